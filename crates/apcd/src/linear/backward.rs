//! The backward steps shared by both linear-Gaussian APCDs (docs/derivation.md §3.2–3.3).
//!
//! [`Backward`] holds the value `V_{t+1}` and the current `Q_t`; each step is one method
//! whose doc states its equation. It is generic over dimension types (see `dims`), so the
//! same code runs on fixed-size and dynamic matrices.

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

use super::dims::{Alloc, Dims};
use super::policy::{LinearGaussianPolicy, ValueFunctions};
use super::solve::Chol;
use super::typed::TypedPrior;
use crate::error::{Error, Result};
use crate::linalg::symmetrize;

/// State of a backward pass: `V_{t+1}` and `Q_t`.
pub(crate) struct Backward<N: Dim, M: Dim, D: Dim, P: Dim>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    dims: Dims<N, M, D, P>,
    /// `V2`, `V1` of the last step computed (`t + 1` while computing step `t`).
    v2: OMatrix<f64, N, N>,
    v1: OVector<f64, N>,
    /// `Q2`, `Q1` of the current step.
    q2: OMatrix<f64, D, D>,
    q1: OVector<f64, D>,
    /// Whether every subtraction of the vanilla steps so far kept its precision
    /// ([`kept_precision`], docs/derivation.md §3.7).
    pub precise: bool,
}

/// The largest cancellation a subtraction of the standard form may have,
/// `max_i before_ii / after_ii` (docs/derivation.md §3.7): `10⁶`, so that the results keep
/// at least ten of double precision's sixteen digits (the diagonal entries of a
/// difference carry errors of about `ε` times the larger term). Beyond it the V-APCD
/// uses its square-root form. The paper-size cases cancel at most `≈ 2·10²`
/// (BENCHMARKS.md, "Numerics of the V-APCD").
pub const CANCELLATION_LIMIT: f64 = 1e6;

/// Whether a subtraction `after = before − (positive semidefinite)` kept its precision
/// along every coordinate: `before(i) ≤ CANCELLATION_LIMIT · max(after(i), 0)` for all `i`
/// (docs/derivation.md §3.7; `false` for a NaN in `before`; a zero `before(i)` passes, as
/// a zero row whose `after(i)` is zero up to rounding). Comparisons only, no division, so
/// that the check costs the standard form next to nothing.
#[inline(always)]
pub(crate) fn kept_precision(
    n: usize,
    before: impl Fn(usize) -> f64,
    after: impl Fn(usize) -> f64,
) -> bool {
    let mut ok = true;
    for i in 0..n {
        ok &= before(i) <= CANCELLATION_LIMIT * after(i).max(0.0);
    }
    ok
}

