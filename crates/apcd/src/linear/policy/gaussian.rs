//! Time-varying linear-Gaussian policies `π_t(u|x) = N(u; K_t x + k_t, Σ_t)`.

use nalgebra::{DMatrix, DMatrixView, DVector, DVectorView};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::super::kernels::{affine, block_affine, matvec_acc, resize};
use super::super::solve::Chol;
use crate::linalg::LN_2PI;
use crate::policy::Policy;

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
    ///
    /// `Σ` is factorised by the same routine as in the recursions, so a policy rebuilt
    /// from its gains, offsets and covariances (a policy file read back) draws the same
    /// actions, bit for bit, as the policy the recursions returned.
    pub fn new(gain: DMatrix<f64>, offset: DVector<f64>, cov: DMatrix<f64>) -> Option<Self> {
        let chol = Chol::new(cov.clone())?.into_l();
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
/// as both APCDs return for linear-Gaussian models (docs/derivation.md §3).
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

    /// A policy of contiguous column-major arrays, which become its storage (no copy):
    /// `gains` holds `K*_t` (`m × n`) at `t·m·n`, `offsets` `k*_t` at `t·m`, `covs` `Σ*_t`
    /// at `t·m²` and `chols` its lower Cholesky factor at `t·m²`, as
    /// [`LinearGaussianStep::cov_cholesky`] gives it (the factor is not checked: a policy
    /// file reader computes it with [`LinearGaussianStep::new`] while it checks the file).
    ///
    /// # Panics
    /// If `n` or `m` is 0, the arrays are empty or their lengths are not those of one
    /// number of steps.
    pub fn from_column_major(
        n: usize,
        m: usize,
        gains: Vec<f64>,
        offsets: Vec<f64>,
        covs: Vec<f64>,
        chols: Vec<f64>,
    ) -> Self {
        assert!(
            n > 0 && m > 0 && !offsets.is_empty() && offsets.len() % m == 0,
            "a policy has at least one step"
        );
        let steps = offsets.len() / m;
        assert!(
            gains.len() == steps * m * n
                && covs.len() == steps * m * m
                && chols.len() == steps * m * m,
            "arrays of one number of steps"
        );
        Self {
            n,
            m,
            steps,
            gains,
            offsets,
            covs,
            chols,
        }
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
    ///
    /// # Panics
    /// If `x` is not of length `n`.
    pub fn mean_action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        assert_eq!(
            x.len(),
            self.n,
            "state of length {}, expected {}",
            x.len(),
            self.n
        );
        let mut u = DVector::zeros(self.m);
        affine(
            self.gain_slice(t),
            self.m,
            self.n,
            x.as_slice(),
            self.offset_slice(t),
            u.as_mut_slice(),
        );
        u
    }

    /// The mean actions of a block of states, `U = K*_t X + k*_t 1ᵀ`: column `r` of the
    /// `n × R` matrix `X` is one state, column `r` of `out` (resized to `m × R` if needed)
    /// its action. Column by column the same arithmetic as
    /// [`LinearGaussianPolicy::mean_action`], so the results are identical.
    ///
    /// ```
    /// # use apcd::linear::{LinearGaussianPolicy, LinearGaussianStep};
    /// # use nalgebra::{dmatrix, dvector, DMatrix};
    /// let step = LinearGaussianStep::new(dmatrix![1.0, 2.0], dvector![0.5], dmatrix![1.0]).unwrap();
    /// let policy = LinearGaussianPolicy::new(vec![step]);
    /// let xs = dmatrix![1.0, 0.0, 2.0; 0.0, 1.0, 1.0];
    /// let mut us = DMatrix::zeros(1, 3);
    /// policy.mean_actions(0, &xs, &mut us);
    /// assert_eq!(us, dmatrix![1.5, 2.5, 4.5]);
    /// ```
    ///
    /// # Panics
    /// If `X` does not have `n` rows.
    pub fn mean_actions(&self, t: usize, xs: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        assert_eq!(
            xs.nrows(),
            self.n,
            "states of dimension {}, expected {}",
            xs.nrows(),
            self.n
        );
        resize(out, self.m, xs.ncols());
        block_affine(
            self.gain_slice(t),
            self.m,
            self.n,
            xs.as_slice(),
            self.offset_slice(t),
            out.as_mut_slice(),
        );
    }

    /// Sampled actions of a block of states from standard normal draws `E` (`m × R`,
    /// column-major in `normals`): `U = K*_t X + k*_t 1ᵀ + chol(Σ*_t) E`, the same draw as
    /// [`Policy::sample`] makes from the same normals.
    ///
    /// # Panics
    /// If `X` does not have `n` rows or `normals` is not of length `m·R`.
    pub fn sample_actions(
        &self,
        t: usize,
        xs: &DMatrix<f64>,
        normals: &[f64],
        out: &mut DMatrix<f64>,
    ) {
        let m = self.m;
        assert_eq!(normals.len(), m * xs.ncols(), "action draws must be m x R");
        self.mean_actions(t, xs, out);
        let chol = self.chol_slice(t);
        for (u, e) in out
            .as_mut_slice()
            .chunks_exact_mut(m)
            .zip(normals.chunks_exact(m))
        {
            matvec_acc(chol, m, m, e, u);
        }
    }

    pub(crate) fn gain_slice(&self, t: usize) -> &[f64] {
        let mn = self.m * self.n;
        &self.gains[t * mn..(t + 1) * mn]
    }

    pub(crate) fn offset_slice(&self, t: usize) -> &[f64] {
        &self.offsets[t * self.m..(t + 1) * self.m]
    }

    pub(crate) fn chol_slice(&self, t: usize) -> &[f64] {
        let mm = self.m * self.m;
        &self.chols[t * mm..(t + 1) * mm]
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
