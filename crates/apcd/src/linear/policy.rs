//! Linear-Gaussian policies and the V-APCD mixture policy.

use nalgebra::{Cholesky, DMatrix, DMatrixView, DVector, DVectorView, SymmetricEigen};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::backward::Quadratic;
use super::simulate::{affine, matvec_acc};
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

    fn gain_slice(&self, t: usize) -> &[f64] {
        let mn = self.m * self.n;
        &self.gains[t * mn..(t + 1) * mn]
    }

    fn offset_slice(&self, t: usize) -> &[f64] {
        &self.offsets[t * self.m..(t + 1) * self.m]
    }

    fn chol_slice(&self, t: usize) -> &[f64] {
        let mm = self.m * self.m;
        &self.chols[t * mm..(t + 1) * mm]
    }
}

/// Resizes `out` to `rows × cols` unless it has that shape.
fn resize(out: &mut DMatrix<f64>, rows: usize, cols: usize) {
    if out.shape() != (rows, cols) {
        *out = DMatrix::zeros(rows, cols);
    }
}

/// `out[:, r] = A xs[:, r] + b` for every column, with literal dimensions for common sizes
/// (the kernels unroll).
fn block_affine(a: &[f64], rows: usize, cols: usize, xs: &[f64], b: &[f64], out: &mut [f64]) {
    #[inline(always)]
    fn run(a: &[f64], rows: usize, cols: usize, xs: &[f64], b: &[f64], out: &mut [f64]) {
        for (u, x) in out.chunks_exact_mut(rows).zip(xs.chunks_exact(cols)) {
            affine(a, rows, cols, x, b, u);
        }
    }
    match (rows, cols) {
        (1, 1) => run(a, 1, 1, xs, b, out),
        (1, 2) => run(a, 1, 2, xs, b, out),
        (1, 3) => run(a, 1, 3, xs, b, out),
        (2, 2) => run(a, 2, 2, xs, b, out),
        (2, 4) => run(a, 2, 4, xs, b, out),
        (3, 6) => run(a, 3, 6, xs, b, out),
        _ => run(a, rows, cols, xs, b, out),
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
    /// The value functions `V_t(x) = ½ xᵀ H_t x + g_tᵀ x`, `t = 0..steps.len()−1`.
    ///
    /// # Panics
    /// If `steps` is empty or the quadratics' dimensions differ.
    pub fn from_quadratics(steps: &[Quadratic]) -> Self {
        assert!(!steps.is_empty(), "value functions have at least one step");
        let n = steps[0].gradient.len();
        let mut v = Self::zeros(n, steps.len());
        for (t, q) in steps.iter().enumerate() {
            assert!(
                q.hessian.shape() == (n, n) && q.gradient.len() == n,
                "all steps must share the dimension"
            );
            v.set(t, q.hessian.as_slice(), q.gradient.as_slice());
        }
        v
    }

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
    /// The Gaussians `N(μ_t, C_t)`, `t = 0..steps.len()−1`.
    ///
    /// # Panics
    /// If `steps` is empty or the Gaussians' dimensions differ.
    pub fn from_gaussians(steps: &[Gaussian]) -> Self {
        assert!(!steps.is_empty(), "marginals have at least one step");
        let n = steps[0].mean.len();
        let mut g = Self::zeros(n, steps.len());
        for (t, s) in steps.iter().enumerate() {
            assert!(
                s.cov.shape() == (n, n) && s.mean.len() == n,
                "all steps must share the dimension"
            );
            g.set(t, s.mean.as_slice(), s.cov.as_slice());
        }
        g
    }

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
    /// `C` positive definite: lower Cholesky factor `L`, the reciprocals of its diagonal
    /// and `−½ (log det C + n log 2π)`.
    Full {
        mean: DVector<f64>,
        chol: DMatrix<f64>,
        inv_diag: DVector<f64>,
        constant: f64,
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
            let n = chol.nrows();
            return LogDensity::Full {
                mean: g.mean.clone(),
                inv_diag: chol.diagonal().map(|d| 1.0 / d),
                chol,
                constant: -0.5 * (log_det + n as f64 * LN_2PI),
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

    /// `log N(x; μ, C)` for `x` of length `n`, with `scratch` of length `n`.
    ///
    /// `C` positive definite: `−½ (‖L⁻¹(x − μ)‖² + log det C + n log 2π)`, by forward
    /// substitution (multiplying by the precomputed reciprocals of `L`'s diagonal). `C` singular: `−∞` if `x − μ` has a component in the null space larger
    /// than `10⁻⁹ (1 + ‖x‖ + ‖μ‖)`, else `−½ Σ_i (y_i²/λ_i + log λ_i + log 2π)` with
    /// `y = Uᵀ(x − μ)` over the range's eigenpairs `(λ_i, U_i)`.
    #[inline(always)]
    pub fn eval_slice(&self, n: usize, x: &[f64], scratch: &mut [f64]) -> f64 {
        let x = &x[..n];
        let r = &mut scratch[..n];
        match self {
            LogDensity::Full {
                mean,
                chol,
                inv_diag,
                constant,
            } => {
                let l = chol.as_slice();
                let inv_diag = inv_diag.as_slice();
                let mut local = [0.0f64; 8];
                let r: &mut [f64] = if n <= local.len() { &mut local[..n] } else { r };
                for ((ri, xi), mi) in r.iter_mut().zip(x).zip(mean.as_slice()) {
                    *ri = xi - mi;
                }
                for i in 0..n {
                    let c = r[i] * inv_diag[i];
                    r[i] = c;
                    for j in i + 1..n {
                        r[j] -= c * l[j + n * i];
                    }
                }
                let mut ss = 0.0;
                for ri in r.iter() {
                    ss += ri * ri;
                }
                constant - 0.5 * ss
            }
            LogDensity::Degenerate {
                mean,
                range,
                eigenvalues,
                null,
            } => {
                let mean = mean.as_slice();
                for ((ri, xi), mi) in r.iter_mut().zip(x).zip(mean) {
                    *ri = xi - mi;
                }
                let dot = |col: &[f64], r: &[f64]| -> f64 {
                    let mut d = 0.0;
                    for (a, b) in col.iter().zip(r) {
                        d += a * b;
                    }
                    d
                };
                let norm = |v: &[f64]| dot(v, v).sqrt();
                let mut off2 = 0.0;
                for col in null.as_slice().chunks_exact(n) {
                    let y = dot(col, r);
                    off2 += y * y;
                }
                if off2.sqrt() > 1e-9 * (1.0 + norm(x) + norm(mean)) {
                    return f64::NEG_INFINITY;
                }
                let mut s = 0.0;
                for (col, &lambda) in range.as_slice().chunks_exact(n).zip(eigenvalues.iter()) {
                    let y = dot(col, r);
                    s += y * y / lambda + lambda.ln() + LN_2PI;
                }
                -0.5 * s
            }
        }
    }

    /// [`LogDensity::eval_slice`] for `R` states given as the rows of `xt` (`n × R`
    /// row-major: entry `i` of state `r` at `xt[i·R + r]`) into `out[..R]`, with `res` of
    /// length `n·R` as scratch.
    ///
    /// For positive definite `C` the forward substitution runs on whole rows (vectorised
    /// across the states); every entry goes through the same operations, in the same
    /// order, as in [`LogDensity::eval_slice`], so the results are identical.
    fn eval_rows(&self, n: usize, xt: &[f64], res: &mut [f64], out: &mut [f64]) {
        let runs = out.len();
        match self {
            LogDensity::Full {
                mean,
                chol,
                inv_diag,
                constant,
            } => {
                let l = chol.as_slice();
                let res = &mut res[..n * runs];
                for ((row, x), &mi) in res
                    .chunks_exact_mut(runs)
                    .zip(xt.chunks_exact(runs))
                    .zip(mean.iter())
                {
                    for (v, &xv) in row.iter_mut().zip(x) {
                        *v = xv - mi;
                    }
                }
                // Row i is final once scaled: its square joins the sum in the order
                // i = 0, 1, … as in `eval_slice`.
                out.fill(0.0);
                for i in 0..n {
                    let (head, tail) = res.split_at_mut((i + 1) * runs);
                    let ri = &mut head[i * runs..];
                    let inv = inv_diag[i];
                    for (v, o) in ri.iter_mut().zip(out.iter_mut()) {
                        *v *= inv;
                        *o += *v * *v;
                    }
                    for (j, rj) in (i + 1..n).zip(tail.chunks_exact_mut(runs)) {
                        let lji = l[j + n * i];
                        for (a, &c) in rj.iter_mut().zip(ri.iter()) {
                            *a -= c * lji;
                        }
                    }
                }
                for o in out.iter_mut() {
                    *o = constant - 0.5 * *o;
                }
            }
            LogDensity::Degenerate { .. } => {
                let mut x = vec![0.0; n];
                let mut scratch = vec![0.0; n];
                for (r, o) in out.iter_mut().enumerate() {
                    for (i, xi) in x.iter_mut().enumerate() {
                        *xi = xt[i * runs + r];
                    }
                    *o = self.eval_slice(n, &x, &mut scratch);
                }
            }
        }
    }
}

/// `dst[i·cols + c] = src[c·rows + i]`: a column-major `rows × cols` block as rows.
fn transpose_into(src: &[f64], rows: usize, cols: usize, dst: &mut Vec<f64>) {
    dst.clear();
    dst.resize(rows * cols, 0.0);
    for (c, col) in src.chunks_exact(rows).enumerate() {
        for (i, &v) in col.iter().enumerate() {
            dst[i * cols + c] = v;
        }
    }
}

/// [`weights_from_log`] for `R` sets of `N` log-weights stored as rows (`lw[c·R + r]` is
/// component `c` of set `r`), in place, with the same arithmetic per set.
fn weights_from_log_rows(lw: &mut [f64], nc: usize, runs: usize) {
    let mut max = vec![f64::NEG_INFINITY; runs];
    for row in lw.chunks_exact(runs) {
        for (m, &v) in max.iter_mut().zip(row) {
            *m = m.max(v);
        }
    }
    let mut sum = vec![0.0; runs];
    for row in lw.chunks_exact_mut(runs) {
        for ((w, &m), s) in row.iter_mut().zip(&max).zip(sum.iter_mut()) {
            let d = *w - m;
            *w = if d < NEGLIGIBLE_LOG_WEIGHT {
                0.0
            } else {
                exp_weight(d)
            };
            *s += *w;
        }
    }
    let inv: Vec<f64> = sum.iter().map(|s| 1.0 / s).collect();
    let uniform = 1.0 / nc as f64;
    for row in lw.chunks_exact_mut(runs) {
        for ((w, &i), &m) in row.iter_mut().zip(&inv).zip(&max) {
            *w = if m == f64::NEG_INFINITY {
                uniform
            } else {
                *w * i
            };
        }
    }
}

/// Log-weights below the largest by more than this are given weight zero:
/// `e^{−72} ≈ 5·10⁻³²`, far below the rounding of the sum they would be added to.
const NEGLIGIBLE_LOG_WEIGHT: f64 = -72.0;

/// `e^d` for `d ∈ [−72, 0]` (a relative log-weight), within a few ulp of `f64::exp`,
/// written so that loops over it vectorise: `d = k ln 2 + r` with `k = round(d / ln 2)`
/// (by the `1.5·2⁵²` rounding trick), `|r| ≤ ln 2 / 2`, `e^r` by its Taylor series to
/// `r¹³` (truncation below `5·10⁻¹⁸`; Estrin's scheme), times `2^k` built from the
/// exponent bits. Outside the domain the result is meaningless (callers give such weights
/// 0 first).
#[inline(always)]
fn exp_weight(d: f64) -> f64 {
    // 1.5·2⁵²: adding and subtracting it rounds to an integer.
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    // ln 2 split as in fdlibm: `k·LN2_HI` is exact for |k| < 2¹¹.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // a_j = 1/j!, j = 0..13, evaluated by Estrin's scheme (short dependency chains, so
    // that the vectorised loop is not latency bound).
    const A: [f64; 14] = [
        1.0,
        1.0,
        0.5,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
        1.0 / 40_320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];
    let t = d * std::f64::consts::LOG2_E + MAGIC;
    let k = t - MAGIC;
    let r = (d - k * LN2_HI) - k * LN2_LO;
    let (r2, r4) = (r * r, r * r * (r * r));
    let r8 = r4 * r4;
    let q = |j: usize| A[j] + A[j + 1] * r;
    let low = (q(0) + q(2) * r2) + (q(4) + q(6) * r2) * r4;
    let high = (q(8) + q(10) * r2) + q(12) * r4;
    let p = low + high * r8;
    let ki = t.to_bits() as i64 - MAGIC.to_bits() as i64;
    p * f64::from_bits(((ki + 1023) as u64) << 52)
}

/// Turns unnormalised log-weights into weights, in place:
/// `w_n = exp(lw_n − max) / Σ_k exp(lw_k − max)` (one [`exp_weight`] per component, none
/// for those below the largest by more than 72); uniform if all are `−∞`.
fn weights_from_log(lw: &mut [f64]) {
    let max = lw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        let u = 1.0 / lw.len() as f64;
        lw.iter_mut().for_each(|w| *w = u);
        return;
    }
    let mut sum = 0.0;
    for w in lw.iter_mut() {
        let d = *w - max;
        *w = if d < NEGLIGIBLE_LOG_WEIGHT {
            0.0
        } else {
            exp_weight(d)
        };
        sum += *w;
    }
    let inv = 1.0 / sum;
    lw.iter_mut().for_each(|w| *w *= inv);
}

/// Normalises log-weights with log-sum-exp; uniform if all are `−∞`.
fn normalize_log_weights(lw: &mut [f64]) {
    let lse = log_sum_exp(lw);
    if lse == f64::NEG_INFINITY {
        let u = -(lw.len() as f64).ln();
        lw.iter_mut().for_each(|w| *w = u);
    } else {
        lw.iter_mut().for_each(|w| *w -= lse);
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
        let n = x.len();
        let mut scratch = vec![0.0; n];
        let mut lw: Vec<f64> = self
            .densities
            .iter()
            .map(|d| d[t].eval_slice(n, x.as_slice(), &mut scratch))
            .collect();
        normalize_log_weights(&mut lw);
        lw
    }

    /// The mixture mean `Σ_n w_{n,t}(x) (K*_n x + k*_n)`.
    ///
    /// The weights are formed as `exp(lw_n − max_k lw_k)` normalised by their sum (the
    /// exponential by a polynomial within 2 ulp of `f64::exp`, vectorisable in the batched
    /// path); components whose weight is below `e^{−72}` of the largest are skipped.
    pub fn mean_action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        let (n, m) = self.dims();
        assert_eq!(x.len(), n, "state of length {}, expected {n}", x.len());
        let mut scratch = vec![0.0; n];
        let mut w: Vec<f64> = self
            .densities
            .iter()
            .map(|d| d[t].eval_slice(n, x.as_slice(), &mut scratch))
            .collect();
        weights_from_log(&mut w);
        let mut u = DVector::zeros(m);
        let mut tmp = vec![0.0; m];
        self.mix_means(t, n, m, x.as_slice(), &w, &mut tmp, u.as_mut_slice());
        u
    }

    /// `(n, m)`.
    fn dims(&self) -> (usize, usize) {
        let p = &self.components[0].policy;
        (p.state_dim(), p.action_dim())
    }

    /// `u = Σ_n w_n (K_n x + k_n)` over the components of non-zero weight.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn mix_means(
        &self,
        t: usize,
        n: usize,
        m: usize,
        x: &[f64],
        w: &[f64],
        tmp: &mut [f64],
        u: &mut [f64],
    ) {
        u[..m].fill(0.0);
        for (c, &e) in self.components.iter().zip(w) {
            if e == 0.0 {
                continue;
            }
            let p = &c.policy;
            affine(p.gain_slice(t), m, n, x, p.offset_slice(t), tmp);
            for (ui, vi) in u.iter_mut().zip(tmp.iter()) {
                *ui += vi * e;
            }
        }
    }

    /// The weights of the `R` states given as the rows of `xt` (`n × R` row-major) into
    /// `w` (`N × R` row-major: `w[c·R + r]` is `w_c` of state `r`), with the arithmetic of
    /// [`MixturePolicy::mean_action`].
    fn block_weights(&self, t: usize, n: usize, runs: usize, xt: &[f64], w: &mut Vec<f64>) {
        let nc = self.components.len();
        w.clear();
        w.resize(nc * runs, 0.0);
        let mut res = vec![0.0; n * runs];
        for (d, row) in self.densities.iter().zip(w.chunks_exact_mut(runs)) {
            d[t].eval_rows(n, xt, &mut res, row);
        }
        weights_from_log_rows(w, nc, runs);
    }

    /// The mixture means of a block of states: column `r` of `out` (resized to `m × R` if
    /// needed) is `Σ_n w_{n,t}(x_r) (K*_n x_r + k*_n)` for column `x_r` of the `n × R`
    /// matrix `xs`.
    ///
    /// The log-weights `log N(x_r; μ_{n,t}, C_{n,t})` of the whole block use the factors
    /// prepared when the mixture was built (lower Cholesky factor, the reciprocals of its
    /// diagonal and `log det C`, or the eigen-decomposition of a singular `C`), computed
    /// row-wise across the block; per state they are turned into weights relative to the
    /// largest (`exp(lw − max)`, normalised), and components of negligible weight are
    /// skipped. Entry by entry this is the same arithmetic as
    /// [`MixturePolicy::mean_action`], so the results are identical.
    ///
    /// # Panics
    /// If `xs` does not have `n` rows.
    pub fn mean_actions(&self, t: usize, xs: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        let (n, m) = self.dims();
        assert_eq!(
            xs.nrows(),
            n,
            "states of dimension {}, expected {n}",
            xs.nrows()
        );
        let runs = xs.ncols();
        resize(out, m, runs);
        if runs == 0 {
            return;
        }
        let mut xt = Vec::new();
        transpose_into(xs.as_slice(), n, runs, &mut xt);
        let mut w = Vec::new();
        self.block_weights(t, n, runs, &xt, &mut w);
        // Row-major m × R accumulators: u = Σ_c w_c ⊙ (K_c X + k_c 1ᵀ).
        let mut ut = vec![0.0; m * runs];
        let mut tmp = vec![0.0; m * runs];
        for (c, wc) in self.components.iter().zip(w.chunks_exact(runs)) {
            if wc.iter().all(|&v| v == 0.0) {
                continue;
            }
            let p = &c.policy;
            let (gain, offset) = (p.gain_slice(t), p.offset_slice(t));
            for (i, row) in tmp.chunks_exact_mut(runs).enumerate() {
                row.fill(offset[i]);
                for (k, x) in xt.chunks_exact(runs).enumerate() {
                    let a = gain[i + m * k];
                    for (o, &xv) in row.iter_mut().zip(x) {
                        *o += a * xv;
                    }
                }
            }
            for (urow, trow) in ut.chunks_exact_mut(runs).zip(tmp.chunks_exact(runs)) {
                for ((u, &v), &e) in urow.iter_mut().zip(trow).zip(wc) {
                    // Adding 0 for a zero weight (rather than skipping) keeps the loop
                    // vectorised; it changes at most the sign of a zero.
                    *u += if e != 0.0 { v * e } else { 0.0 };
                }
            }
        }
        for (r, col) in out.as_mut_slice().chunks_exact_mut(m).enumerate() {
            for (i, u) in col.iter_mut().enumerate() {
                *u = ut[i * runs + r];
            }
        }
    }

    /// Sampled actions of a block of states with common random numbers: for column `r`,
    /// the component is the first `i` with `Σ_{k≤i} w_{k,t}(x_r) > s_r` (`s_r =
    /// uniforms[r]`, the rule of [`Policy::sample`]), and the action is
    /// `K*_i x_r + k*_i + chol(Σ*_i) e_r` with `e_r` column `r` of the `m × R` normals.
    ///
    /// # Panics
    /// If `xs` does not have `n` rows, `normals` is not of length `m·R` or `uniforms` not
    /// of length `R`.
    pub fn sample_actions(
        &self,
        t: usize,
        xs: &DMatrix<f64>,
        normals: &[f64],
        uniforms: &[f64],
        out: &mut DMatrix<f64>,
    ) {
        let (n, m) = self.dims();
        assert_eq!(
            xs.nrows(),
            n,
            "states of dimension {}, expected {n}",
            xs.nrows()
        );
        let runs = xs.ncols();
        assert_eq!(normals.len(), m * runs, "action draws must be m x R");
        assert_eq!(uniforms.len(), runs, "selection draws must be one per run");
        resize(out, m, runs);
        if runs == 0 {
            return;
        }
        let mut xt = Vec::new();
        transpose_into(xs.as_slice(), n, runs, &mut xt);
        let mut w = Vec::new();
        self.block_weights(t, n, runs, &xt, &mut w);
        let nc = self.components.len();
        for (r, (u, x)) in out
            .as_mut_slice()
            .chunks_exact_mut(m)
            .zip(xs.as_slice().chunks_exact(n))
            .enumerate()
        {
            let mut acc = 0.0;
            let mut pick = nc - 1;
            for i in 0..nc {
                acc += w[i * runs + r];
                if uniforms[r] < acc {
                    pick = i;
                    break;
                }
            }
            let p = &self.components[pick].policy;
            affine(p.gain_slice(t), m, n, x, p.offset_slice(t), u);
            matvec_acc(p.chol_slice(t), m, m, &normals[r * m..(r + 1) * m], u);
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_weight_matches_exp_on_its_domain() {
        let mut worst: f64 = 0.0;
        let count = 200_000;
        for i in 0..=count {
            let d = NEGLIGIBLE_LOG_WEIGHT * i as f64 / count as f64;
            let (got, want) = (exp_weight(d), d.exp());
            worst = worst.max((got - want).abs() / want);
        }
        for d in [
            0.0,
            -1e-300,
            -0.5 * std::f64::consts::LN_2,
            -1.0,
            -71.999999,
        ] {
            let (got, want) = (exp_weight(d), d.exp());
            worst = worst.max((got - want).abs() / want);
        }
        assert!(worst <= 2.0 * f64::EPSILON, "relative error {worst:e}");
        assert_eq!(exp_weight(0.0), 1.0);
    }
}