impl<N: Dim, M: Dim, D: Dim, P: Dim> Backward<N, M, D, P>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    pub fn new(dims: Dims<N, M, D, P>) -> Self {
        Self {
            dims,
            v2: OMatrix::zeros_generic(dims.n, dims.n),
            v1: OVector::zeros_generic(dims.n, U1),
            q2: OMatrix::zeros_generic(dims.d, dims.d),
            q1: OVector::zeros_generic(dims.d, U1),
            precise: true,
        }
    }

    /// The final step (docs/derivation.md §2): there is no `V_{T+1}`, so `Q2 = r2`, `Q1 = r1`.
    pub fn terminal_q(&mut self, r2: &OMatrix<f64, D, D>, r1: &OVector<f64, D>) {
        self.q2.copy_from(r2);
        self.q1.copy_from(r1);
    }

    /// Natural backward step (docs/derivation.md §3.2, natural row):
    ///
    /// `Q2 = r2 + Fᵀ V2 F`,  `Q1 = r1 + Fᵀ (V2 f + V1)`,
    ///
    /// with `V2, V1` the value at `t + 1` and `(r2, r1)` the (averaged) emission term at `t`.
    pub fn natural_q(
        &mut self,
        r2: &OMatrix<f64, D, D>,
        r1: &OVector<f64, D>,
        f: &OMatrix<f64, N, D>,
        f_off: &OVector<f64, N>,
    ) {
        let v = &self.v2 * f_off + &self.v1;
        self.set_q(r2, r1, f, &self.v2 * f, v);
    }

    /// `Q2 = r2 + Fᵀ H`,  `Q1 = r1 + Fᵀ v`, from `H = X F` (`X` the symmetric `V2` or
    /// `M V2`) and the propagated linear term `v`; `Q2` re-symmetrised.
    #[inline(always)]
    fn set_q(
        &mut self,
        r2: &OMatrix<f64, D, D>,
        r1: &OVector<f64, D>,
        f: &OMatrix<f64, N, D>,
        h: OMatrix<f64, N, D>,
        v: OVector<f64, N>,
    ) {
        self.q2 = f.tr_mul(&h) + r2;
        symmetrize(&mut self.q2);
        self.q1 = f.tr_mul(&v) + r1;
    }

    /// Vanilla backward step (docs/derivation.md §3.2, vanilla row):
    ///
    /// `M = (I + V2 Q)⁻¹`,  `Q2 = r2 + Fᵀ (M V2) F`,  `Q1 = r1 + Fᵀ M (V2 f + V1)`.
    ///
    /// `M V2 = (V2⁻¹ + Q)⁻¹` only when `V2` is invertible, which it often is not
    /// (position-only features), so with `Q = L Lᵀ` (`l`: the noise factor, zero-padded to
    /// `n × n`) it is formed by the push-through identity
    /// `(I + V2 L Lᵀ)⁻¹ = I − V2 L S⁻¹ Lᵀ`, `S = I + Lᵀ V2 L`:
    ///
    /// `M V2 = V2 − Wᵀ W`,  `M v = v − Wᵀ L_S⁻¹ Lᵀ v`,  `W = L_S⁻¹ Lᵀ V2`,  `S = L_S L_Sᵀ`.
    ///
    /// `S` is symmetric with eigenvalues ≥ 1 (`V2` is positive semidefinite), so its
    /// Cholesky factor exists; `M V2` is re-symmetrised. With `Q = 0` (`deterministic`)
    /// this is the natural step.
    #[allow(clippy::too_many_arguments)]
    pub fn vanilla_q(
        &mut self,
        r2: &OMatrix<f64, D, D>,
        r1: &OVector<f64, D>,
        f: &OMatrix<f64, N, D>,
        f_off: &OVector<f64, N>,
        l: &OMatrix<f64, N, N>,
        deterministic: bool,
        step: usize,
    ) -> Result<()> {
        if deterministic {
            self.natural_q(r2, r1, f, f_off);
            return Ok(());
        }
        let n = self.dims.n;
        // Y = V2 L, S = I + Lᵀ Y = L_S L_Sᵀ, W = L_S⁻¹ Yᵀ.
        let y = &self.v2 * l;
        let s = l.tr_mul(&y) + OMatrix::<f64, N, N>::identity_generic(n, n);
        // (On failure only, S again: a non-finite entry is an overflow.)
        let ls = Chol::new(s).ok_or_else(|| {
            let again = l.tr_mul(&(&self.v2 * l));
            Error::not_pd_or_overflow("I + Lᵀ V2 L (vanilla step)", Some(step), again.iter())
        })?;
        let w = ls.lower_solve(y.transpose());
        // M V2 = V2 − WᵀW;  v = V2 f + V1, M v = v − Wᵀ L_S⁻¹ Lᵀ v.
        let mut mv2 = &self.v2 - w.tr_mul(&w);
        symmetrize(&mut mv2);
        self.precise &= kept_precision(n.value(), |i| self.v2[(i, i)], |i| mv2[(i, i)]);
        let v = &self.v2 * f_off + &self.v1;
        let wv = ls.lower_solve(l.tr_mul(&v));
        let mv = v - w.tr_mul(&wv);
        self.set_q(r2, r1, f, mv2 * f, mv);
        Ok(())
    }

    /// Policy and value update (docs/derivation.md §3.3), the "Bayesian" policy `π = ρ·exp(V − Q)`:
    ///
    /// `Σ* = (S⁻¹ + Quu)⁻¹`,  `K* = Σ* (S⁻¹ K − Qux)`,  `k* = Σ* (S⁻¹ k − Qu)`,
    ///
    /// `V2 = Qxx + Kᵀ S⁻¹ K − K*ᵀ Σ*⁻¹ K*`,  `V1 = Qx + Kᵀ S⁻¹ k − K*ᵀ Σ*⁻¹ k*`.
    ///
    /// With `B = S⁻¹K − Qux`, `b = S⁻¹k − Qu` and `S⁻¹ + Quu = L_π L_πᵀ`:
    /// `K* = L_π⁻ᵀ Y`, `k* = L_π⁻ᵀ y` with `Y = L_π⁻¹ B`, `y = L_π⁻¹ b`, so
    /// `K*ᵀ Σ*⁻¹ K* = Yᵀ Y`, `K*ᵀ Σ*⁻¹ k* = Yᵀ y`, and `Σ* = Zᵀ Z`, `Z = L_π⁻¹`.
    /// `V2` is the Schur complement of the positive semidefinite Hessian of
    /// `Q(x,u) − log ρ(u|x)` in `(x, u)`, so it stays positive semidefinite; it is
    /// re-symmetrised at every step. The new value replaces `V_{t+1}` in `self`. With
    /// `check_precision` (the V-APCD), the cancellation in `V2` is checked into
    /// [`Backward::precise`].
    pub fn policy_and_value(
        &mut self,
        prior: &TypedPrior<N, M>,
        step: usize,
        policy: &mut LinearGaussianPolicy,
        value: &mut ValueFunctions,
        check_precision: bool,
    ) -> Result<()> {
        let Dims { n, m, .. } = self.dims;
        let nv = n.value();
        let prec = &prior.s_inv + self.q2.generic_view((nv, nv), (m, m));
        let lp = Chol::new(prec).ok_or_else(|| {
            Error::not_pd_or_overflow("policy precision S⁻¹ + Quu", Some(step), self.q2.iter())
        })?;
        // Y = L_π⁻¹ B, y = L_π⁻¹ b; K* = L_π⁻ᵀ Y, k* = L_π⁻ᵀ y.
        let yb = lp.lower_solve(&prior.s_inv_gain - self.q2.generic_view((nv, 0), (m, n)));
        let yv = lp.lower_solve(&prior.s_inv_offset - self.q1.generic_view((nv, 0), (m, U1)));
        let gain = lp.upper_solve(yb.clone());
        let offset = lp.upper_solve(yv.clone());
        let z = lp.lower_inverse();
        let mut cov = z.tr_mul(&z);
        symmetrize(&mut cov);
        // Σ* is the inverse of a positive definite matrix: it fails only when Quu is too
        // large for double precision (Σ* underflows).
        let cov_chol = Chol::new(cov.clone())
            .ok_or_else(|| {
                Error::not_pd_or_overflow("policy covariance Σ*", Some(step), self.q2.iter())
            })?
            .into_l();
        // V2 = Qxx + KᵀS⁻¹K − YᵀY, V1 = Qx + KᵀS⁻¹k − Yᵀy.
        self.v2 = self.q2.generic_view((0, 0), (n, n)) + &prior.gain_quad - yb.tr_mul(&yb);
        symmetrize(&mut self.v2);
        if check_precision {
            // Against the prior's own term `KᵀS⁻¹K` at least: where nothing is observed from
            // here on, `V2 = KᵀS⁻¹K − KᵀS⁻¹K = 0` up to `ε·KᵀS⁻¹K`, an error of the size of
            // the prior's own rounding, not a loss.
            let before = |i: usize| self.q2[(i, i)] + prior.gain_quad[(i, i)];
            let after = |i: usize| self.v2[(i, i)] + prior.gain_quad[(i, i)];
            self.precise &= kept_precision(nv, before, after);
        }
        self.v1 = self.q1.generic_view((0, 0), (n, U1)) + &prior.gain_lin - yb.tr_mul(&yv);
        policy.set(
            step,
            gain.as_slice(),
            offset.as_slice(),
            cov.as_slice(),
            cov_chol.as_slice(),
        );
        value.set(step, self.v2.as_slice(), self.v1.as_slice());
        Ok(())
    }
}
