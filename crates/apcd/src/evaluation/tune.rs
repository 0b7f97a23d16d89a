//! Evidence-based tuning: maximise `Σ_n log p(Z^n)` over log-scale scalars of the model
//! (docs/derivation.md §8.3).

use nalgebra::DMatrix;

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linear::{LinearGaussianModel, LinearGaussianParams};
use crate::steps::Steps;

use super::closed_loop::log_evidence;

/// A scalar of the model that [`tune`] can set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TuneParam {
    /// `σ²`: the prior covariance becomes `S_t = σ² I` at every step.
    Sigma2,
    /// A factor `c` on the feature noise: `R_t ← c R_t`.
    FeatureScale,
    /// A factor `c` on the process noise: `Q_t ← c Q_t`.
    ProcessScale,
}

impl TuneParam {
    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            TuneParam::Sigma2 => "sigma2",
            TuneParam::FeatureScale => "feature_scale",
            TuneParam::ProcessScale => "process_scale",
        }
    }

    /// Parses `sigma2`, `feature_scale` or `process_scale`.
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim() {
            "sigma2" => Some(TuneParam::Sigma2),
            "feature_scale" => Some(TuneParam::FeatureScale),
            "process_scale" => Some(TuneParam::ProcessScale),
            _ => None,
        }
    }

    /// The default search range of `log10` of the value: `σ²` in `[10⁻⁶, 10¹⁰]`, the
    /// factors in `[10⁻⁸, 10⁸]`.
    fn range(self) -> (f64, f64) {
        match self {
            TuneParam::Sigma2 => (-6.0, 10.0),
            TuneParam::FeatureScale | TuneParam::ProcessScale => (-8.0, 8.0),
        }
    }
}

/// The search: a coarse grid on `log10` per coordinate, then golden-section refinement in
/// the bracket around the best grid point, coordinate after coordinate, for a few sweeps.
#[derive(Debug, Clone, PartialEq)]
pub struct TuneSettings {
    /// Grid spacing in `log10` (default 0.5).
    pub grid_step: f64,
    /// Golden-section tolerance in `log10` (default 1e-4).
    pub tolerance: f64,
    /// Coordinate sweeps (default 4; one suffices for a single parameter).
    pub sweeps: usize,
    /// Overrides of the `log10` search range per parameter.
    pub ranges: Vec<(TuneParam, f64, f64)>,
}

impl Default for TuneSettings {
    fn default() -> Self {
        Self {
            grid_step: 0.5,
            tolerance: 1e-4,
            sweeps: 4,
            ranges: Vec::new(),
        }
    }
}

/// The tuned values, the evidence there and the tuned model.
#[derive(Debug, Clone)]
pub struct TuneResult {
    /// The value of every tuned parameter (not its logarithm), in the order asked for.
    pub values: Vec<(TuneParam, f64)>,
    /// `Σ_n log p(Z^n)` of the tuned model.
    pub log_evidence: f64,
    /// The parameters whose optimum lies at an end of the search range.
    pub at_bound: Vec<TuneParam>,
    /// The number of evidence evaluations.
    pub evaluations: usize,
    /// The model with the tuned values.
    pub model: LinearGaussianModel,
}

/// The model with the given values set: `S_t = σ² I`, `R_t ← c R_t`, `Q_t ← c Q_t`
/// (docs/derivation.md §8.3).
///
/// # Errors
/// A value that is not finite and positive; the rebuilt model's validation.
pub fn apply_params(
    base: &LinearGaussianParams,
    values: &[(TuneParam, f64)],
) -> Result<LinearGaussianModel> {
    let mut p = base.clone();
    for &(param, v) in values {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::Invalid {
                what: param.name().into(),
                step: None,
                message: format!("must be finite and positive, found {v}"),
            });
        }
        match param {
            TuneParam::Sigma2 => {
                p.prior.cov = Steps::Constant(DMatrix::identity(p.action_dim, p.action_dim) * v)
            }
            TuneParam::FeatureScale => p.emission.cov = p.emission.cov.map(|r| r * v),
            TuneParam::ProcessScale => p.transition.cov = p.transition.cov.map(|q| q * v),
        }
    }
    LinearGaussianModel::new(p)
}

/// The objective: `Σ_n log p(Z^n)` at `log10` values `x`, `−∞` where the model or the
/// filter fails.
struct Objective<'a> {
    base: &'a LinearGaussianParams,
    demos: &'a Demonstrations,
    params: &'a [TuneParam],
    evaluations: usize,
}

impl Objective<'_> {
    fn eval(&mut self, x: &[f64]) -> f64 {
        self.evaluations += 1;
        let values: Vec<(TuneParam, f64)> = self
            .params
            .iter()
            .zip(x)
            .map(|(&p, &l)| (p, 10f64.powf(l)))
            .collect();
        match apply_params(self.base, &values).and_then(|m| log_evidence(&m, self.demos)) {
            Ok(v) => {
                let s: f64 = v.iter().sum();
                if s.is_nan() {
                    f64::NEG_INFINITY
                } else {
                    s
                }
            }
            Err(_) => f64::NEG_INFINITY,
        }
    }
}

