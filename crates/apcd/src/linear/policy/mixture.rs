//! The V-APCD mixture policy `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)` (see
//! docs/derivation.md §3.5).

use std::sync::Arc;

use nalgebra::{Cholesky, DMatrix, DVector, SymmetricEigen};

use rand::Rng;

use super::super::kernels::{
    affine, avx2_or_portable, exp_weight, matvec_acc, resize, transpose_into,
    weights_from_log_rows, NEGLIGIBLE_LOG_WEIGHT,
};
use super::{Gaussian, LinearGaussianPolicy, Marginals, ValueFunctions};
use crate::linalg::{psd_tolerance, LN_2PI};
use crate::policy::{log_sum_exp, normalize_log_weights, Policy};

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
        let tol = psd_tolerance(n, eig.eigenvalues.amax().max(f64::MIN_POSITIVE));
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
    /// substitution (multiplying by the precomputed reciprocals of `L`'s diagonal): a block
    /// of one state of [`LogDensity::eval_rows`]. `C` singular: `−∞` if `x − μ` has a
    /// component in the null space larger than `10⁻⁹ (1 + ‖x‖ + ‖μ‖)`, else
    /// `−½ Σ_i (y_i²/λ_i + log λ_i + log 2π)` with `y = Uᵀ(x − μ)` over the range's
    /// eigenpairs `(λ_i, U_i)`.
    pub fn eval_slice(&self, n: usize, x: &[f64], scratch: &mut [f64]) -> f64 {
        match self {
            LogDensity::Full { .. } => {
                let mut out = [0.0];
                self.eval_rows(n, &x[..n], scratch, &mut out);
                out[0]
            }
            LogDensity::Degenerate {
                mean,
                range,
                eigenvalues,
                null,
            } => Self::eval_degenerate(n, x, scratch, mean, range, eigenvalues, null),
        }
    }

    /// [`LogDensity::eval_slice`] of a singular `C`, with `r` of length `n` as scratch.
    fn eval_degenerate(
        n: usize,
        x: &[f64],
        r: &mut [f64],
        mean: &DVector<f64>,
        range: &DMatrix<f64>,
        eigenvalues: &DVector<f64>,
        null: &DMatrix<f64>,
    ) -> f64 {
        let (x, r, mean) = (&x[..n], &mut r[..n], mean.as_slice());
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

    /// [`LogDensity::eval_slice`] for `R` states given as the rows of `xt` (`n × R`
    /// row-major: entry `i` of state `r` at `xt[i·R + r]`) into `out[..R]`, with `res` of
    /// length `n·R` as scratch.
    ///
    /// For positive definite `C` the forward substitution runs on whole rows (vectorised
    /// across the states): row `i` is scaled by `1 / L_ii`, its square added to the state's
    /// sum (in the order `i = 0, 1, …`), and `L_ji ×` row `i` subtracted from every later
    /// row `j`.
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
                // i = 0, 1, ….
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
            LogDensity::Degenerate {
                mean,
                range,
                eigenvalues,
                null,
            } => {
                let mut x = vec![0.0; n];
                for (r, o) in out.iter_mut().enumerate() {
                    for (i, xi) in x.iter_mut().enumerate() {
                        *xi = xt[i * runs + r];
                    }
                    *o = Self::eval_degenerate(n, &x, res, mean, range, eigenvalues, null);
                }
            }
        }
    }
}

/// One V-APCD component: the policy conditioned on one demonstration `Z^n`, with its
/// value quadratics, smoothing marginals and evidence (docs/derivation.md §2, §3.5).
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

/// States per group of the blocked mixture kernel ([`MixturePolicy::mean_actions`]).
const LANES: usize = 4;

