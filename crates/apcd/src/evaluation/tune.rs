//! Evidence-based tuning: maximise `Σ_n log p(Z^n)` over log-scale scalars of the model
//! (docs/derivation.md §8.3).

use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linear::{LinearGaussianModel, LinearGaussianParams};
use crate::steps::Steps;

use super::closed_loop::{group_log_likelihoods, log_evidence, pattern_groups, prior_policy};
use crate::linear::LinearGaussianPolicy;

/// A scalar of the model that [`tune`] can set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TuneParam {
    /// `σ²`: the prior covariance becomes `S_t = σ² I` at every step.
    Sigma2,
    /// A factor `c` on the feature noise: `R_t ← c R_t`.
    FeatureScale,
    /// A factor `c` on the process noise: `Q_t ← c Q_t`.
    ProcessScale,
    /// A factor `c` on the learned policy's covariance, `Σ*_t ← c Σ*_t` (every
    /// component's for V-APCD; docs/derivation.md §8.6): a scalar of the policy, not of the
    /// model, so only the held-out objective ([`super::heldout`]) can tune it.
    CovScale,
}

impl TuneParam {
    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            TuneParam::Sigma2 => "sigma2",
            TuneParam::FeatureScale => "feature_scale",
            TuneParam::ProcessScale => "process_scale",
            TuneParam::CovScale => crate::linear::COV_SCALE,
        }
    }

    /// Parses `sigma2`, `feature_scale`, `process_scale` or `cov_scale`.
    pub fn parse(s: &str) -> Option<Self> {
        match s.trim() {
            "sigma2" => Some(TuneParam::Sigma2),
            "feature_scale" => Some(TuneParam::FeatureScale),
            "process_scale" => Some(TuneParam::ProcessScale),
            "cov_scale" => Some(TuneParam::CovScale),
            _ => None,
        }
    }

    /// Whether the scalar belongs to the learned policy ([`TuneParam::CovScale`]) rather
    /// than to the model.
    pub fn is_policy_scalar(self) -> bool {
        self == TuneParam::CovScale
    }

    /// The default search range of `log10` of the value: `σ²` in `[10⁻⁶, 10¹⁰]`, the
    /// model's factors in `[10⁻⁸, 10⁸]`, `cov_scale` in `[10⁻⁴, 10⁸]`.
    fn range(self) -> (f64, f64) {
        match self {
            TuneParam::Sigma2 => (-6.0, 10.0),
            TuneParam::FeatureScale | TuneParam::ProcessScale => (-8.0, 8.0),
            TuneParam::CovScale => (-4.0, 8.0),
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
    /// The value of every tuned parameter (not its logarithm), in the order asked for;
    /// the flat ones ([`TuneResult::flat`]) are left out: the model keeps its own.
    pub values: Vec<(TuneParam, f64)>,
    /// `Σ_n log p(Z^n)` of the tuned model.
    pub log_evidence: f64,
    /// The parameters whose optimum lies at an end of the search range.
    pub at_bound: Vec<TuneParam>,
    /// The parameters the evidence does not depend on (equal on their whole grid, e.g.
    /// `sigma2` when no feature sees the action or nothing is observed): not tuned, the
    /// model's value left as it was.
    pub flat: Vec<TuneParam>,
    /// Combinations of the tuned parameters the evidence hardly tells apart: unit
    /// directions in `log10` space (one entry per tuned parameter, in order) along which
    /// the evidence changes by less than [`IDENTIFIED`] over one decade at the optimum
    /// (a ridge: the parameters are not separately identified).
    pub ridges: Vec<Vec<(TuneParam, f64)>>,
    /// The number of evidence evaluations.
    pub evaluations: usize,
    /// The model with the tuned values.
    pub model: LinearGaussianModel,
}

/// The model with the given values set: `S_t = σ² I`, `R_t ← c R_t`, `Q_t ← c Q_t`
/// (docs/derivation.md §8.3); `cov_scale`, a scalar of the policy, leaves the model as it
/// is (it is checked, and applied to the learned policy by the caller).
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
                message: format!(
                    "must be finite and positive, found {}",
                    crate::error::Num(v)
                ),
            });
        }
        match param {
            TuneParam::Sigma2 => {
                p.prior.cov = Steps::Constant(DMatrix::identity(p.action_dim, p.action_dim) * v)
            }
            TuneParam::FeatureScale => p.emission.cov = p.emission.cov.map(|r| r * v),
            TuneParam::ProcessScale => p.transition.cov = p.transition.cov.map(|q| q * v),
            TuneParam::CovScale => {}
        }
    }
    LinearGaussianModel::new(p)
}