/// Golden-section search for the maximum of `f` on `[a, b]` to width `tol`; returns the
/// best point seen and its value (with the ends' values `fa`, `fb` as candidates).
fn golden_max(
    mut f: impl FnMut(f64) -> f64,
    mut a: f64,
    mut b: f64,
    tol: f64,
    start: (f64, f64),
) -> (f64, f64) {
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let mut best = start;
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let mut fc = f(c);
    let mut fd = f(d);
    while (b - a).abs() > tol {
        if fc >= fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
        for (x, v) in [(c, fc), (d, fd)] {
            if v > best.1 {
                best = (x, v);
            }
        }
    }
    best
}

/// Maximises `Σ_n log p(Z^n)` (the exact evidence under the prior closed loop) over the
/// named scalars on a `log10` scale (docs/derivation.md §8.3): for each coordinate in
/// turn a coarse grid over its range, then golden-section search in the bracket of one
/// grid step either side of the best grid point; repeated for `settings.sweeps` sweeps
/// (one for a single parameter) or until a sweep improves the evidence by less than
/// `1e-9` relatively. Unnamed scalars keep the model's values; the factors start at 1 and
/// `σ²` at the best grid point.
///
/// # Errors
/// No parameter or one named twice; demonstrations that do not fit the model; no finite
/// evidence anywhere on the grid.
pub fn tune(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    params: &[TuneParam],
    settings: &TuneSettings,
) -> Result<TuneResult> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    if params.is_empty() {
        return Err(Error::Invalid {
            what: "tune parameters".into(),
            step: None,
            message: "name at least one of sigma2, feature_scale, process_scale".into(),
        });
    }
    for (i, p) in params.iter().enumerate() {
        if params[..i].contains(p) {
            return Err(Error::Invalid {
                what: "tune parameters".into(),
                step: None,
                message: format!("{} named twice", p.name()),
            });
        }
    }
    let range = |p: TuneParam| {
        settings
            .ranges
            .iter()
            .find(|r| r.0 == p)
            .map(|r| (r.1, r.2))
            .unwrap_or_else(|| p.range())
    };
    let base = model.params();
    let mut obj = Objective {
        base,
        demos,
        params,
        evaluations: 0,
    };
    // Start: factors at 1, σ² at the middle of its range (replaced by the grid's best).
    let mut x: Vec<f64> = params
        .iter()
        .map(|&p| match p {
            TuneParam::Sigma2 => {
                let (lo, hi) = range(p);
                0.5 * (lo + hi)
            }
            _ => 0.0,
        })
        .collect();
    let mut fx = obj.eval(&x);
    let sweeps = if params.len() == 1 {
        1
    } else {
        settings.sweeps.max(1)
    };
    for _ in 0..sweeps {
        let before = fx;
        for k in 0..params.len() {
            let (lo, hi) = range(params[k]);
            let steps = ((hi - lo) / settings.grid_step).round().max(1.0) as usize;
            let h = (hi - lo) / steps as f64;
            let mut grid_best = (x[k], fx);
            for i in 0..=steps {
                let mut y = x.clone();
                y[k] = lo + i as f64 * h;
                let v = obj.eval(&y);
                if v > grid_best.1 {
                    grid_best = (y[k], v);
                }
            }
            let (a, b) = ((grid_best.0 - h).max(lo), (grid_best.0 + h).min(hi));
            let (xk, fk) = golden_max(
                |l| {
                    let mut y = x.clone();
                    y[k] = l;
                    obj.eval(&y)
                },
                a,
                b,
                settings.tolerance,
                grid_best,
            );
            if fk >= fx {
                x[k] = xk;
                fx = fk;
            }
        }
        if fx.is_finite() && (fx - before).abs() <= 1e-9 * fx.abs().max(1.0) {
            break;
        }
    }
    if !fx.is_finite() {
        return Err(Error::Invalid {
            what: "tune".into(),
            step: None,
            message: "the evidence is not finite anywhere in the search range".into(),
        });
    }
    let values: Vec<(TuneParam, f64)> = params
        .iter()
        .zip(&x)
        .map(|(&p, &l)| (p, 10f64.powf(l)))
        .collect();
    let at_bound = params
        .iter()
        .zip(&x)
        .filter(|(&p, &l)| {
            let (lo, hi) = range(p);
            (l - lo).abs() < 2.0 * settings.tolerance || (hi - l).abs() < 2.0 * settings.tolerance
        })
        .map(|(&p, _)| p)
        .collect();
    let model = apply_params(base, &values)?;
    Ok(TuneResult {
        values,
        log_evidence: fx,
        at_bound,
        evaluations: obj.evaluations,
        model,
    })
}