/// A V-APCD component prepared for mixing: the component and the factors of its
/// marginals' log-densities `log p(x_t = x | Z^n)` (lower Cholesky factor, reciprocals of
/// its diagonal and `−½ (log det C + n log 2π)`, or the eigen-decomposition of a singular
/// `C`), computed once. Shared through [`Arc`] by every mixture it belongs to, e.g. the
/// subsets of a sweep ([`MixturePolicy::from_prepared`]); it dereferences to its
/// [`VanillaComponent`].
#[derive(Debug, Clone)]
pub struct PreparedComponent {
    component: VanillaComponent,
    /// `densities[t]` evaluates `log p(x_t = x | Z^n)`.
    densities: Vec<LogDensity>,
    /// If every marginal is positive definite: per step, `μ_t` (`n`), `L_t` (`n × n`,
    /// column-major), `1 / diag L_t` (`n`), the constant, contiguously (stride
    /// `n² + 2n + 1`), for the blocked kernel.
    packed: Option<Vec<f64>>,
}

impl PreparedComponent {
    /// Prepares the log-density factors of every step of `component`.
    pub fn new(component: VanillaComponent) -> Self {
        let steps = component.marginals.len();
        let densities: Vec<LogDensity> = (0..steps)
            .map(|t| LogDensity::new(&component.marginals.at(t)))
            .collect();
        let packed = densities
            .iter()
            .map(|d| match d {
                LogDensity::Full {
                    mean,
                    chol,
                    inv_diag,
                    constant,
                } => Some(
                    mean.iter()
                        .chain(chol.iter())
                        .chain(inv_diag.iter())
                        .chain(std::iter::once(constant))
                        .copied()
                        .collect::<Vec<f64>>(),
                ),
                LogDensity::Degenerate { .. } => None,
            })
            .collect::<Option<Vec<Vec<f64>>>>()
            .map(|v| v.concat());
        Self {
            component,
            densities,
            packed,
        }
    }

    /// The component.
    pub fn component(&self) -> &VanillaComponent {
        &self.component
    }
}

impl std::ops::Deref for PreparedComponent {
    type Target = VanillaComponent;

    fn deref(&self) -> &VanillaComponent {
        &self.component
    }
}

/// The V-APCD mixture `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)` with
/// `w_{n,t}(x) ∝ p(x_t = x | Z^n)` (docs/derivation.md §2), evaluated in log space.
///
/// Where `x` lies off the support of every `p(x_t | Z^n)` (possible only when those
/// marginals are singular) the weights fall back to uniform.
#[derive(Debug, Clone)]
pub struct MixturePolicy {
    components: Vec<Arc<PreparedComponent>>,
}

impl MixturePolicy {
    /// The mixture of the given components (all of the same horizon and dimensions).
    ///
    /// # Panics
    /// If `components` is empty or their horizons differ.
    pub fn new(components: Vec<VanillaComponent>) -> Self {
        Self::from_prepared(
            components
                .into_iter()
                .map(|c| Arc::new(PreparedComponent::new(c)))
                .collect(),
        )
    }

    /// The mixture of components prepared once ([`PreparedComponent`]) and shared.
    ///
    /// # Panics
    /// If `components` is empty or their horizons differ.
    pub fn from_prepared(components: Vec<Arc<PreparedComponent>>) -> Self {
        assert!(
            !components.is_empty(),
            "a mixture has at least one component"
        );
        let steps = components[0].marginals.len();
        assert!(
            components.iter().all(|c| c.marginals.len() == steps),
            "mixture components must share the horizon"
        );
        Self { components }
    }

    /// The components, one per demonstration (each dereferences to its
    /// [`VanillaComponent`]).
    pub fn components(&self) -> &[Arc<PreparedComponent>] {
        &self.components
    }

