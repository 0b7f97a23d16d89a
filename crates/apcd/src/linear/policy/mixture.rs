//! The V-APCD mixture policy `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)` (see
//! docs/derivation.md §3.5).

use std::sync::atomic::{AtomicU32, AtomicU8, Ordering};
use std::sync::{Arc, OnceLock};

use nalgebra::{Cholesky, DMatrix, DVector, SymmetricEigen};

use rand::Rng;

use super::super::kernels::{
    affine, avx2_or_portable, exp_weight, matvec_acc, resize, transpose_into,
    weights_from_log_rows, NEGLIGIBLE_LOG_WEIGHT,
};
use super::index::{Marginal, StepIndex, MAX_INDEX_DIM};
use super::{Gaussian, LinearGaussianPolicy, Marginals, ValueFunctions};
use crate::linalg::{psd_tolerance, LN_2PI};
use crate::policy::{log_sum_exp, log_sum_exp_iter, normalize_log_weights, Policy};

/// A computed log-density `v` of a state, `−∞` in place of NaN when the state is finite
/// (`finite()`): for a finite state and finite factors the evaluation gives NaN only
/// through an overflow (`∞ − ∞`, `∞ · 0`), where the squared distance it computes exceeds
/// the largest double over `n²`: the density is 0 to the precision of any representable
/// weight (docs/derivation.md §3.5 "Overflow"). A NaN state keeps its NaN.
#[inline(always)]
fn nan_of_overflow(v: f64, finite: impl FnOnce() -> bool) -> f64 {
    if v.is_nan() && finite() {
        f64::NEG_INFINITY
    } else {
        v
    }
}

