//! Linear-Gaussian policies and the V-APCD mixture policy.

use nalgebra::{Cholesky, DMatrix, DMatrixView, DVector, DVectorView, SymmetricEigen};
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
}

impl LinearGaussianStep {
    /// A step with gain `K` (`m × n`), offset `k` and covariance `Σ`; `None` if `Σ` is not
    /// positive definite.
    pub fn new(gain: DMatrix<f64>, offset: DVector<f64>, cov: DMatrix<f64>) -> Option<Self> {
        let chol = Cholesky::new(cov.clone())?.unpack();
        Some(Self {
            gain,
            offset,
            cov,
            chol,
        })
    }

    /// A step from its parts and the lower Cholesky factor of `Σ` (not checked).
    pub(crate) fn from_parts(
        gain: DMatrix<f64>,
        offset: DVector<f64>,
        cov: DMatrix<f64>,
        chol: DMatrix<f64>,
    ) -> Self {
        Self {
            gain,
            offset,
            cov,
            chol,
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
        gaussian_log_density(&(u - self.mean(x)), self.chol.as_view())
    }

    /// `K x + k + L e`, `e ~ N(0, I)`, `Σ = L Lᵀ`.
    pub fn sample(&self, x: &DVector<f64>, rng: &mut dyn Rng) -> DVector<f64> {
        self.mean(x) + &self.chol * standard_normal(self.offset.len(), rng)
    }
}

/// A time-varying linear-Gaussian policy `π_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)`,
/// as both APCDs return for linear-Gaussian models (SPEC §3).
///
/// The steps are stored contiguously (one allocation per field for the whole horizon);
/// [`LinearGaussianPolicy::gain`] and friends return views, [`LinearGaussianPolicy::step`]
/// an owned copy of one step.
#[derive(Debug, Clone, PartialEq)]
pub struct LinearGaussianPolicy {
    n: usize,
    m: usize,
    steps: usize,
    gains: Vec<f64>,
    offsets: Vec<f64>,
    covs: Vec<f64>,
    /// Lower Cholesky factors of the covariances.
    chols: Vec<f64>,
}

impl LinearGaussianPolicy {
    /// A policy from its steps `t = 0..=T`.
    ///
    /// # Panics
    /// If `steps` is empty or the steps' dimensions differ.
    pub fn new(steps: Vec<LinearGaussianStep>) -> Self {
        assert!(!steps.is_empty(), "a policy has at least one step");
        let (m, n) = steps[0].gain.shape();
        let mut p = Self::zeros(n, m, steps.len());
        for (t, s) in steps.iter().enumerate() {
            assert_eq!(
                s.gain.shape(),
                (m, n),
                "all steps must share the dimensions"
            );
            p.set(
                t,
                s.gain.as_slice(),
                s.offset.as_slice(),
                s.cov.as_slice(),
                s.chol.as_slice(),
            );
        }
        p
    }

    /// A policy of `steps` steps, all zero (to be filled with [`Self::set`]).
    pub(crate) fn zeros(n: usize, m: usize, steps: usize) -> Self {
        Self {
            n,
            m,
            steps,
            gains: vec![0.0; steps * m * n],
            offsets: vec![0.0; steps * m],
            covs: vec![0.0; steps * m * m],
            chols: vec![0.0; steps * m * m],
        }
    }

    /// Writes step `t` from column-major slices (`chol`: lower Cholesky factor of `cov`).
    pub(crate) fn set(
        &mut self,
        t: usize,
        gain: &[f64],
        offset: &[f64],
        cov: &[f64],
        chol: &[f64],
    ) {
        let (mn, mm) = (self.m * self.n, self.m * self.m);
        self.gains[t * mn..(t + 1) * mn].copy_from_slice(gain);
        self.offsets[t * self.m..(t + 1) * self.m].copy_from_slice(offset);
        self.covs[t * mm..(t + 1) * mm].copy_from_slice(cov);
        self.chols[t * mm..(t + 1) * mm].copy_from_slice(chol);
    }