    /// `log w_{n,t}(x)` for every component `n` (log-sum-exp normalised).
    pub fn log_weights(&self, t: usize, x: &DVector<f64>) -> Vec<f64> {
        let n = x.len();
        let mut scratch = vec![0.0; n];
        let mut lw: Vec<f64> = self
            .components
            .iter()
            .map(|c| c.densities[t].eval_slice(n, x.as_slice(), &mut scratch))
            .collect();
        if !normalize_log_weights(&mut lw) {
            // Off the support of every marginal: uniform weights.
            let u = -(lw.len() as f64).ln();
            lw.iter_mut().for_each(|w| *w = u);
        }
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
        // One state is a block of one: the same arithmetic as `mean_actions`.
        let xs = DMatrix::from_column_slice(n, 1, x.as_slice());
        let mut out = DMatrix::zeros(m, 1);
        self.mean_actions(t, &xs, &mut out);
        DVector::from_column_slice(out.as_slice())
    }

    /// `(n, m, R)` of a block of states `xs` (`n × R`).
    ///
    /// # Panics
    /// If `xs` does not have `n` rows.
    fn block_dims(&self, xs: &DMatrix<f64>) -> (usize, usize, usize) {
        let (n, m) = self.dims();
        assert_eq!(
            xs.nrows(),
            n,
            "states of dimension {}, expected {n}",
            xs.nrows()
        );
        (n, m, xs.ncols())
    }

    /// `(n, m)`.
    fn dims(&self) -> (usize, usize) {
        let p = &self.components[0].policy;
        (p.state_dim(), p.action_dim())
    }

