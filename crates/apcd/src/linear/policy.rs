//! Linear-Gaussian policies and the V-APCD mixture policy.

use nalgebra::{Cholesky, DMatrix, DVector, SymmetricEigen};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::backward::Quadratic;
use crate::linalg::LN_2PI;
use crate::policy::{log_sum_exp, Policy};

/// One step of a linear-Gaussian policy `π_t(u|x) = N(u; K x + k, Σ)`.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianStep {
    gain: DMatrix<f64>,
    offset: DVector<f64>,
    cov: DMatrix<f64>,
    /// Lower Cholesky factor of `Σ`.
    chol: DMatrix<f64>,
    log_det: f64,
}

impl LinearGaussianStep {
    /// A step with gain `K` (`m × n`), offset `k` and covariance `Σ`; `None` if `Σ` is not
    /// positive definite.
    pub fn new(gain: DMatrix<f64>, offset: DVector<f64>, cov: DMatrix<f64>) -> Option<Self> {
        let chol = Cholesky::new(cov.clone())?.unpack();
        let log_det = 2.0 * chol.diagonal().iter().map(|d| d.ln()).sum::<f64>();
        Some(Self {
            gain,
            offset,
            cov,
            chol,
            log_det,
        })
    }

    /// A step from its parts and the lower Cholesky factor of `Σ` (not checked).
    pub(crate) fn from_parts(
        gain: DMatrix<f64>,
        offset: DVector<f64>,
        cov: DMatrix<f64>,
        chol: DMatrix<f64>,
    ) -> Self {
        let log_det = 2.0 * chol.diagonal().iter().map(|d| d.ln()).sum::<f64>();
        Self {
            gain,
            offset,
            cov,
            chol,
            log_det,
        }
    }

    /// `K_t`.
    pub fn gain(&self) -> &DMatrix<f64> {
        &self.gain
    }

    /// `k_t`.
    pub fn offset(&self) -> &DVector<f64> {
        &self.offset
    }

    /// `Σ_t`.
    pub fn cov(&self) -> &DMatrix<f64> {
        &self.cov
    }

    /// The lower Cholesky factor of `Σ_t`.
    pub fn cov_cholesky(&self) -> &DMatrix<f64> {
        &self.chol
    }

    /// `K x + k`.
    pub fn mean(&self, x: &DVector<f64>) -> DVector<f64> {
        &self.gain * x + &self.offset
    }

    /// `log N(u; K x + k, Σ)`.
    pub fn log_density(&self, x: &DVector<f64>, u: &DVector<f64>) -> f64 {
        let r = u - self.mean(x);
        let w = self
            .chol
            .solve_lower_triangular(&r)
            .expect("positive Cholesky diagonal");
        -0.5 * (w.norm_squared() + self.log_det + r.len() as f64 * LN_2PI)
    }

    /// `K x + k + L e`, `e ~ N(0, I)`, `Σ = L Lᵀ`.
    pub fn sample(&self, x: &DVector<f64>, rng: &mut dyn Rng) -> DVector<f64> {
        let e = DVector::from_fn(self.offset.len(), |_, _| {
            <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
        });
        self.mean(x) + &self.chol * e
    }
}

/// A time-varying linear-Gaussian policy `π_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)`,
/// as both APCDs return for linear-Gaussian models (SPEC §3).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianPolicy {
    steps: Vec<LinearGaussianStep>,
}

impl LinearGaussianPolicy {
    /// A policy from its steps `t = 0..=T`.
    ///
    /// # Panics
    /// If `steps` is empty.
    pub fn new(steps: Vec<LinearGaussianStep>) -> Self {
        assert!(!steps.is_empty(), "a policy has at least one step");
        Self { steps }
    }

    /// The steps `t = 0..=T`.
    pub fn steps(&self) -> &[LinearGaussianStep] {
        &self.steps
    }

    /// Step `t`.
    pub fn step(&self, t: usize) -> &LinearGaussianStep {
        &self.steps[t]
    }

    /// `K*_t x + k*_t`.
    pub fn mean_action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        self.steps[t].mean(x)
    }
}