/// `log N(x; μ, C)` evaluator for a possibly singular `C`: on the support
/// `μ + range(C)` the density of the non-degenerate part, `−∞` off it.
#[derive(Debug, Clone)]
pub(crate) enum LogDensity {
    /// `C` positive definite: the entries below the diagonal of its lower Cholesky factor
    /// `L` (column by column, [`strict_lower`]), the reciprocals of its diagonal and
    /// `−½ (log det C + n log 2π)`.
    Full {
        mean: DVector<f64>,
        lower: Vec<f64>,
        inv_diag: DVector<f64>,
        constant: f64,
        /// `‖L‖_F²` (for the pruning's guess, [`density_guess_factors`]).
        frobenius2: f64,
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
                lower: strict_lower(&chol),
                constant: -0.5 * (log_det + n as f64 * LN_2PI),
                frobenius2: chol.norm_squared(),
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

    /// `μ`.
    fn mean(&self) -> &[f64] {
        match self {
            LogDensity::Full { mean, .. } | LogDensity::Degenerate { mean, .. } => mean.as_slice(),
        }
    }

    /// `log N(x; μ, C)` for `x` of length `n`, with `scratch` of length `n`.
    ///
    /// `C` positive definite: `−½ (‖L⁻¹(x − μ)‖² + log det C + n log 2π)`, by forward
    /// substitution (multiplying by the precomputed reciprocals of `L`'s diagonal): a block
    /// of one state of [`LogDensity::eval_rows`]. `C` singular: `−∞` if `x − μ` has a
    /// component in the null space larger than `10⁻⁹ (1 + ‖x‖ + ‖μ‖)`, else
    /// `−½ Σ_i (y_i²/λ_i + log λ_i + log 2π)` with `y = Uᵀ(x − μ)` over the range's
    /// eigenpairs `(λ_i, U_i)`. For a finite `x` a NaN of overflow is `−∞`
    /// ([`nan_of_overflow`]).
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

    /// [`LogDensity::eval_slice`], or `None` once the log-density is proved below `cut`
    /// (docs/derivation.md §3.5 "Pruning"): for positive definite `C`, the forward
    /// substitution of [`LogDensity::eval_rows`] for one state, stopped after row `i` if
    /// `c − ½ Σ_{k≤i} y_k² < cut` (the terms still to come are squares, and rounded
    /// addition of a non-negative term never decreases the sum, so the final value is at
    /// most this; a NaN of overflow is `−∞`). Not stopped, the value is that of
    /// [`LogDensity::eval_slice`] bit for bit (the same operations in the same order). A
    /// singular `C` is evaluated whole.
    pub(crate) fn eval_below(&self, n: usize, x: &[f64], r: &mut [f64], cut: f64) -> Option<f64> {
        let LogDensity::Full {
            mean,
            lower,
            inv_diag,
            constant,
            ..
        } = self
        else {
            return Some(self.eval_slice(n, x, r));
        };
        full_below(
            n,
            mean.as_slice(),
            lower,
            inv_diag.as_slice(),
            *constant,
            x,
            r,
            cut,
        )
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
        nan_of_overflow(-0.5 * s, || x.iter().all(|v| v.is_finite()))
    }

    /// [`LogDensity::eval_slice`] for `R` states given as the rows of `xt` (`n × R`
    /// row-major: entry `i` of state `r` at `xt[i·R + r]`) into `out[..R]`, with `res` of
    /// length `n·R` as scratch.
    ///
    /// For positive definite `C` the forward substitution runs on whole rows (vectorised
    /// across the states): row `i` is scaled by `1 / L_ii`, its square added to the state's
    /// sum (in the order `i = 0, 1, …`), and `L_ji ×` row `i` subtracted from every later
    /// row `j`. A NaN of overflow of a finite state is `−∞` ([`nan_of_overflow`]).
    fn eval_rows(&self, n: usize, xt: &[f64], res: &mut [f64], out: &mut [f64]) {
        let runs = out.len();
        match self {
            LogDensity::Full {
                mean,
                lower,
                inv_diag,
                constant,
                ..
            } => full_rows(
                n,
                mean.as_slice(),
                lower,
                inv_diag.as_slice(),
                *constant,
                xt,
                res,
                out,
            ),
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

/// Where the entries below the diagonal of column `i` of an `n × n` lower triangular
/// matrix start in [`strict_lower`]'s packing: `Σ_{k<i} (n − 1 − k)`.
#[inline(always)]
pub(super) fn tri(n: usize, i: usize) -> usize {
    i * (2 * n - i - 1) / 2
}

/// The entries below the diagonal of a lower triangular `L`, column by column: `L_ji`
/// (`j > i`) at [`tri`]`(n, i) + j − i − 1`. The forward substitutions read nothing else
/// of `L` (its diagonal enters as the reciprocals), so nothing else is stored.
fn strict_lower(l: &DMatrix<f64>) -> Vec<f64> {
    let n = l.nrows();
    let mut out = Vec::with_capacity(n * n.saturating_sub(1) / 2);
    for i in 0..n {
        out.extend((i + 1..n).map(|j| l[(j, i)]));
    }
    out
}

/// `log N(x_r; μ, L Lᵀ)` for the `R = out.len()` states given as the rows of `xt` (`n × R`
/// row-major) into `out`, with `res` of length `n·R` as scratch: `lower` the entries below
/// the diagonal of the lower triangular `L` ([`strict_lower`]), `inv_diag` the reciprocals
/// of its diagonal, `constant` `−½ (log det C + n log 2π)`.
///
/// The forward substitution runs on whole rows (vectorised across the states): row `i` is
/// scaled by `1 / L_ii`, its square added to the state's sum (in the order `i = 0, 1, …`),
/// and `L_ji ×` row `i` subtracted from every later row `j`.
#[allow(clippy::too_many_arguments)]
fn full_rows(
    n: usize,
    mean: &[f64],
    lower: &[f64],
    inv_diag: &[f64],
    constant: f64,
    xt: &[f64],
    res: &mut [f64],
    out: &mut [f64],
) {
    let runs = out.len();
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
    // Row i is final once scaled: its square joins the sum in the order i = 0, 1, ….
    out.fill(0.0);
    for i in 0..n {
        let (head, tail) = res.split_at_mut((i + 1) * runs);
        let ri = &mut head[i * runs..];
        let inv = inv_diag[i];
        for (v, o) in ri.iter_mut().zip(out.iter_mut()) {
            *v *= inv;
            *o += *v * *v;
        }
        let column = &lower[tri(n, i)..tri(n, i) + (n - 1 - i)];
        for (&lji, rj) in column.iter().zip(tail.chunks_exact_mut(runs)) {
            for (a, &c) in rj.iter_mut().zip(ri.iter()) {
                *a -= c * lji;
            }
        }
    }
    for (r, o) in out.iter_mut().enumerate() {
        *o = nan_of_overflow(constant - 0.5 * *o, || {
            xt.chunks_exact(runs).all(|row| row[r].is_finite())
        });
    }
}

/// [`LogDensity::eval_below`] of positive definite factors (those of [`full_rows`]) for
/// one state `x`, with `r` of length `n` as scratch: the forward substitution stopped after
/// row `i` if `c − ½ Σ_{k≤i} y_k² < cut`, else the value of [`full_rows`] bit for bit.
#[allow(clippy::too_many_arguments)]
fn full_below(
    n: usize,
    mean: &[f64],
    lower: &[f64],
    inv_diag: &[f64],
    constant: f64,
    x: &[f64],
    r: &mut [f64],
    cut: f64,
) -> Option<f64> {
    let r = &mut r[..n];
    for ((v, &xv), &mi) in r.iter_mut().zip(&x[..n]).zip(mean.iter()) {
        *v = xv - mi;
    }
    let mut ss = 0.0;
    for i in 0..n {
        r[i] *= inv_diag[i];
        ss += r[i] * r[i];
        if constant - 0.5 * ss < cut {
            return None;
        }
        let ri = r[i];
        let column = &lower[tri(n, i)..tri(n, i) + (n - 1 - i)];
        for (rj, &lji) in r[i + 1..].iter_mut().zip(column) {
            *rj -= ri * lji;
        }
    }
    Some(nan_of_overflow(constant - 0.5 * ss, || {
        x[..n].iter().all(|v| v.is_finite())
    }))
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
///
/// The factors are stored once: when every marginal is positive definite, per step the
/// entries of `L_t` below its diagonal (`n(n−1)/2`, column by column), `1 / diag L_t`
/// (`n`) and the constant contiguously (stride `n(n−1)/2 + n + 1`), the means `μ_t` being
/// the marginals' own; otherwise one evaluator per step (docs/derivation.md §6.1).
#[derive(Debug, Clone)]
pub struct PreparedComponent {
    component: VanillaComponent,
    densities: Densities,
    /// Per step, `(h_t, c_t)` of the guess `c_t − h_t ‖x − μ_t‖²` at the log-density that
    /// picks the pruning's seed ([`density_guess_factors`], docs/derivation.md §3.5
    /// "Pruning").
    guesses: Vec<[f64; 2]>,
}

/// The log-density factors of a component's marginals ([`PreparedComponent`]).
#[derive(Debug, Clone)]
enum Densities {
    /// Every marginal positive definite: per step the entries of `L_t` below its diagonal,
    /// `1 / diag L_t`, the constant (stride `n(n−1)/2 + n + 1`); the means are the
    /// marginals'.
    Packed(Vec<f64>),
    /// Some marginal singular: `evaluators[t]` evaluates `log p(x_t = x | Z^n)`.
    PerStep(Vec<LogDensity>),
}

/// The factors `(h, c)` of the guess `G(x) = c − h ‖x − μ‖²` at `log N(x; μ, C)` that
/// picks the pruning's seed, the component whose exact log-density sets the first cut
/// (docs/derivation.md §3.5 "Pruning"). Only how much is pruned depends on it, never a
/// result, so it need not bound anything: for positive definite `C = L Lᵀ`,
/// `h = 1 / (2 ‖L‖_F²)` (`‖L‖_F² = tr C ≥ λ_max(C)`) and `c` the density's constant; for a
/// singular `C`, `h = 1 / (2 λ_max)` and `c = −½ Σ_i (log λ_i + log 2π)` over its range.
pub(crate) fn density_guess_factors(d: &LogDensity) -> [f64; 2] {
    let [h, c] = match d {
        LogDensity::Full {
            frobenius2,
            constant,
            ..
        } => [0.5 / frobenius2, *constant],
        LogDensity::Degenerate { eigenvalues, .. } => [
            0.5 / eigenvalues.max(),
            -0.5 * eigenvalues.iter().map(|l| l.ln() + LN_2PI).sum::<f64>(),
        ],
    };
    finite_guess(h, c)
}

/// `[h, c]` if both are finite, else the guess that is never the seed.
fn finite_guess(h: f64, c: f64) -> [f64; 2] {
    if h.is_finite() && c.is_finite() {
        [h, c]
    } else {
        [0.0, f64::NEG_INFINITY]
    }
}

/// How [`MixturePolicy::mean_actions_with`] computes the means (the same numbers by
/// every path; for the tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum MeanPath {
    /// The register-blocked kernel where it applies (fixed sizes, positive definite
    /// marginals).
    Blocked,
    /// The row-wise path of every size ([`LogDensity::eval_rows`] over the block),
    /// every component evaluated whole.
    Rows,
    /// The index of the components ([`MixturePolicy::indexed_means`]) wherever it is
    /// built, whatever the share of components it skips; elsewhere [`MeanPath::Blocked`].
    #[cfg(test)]
    Indexed,
}

/// Mixtures with fewer components are sampled without pruning (the same numbers: the
/// pruning only saves work, docs/derivation.md §3.5 "Pruning").
const PRUNE_MIN_COMPONENTS: usize = 16;

/// Components whose log-density is below the largest by more than 746 have `exp` of their
/// relative log-weight exactly 0 (`e^{−746} < 2^{−1075}`, half the smallest subnormal):
/// the cut of the sampling and log-sum-exp paths.
const EXP_ZERO_CUT: f64 = -746.0;

/// Components whose log-density is below the largest by more than 73 get weight exactly
/// 0 in the means and in `sample_actions` (the computed relative log-weight is then at
/// most −73, below [`NEGLIGIBLE_LOG_WEIGHT`]): the cut of the indexed mean path.
const MEAN_CUT: f64 = NEGLIGIBLE_LOG_WEIGHT - 1.0;

/// Mixtures with fewer components are evaluated without the index of their means
/// ([`StepIndex`]): a pass over every component is as quick.
const INDEX_MIN_COMPONENTS: usize = 32;

/// The indexed path of a block is abandoned for the pass over every component when at its
/// first state more than one component in this many may carry weight (the index then
/// saves less than its traversal costs; the numbers are the same either way).
const INDEX_USEFUL_SHARE: usize = 4;

/// The seed's guess `G(x) = c − h ‖x − μ‖²` ([`density_guess_factors`]).
#[inline(always)]
fn density_guess(x: &[f64], mean: &[f64], [h, c]: [f64; 2]) -> f64 {
    let mut d = 0.0;
    for (xi, mi) in x.iter().zip(mean) {
        let r = xi - mi;
        d += r * r;
    }
    c - h * d
}

/// The cut `θ = M₀ − 10⁻⁸ |M₀| + T − 1` (rounded) below which a prefix of a component's
/// evaluation proves its relative log-weight below `T` (docs/derivation.md §3.5
/// "Pruning"), for `M₀` a computed log-density (at most the largest): the subtracted
/// margin exceeds the rounding of the expression, so `θ ≤ M₀ + T` exactly. `−∞` when
/// `M₀` is not finite: nothing is pruned.
#[inline(always)]
fn prune_cut(m0: f64, t: f64) -> f64 {
    if m0.is_finite() {
        m0 - 1e-8 * m0.abs() + t - 1.0
    } else {
        f64::NEG_INFINITY
    }
}

impl PreparedComponent {
    /// Prepares the log-density factors of every step of `component`: the lower Cholesky
    /// factor of each `C_t` (by `nalgebra`'s Cholesky, as [`LogDensity`] always did), the
    /// reciprocals of its diagonal and `−½ (log det C_t + n log 2π)`; if some `C_t` is not
    /// positive definite, an evaluator per step instead (the eigen-decomposition of the
    /// singular ones).
    pub fn new(component: VanillaComponent) -> Self {
        let (densities, guesses) = Self::packed(&component.marginals).unwrap_or_else(|| {
            let d: Vec<LogDensity> = (0..component.marginals.len())
                .map(|t| LogDensity::new(&component.marginals.at(t)))
                .collect();
            let guesses = d.iter().map(density_guess_factors).collect();
            (Densities::PerStep(d), guesses)
        });
        Self {
            component,
            densities,
            guesses,
        }
    }

    /// The packed factors and the pruning's guesses ([`density_guess_factors`]), `None`
    /// if some marginal is not positive definite.
    fn packed(marginals: &Marginals) -> Option<(Densities, Vec<[f64; 2]>)> {
        let steps = marginals.len();
        let n = marginals.mean(0).len();
        let stride = n * n.saturating_sub(1) / 2 + n + 1;
        let mut packed = Vec::with_capacity(steps * stride);
        let mut guesses = Vec::with_capacity(steps);
        for t in 0..steps {
            let chol = Cholesky::new(marginals.cov(t).into_owned())?.unpack();
            let log_det = 2.0 * chol.diagonal().iter().map(|d| d.ln()).sum::<f64>();
            let constant = -0.5 * (log_det + n as f64 * LN_2PI);
            packed.extend_from_slice(&strict_lower(&chol));
            packed.extend(chol.diagonal().iter().map(|d| 1.0 / d));
            packed.push(constant);
            guesses.push(finite_guess(0.5 / chol.norm_squared(), constant));
        }
        Some((Densities::Packed(packed), guesses))
    }

    /// `μ_t`.
    fn mean(&self, t: usize) -> &[f64] {
        match &self.densities {
            Densities::Packed(_) => self.component.marginals.mean_slice(t),
            Densities::PerStep(d) => d[t].mean(),
        }
    }

    /// [`PreparedComponent::eval_below`] kept out of line (the index's queries call it;
    /// the pass over every component inlines its own copy).
    #[inline(never)]
    fn eval_below_outlined(
        &self,
        t: usize,
        n: usize,
        x: &[f64],
        r: &mut [f64],
        cut: f64,
    ) -> Option<f64> {
        self.eval_below(t, n, x, r, cut)
    }

    /// [`LogDensity::eval_below`] of step `t`.
    #[inline(always)]
    fn eval_below(&self, t: usize, n: usize, x: &[f64], r: &mut [f64], cut: f64) -> Option<f64> {
        match &self.densities {
            Densities::Packed(_) => {
                let (l, inv_diag, constant) = self.factors(t, n);
                let mean = self.component.marginals.mean_slice(t);
                full_below(n, mean, l, inv_diag, constant, x, r, cut)
            }
            Densities::PerStep(d) => d[t].eval_below(n, x, r, cut),
        }
    }

    /// The component.
    pub fn component(&self) -> &VanillaComponent {
        &self.component
    }

    /// Whether every marginal is positive definite (the factors are packed).
    fn is_packed(&self) -> bool {
        matches!(self.densities, Densities::Packed(_))
    }

    /// The entries of `L_t` below its diagonal, `1 / diag L_t` and the constant of step
    /// `t` (packed factors only).
    fn factors(&self, t: usize, n: usize) -> (&[f64], &[f64], f64) {
        let Densities::Packed(p) = &self.densities else {
            unreachable!("packed factors")
        };
        let lower = n * n.saturating_sub(1) / 2;
        let stride = lower + n + 1;
        let d = &p[t * stride..(t + 1) * stride];
        let (l, rest) = d.split_at(lower);
        (l, &rest[..n], rest[n])
    }

    /// [`LogDensity::eval_slice`] of step `t`.
    fn eval_slice(&self, t: usize, n: usize, x: &[f64], scratch: &mut [f64]) -> f64 {
        match &self.densities {
            Densities::Packed(_) => {
                let mut out = [0.0];
                self.eval_rows(t, n, &x[..n], scratch, &mut out);
                out[0]
            }
            Densities::PerStep(d) => d[t].eval_slice(n, x, scratch),
        }
    }

    /// [`LogDensity::eval_rows`] of step `t`.
    fn eval_rows(&self, t: usize, n: usize, xt: &[f64], res: &mut [f64], out: &mut [f64]) {
        match &self.densities {
            Densities::Packed(_) => {
                let (l, inv_diag, constant) = self.factors(t, n);
                let mean = self.component.marginals.mean_slice(t);
                full_rows(n, mean, l, inv_diag, constant, xt, res, out);
            }
            Densities::PerStep(d) => d[t].eval_rows(n, xt, res, out),
        }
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
    /// Per step, built on first use ([`MixturePolicy::guess_table`]): every component's
    /// `μ_t`, `h_t`, `c_t` (stride `n + 2`) for the pruning's seed, contiguously.
    guess_tables: Vec<OnceLock<Vec<f64>>>,
    /// Per step, built on first use ([`MixturePolicy::step_index`]): the index of the
    /// components by their means, `None` where it does not apply.
    indexes: Vec<OnceLock<Option<StepIndex>>>,
    /// Per step, when its index is used ([`IndexUse`]).
    index_use: Vec<IndexUse>,
}

/// When a step's index is used ([`MixturePolicy::useful_index`]; the numbers are the same
/// either way): it is built only after [`INDEX_AFTER_PASSES`] passes over every component
/// at the step (its construction costs about ten of them, so a few calls per step never
/// pay for it), and then, per cut, used unless at the first state it was queried at more
/// than one component in [`INDEX_USEFUL_SHARE`] carried weight (it then costs more than
/// the pass it replaces). Shared by the threads that evaluate the mixture; a clone copies
/// the state.
#[derive(Debug)]
struct IndexUse {
    /// The passes over every component at the step so far (up to the threshold).
    passes: AtomicU32,
    /// Per cut ([`Cut`]): 0 untried, 1 useful, 2 useless.
    verdict: [AtomicU8; 2],
}

/// The cut an index query is made for: the means' and `sample_actions`' ([`MEAN_CUT`]),
/// or the exact zeros of `sample` ([`EXP_ZERO_CUT`]).
#[derive(Debug, Clone, Copy)]
enum Cut {
    Mean = 0,
    Sample = 1,
}

/// Passes over every component at a step before its index is built ([`IndexUse`]).
const INDEX_AFTER_PASSES: u32 = 16;

const UNTRIED: u8 = 0;
const USEFUL: u8 = 1;
const USELESS: u8 = 2;

impl IndexUse {
    fn new() -> Self {
        Self {
            passes: AtomicU32::new(0),
            verdict: [AtomicU8::new(UNTRIED), AtomicU8::new(UNTRIED)],
        }
    }
}

impl Clone for IndexUse {
    fn clone(&self) -> Self {
        let load = |v: &AtomicU8| AtomicU8::new(v.load(Ordering::Relaxed));
        Self {
            passes: AtomicU32::new(self.passes.load(Ordering::Relaxed)),
            verdict: [load(&self.verdict[0]), load(&self.verdict[1])],
        }
    }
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
        let guess_tables = (0..steps).map(|_| OnceLock::new()).collect();
        let indexes = (0..steps).map(|_| OnceLock::new()).collect();
        let index_use = (0..steps).map(|_| IndexUse::new()).collect();
        Self {
            components,
            guess_tables,
            indexes,
            index_use,
        }
    }

    /// The components, one per demonstration (each dereferences to its
    /// [`VanillaComponent`]).
    pub fn components(&self) -> &[Arc<PreparedComponent>] {
        &self.components
    }

    /// `log w_{n,t}(x)` for every component `n` (log-sum-exp normalised; a component
    /// whose evaluation overflows at a finite state has log-density `−∞`,
    /// docs/derivation.md §3.5 "Overflow").
    pub fn log_weights(&self, t: usize, x: &DVector<f64>) -> Vec<f64> {
        let n = x.len();
        let mut scratch = vec![0.0; n];
        let mut lw: Vec<f64> = self
            .components
            .iter()
            .map(|c| c.eval_slice(t, n, x.as_slice(), &mut scratch))
            .collect();
        if !normalize_log_weights(&mut lw) {
            // Off the support of every marginal: uniform weights.
            let u = -(lw.len() as f64).ln();
            lw.iter_mut().for_each(|w| *w = u);
        }
        lw
    }

    /// The components that may carry weight at `x`, with their log-densities
    /// `log p(x_t = x | Z^n)` (computed as in [`MixturePolicy::log_weights`]), in the
    /// order of the components: every component but those whose evaluation
    /// ([`LogDensity::eval_below`]) stops because a prefix of it proves the log-density
    /// below the largest by more than `−cut` (docs/derivation.md §3.5 "Pruning"). The
    /// seed, the component of the largest guess ([`density_guess_factors`]), is evaluated
    /// first; its log-density `M₀` sets the cut ([`prune_cut`]), and each larger
    /// log-density met raises it. Mixtures of fewer than [`PRUNE_MIN_COMPONENTS`]
    /// components, and states that are not finite, are not pruned.
    fn weight_carriers(&self, t: usize, x: &[f64], cut: f64) -> Vec<(usize, f64)> {
        let n = x.len();
        let mut scratch = vec![0.0; n];
        let nc = self.components.len();
        if nc < PRUNE_MIN_COMPONENTS || !x.iter().all(|v| v.is_finite()) {
            return (0..nc)
                .map(|i| {
                    let c = &self.components[i];
                    (i, c.eval_slice(t, n, x, &mut scratch))
                })
                .collect();
        }
        if let Some(index) = self.useful_index(t, Cut::Sample, false, 1) {
            return self.indexed_carriers(index, t, x, cut);
        }
        let seed = self.seed(t, x);
        let m0 = self.components[seed].eval_slice(t, n, x, &mut scratch);
        // The running maximum of the computed log-densities (at most the largest).
        let mut max = m0;
        let mut bar = prune_cut(max, cut);
        let mut carriers = Vec::new();
        for (i, c) in self.components.iter().enumerate() {
            let l = if i == seed {
                m0
            } else {
                match c.eval_below(t, n, x, &mut scratch, bar) {
                    Some(l) => l,
                    None => continue,
                }
            };
            if l > max {
                max = l;
                bar = prune_cut(max, cut);
            }
            carriers.push((i, l));
        }
        carriers
    }

    /// Step `t`'s index of the components by their means (docs/derivation.md §3.5
    /// "Index"), built on first use: for mixtures of at least [`INDEX_MIN_COMPONENTS`]
    /// components whose marginals are all positive definite (packed), in dimensions up to
    /// [`MAX_INDEX_DIM`]; `None` otherwise.
    fn step_index(&self, t: usize) -> Option<&StepIndex> {
        self.indexes[t]
            .get_or_init(|| {
                let n = self.dims().0;
                let nc = self.components.len();
                if nc < INDEX_MIN_COMPONENTS
                    || n > MAX_INDEX_DIM
                    || !self.components.iter().all(|c| c.is_packed())
                {
                    return None;
                }
                let marginals: Vec<Marginal<'_>> = self
                    .components
                    .iter()
                    .map(|c| {
                        let (lower, inv_diag, constant) = c.factors(t, n);
                        Marginal {
                            mean: c.mean(t),
                            lower,
                            inv_diag,
                            constant,
                        }
                    })
                    .collect();
                if !marginals
                    .iter()
                    .all(|m| m.mean.iter().all(|v| v.is_finite()))
                {
                    return None;
                }
                Some(StepIndex::build(n, &marginals))
            })
            .as_ref()
    }

    /// [`MixturePolicy::weight_carriers`] by the index (docs/derivation.md §3.5 "Index"):
    /// the same components with the same log-densities, less those the index proves below
    /// the cut (which carry weight exactly 0). Kept out of line, so that the pass over
    /// every component is compiled as before.
    #[inline(never)]
    fn indexed_carriers(
        &self,
        index: &StepIndex,
        t: usize,
        x: &[f64],
        cut: f64,
    ) -> Vec<(usize, f64)> {
        let n = x.len();
        let mut scratch = vec![0.0; n];
        let carriers = index.carriers(
            x,
            |max| prune_cut(max, cut),
            |i, bar| self.components[i].eval_below_outlined(t, n, x, &mut scratch, bar),
        );
        self.record_index_use(t, Cut::Sample, carriers.len());
        carriers
    }

    /// Step `t`'s index ([`MixturePolicy::step_index`]) for a query with `cut` at `states`
    /// states when it is to be used ([`IndexUse`]; counting the call as `states` passes
    /// over every component when it is not yet built), or whenever it applies if `force`
    /// (the tests).
    fn useful_index(&self, t: usize, cut: Cut, force: bool, states: usize) -> Option<&StepIndex> {
        if force {
            return self.step_index(t);
        }
        let state = &self.index_use[t];
        if state.verdict[cut as usize].load(Ordering::Relaxed) == USELESS {
            return None;
        }
        if self.indexes[t].get().is_none()
            && state.passes.fetch_add(
                states.min(INDEX_AFTER_PASSES as usize) as u32,
                Ordering::Relaxed,
            ) < INDEX_AFTER_PASSES
        {
            return None;
        }
        self.step_index(t)
    }

    /// Records at the first query of step `t`'s index with `cut` whether it paid off:
    /// `carriers` of the mixture's components may carry weight at the state
    /// ([`IndexUse`]).
    fn record_index_use(&self, t: usize, cut: Cut, carriers: usize) {
        let flag = &self.index_use[t].verdict[cut as usize];
        if flag.load(Ordering::Relaxed) == UNTRIED {
            let decided = if carriers * INDEX_USEFUL_SHARE > self.components.len() {
                USELESS
            } else {
                USEFUL
            };
            flag.store(decided, Ordering::Relaxed);
        }
    }

    /// The components that may carry weight in the means at the finite state `x` (those
    /// within 73 nats of the largest log-density, [`MEAN_CUT`]) by the index, with their
    /// relative weights `e_i = exp(lw_i − max)` (0 below [`NEGLIGIBLE_LOG_WEIGHT`], the
    /// rounding of [`weights_from_log_rows`]) in the order of the components, and
    /// `1 / Σ e_i`; `None` if every log-density is `−∞` (the uniform weights of the full
    /// pass). The skipped components have weight exactly 0 on the full pass, and the
    /// others' are computed by the same operations in the same order, so the weights are
    /// those of the full pass bit for bit (docs/derivation.md §3.5 "Index").
    fn indexed_weights(
        &self,
        index: &StepIndex,
        t: usize,
        x: &[f64],
        scratch: &mut [f64],
    ) -> Option<(Vec<(usize, f64)>, f64)> {
        let n = x.len();
        let mut carriers = index.carriers(
            x,
            |max| prune_cut(max, MEAN_CUT),
            |i, bar| self.components[i].eval_below_outlined(t, n, x, scratch, bar),
        );
        self.record_index_use(t, Cut::Mean, carriers.len());
        let max = carriers
            .iter()
            .fold(f64::NEG_INFINITY, |m, &(_, l)| m.max(l));
        if max == f64::NEG_INFINITY {
            return None;
        }
        let mut sum = 0.0;
        for (_, l) in carriers.iter_mut() {
            let d = *l - max;
            *l = if d < NEGLIGIBLE_LOG_WEIGHT {
                0.0
            } else {
                exp_weight(d)
            };
            sum += *l;
        }
        Some((carriers, 1.0 / sum))
    }

    /// [`MixturePolicy::mean_actions`] by the index (docs/derivation.md §3.5 "Index"):
    /// per state the weights of the components that may carry weight
    /// ([`MixturePolicy::indexed_weights`]) and `u = Σ_i w_i (K_i x + k_i)` over them, in
    /// the order and with the operations of the full pass (the same numbers bit for bit).
    /// States that are not finite, or where every log-density is `−∞`, are computed by the
    /// full pass. Returns `false`, writing nothing, where no index applies or (unless
    /// `force`) it was found useless at the step ([`IndexUse`]).
    fn indexed_means(
        &self,
        t: usize,
        xs: &DMatrix<f64>,
        out: &mut DMatrix<f64>,
        force: bool,
    ) -> bool {
        let Some(index) = self.useful_index(t, Cut::Mean, force, xs.ncols()) else {
            return false;
        };
        let (n, m, runs) = self.block_dims(xs);
        let mut scratch = vec![0.0; n];
        let mut columns = Vec::with_capacity(runs);
        for x in xs.as_slice().chunks_exact(n) {
            let weights = if x.iter().all(|v| v.is_finite()) {
                self.indexed_weights(index, t, x, &mut scratch)
            } else {
                None
            };
            columns.push(weights);
        }
        resize(out, m, runs);
        let mut u = vec![0.0; m];
        for (r, weights) in columns.into_iter().enumerate() {
            let x = &xs.as_slice()[r * n..(r + 1) * n];
            let Some((carriers, inv)) = weights else {
                let mut one = DMatrix::zeros(m, 1);
                let col = DMatrix::from_column_slice(n, 1, x);
                self.mean_actions_with(t, &col, &mut one, MeanPath::Rows);
                out.column_mut(r).copy_from(&one.column(0));
                continue;
            };
            u.fill(0.0);
            for (i, e) in carriers {
                if e == 0.0 {
                    continue;
                }
                let w = e * inv;
                let p = &self.components[i].policy;
                let (gain, offset) = (p.gain_slice(t), p.offset_slice(t));
                for (row, ui) in u.iter_mut().enumerate() {
                    let mut v = offset[row];
                    for (k, &xk) in x.iter().enumerate() {
                        v += gain[row + m * k] * xk;
                    }
                    *ui += v * w;
                }
            }
            out.column_mut(r).copy_from_slice(&u);
        }
        true
    }

    /// The pruning's seed at `x`: the first component of the largest guess
    /// `c − h ‖x − μ‖²` ([`density_guess_factors`]) at step `t` (component 0 if no guess
    /// is above `−∞`). Any component would do; one near the largest log-density prunes
    /// the most.
    fn seed(&self, t: usize, x: &[f64]) -> usize {
        let n = x.len();
        let mut seed = (0, f64::NEG_INFINITY);
        for (i, row) in self.guess_table(t).chunks_exact(n + 2).enumerate() {
            let g = density_guess(x, &row[..n], [row[n], row[n + 1]]);
            if g > seed.1 {
                seed = (i, g);
            }
        }
        seed.0
    }

    /// Step `t`'s table of the seed's guesses (built on first use): for every component,
    /// `μ_t` (`n`), then `h_t` and `c_t` of [`density_guess_factors`], contiguously.
    fn guess_table(&self, t: usize) -> &[f64] {
        self.guess_tables[t].get_or_init(|| {
            let mut table = Vec::new();
            for c in &self.components {
                table.extend_from_slice(c.mean(t));
                table.extend_from_slice(&c.guesses[t]);
            }
            table
        })
    }

    /// [`Policy::sample`]'s choice of component at `x` given the uniform draw `r`: the
    /// first `i` with `Σ_{k≤i} exp(lw_k) > r` for the normalised log-weights `lw` of
    /// [`MixturePolicy::log_weights`] (the last component if none), computed over the
    /// components that may carry weight ([`MixturePolicy::weight_carriers`] with the cut
    /// of exact zeros, [`EXP_ZERO_CUT`]): the others add exactly 0 to the log-sum-exp
    /// and to the running sum, so the choice is the same (docs/derivation.md §3.5
    /// "Pruning").
    fn pick_component(&self, t: usize, x: &DVector<f64>, r: f64) -> usize {
        let nc = self.components.len();
        let carriers = self.weight_carriers(t, x.as_slice(), EXP_ZERO_CUT);
        let lse = log_sum_exp_iter(carriers.iter().map(|&(_, l)| l));
        let mut acc = 0.0;
        if lse == f64::NEG_INFINITY {
            // Off the support of every marginal (nothing was pruned): uniform weights.
            let u = -(nc as f64).ln();
            for i in 0..nc {
                acc += u.exp();
                if r < acc {
                    return i;
                }
            }
            return nc - 1;
        }
        for (i, l) in carriers {
            acc += (l - lse).exp();
            if r < acc {
                return i;
            }
        }
        nc - 1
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
            c.eval_rows(t, n, xt, &mut res, row);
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
        self.mean_actions_with(t, xs, out, MeanPath::Blocked);
    }

    /// [`MixturePolicy::mean_actions`] by `path`: the same numbers by every path.
    pub(crate) fn mean_actions_with(
        &self,
        t: usize,
        xs: &DMatrix<f64>,
        out: &mut DMatrix<f64>,
        path: MeanPath,
    ) {
        let (n, m, runs) = self.block_dims(xs);
        resize(out, m, runs);
        if runs == 0 {
            return;
        }
        #[cfg(test)]
        let force = path == MeanPath::Indexed;
        #[cfg(not(test))]
        let force = false;
        if path != MeanPath::Rows && self.indexed_means(t, xs, out, force) {
            return;
        }
        if path != MeanPath::Rows && self.components.iter().all(|c| c.is_packed()) {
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
        let nc = self.components.len();
        let picks = self
            .indexed_picks(t, xs, uniforms, false)
            .unwrap_or_else(|| {
                let mut xt = Vec::new();
                transpose_into(xs.as_slice(), n, runs, &mut xt);
                let mut w = Vec::new();
                self.block_weights(t, n, runs, &xt, &mut w);
                (0..runs)
                    .map(|r| {
                        first_above((0..nc).map(|i| w[i * runs + r]), uniforms[r]).unwrap_or(nc - 1)
                    })
                    .collect()
            });
        for (r, ((u, x), pick)) in out
            .as_mut_slice()
            .chunks_exact_mut(m)
            .zip(xs.as_slice().chunks_exact(n))
            .zip(picks)
            .enumerate()
        {
            let p = &self.components[pick].policy;
            affine(p.gain_slice(t), m, n, x, p.offset_slice(t), u);
            matvec_acc(p.chol_slice(t), m, m, &normals[r * m..(r + 1) * m], u);
        }
    }

    /// [`MixturePolicy::sample_actions`]' choices of component by the index
    /// (docs/derivation.md §3.5 "Index"): per state the first component whose cumulative
    /// weight exceeds the draw, over the components that may carry weight
    /// ([`MixturePolicy::indexed_weights`]; the others add exactly 0), the last component
    /// if none; a state that is not finite, or where every log-density is `−∞`, by the
    /// full pass of one state. `None` where no index applies or (unless `force`) it was
    /// found useless at the step ([`IndexUse`]).
    fn indexed_picks(
        &self,
        t: usize,
        xs: &DMatrix<f64>,
        uniforms: &[f64],
        force: bool,
    ) -> Option<Vec<usize>> {
        let index = self.useful_index(t, Cut::Mean, force, xs.ncols())?;
        let n = xs.nrows();
        let nc = self.components.len();
        let mut scratch = vec![0.0; n];
        let mut picks = Vec::with_capacity(xs.ncols());
        for (r, x) in xs.as_slice().chunks_exact(n).enumerate() {
            let weights = if x.iter().all(|v| v.is_finite()) {
                self.indexed_weights(index, t, x, &mut scratch)
            } else {
                None
            };
            let pick = match weights {
                Some((carriers, inv)) => {
                    let w = carriers.iter().map(|&(_, e)| e * inv);
                    first_above(w, uniforms[r]).map_or(nc - 1, |k| carriers[k].0)
                }
                None => {
                    let mut w = Vec::new();
                    self.block_weights(t, n, 1, x, &mut w);
                    first_above(w.iter().copied(), uniforms[r]).unwrap_or(nc - 1)
                }
            };
            picks.push(pick);
        }
        Some(picks)
    }
}

/// The first position where the running sum of `weights` exceeds `draw`, if any (the
/// choice of component of a uniform draw).
fn first_above(weights: impl Iterator<Item = f64>, draw: f64) -> Option<usize> {
    let mut acc = 0.0;
    for (i, w) in weights.enumerate() {
        acc += w;
        if draw < acc {
            return Some(i);
        }
    }
    None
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
            let mut finite = [true; LANES];
            for k in 0..LANES {
                finite[k] = x.iter().all(|xi| xi[k].is_finite());
            }
            // log N(x; μ_c, L_c L_cᵀ) by forward substitution (a NaN of overflow of a
            // finite state is −∞, [`nan_of_overflow`]), and the running maximum.
            let mut max = [f64::NEG_INFINITY; LANES];
            for (c, lwc) in mix.components.iter().zip(lw.chunks_exact_mut(LANES)) {
                let (l, inv_diag, constant) = c.factors(t, N);
                let mean = c.component.marginals.mean_slice(t);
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
                        let lji = l[tri(N, i) + j - i - 1];
                        for k in 0..LANES {
                            r[j][k] -= r[i][k] * lji;
                        }
                    }
                }
                for k in 0..LANES {
                    lwc[k] = nan_of_overflow(constant - 0.5 * ss[k], || finite[k]);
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

    /// Draws the component by [`MixturePolicy::pick_component`] (the rule below, over
    /// the components that may carry weight), then its action.
    fn sample(&self, t: usize, x: &DVector<f64>, rng: &mut dyn Rng) -> DVector<f64> {
        let r: f64 = rand::RngExt::random(rng);
        let pick = self.pick_component(t, x, r);
        self.components[pick].policy.sample(t, x, rng)
    }
}

#[cfg(test)]
impl MixturePolicy {
    /// [`MixturePolicy::pick_component`] without pruning, as before the pruning: over the
    /// normalised log-weights of every component ([`MixturePolicy::log_weights`]).
    fn pick_component_unpruned(&self, t: usize, x: &DVector<f64>, r: f64) -> usize {
        let lw = self.log_weights(t, x);
        let mut acc = 0.0;
        for (i, w) in lw.iter().enumerate() {
            acc += w.exp();
            if r < acc {
                return i;
            }
        }
        lw.len() - 1
    }

    /// [`Policy::sample`] without pruning (the reference of the tests).
    fn sample_unpruned(&self, t: usize, x: &DVector<f64>, rng: &mut dyn Rng) -> DVector<f64> {
        let r: f64 = rand::RngExt::random(rng);
        let pick = self.pick_component_unpruned(t, x, r);
        self.components[pick].policy.sample(t, x, rng)
    }
}

#[cfg(test)]
mod tests {
    use super::super::{LinearGaussianStep, Quadratic};
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| {
            scale * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
        })
    }

    /// The marginal covariances of a random component.
    #[derive(Clone, Copy, Debug, PartialEq)]
    enum Kind {
        /// `(B Bᵀ + 0.05 I) · s`, `s` log-normal over several decades.
        Full,
        /// As [`Kind::Full`], with action offsets of `10²⁵`: a weight as small as
        /// `e^{−72}` moves the mean (so that a cut too close to the largest shows).
        Loud,
        /// `B Bᵀ · s` of rank `n − 1`: singular.
        Singular,
        /// `10⁻²⁰ I`: diagonal and tiny, whose evaluation overflows to NaN at states of
        /// `10³⁰⁰` (`y = ∞`, then `∞ · 0`).
        Tiny,
        /// `10³⁰⁰ I`: a finite log-density at states of `10³⁰⁰`.
        Huge,
    }

    /// A component with random gains, offsets and action covariances, and random
    /// marginals of `kind` with means `center + spread · N(0, I)`.
    fn random_component(
        rng: &mut ChaCha8Rng,
        (n, m, steps): (usize, usize, usize),
        center: f64,
        spread: f64,
        kind: Kind,
    ) -> VanillaComponent {
        let policy = LinearGaussianPolicy::new(
            (0..steps)
                .map(|_| {
                    let a = randn(rng, m, m, 0.5);
                    let loud = if kind == Kind::Loud { 1e25 } else { 1.0 };
                    LinearGaussianStep::new(
                        randn(rng, m, n, 1.0),
                        randn(rng, m, 1, loud).column(0).into_owned(),
                        &a * a.transpose() + DMatrix::identity(m, m) * 0.1,
                    )
                    .unwrap()
                })
                .collect(),
        );
        let gaussians: Vec<Gaussian> = (0..steps)
            .map(|_| {
                let scale = 10f64.powf(randn(rng, 1, 1, 1.5)[0]);
                let cov = match kind {
                    Kind::Full | Kind::Loud => {
                        let b = randn(rng, n, n, 1.0);
                        (&b * b.transpose() + DMatrix::identity(n, n) * 0.05) * scale
                    }
                    Kind::Singular => {
                        let b = randn(rng, n, n - 1, 1.0);
                        &b * b.transpose() * scale
                    }
                    Kind::Tiny => DMatrix::identity(n, n) * 1e-20,
                    Kind::Huge => DMatrix::identity(n, n) * 1e300,
                };
                Gaussian {
                    mean: randn(rng, n, 1, spread).column(0).add_scalar(center),
                    cov,
                }
            })
            .collect();
        let value = ValueFunctions::from_quadratics(&vec![
            Quadratic {
                hessian: DMatrix::zeros(n, n),
                gradient: DVector::zeros(n),
            };
            steps
        ]);
        VanillaComponent {
            policy,
            value,
            marginals: Marginals::from_gaussians(&gaussians),
            log_likelihood: 0.0,
        }
    }

    fn same(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// A mixture of the test: `(kind, count)` groups of random components about `center`,
    /// and `ties` of them repeated (the same prepared component twice).
    fn mixture(
        rng: &mut ChaCha8Rng,
        dims: (usize, usize, usize),
        groups: &[(Kind, usize)],
        spread: f64,
        ties: usize,
    ) -> MixturePolicy {
        let mut components: Vec<Arc<PreparedComponent>> = Vec::new();
        for &(kind, count) in groups {
            for _ in 0..count {
                let c = random_component(rng, dims, 0.0, spread, kind);
                components.push(Arc::new(PreparedComponent::new(c)));
            }
        }
        for i in 0..ties {
            let c = components[(i * 7) % components.len()].clone();
            components.push(c);
        }
        MixturePolicy::from_prepared(components)
    }

    /// States of the test: about the origin at scales from 0.1 to `10³⁰⁰`, the marginal
    /// means of components and midpoints of pairs of them (ties between components),
    /// one coordinate at `10³⁰⁰`, and states that are not finite.
    fn states(rng: &mut ChaCha8Rng, mix: &MixturePolicy, t: usize) -> Vec<DVector<f64>> {
        let n = mix.dims().0;
        let mut cols: Vec<DVector<f64>> = Vec::new();
        for scale in [0.1, 1.0, 3.0, 10.0, 100.0, 1e3, 1e4, 1e200, 1e300] {
            for _ in 0..5 {
                cols.push(randn(rng, n, 1, scale).column(0).into_owned());
            }
        }
        let nc = mix.components().len();
        for i in 0..12 {
            let a = mix.components()[(i * 13) % nc]
                .marginals
                .mean(t)
                .into_owned();
            let b = mix.components()[(i * 29 + 5) % nc]
                .marginals
                .mean(t)
                .into_owned();
            cols.push((&a + &b) * 0.5);
            cols.push(a);
        }
        let mut big = DVector::zeros(n);
        big[0] = 1e300;
        cols.push(big);
        let mut partly_nan = DVector::zeros(n);
        partly_nan[n - 1] = f64::NAN;
        cols.push(partly_nan);
        cols.push(DVector::from_element(n, f64::NAN));
        cols.push(DVector::from_element(n, f64::INFINITY));
        cols
    }

    /// The pruned evaluation of `mix` at the states of [`states`] against the unpruned:
    /// the components that may carry weight, their log-densities and log-sum-exp; the
    /// choice of component of `sample` at every draw where the cumulative weights step
    /// (and just below), and sampled actions with the same seeds. And the means (not
    /// pruned) of the whole block and of blocks of 1 to 3 states by the blocked kernel
    /// against the row-wise path, and one state's `mean_action`, bit for bit (the rule
    /// for overflow the same on both paths). Returns how many states the sampling path
    /// pruned at.
    fn check_bit_for_bit(rng: &mut ChaCha8Rng, mix: &MixturePolicy, label: &str) -> usize {
        let (n, m) = mix.dims();
        let nc = mix.components().len();
        let steps = mix.horizon() + 1;
        let mut pruned_states = 0;
        for t in 0..steps {
            let cols = states(rng, mix, t);
            let xs = DMatrix::from_columns(&cols);
            let means = |xs: &DMatrix<f64>, path| {
                let mut out = DMatrix::zeros(m, 0);
                mix.mean_actions_with(t, xs, &mut out, path);
                out
            };
            let want = means(&xs, MeanPath::Rows);
            for path in [MeanPath::Blocked, MeanPath::Indexed] {
                let got = means(&xs, path);
                assert!(
                    same(got.as_slice(), want.as_slice()),
                    "{label} t {t} {path:?}: means differ\n{got}\n{want}"
                );
            }
            for width in 1..4 {
                for (c, block) in cols.chunks(width).enumerate() {
                    let xb = DMatrix::from_columns(block);
                    let want = means(&xb, MeanPath::Rows);
                    for path in [MeanPath::Blocked, MeanPath::Indexed] {
                        let got = means(&xb, path);
                        assert!(
                            same(got.as_slice(), want.as_slice()),
                            "{label} t {t} block {c} of {width} {path:?}: {got} vs {want}"
                        );
                    }
                }
            }
            let mut scratch = vec![0.0; n];
            for (c, x) in cols.iter().enumerate() {
                let one = mix.mean_action(t, x);
                assert!(
                    same(one.as_slice(), want.column(c).as_slice()),
                    "{label} t {t} state {c}: mean_action {one} vs {}",
                    want.column(c)
                );
                let raw: Vec<f64> = mix
                    .components()
                    .iter()
                    .map(|p| p.eval_slice(t, n, x.as_slice(), &mut scratch))
                    .collect();
                let carriers = mix.weight_carriers(t, x.as_slice(), EXP_ZERO_CUT);
                if carriers.len() < nc {
                    pruned_states += 1;
                }
                for &(i, l) in &carriers {
                    assert_eq!(l.to_bits(), raw[i].to_bits(), "{label} t {t} state {c}");
                }
                let lse = log_sum_exp_iter(carriers.iter().map(|&(_, l)| l));
                assert_eq!(
                    lse.to_bits(),
                    log_sum_exp(&raw).to_bits(),
                    "{label} t {t} state {c}: log-sum-exp"
                );
                // The draws where the unpruned choice changes, and the doubles below them
                // (uniform draws are in [0, 1)).
                let lw = mix.log_weights(t, x);
                let mut draws = vec![0.0, 1e-300, 0.5, 1.0 - f64::EPSILON];
                let mut acc = 0.0;
                for w in &lw {
                    acc += w.exp();
                    draws.push(acc);
                    draws.push(acc.next_down().max(0.0));
                }
                for r in draws {
                    assert_eq!(
                        mix.pick_component(t, x, r),
                        mix.pick_component_unpruned(t, x, r),
                        "{label} t {t} state {c} draw {r}"
                    );
                }
                // `sample_actions`' choices by the index against the full pass, at the
                // draws where the full pass's cumulative weights step.
                let mut w = Vec::new();
                mix.block_weights(t, n, 1, x.as_slice(), &mut w);
                let mut draws = vec![0.0, 1e-300, 0.5, 1.0 - f64::EPSILON];
                let mut acc = 0.0;
                for &v in &w {
                    acc += v;
                    draws.push(acc);
                    draws.push(acc.next_down().max(0.0));
                }
                let col = DMatrix::from_column_slice(n, 1, x.as_slice());
                for r in draws {
                    let full = first_above(w.iter().copied(), r).unwrap_or(nc - 1);
                    if let Some(picks) = mix.indexed_picks(t, &col, &[r], true) {
                        assert_eq!(picks, vec![full], "{label} t {t} state {c} draw {r}");
                    }
                }
                for seed in 0..3 {
                    let mut r1 = ChaCha8Rng::seed_from_u64(seed);
                    let mut r2 = ChaCha8Rng::seed_from_u64(seed);
                    let got = mix.sample(t, x, &mut r1);
                    let want = mix.sample_unpruned(t, x, &mut r2);
                    assert!(
                        same(got.as_slice(), want.as_slice()),
                        "{label} t {t} state {c} seed {seed}: {got} vs {want}"
                    );
                }
            }
        }
        pruned_states
    }

    /// A mixture of [`pruned_samples_equal_the_unpruned_bit_for_bit`]: label,
    /// `(n, m, steps)`, groups, spread of the means, repeated components, and whether the
    /// sampling path must prune somewhere.
    type Case<'a> = (
        &'a str,
        (usize, usize, usize),
        &'a [(Kind, usize)],
        f64,
        usize,
        bool,
    );

    /// The pruning of the sampling path (docs/derivation.md §3.5 "Pruning") changes no
    /// bit, and the means agree across paths ([`check_bit_for_bit`]): seeded random
    /// mixtures below and above the threshold of 16 components, of the fixed sizes of the
    /// blocked kernel ((4, 2), (2, 1)) and a dynamic size ((3, 2)), with components near
    /// each other (one motion) and thousands of nats apart, singular marginals, repeated
    /// components (ties), marginals whose evaluation overflows; states from the marginal
    /// means to `10³⁰⁰` and not finite. Every log-sum-exp and sampled component equals
    /// the unpruned one bit for bit, and the pruning does skip components where it can.
    #[test]
    fn pruned_samples_equal_the_unpruned_bit_for_bit() {
        use Kind::*;
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let cases: &[Case] = &[
            (
                "spread",
                (4, 2, 3),
                &[(Full, 200), (Loud, 40)],
                3.0,
                10,
                true,
            ),
            (
                "far apart",
                (4, 2, 2),
                &[(Full, 150), (Loud, 20)],
                1e3,
                5,
                true,
            ),
            ("one motion", (4, 2, 2), &[(Full, 150)], 0.01, 0, false),
            (
                "overflow",
                (4, 2, 2),
                &[(Huge, 3), (Full, 60), (Tiny, 10)],
                3.0,
                3,
                true,
            ),
            ("at the threshold", (4, 2, 2), &[(Full, 16)], 10.0, 0, true),
            (
                "below the threshold",
                (4, 2, 2),
                &[(Full, 12), (Tiny, 3)],
                10.0,
                0,
                false,
            ),
            (
                "n = 2",
                (2, 1, 2),
                &[(Huge, 2), (Full, 100), (Loud, 20), (Tiny, 5)],
                5.0,
                4,
                true,
            ),
            (
                "singular",
                (4, 2, 2),
                &[(Full, 80), (Singular, 10)],
                3.0,
                2,
                true,
            ),
            (
                "dynamic size",
                (3, 2, 2),
                &[(Huge, 2), (Full, 80), (Singular, 5), (Tiny, 5)],
                3.0,
                2,
                true,
            ),
        ];
        for &(label, dims, groups, spread, ties, prunes) in cases {
            let mix = mixture(&mut rng, dims, groups, spread, ties);
            let pruned = check_bit_for_bit(&mut rng, &mix, label);
            if mix.components().len() < PRUNE_MIN_COMPONENTS {
                assert_eq!(pruned, 0, "{label}: pruned below the threshold");
            } else if prunes {
                assert!(pruned > 0, "{label}: the sampling path pruned nothing");
            }
        }
    }

    /// A finite state where a component's evaluation overflows (`10⁻²⁰ I` at
    /// `x = (10³⁰⁰, 0, 0, 0)`: `y₀ = ∞`, then `∞ · 0 = NaN`) gives that component weight 0
    /// (its squared distance is `10⁶²⁰`), not NaN weights and means: the mean is the
    /// other component's `K x + k` and the log-weights `(0, −∞)`. Before, the log-density
    /// was NaN and so were the weights, the mean and the sampled component (the last).
    #[test]
    fn an_overflowing_component_gets_weight_zero() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let dims = (4, 2, 1);
        let huge = random_component(&mut rng, dims, 0.0, 1.0, Kind::Huge);
        let tiny = random_component(&mut rng, dims, 0.0, 1.0, Kind::Tiny);
        let want_policy = huge.policy.clone();
        let mix = MixturePolicy::new(vec![huge, tiny]);
        let x = DVector::from_column_slice(&[1e300, 0.0, 0.0, 0.0]);
        let lw = mix.log_weights(0, &x);
        assert_eq!(lw, vec![0.0, f64::NEG_INFINITY]);
        let got = mix.mean_action(0, &x);
        let want = want_policy.mean_action(0, &x);
        for (g, w) in got.iter().zip(want.iter()) {
            assert!((g - w).abs() <= 1e-12 * w.abs(), "mean {got} vs {want}");
        }
        assert_eq!(mix.pick_component(0, &x, 0.999), 0);
        // Blocked and row-wise paths agree.
        let mut rows = DMatrix::zeros(2, 0);
        mix.mean_actions_with(0, &DMatrix::from_columns(&[x]), &mut rows, MeanPath::Rows);
        assert!(same(rows.as_slice(), got.as_slice()));
    }

    /// The stopped evaluation (docs/derivation.md §3.5 "Pruning") gives the computed value
    /// bit for bit unless that value is below the cut, and stops when the cut is far above.
    #[test]
    fn the_stopped_evaluation_is_exact_or_below_the_cut() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for n in [1, 2, 4, 7] {
            for i in 0..300 {
                let kind = if i % 10 == 0 { Kind::Tiny } else { Kind::Full };
                let c =
                    PreparedComponent::new(random_component(&mut rng, (n, 1, 1), 0.0, 2.0, kind));
                let scale = 10f64.powf(randn(&mut rng, 1, 1, 2.0)[0]);
                let mut x = randn(&mut rng, n, 1, scale);
                if i % 7 == 0 {
                    x[0] = 1e300;
                }
                let l = c.eval_slice(0, n, x.as_slice(), &mut vec![0.0; n]);
                assert!(!l.is_nan(), "n {n}: NaN log-density at a finite state");
                for cut in [f64::NEG_INFINITY, l - 1.0, l, l + 1e-9, l + 5.0] {
                    match c.eval_below(0, n, x.as_slice(), &mut vec![0.0; n], cut) {
                        Some(v) => assert_eq!(v.to_bits(), l.to_bits(), "n {n} cut {cut}"),
                        None => assert!(l < cut, "n {n}: stopped at cut {cut} above {l}"),
                    }
                }
                if l.is_finite() && l + 5.0 > l {
                    assert!(c
                        .eval_below(0, n, x.as_slice(), &mut vec![0.0; n], l + 5.0)
                        .is_none());
                }
            }
        }
    }

    /// The index's bound (docs/derivation.md §3.5 "Index") is never below a computed
    /// log-density: indexes of seeded random positive definite marginals of every scale
    /// (`10⁻²⁰ I` to `10³⁰⁰ I` in one index, so that the coordinate scale fits none of them,
    /// and condition numbers to `10⁴`) in dimensions 1 to 12, at states from the mean itself
    /// to `10³⁰⁰` away.
    #[test]
    fn the_index_bound_is_above_every_computed_log_density() {
        use Kind::*;
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let mut checked = 0;
        let mut useful = 0;
        for n in [1, 2, 3, 4, 7, 12] {
            for groups in [
                &[(Full, 40)][..],
                &[(Full, 30), (Tiny, 5), (Huge, 5)][..],
                &[(Tiny, 40)][..],
            ] {
                let mix = mixture(&mut rng, (n, 1, 1), groups, 3.0, 0);
                let index = mix.step_index(0).expect("an index");
                for (i, c) in mix.components().iter().enumerate() {
                    let mean = c.mean(0).to_vec();
                    for scale in [0.0, 1e-160, 1e-12, 1e-3, 0.3, 3.0, 1e2, 1e8, 1e150, 1e300] {
                        let x: Vec<f64> = mean
                            .iter()
                            .map(|m| m + scale * randn(&mut rng, 1, 1, 1.0)[0])
                            .collect();
                        if !x.iter().all(|v| v.is_finite()) {
                            continue;
                        }
                        let l = c.eval_slice(0, n, &x, &mut vec![0.0; n]);
                        let u = index.bound_at(i, &x);
                        assert!(
                            u >= l,
                            "n {n} scale {scale}: bound {u} below log-density {l}"
                        );
                        if u < l + 1e3 && u > l - 1.0 && l < c.factors(0, n).2 - 10.0 {
                            useful += 1;
                        }
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 5_000, "{checked}");
        // The bound is not vacuous: within 1000 nats of the value where it matters.
        assert!(useful > 200, "{useful}");
    }

    /// The index's carriers are every component within the cut of the largest computed
    /// log-density, with their computed log-densities, in the order of the components (a
    /// brute-force pass over all components is the reference); and on components far
    /// apart it skips most of them.
    #[test]
    fn the_index_finds_every_component_that_carries_weight() {
        use Kind::*;
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        for (label, dims, groups, spread, far) in [
            (
                "spread",
                (4, 2, 2),
                &[(Full, 300), (Loud, 20)][..],
                3.0,
                false,
            ),
            ("far apart", (4, 2, 2), &[(Full, 500)][..], 1e3, true),
            ("one motion", (4, 2, 2), &[(Full, 200)][..], 0.01, false),
            (
                "extremes",
                (3, 2, 2),
                &[(Huge, 5), (Full, 100), (Tiny, 40)][..],
                5.0,
                false,
            ),
            (
                "n = 1",
                (1, 1, 2),
                &[(Full, 200), (Tiny, 10)][..],
                30.0,
                true,
            ),
        ] {
            let mix = mixture(&mut rng, dims, groups, spread, 3);
            let n = dims.0;
            let nc = mix.components().len();
            let mut skipped = 0;
            for t in 0..dims.2 {
                let index = mix.step_index(t).expect("an index");
                for (c, x) in states(&mut rng, &mix, t).iter().enumerate() {
                    if !x.iter().all(|v| v.is_finite()) {
                        continue;
                    }
                    let raw: Vec<f64> = mix
                        .components()
                        .iter()
                        .map(|p| p.eval_slice(t, n, x.as_slice(), &mut vec![0.0; n]))
                        .collect();
                    let max = raw.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    for cut in [EXP_ZERO_CUT, MEAN_CUT] {
                        let got = index.carriers(
                            x.as_slice(),
                            |m| prune_cut(m, cut),
                            |i, _| Some(raw[i]),
                        );
                        assert!(got.windows(2).all(|w| w[0].0 < w[1].0), "{label}: order");
                        for &(i, l) in &got {
                            assert_eq!(l.to_bits(), raw[i].to_bits());
                        }
                        let theta = prune_cut(max, cut);
                        for (i, &l) in raw.iter().enumerate() {
                            if l >= theta && l > f64::NEG_INFINITY {
                                assert!(
                                    got.iter().any(|&(k, _)| k == i),
                                    "{label} t {t} state {c} cut {cut}: component {i} ({l}, max {max}) missed"
                                );
                            }
                        }
                        skipped += nc - got.len();
                    }
                }
            }
            if far {
                assert!(skipped > 0, "{label}: the index skipped nothing");
            }
        }
    }

    /// `exp` is exactly 0 at and below the cut of exact zeros (the platform's `f64::exp`,
    /// on which the sampling path's pruning relies).
    #[test]
    fn exp_is_zero_below_the_cut() {
        let mut d = EXP_ZERO_CUT;
        while d > -2000.0 {
            assert_eq!(d.exp(), 0.0, "exp({d})");
            d -= 0.013;
        }
        assert_eq!(f64::NEG_INFINITY.exp(), 0.0);
    }
}