/// The objective: `Σ_n log p(Z^n)` at `log10` values `x`, `−∞` where the model or the
/// filter fails or the sum is NaN.
fn objective(
    base: &LinearGaussianParams,
    demos: &Demonstrations,
    params: &[TuneParam],
    x: &[f64],
) -> f64 {
    match model_at(base, params, x).and_then(|m| log_evidence(&m, demos)) {
        Ok(v) => finite_or_neg_inf(v.iter().sum()),
        Err(_) => f64::NEG_INFINITY,
    }
}

/// `s`, or `−∞` if it is NaN.
fn finite_or_neg_inf(s: f64) -> f64 {
    if s.is_nan() {
        f64::NEG_INFINITY
    } else {
        s
    }
}

/// The change of the evidence over one decade (`½ |λ|` for a curvature `λ` in `log10`
/// units) below which a direction counts as not identified: a likelihood ratio of `e^½`.
pub const IDENTIFIED: f64 = 0.5;

/// Relative spread of the evidence over a parameter's whole grid below which the
/// parameter counts as flat (rounding, not information).
const FLAT: f64 = 1e-12;

/// The model at `log10` values `x` of `params` ([`apply_params`] of `10^x`).
pub(crate) fn model_at(
    base: &LinearGaussianParams,
    params: &[TuneParam],
    x: &[f64],
) -> Result<LinearGaussianModel> {
    let values: Vec<(TuneParam, f64)> = params
        .iter()
        .zip(x)
        .map(|(&p, &l)| (p, 10f64.powf(l)))
        .collect();
    apply_params(base, &values)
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
    check_params(params)?;
    check_model_scalars(params)?;
    let base = model.params();
    search(base, params, settings, &mut |x| {
        objective(base, demos, params, x)
    })
}

/// A scalar of the policy (`cov_scale`) is an error for the evidence, which does not
/// depend on it (it is the prior closed loop's).
fn check_model_scalars(params: &[TuneParam]) -> Result<()> {
    match params.iter().find(|p| p.is_policy_scalar()) {
        Some(p) => Err(Error::Invalid {
            what: "tune parameters".into(),
            step: None,
            message: format!(
                "{} scales the learned policy, which the evidence does not see; tune it with the held-out objective",
                p.name()
            ),
        }),
        None => Ok(()),
    }
}