impl Policy for LinearGaussianPolicy {
    type State = DVector<f64>;
    type Action = DVector<f64>;

    fn horizon(&self) -> usize {
        self.steps.len() - 1
    }

    fn action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        self.mean_action(t, x)
    }

    fn log_density(&self, t: usize, x: &DVector<f64>, u: &DVector<f64>) -> f64 {
        self.steps[t].log_density(x, u)
    }

    fn sample(&self, t: usize, x: &DVector<f64>, rng: &mut dyn Rng) -> DVector<f64> {
        self.steps[t].sample(x, rng)
    }
}

/// A Gaussian `N(μ, C)`, e.g. a smoothing marginal `p(x_t | Z)` (SPEC §3.5).
#[derive(Debug, Clone, PartialEq)]
pub struct Gaussian {
    /// `μ`.
    pub mean: DVector<f64>,
    /// `C` (symmetric positive semidefinite).
    pub cov: DMatrix<f64>,
}

/// `log N(x; μ, C)` evaluator for a possibly singular `C`: on the support
/// `μ + range(C)` the density of the non-degenerate part, `−∞` off it.
#[derive(Debug, Clone)]
pub(crate) enum LogDensity {
    /// `C` positive definite: lower Cholesky factor and `log det C`.
    Full {
        mean: DVector<f64>,
        chol: DMatrix<f64>,
        log_det: f64,
    },
    /// `C` singular: eigenvectors and eigenvalues of its range, eigenvectors of its null space.
    Degenerate {
        mean: DVector<f64>,
        range: DMatrix<f64>,
        eigenvalues: DVector<f64>,
        null: DMatrix<f64>,
    },
}

impl LogDensity {
    pub fn new(g: &Gaussian) -> Self {
        if let Some(c) = Cholesky::new(g.cov.clone()) {
            let chol = c.unpack();
            let log_det = 2.0 * chol.diagonal().iter().map(|d| d.ln()).sum::<f64>();
            return LogDensity::Full {
                mean: g.mean.clone(),
                chol,
                log_det,
            };
        }
        let n = g.cov.nrows();
        let eig = SymmetricEigen::new(g.cov.clone());
        let tol = 100.0 * n as f64 * f64::EPSILON * eig.eigenvalues.amax().max(f64::MIN_POSITIVE);
        let keep: Vec<usize> = (0..n).filter(|&i| eig.eigenvalues[i] > tol).collect();
        let drop: Vec<usize> = (0..n).filter(|&i| eig.eigenvalues[i] <= tol).collect();
        LogDensity::Degenerate {
            mean: g.mean.clone(),
            range: eig.eigenvectors.select_columns(&keep),
            eigenvalues: DVector::from_iterator(
                keep.len(),
                keep.iter().map(|&i| eig.eigenvalues[i]),
            ),
            null: eig.eigenvectors.select_columns(&drop),
        }
    }

    pub fn eval(&self, x: &DVector<f64>) -> f64 {
        match self {
            LogDensity::Full {
                mean,
                chol,
                log_det,
            } => {
                let w = chol
                    .solve_lower_triangular(&(x - mean))
                    .expect("positive Cholesky diagonal");
                -0.5 * (w.norm_squared() + log_det + x.len() as f64 * LN_2PI)
            }
            LogDensity::Degenerate {
                mean,
                range,
                eigenvalues,
                null,
            } => {
                let r = x - mean;
                let off = null.tr_mul(&r).norm();
                if off > 1e-9 * (1.0 + x.norm() + mean.norm()) {
                    return f64::NEG_INFINITY;
                }
                let y = range.tr_mul(&r);
                let mut s = 0.0;
                for i in 0..y.len() {
                    s += y[i] * y[i] / eigenvalues[i] + eigenvalues[i].ln() + LN_2PI;
                }
                -0.5 * s
            }
        }
    }
}