    /// The weights of the `R` states given as the rows of `xt` (`n × R` row-major) into
    /// `w` (`N × R` row-major: `w[c·R + r]` is `w_c` of state `r`), with the arithmetic of
    /// [`MixturePolicy::mean_action`].
    fn block_weights(&self, t: usize, n: usize, runs: usize, xt: &[f64], w: &mut Vec<f64>) {
        let nc = self.components.len();
        w.clear();
        w.resize(nc * runs, 0.0);
        let mut res = vec![0.0; n * runs];
        for (c, row) in self.components.iter().zip(w.chunks_exact_mut(runs)) {
            c.densities[t].eval_rows(n, xt, &mut res, row);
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
    /// [`MixturePolicy::mean_action`] (a block of one), so the results are identical.
    /// For the fixed sizes with positive definite marginals the register-blocked kernel
    /// `blocked_means` does the same computation group by group.
    ///
    /// # Panics
    /// If `xs` does not have `n` rows.
    pub fn mean_actions(&self, t: usize, xs: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        let (n, m, runs) = self.block_dims(xs);
        resize(out, m, runs);
        if runs == 0 {
            return;
        }
        if self.components.iter().all(|c| c.packed.is_some()) {
            let mut lw = Vec::new();
            let (x, o) = (xs.as_slice(), out.as_mut_slice());
            macro_rules! fixed {
                ($nn:literal, $mm:literal) => {
                    return blocked_means::<$nn, $mm>(self, t, x, o, &mut lw)
                };
            }
            macro_rules! dynamic {
                ($nv:expr, $mv:expr) => {
                    ()
                };
            }
            super::super::dims::size_table!((n, m) fixed dynamic);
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
        let (n, m, runs) = self.block_dims(xs);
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

avx2_or_portable! {
    /// [`MixturePolicy::mean_actions`] of `mix` for fixed `(N, M)` when every marginal is
    /// positive definite: the block is taken [`LANES`] states at a time, and for each group
    /// the log-weights of all components, their maximum, the weights
    /// `w_c = exp(lw_c − max) / Σ_k exp(lw_k − max)` and the mean
    /// `u = Σ_c w_c (K_c x + k_c)` stay in local arrays (registers): one pass over the
    /// components' factors per group instead of one pass per component over the block.
    // Lane loops are indexed: the same `k` runs over several arrays of a group.
    fn blocked_means[const N: usize, const M: usize](
        mix: &MixturePolicy,
        t: usize,
        xs: &[f64],
        out: &mut [f64],
        lw: &mut Vec<f64>,
    ) {
        let nc = mix.components.len();
        let stride = N * N + 2 * N + 1;
        let runs = xs.len() / N;
        lw.clear();
        lw.resize(nc * LANES, 0.0);
        let uniform = 1.0 / nc as f64;
        for start in (0..runs).step_by(LANES) {
            let lanes = LANES.min(runs - start);
            let mut x = [[0.0f64; LANES]; N];
            for k in 0..lanes {
                for (i, xi) in x.iter_mut().enumerate() {
                    xi[k] = xs[(start + k) * N + i];
                }
            }
            // log N(x; μ_c, L_c L_cᵀ) by forward substitution, and the running maximum.
            let mut max = [f64::NEG_INFINITY; LANES];
            for (c, lwc) in mix.components.iter().zip(lw.chunks_exact_mut(LANES)) {
                let d = &c.packed.as_deref().expect("positive definite marginals")
                    [t * stride..(t + 1) * stride];
                let (mean, rest) = d.split_at(N);
                let (l, rest) = rest.split_at(N * N);
                let (inv_diag, constant) = (&rest[..N], rest[N]);
                let mut r = [[0.0f64; LANES]; N];
                for i in 0..N {
                    for k in 0..LANES {
                        r[i][k] = x[i][k] - mean[i];
                    }
                }
                let mut ss = [0.0f64; LANES];
                for i in 0..N {
                    for k in 0..LANES {
                        r[i][k] *= inv_diag[i];
                        ss[k] += r[i][k] * r[i][k];
                    }
                    for j in i + 1..N {
                        let lji = l[j + N * i];
                        for k in 0..LANES {
                            r[j][k] -= r[i][k] * lji;
                        }
                    }
                }
                for k in 0..LANES {
                    lwc[k] = constant - 0.5 * ss[k];
                    max[k] = max[k].max(lwc[k]);
                }
            }
            // Weights relative to the largest, and their sum. A component negligible in
            // every lane is set to 0 without its exponentials (adding 0 to the sums
            // changes nothing); otherwise the exponentials of all lanes are computed (a
            // vectorised loop) and the negligible ones replaced by 0.
            let mut sum = [0.0f64; LANES];
            for lwc in lw.chunks_exact_mut(LANES) {
                let mut d = [0.0f64; LANES];
                for k in 0..LANES {
                    d[k] = lwc[k] - max[k];
                }
                if d.iter().all(|&v| v < NEGLIGIBLE_LOG_WEIGHT) {
                    lwc.fill(0.0);
                    continue;
                }
                for k in 0..LANES {
                    let e = exp_weight(d[k]);
                    lwc[k] = if d[k] < NEGLIGIBLE_LOG_WEIGHT { 0.0 } else { e };
                    sum[k] += lwc[k];
                }
            }
            let mut inv = [0.0f64; LANES];
            for k in 0..LANES {
                inv[k] = 1.0 / sum[k];
            }
            // u = Σ_c w_c (K_c x + k_c), skipping components of zero weight in every lane.
            let mut u = [[0.0f64; LANES]; M];
            for (c, lwc) in mix.components.iter().zip(lw.chunks_exact(LANES)) {
                if lwc.iter().all(|&e| e == 0.0) {
                    continue;
                }
                let p = &c.policy;
                let (gain, offset) = (p.gain_slice(t), p.offset_slice(t));
                let mut w = [0.0f64; LANES];
                for k in 0..LANES {
                    w[k] = if max[k] == f64::NEG_INFINITY {
                        uniform
                    } else {
                        lwc[k] * inv[k]
                    };
                }
                for (i, ui) in u.iter_mut().enumerate() {
                    let mut v = [offset[i]; LANES];
                    for (j, xj) in x.iter().enumerate() {
                        let a = gain[i + M * j];
                        for k in 0..LANES {
                            v[k] += a * xj[k];
                        }
                    }
                    for k in 0..LANES {
                        // Adding 0 for a zero weight keeps the loop vectorised.
                        ui[k] += if w[k] != 0.0 { v[k] * w[k] } else { 0.0 };
                    }
                }
            }
            for k in 0..lanes {
                for (i, ui) in u.iter().enumerate() {
                    out[(start + k) * M + i] = ui[k];
                }
            }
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