    /// `T`: the policy acts at `t = 0..=T`.
    pub fn horizon(&self) -> usize {
        self.steps - 1
    }

    /// `n`.
    pub fn state_dim(&self) -> usize {
        self.n
    }

    /// `m`.
    pub fn action_dim(&self) -> usize {
        self.m
    }

    /// `K*_t` (`m × n`).
    pub fn gain(&self, t: usize) -> DMatrixView<'_, f64> {
        let mn = self.m * self.n;
        DMatrixView::from_slice(&self.gains[t * mn..(t + 1) * mn], self.m, self.n)
    }

    /// `k*_t`.
    pub fn offset(&self, t: usize) -> DVectorView<'_, f64> {
        DVectorView::from_slice(&self.offsets[t * self.m..(t + 1) * self.m], self.m)
    }

    /// `Σ*_t`.
    pub fn cov(&self, t: usize) -> DMatrixView<'_, f64> {
        let mm = self.m * self.m;
        DMatrixView::from_slice(&self.covs[t * mm..(t + 1) * mm], self.m, self.m)
    }

    /// The lower Cholesky factor of `Σ*_t`.
    pub fn cov_cholesky(&self, t: usize) -> DMatrixView<'_, f64> {
        let mm = self.m * self.m;
        DMatrixView::from_slice(&self.chols[t * mm..(t + 1) * mm], self.m, self.m)
    }

    /// Step `t` as an owned [`LinearGaussianStep`].
    pub fn step(&self, t: usize) -> LinearGaussianStep {
        LinearGaussianStep::from_parts(
            self.gain(t).into_owned(),
            self.offset(t).into_owned(),
            self.cov(t).into_owned(),
            self.cov_cholesky(t).into_owned(),
        )
    }

    /// `K*_t x + k*_t`.
    pub fn mean_action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        self.gain(t) * x + self.offset(t)
    }
}

impl Policy for LinearGaussianPolicy {
    type State = DVector<f64>;
    type Action = DVector<f64>;

    fn horizon(&self) -> usize {
        self.steps - 1
    }

    fn action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        self.mean_action(t, x)
    }

    fn log_density(&self, t: usize, x: &DVector<f64>, u: &DVector<f64>) -> f64 {
        gaussian_log_density(&(u - self.mean_action(t, x)), self.cov_cholesky(t))
    }

    fn sample(&self, t: usize, x: &DVector<f64>, rng: &mut dyn Rng) -> DVector<f64> {
        self.mean_action(t, x) + self.cov_cholesky(t) * standard_normal(self.m, rng)
    }
}

/// `log N(r; 0, L Lᵀ)` for a lower Cholesky factor `L`.
fn gaussian_log_density(r: &DVector<f64>, chol: DMatrixView<'_, f64>) -> f64 {
    let w = chol
        .solve_lower_triangular(r)
        .expect("positive Cholesky diagonal");
    let log_det = 2.0 * chol.diagonal().iter().map(|d| d.ln()).sum::<f64>();
    -0.5 * (w.norm_squared() + log_det + r.len() as f64 * LN_2PI)
}

/// A vector of `k` independent standard normal draws.
fn standard_normal(k: usize, rng: &mut dyn Rng) -> DVector<f64> {
    DVector::from_fn(k, |_, _| {
        <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
    })
}

/// Quadratics `½ xᵀ H_t x + g_tᵀ x` for `t = 0..=T`, stored contiguously: the value
/// functions `V_t` of a backward pass.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueFunctions {
    n: usize,
    hessians: Vec<f64>,
    gradients: Vec<f64>,
}

impl ValueFunctions {
    pub(crate) fn zeros(n: usize, steps: usize) -> Self {
        Self {
            n,
            hessians: vec![0.0; steps * n * n],
            gradients: vec![0.0; steps * n],
        }
    }