/// One V-APCD component: the policy conditioned on one demonstration `Z^n`, with its
/// value quadratics, smoothing marginals and evidence (SPEC §2, §3.5).
#[derive(Debug, Clone)]
pub struct VanillaComponent {
    /// `π*^n_t(u|x) = p(u_t | x_t, z_t..z_T)`.
    pub policy: LinearGaussianPolicy,
    /// `V*_t(x) = l(z_t..z_T | x_t = x)` up to a constant, `t = 0..=T`.
    pub value: Vec<Quadratic>,
    /// `p(x_t | Z^n) = N(μ_t, C_t)` under the prior closed loop, `t = 0..=T`.
    pub marginals: Vec<Gaussian>,
    /// `log p(Z^n)` under the prior closed loop.
    pub log_likelihood: f64,
}

/// The V-APCD mixture `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)` with
/// `w_{n,t}(x) ∝ p(x_t = x | Z^n)` (SPEC §2), evaluated in log space.
///
/// Where `x` lies off the support of every `p(x_t | Z^n)` (possible only when those
/// marginals are singular) the weights fall back to uniform.
#[derive(Debug, Clone)]
pub struct MixturePolicy {
    components: Vec<VanillaComponent>,
    /// `densities[n][t]` evaluates `log p(x_t = x | Z^n)`.
    densities: Vec<Vec<LogDensity>>,
}

impl MixturePolicy {
    /// The mixture of the given components (all of the same horizon and dimensions).
    ///
    /// # Panics
    /// If `components` is empty or their horizons differ.
    pub fn new(components: Vec<VanillaComponent>) -> Self {
        assert!(
            !components.is_empty(),
            "a mixture has at least one component"
        );
        let steps = components[0].marginals.len();
        assert!(
            components.iter().all(|c| c.marginals.len() == steps),
            "mixture components must share the horizon"
        );
        let densities = components
            .iter()
            .map(|c| c.marginals.iter().map(LogDensity::new).collect())
            .collect();
        Self {
            components,
            densities,
        }
    }

    /// The components, one per demonstration.
    pub fn components(&self) -> &[VanillaComponent] {
        &self.components
    }

    /// `log w_{n,t}(x)` for every component `n` (log-sum-exp normalised).
    pub fn log_weights(&self, t: usize, x: &DVector<f64>) -> Vec<f64> {
        let mut lw: Vec<f64> = self.densities.iter().map(|d| d[t].eval(x)).collect();
        let lse = log_sum_exp(&lw);
        if lse == f64::NEG_INFINITY {
            let u = -(lw.len() as f64).ln();
            lw.iter_mut().for_each(|w| *w = u);
        } else {
            lw.iter_mut().for_each(|w| *w -= lse);
        }
        lw
    }

    /// The mixture mean `Σ_n w_{n,t}(x) (K*_n x + k*_n)`.
    pub fn mean_action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        let lw = self.log_weights(t, x);
        let mut u = DVector::zeros(self.components[0].policy.step(t).offset().len());
        for (c, w) in self.components.iter().zip(lw) {
            if w > f64::NEG_INFINITY {
                u += c.policy.step(t).mean(x) * w.exp();
            }
        }
        u
    }
}

impl Policy for MixturePolicy {
    type State = DVector<f64>;
    type Action = DVector<f64>;

    fn horizon(&self) -> usize {
        self.components[0].policy.horizon()
    }

    fn action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        self.mean_action(t, x)
    }

    fn log_density(&self, t: usize, x: &DVector<f64>, u: &DVector<f64>) -> f64 {
        let lw = self.log_weights(t, x);
        let terms: Vec<f64> = self
            .components
            .iter()
            .zip(lw)
            .map(|(c, w)| w + c.policy.step(t).log_density(x, u))
            .collect();
        log_sum_exp(&terms)
    }

    fn sample(&self, t: usize, x: &DVector<f64>, rng: &mut dyn Rng) -> DVector<f64> {
        let lw = self.log_weights(t, x);
        let r: f64 = rand::RngExt::random(rng);
        let mut acc = 0.0;
        let mut pick = lw.len() - 1;
        for (i, w) in lw.iter().enumerate() {
            acc += w.exp();
            if r < acc {
                pick = i;
                break;
            }
        }
        self.components[pick].policy.step(t).sample(x, rng)
    }
}