/// No parameter or one named twice is an error.
pub(crate) fn check_params(params: &[TuneParam]) -> Result<()> {
    if params.is_empty() {
        return Err(Error::Invalid {
            what: "tune parameters".into(),
            step: None,
            message: "name at least one of sigma2, feature_scale, process_scale, cov_scale".into(),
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
    Ok(())
}

/// The search of [`tune`] on the objective `eval` (the evidence at `log10` values):
/// coordinate sweeps of grid and golden-section search ([`coordinate_sweeps`]), for more
/// than one parameter a joint refinement by projected Newton steps ([`refine_jointly`],
/// so that the result does not depend on the order of the parameters on a ridge), then the
/// curvature at the optimum for the ridges ([`ridges_at`]). Flat parameters are skipped
/// and left as the model has them.
pub(crate) fn search(
    base: &LinearGaussianParams,
    params: &[TuneParam],
    settings: &TuneSettings,
    eval: &mut dyn FnMut(&[f64]) -> f64,
) -> Result<TuneResult> {
    let ranges: Vec<(f64, f64)> = params.iter().map(|&p| range_of(settings, p)).collect();
    let mut evaluations = 0usize;
    let mut eval = |x: &[f64]| {
        evaluations += 1;
        eval(x)
    };
    let mut x = start(params, &|p| range_of(settings, p));
    let mut fx = eval(&x);
    let mut flat = vec![false; params.len()];
    coordinate_sweeps(settings, &ranges, &mut eval, &mut x, &mut fx, &mut flat);
    if !fx.is_finite() {
        return Err(Error::Invalid {
            what: "tune".into(),
            step: None,
            message: "the evidence is not finite anywhere in the search range".into(),
        });
    }
    let free: Vec<usize> = (0..params.len()).filter(|&k| !flat[k]).collect();
    if free.len() > 1 {
        refine_jointly(&ranges, &free, &mut eval, &mut x, &mut fx);
    }
    let ridges = if free.is_empty() {
        Vec::new()
    } else {
        ridges_at(&ranges, &free, &mut eval, &x, fx)
            .into_iter()
            .map(|v| free.iter().zip(v).map(|(&k, c)| (params[k], c)).collect())
            .collect()
    };
    let values: Vec<(TuneParam, f64)> = free
        .iter()
        .map(|&k| (params[k], 10f64.powf(x[k])))
        .collect();
    let at_bound = free
        .iter()
        .filter(|&&k| {
            let (lo, hi) = ranges[k];
            (x[k] - lo).abs() < 2.0 * settings.tolerance
                || (hi - x[k]).abs() < 2.0 * settings.tolerance
        })
        .map(|&k| params[k])
        .collect();
    let model = apply_params(base, &values)?;
    Ok(TuneResult {
        values,
        log_evidence: fx,
        at_bound,
        flat: (0..params.len())
            .filter(|&k| flat[k])
            .map(|k| params[k])
            .collect(),
        ridges,
        evaluations,
        model,
    })
}

/// Coordinate sweeps (docs/derivation.md §8.3): for each coordinate in turn a coarse grid
/// over its range, then golden-section search in the bracket of one grid step either side
/// of the best grid point; repeated for `settings.sweeps` sweeps (one for a single
/// parameter) or until a sweep improves the evidence by less than `1e-9` relatively. A
/// coordinate whose grid is flat (every value within [`FLAT`] of the others) is marked in
/// `flat` and not moved.
fn coordinate_sweeps(
    settings: &TuneSettings,
    ranges: &[(f64, f64)],
    eval: &mut dyn FnMut(&[f64]) -> f64,
    x: &mut [f64],
    fx: &mut f64,
    flat: &mut [bool],
) {
    let sweeps = if x.len() == 1 {
        1
    } else {
        settings.sweeps.max(1)
    };
    for _ in 0..sweeps {
        let before = *fx;
        for k in 0..x.len() {
            if flat[k] {
                continue;
            }
            let (lo, hi) = ranges[k];
            let (steps, h) = grid(lo, hi, settings.grid_step);
            let mut grid_best = (x[k], *fx);
            let (mut low, mut high) = (*fx, *fx);
            for i in 0..=steps {
                let mut y = x.to_vec();
                y[k] = lo + i as f64 * h;
                let v = eval(&y);
                low = low.min(v);
                high = high.max(v);
                if v > grid_best.1 {
                    grid_best = (y[k], v);
                }
            }
            if high.is_finite() && low.is_finite() && high - low <= FLAT * high.abs().max(1.0) {
                flat[k] = true;
                continue;
            }
            let (a, b) = ((grid_best.0 - h).max(lo), (grid_best.0 + h).min(hi));
            let (xk, fk) = golden_max(
                |l| {
                    let mut y = x.to_vec();
                    y[k] = l;
                    eval(&y)
                },
                a,
                b,
                settings.tolerance,
                grid_best,
            );
            if fk >= *fx {
                x[k] = xk;
                *fx = fk;
            }
        }
        if fx.is_finite() && (*fx - before).abs() <= 1e-9 * fx.abs().max(1.0) {
            break;
        }
    }
}

/// The step of the finite differences in `log10` units.
const DIFF_STEP: f64 = 1e-2;

/// The gradient and Hessian of `eval` at `x` in the coordinates `free` (central finite
/// differences of step [`DIFF_STEP`], the points shifted inside the box where `x` is
/// within a step of a bound). `None` if a value is not finite.
fn derivatives(
    ranges: &[(f64, f64)],
    free: &[usize],
    eval: &mut dyn FnMut(&[f64]) -> f64,
    x: &[f64],
    fx: f64,
) -> Option<(DVector<f64>, DMatrix<f64>)> {
    let k = free.len();
    let h = DIFF_STEP;
    // The centre of the stencil, at least one step inside the box.
    let mut c = x.to_vec();
    for &i in free {
        let (lo, hi) = ranges[i];
        c[i] = c[i].clamp(lo + h, hi - h);
    }
    let at = |eval: &mut dyn FnMut(&[f64]) -> f64, shifts: &[(usize, f64)]| {
        let mut y = c.clone();
        for &(i, d) in shifts {
            y[free[i]] += d;
        }
        eval(&y)
    };
    let f0 = if c == x { fx } else { at(eval, &[]) };
    let mut g = DVector::zeros(k);
    let mut hess = DMatrix::zeros(k, k);
    for i in 0..k {
        let (fp, fm) = (at(eval, &[(i, h)]), at(eval, &[(i, -h)]));
        g[i] = (fp - fm) / (2.0 * h);
        hess[(i, i)] = (fp - 2.0 * f0 + fm) / (h * h);
        for j in 0..i {
            let fpp = at(eval, &[(i, h), (j, h)]);
            let fpm = at(eval, &[(i, h), (j, -h)]);
            let fmp = at(eval, &[(i, -h), (j, h)]);
            let fmm = at(eval, &[(i, -h), (j, -h)]);
            let v = (fpp - fpm - fmp + fmm) / (4.0 * h * h);
            hess[(i, j)] = v;
            hess[(j, i)] = v;
        }
    }
    (g.iter().chain(hess.iter()).all(|v| v.is_finite()) && f0.is_finite()).then_some((g, hess))
}

/// Joint refinement after the coordinate sweeps (docs/derivation.md §8.3): up to 30
/// projected Newton steps on the `log10` values of `free`, `s = −Σ_i (vᵢᵀg / λᵢ) vᵢ` over
/// the eigenpairs of the Hessian with `λᵢ < 0`, and a gradient step `(vᵢᵀg) vᵢ` along the
/// others (flat or convex: a ridge is followed, not stopped at); each step capped at one
/// decade, projected onto the box and halved until it improves the evidence. Coordinate
/// search zig-zags on a ridge and stops where the order of the parameters leaves it; this
/// moves along the ridge to the joint optimum.
fn refine_jointly(
    ranges: &[(f64, f64)],
    free: &[usize],
    eval: &mut dyn FnMut(&[f64]) -> f64,
    x: &mut [f64],
    fx: &mut f64,
) {
    for _ in 0..30 {
        let Some((g, hess)) = derivatives(ranges, free, eval, x, *fx) else {
            return;
        };
        let eig = SymmetricEigen::new(hess);
        let mut step = DVector::zeros(free.len());
        for i in 0..free.len() {
            let v = eig.eigenvectors.column(i);
            let along = v.dot(&g);
            let lambda = eig.eigenvalues[i];
            step += if lambda < -1e-12 {
                -along / lambda
            } else {
                along
            } * v;
        }
        let longest = step.amax();
        if longest > 1.0 {
            step /= longest;
        }
        let mut improved = false;
        for _ in 0..20 {
            let mut y = x.to_vec();
            for (i, &k) in free.iter().enumerate() {
                let (lo, hi) = ranges[k];
                y[k] = (y[k] + step[i]).clamp(lo, hi);
            }
            let v = eval(&y);
            if v > *fx {
                let gain = v - *fx;
                x.copy_from_slice(&y);
                *fx = v;
                improved = gain > 1e-10 * fx.abs().max(1.0);
                break;
            }
            step /= 2.0;
        }
        if !improved {
            return;
        }
    }
}

/// The ridges at the optimum `x`: the unit eigenvectors (in the coordinates `free`) of the
/// evidence's Hessian in `log10` units whose curvature changes the evidence by less than
/// [`IDENTIFIED`] over a decade, `½ |λ| < IDENTIFIED`. Only for two or more coordinates
/// (a single flat one is reported as flat).
fn ridges_at(
    ranges: &[(f64, f64)],
    free: &[usize],
    eval: &mut dyn FnMut(&[f64]) -> f64,
    x: &[f64],
    fx: f64,
) -> Vec<Vec<f64>> {
    if free.len() < 2 {
        return Vec::new();
    }
    let Some((_, hess)) = derivatives(ranges, free, eval, x, fx) else {
        return Vec::new();
    };
    let eig = SymmetricEigen::new(hess);
    (0..free.len())
        .filter(|&i| 0.5 * eig.eigenvalues[i].abs() < IDENTIFIED)
        .map(|i| {
            let v = eig.eigenvectors.column(i);
            // The sign fixed by the largest entry, positive.
            let sign = if v[v.iamax()] < 0.0 { -1.0 } else { 1.0 };
            v.iter().map(|c| sign * c).collect()
        })
        .collect()
}

/// The start of the search: factors at 1, `σ²` at the middle of its range (replaced by
/// the grid's best).
fn start(params: &[TuneParam], range: &dyn Fn(TuneParam) -> (f64, f64)) -> Vec<f64> {
    params
        .iter()
        .map(|&p| match p {
            TuneParam::Sigma2 => {
                let (lo, hi) = range(p);
                0.5 * (lo + hi)
            }
            _ => 0.0,
        })
        .collect()
}

/// The grid over `[lo, hi]`: `steps` intervals of width `h` (about `step`); the points are
/// `lo + i·h`, `i = 0..=steps`.
fn grid(lo: f64, hi: f64, step: f64) -> (usize, f64) {
    let steps = ((hi - lo) / step).round().max(1.0) as usize;
    (steps, (hi - lo) / steps as f64)
}

/// The model and prior policy at one point of an [`EvidenceCache`], and the evidence of
/// each demonstration there once computed.
struct Point {
    /// `None` if the model does not validate at this point.
    model: OnceLock<Option<(LinearGaussianModel, LinearGaussianPolicy)>>,
    /// Per demonstration: not yet computed, or `log p(Z^n)` (`None` if the filter fails).
    values: Mutex<Vec<Option<Option<f64>>>>,
}

/// The per-demonstration evidence `log p(Z^n)` at points of the search of [`tune`],
/// computed once and shared, for tuning many subsets of the same demonstrations (the
/// evidence-tuned rows of the paper's sweep).
///
/// The demonstrations are independent under the prior, so the evidence of a subset is the
/// sum over its members of their own `log p(Z^n)`; [`EvidenceCache::tune`] of a subset
/// runs the search of [`tune`] on these sums and returns exactly what [`tune`] returns for
/// the selected demonstrations (the same values summed in the same order; the
/// demonstrations of one observation pattern share the filter's covariance pass, which
/// changes no value). Safe to use from several threads; every value is the same whoever
/// computes it.
pub struct EvidenceCache<'a> {
    model: &'a LinearGaussianModel,
    demos: &'a Demonstrations,
    params: Vec<TuneParam>,
    /// Keyed by the bits of the `log10` values.
    points: Mutex<HashMap<Vec<u64>, Arc<Point>>>,
}

impl<'a> EvidenceCache<'a> {
    /// An empty cache for tuning `params` of `model` on subsets of `demos`.
    ///
    /// # Errors
    /// As [`tune`]: no parameter or one named twice; demonstrations that do not fit.
    pub fn new(
        model: &'a LinearGaussianModel,
        demos: &'a Demonstrations,
        params: &[TuneParam],
    ) -> Result<Self> {
        demos.check_fits(model.feature_dim(), model.horizon())?;
        check_params(params)?;
        check_model_scalars(params)?;
        Ok(Self {
            model,
            demos,
            params: params.to_vec(),
            points: Mutex::new(HashMap::new()),
        })
    }

    /// The points of `log10` values every search with `settings` evaluates first (its
    /// start and the grid of the first coordinate), for computing them ahead
    /// ([`EvidenceCache::prefetch`]), e.g. in parallel.
    pub fn grid_points(&self, settings: &TuneSettings) -> Vec<Vec<f64>> {
        let range = |p: TuneParam| range_of(settings, p);
        let x = start(&self.params, &range);
        let (lo, hi) = range(self.params[0]);
        let (steps, h) = grid(lo, hi, settings.grid_step);
        let mut out = vec![x.clone()];
        out.extend((0..=steps).map(|i| {
            let mut y = x.clone();
            y[0] = lo + i as f64 * h;
            y
        }));
        out
    }

    /// Computes `log p(Z^n)` at `log10` values `x` for every demonstration `n` of `seqs`
    /// not computed yet.
    ///
    /// # Panics
    /// If a demonstration index is out of range.
    pub fn prefetch(&self, x: &[f64], seqs: &[usize]) {
        self.values(x, seqs);
    }

    /// `Σ_{n ∈ subset} log p(Z^n)` at `log10` values `x` (in the order of `subset`), `−∞`
    /// where the model or a filter fails or the sum is NaN: the objective of [`tune`] on
    /// the selected demonstrations.
    ///
    /// # Panics
    /// If a demonstration index is out of range.
    pub fn evidence(&self, x: &[f64], subset: &[usize]) -> f64 {
        match self
            .values(x, subset)
            .into_iter()
            .collect::<Option<Vec<f64>>>()
        {
            Some(v) => finite_or_neg_inf(v.iter().sum()),
            None => f64::NEG_INFINITY,
        }
    }

    /// [`tune`] on the demonstrations `subset` (indices into the cache's demonstrations):
    /// the same search and the same result as `tune(model, &demos.select(subset)?, …)`.
    ///
    /// # Errors
    /// An empty subset; no finite evidence anywhere on the grid.
    ///
    /// # Panics
    /// If a demonstration index is out of range.
    pub fn tune(&self, subset: &[usize], settings: &TuneSettings) -> Result<TuneResult> {
        if subset.is_empty() {
            return Err(Error::NoSequences);
        }
        search(self.model.params(), &self.params, settings, &mut |x| {
            self.evidence(x, subset)
        })
    }

    /// The point at `x`, created empty if new.
    fn point(&self, x: &[f64]) -> Arc<Point> {
        let key: Vec<u64> = x.iter().map(|v| v.to_bits()).collect();
        let mut points = self.points.lock().expect("no panic while holding the lock");
        points
            .entry(key)
            .or_insert_with(|| {
                Arc::new(Point {
                    model: OnceLock::new(),
                    values: Mutex::new(vec![None; self.demos.len()]),
                })
            })
            .clone()
    }

    /// `log p(Z^n)` at `x` for each `n` of `seqs` (`None` where the model or the filter
    /// fails), computing the missing ones: one filter per observation pattern.
    fn values(&self, x: &[f64], seqs: &[usize]) -> Vec<Option<f64>> {
        assert!(
            seqs.iter().all(|&s| s < self.demos.len()),
            "demonstration index out of range"
        );
        let point = self.point(x);
        let built = point.model.get_or_init(|| {
            model_at(self.model.params(), &self.params, x)
                .ok()
                .map(|m| {
                    let prior = prior_policy(&m);
                    (m, prior)
                })
        });
        let Some((model, prior)) = built else {
            return vec![None; seqs.len()];
        };
        let missing: Vec<usize> = {
            let v = point
                .values
                .lock()
                .expect("no panic while holding the lock");
            let mut m: Vec<usize> = seqs.iter().copied().filter(|&s| v[s].is_none()).collect();
            m.sort_unstable();
            m.dedup();
            m
        };
        let mut computed = Vec::new();
        for group in pattern_groups(self.demos, &missing) {
            let values = group_log_likelihoods(model, prior, self.demos, &group);
            match values {
                Ok(v) => computed.extend(group.into_iter().zip(v.into_iter().map(Some))),
                Err(_) => computed.extend(group.into_iter().map(|s| (s, None))),
            }
        }
        let mut v = point
            .values
            .lock()
            .expect("no panic while holding the lock");
        for (s, value) in computed {
            v[s] = Some(value);
        }
        seqs.iter()
            .map(|&s| v[s].expect("computed above"))
            .collect()
    }
}

/// The `log10` search range of `p`: the override in `settings` or the default.
fn range_of(settings: &TuneSettings, p: TuneParam) -> (f64, f64) {
    settings
        .ranges
        .iter()
        .find(|r| r.0 == p)
        .map(|r| (r.1, r.2))
        .unwrap_or_else(|| p.range())
}