    pub(crate) fn set(&mut self, t: usize, hessian: &[f64], gradient: &[f64]) {
        let nn = self.n * self.n;
        self.hessians[t * nn..(t + 1) * nn].copy_from_slice(hessian);
        self.gradients[t * self.n..(t + 1) * self.n].copy_from_slice(gradient);
    }

    /// The number of steps, `T + 1`.
    pub fn len(&self) -> usize {
        self.gradients.len() / self.n
    }

    /// Always `false`: a pass has at least one step.
    pub fn is_empty(&self) -> bool {
        self.gradients.is_empty()
    }

    /// `H_t` (`V2` at step `t`).
    pub fn hessian(&self, t: usize) -> DMatrixView<'_, f64> {
        DMatrixView::from_slice(self.hessian_slice(t), self.n, self.n)
    }

    /// `g_t` (`V1` at step `t`).
    pub fn gradient(&self, t: usize) -> DVectorView<'_, f64> {
        DVectorView::from_slice(self.gradient_slice(t), self.n)
    }

    /// `H_t`, column-major.
    pub(crate) fn hessian_slice(&self, t: usize) -> &[f64] {
        let nn = self.n * self.n;
        &self.hessians[t * nn..(t + 1) * nn]
    }

    /// `g_t`.
    pub(crate) fn gradient_slice(&self, t: usize) -> &[f64] {
        &self.gradients[t * self.n..(t + 1) * self.n]
    }

    /// Step `t` as an owned [`Quadratic`].
    pub fn at(&self, t: usize) -> Quadratic {
        Quadratic {
            hessian: self.hessian(t).into_owned(),
            gradient: self.gradient(t).into_owned(),
        }
    }
}

/// Gaussians `N(μ_t, C_t)` for `t = 0..=T`, stored contiguously: the smoothing marginals
/// of a V-APCD component.
#[derive(Debug, Clone, PartialEq)]
pub struct Marginals {
    n: usize,
    means: Vec<f64>,
    covs: Vec<f64>,
}

impl Marginals {
    pub(crate) fn zeros(n: usize, steps: usize) -> Self {
        Self {
            n,
            means: vec![0.0; steps * n],
            covs: vec![0.0; steps * n * n],
        }
    }

    pub(crate) fn set(&mut self, t: usize, mean: &[f64], cov: &[f64]) {
        let nn = self.n * self.n;
        self.means[t * self.n..(t + 1) * self.n].copy_from_slice(mean);
        self.covs[t * nn..(t + 1) * nn].copy_from_slice(cov);
    }

    /// The number of steps, `T + 1`.
    pub fn len(&self) -> usize {
        self.means.len() / self.n
    }

    /// Always `false`.
    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// `μ_t`.
    pub fn mean(&self, t: usize) -> DVectorView<'_, f64> {
        DVectorView::from_slice(&self.means[t * self.n..(t + 1) * self.n], self.n)
    }

    /// `C_t`.
    pub fn cov(&self, t: usize) -> DMatrixView<'_, f64> {
        let nn = self.n * self.n;
        DMatrixView::from_slice(&self.covs[t * nn..(t + 1) * nn], self.n, self.n)
    }

    /// Step `t` as an owned [`Gaussian`].
    pub fn at(&self, t: usize) -> Gaussian {
        Gaussian {
            mean: self.mean(t).into_owned(),
            cov: self.cov(t).into_owned(),
        }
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
    pub value: ValueFunctions,
    /// `p(x_t | Z^n) = N(μ_t, C_t)` under the prior closed loop, `t = 0..=T`.
    pub marginals: Marginals,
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
            .map(|c| {
                (0..steps)
                    .map(|t| LogDensity::new(&c.marginals.at(t)))
                    .collect()
            })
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
        let mut u = DVector::zeros(self.components[0].policy.action_dim());
        for (c, w) in self.components.iter().zip(lw) {
            if w > f64::NEG_INFINITY {
                u += c.policy.mean_action(t, x) * w.exp();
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
            .map(|(c, w)| w + c.policy.log_density(t, x, u))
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
        self.components[pick].policy.sample(t, x, rng)
    }
}
