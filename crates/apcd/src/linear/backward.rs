//! The backward steps shared by both linear-Gaussian APCDs (docs/derivation.md §3.2–3.3).
//!
//! [`Backward`] holds the value `V_{t+1}` and the current `Q_t`; each step is one method
//! whose doc states its equation. It is generic over dimension types (see `dims`), so the
//! same code runs on fixed-size and dynamic matrices.

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

use super::dims::{Alloc, Dims};
use super::policy::{LinearGaussianPolicy, ValueFunctions};
use super::solve::{
    cholesky_in_place, lower_inverse, lower_solve, lower_tr_solve, sub_gram, sym_tr_mul,
};
use super::typed::TypedPrior;
use crate::error::{Error, Result};

/// State of a backward pass: `V_{t+1}` and `Q_t`, and the scratch matrices of a step
/// (allocated once per pass, so a `Dyn` pass allocates nothing per step).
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
    /// Scratch of the vanilla step: `V2 L`, then `W = L_S⁻¹ (V2 L)ᵀ`; `S = I + Lᵀ V2 L` and
    /// its factor `L_S`; `M V2`; `(M V2) F`; `V2 f + V1`, then `M (V2 f + V1)`; `L_S⁻¹ Lᵀ v`.
    y: OMatrix<f64, N, N>,
    s: OMatrix<f64, N, N>,
    mv2: OMatrix<f64, N, N>,
    h: OMatrix<f64, N, D>,
    v: OVector<f64, N>,
    wv: OVector<f64, N>,
    /// Scratch of the policy step: the factor `L_π` of `S⁻¹ + Quu`; `L_π⁻¹ B` and
    /// `L_π⁻¹ b`; `K*`, `k*`; `L_π⁻¹`; `Σ*` and its factor.
    lp: OMatrix<f64, M, M>,
    yb: OMatrix<f64, M, N>,
    yv: OVector<f64, M>,
    gain: OMatrix<f64, M, N>,
    offset: OVector<f64, M>,
    lp_inv: OMatrix<f64, M, M>,
    cov: OMatrix<f64, M, M>,
    cov_chol: OMatrix<f64, M, M>,
}

impl<N: Dim, M: Dim, D: Dim, P: Dim> Backward<N, M, D, P>
where
    DefaultAllocator: Alloc<N, M, D, P>,
{
    pub fn new(dims: Dims<N, M, D, P>) -> Self {
        let Dims { n, m, d, .. } = dims;
        Self {
            dims,
            v2: OMatrix::zeros_generic(n, n),
            v1: OVector::zeros_generic(n, U1),
            q2: OMatrix::zeros_generic(d, d),
            q1: OVector::zeros_generic(d, U1),
            y: OMatrix::zeros_generic(n, n),
            s: OMatrix::zeros_generic(n, n),
            mv2: OMatrix::zeros_generic(n, n),
            h: OMatrix::zeros_generic(n, d),
            v: OVector::zeros_generic(n, U1),
            wv: OVector::zeros_generic(n, U1),
            lp: OMatrix::zeros_generic(m, m),
            yb: OMatrix::zeros_generic(m, n),
            yv: OVector::zeros_generic(m, U1),
            gain: OMatrix::zeros_generic(m, n),
            offset: OVector::zeros_generic(m, U1),
            lp_inv: OMatrix::zeros_generic(m, m),
            cov: OMatrix::zeros_generic(m, m),
            cov_chol: OMatrix::zeros_generic(m, m),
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
        self.v.copy_from(&self.v1);
        self.v.gemv(1.0, &self.v2, f_off, 1.0);
        self.h.gemm(1.0, &self.v2, f, 0.0);
        self.q_from_propagated(r2, r1, f);
    }

    /// `Q2 = r2 + Fᵀ H`, `Q1 = r1 + Fᵀ v` from `H = X F` (`X` the propagated symmetric
    /// `V2` or `M V2`) and `v` (the propagated `V2 f + V1`) in `self.h`, `self.v`; `Q2` is
    /// formed on its lower triangle, so it is exactly symmetric.
    fn q_from_propagated(
        &mut self,
        r2: &OMatrix<f64, D, D>,
        r1: &OVector<f64, D>,
        f: &OMatrix<f64, N, D>,
    ) {
        self.q2.copy_from(r2);
        sym_tr_mul(&mut self.q2, 1.0, f, &self.h);
        self.q1.copy_from(r1);
        self.q1.gemv_tr(1.0, f, &self.v, 1.0);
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
    /// Cholesky factor always exists and `M V2` comes out exactly symmetric. With `Q = 0`
    /// (`deterministic`) this is the natural step.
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
        // Y = V2 L, S = I + Lᵀ Y (lower triangle), S = L_S L_Sᵀ.
        self.y.gemm(1.0, &self.v2, l, 0.0);
        self.s.fill_with_identity();
        sym_tr_mul(&mut self.s, 1.0, l, &self.y);
        if !cholesky_in_place(&mut self.s) {
            return Err(Error::not_pd("I + Lᵀ V2 L (vanilla step)", Some(step)));
        }
        // v = V2 f + V1, w = L_S⁻¹ Lᵀ v.
        self.v.copy_from(&self.v1);
        self.v.gemv(1.0, &self.v2, f_off, 1.0);
        self.wv.gemv_tr(1.0, l, &self.v, 0.0);
        lower_solve(&self.s, &mut self.wv);
        // W = L_S⁻¹ Yᵀ (in place of Y).
        self.y.transpose_mut();
        lower_solve(&self.s, &mut self.y);
        // M V2 = V2 − WᵀW, M v = v − Wᵀ w, H = (M V2) F.
        self.mv2.copy_from(&self.v2);
        sub_gram(&mut self.mv2, &self.y);
        self.v.gemv_tr(-1.0, &self.y, &self.wv, 1.0);
        self.h.gemm(1.0, &self.mv2, f, 0.0);
        self.q_from_propagated(r2, r1, f);
        Ok(())
    }

    /// Policy and value update (docs/derivation.md §3.3), the "Bayesian" policy `π = ρ·exp(V − Q)`:
    ///
    /// `Σ* = (S⁻¹ + Quu)⁻¹`,  `K* = Σ* (S⁻¹ K − Qux)`,  `k* = Σ* (S⁻¹ k − Qu)`,
    ///
    /// `V2 = Qxx + Kᵀ S⁻¹ K − K*ᵀ Σ*⁻¹ K*`,  `V1 = Qx + Kᵀ S⁻¹ k − K*ᵀ Σ*⁻¹ k*`.
    ///
    /// With `B = S⁻¹K − Qux`, `b = S⁻¹k − Qu` and `S⁻¹ + Quu = L_π L_πᵀ`:
    /// `K* = L_π⁻ᵀ Y`, `k* = L_π⁻ᵀ y`, `Y = L_π⁻¹ B`, `y = L_π⁻¹ b`, so
    /// `K*ᵀ Σ*⁻¹ K* = Yᵀ Y`, `K*ᵀ Σ*⁻¹ k* = Yᵀ y` and `Σ* = L_π⁻ᵀ L_π⁻¹`.
    /// `V2` is the Schur complement of the positive semidefinite Hessian of
    /// `Q(x,u) − log ρ(u|x)` in `(x, u)`, so it stays positive semidefinite; it and `Σ*`
    /// are formed as symmetric rank updates, so they are exactly symmetric. The new value
    /// replaces `V_{t+1}` in `self`.
    pub fn policy_and_value(
        &mut self,
        prior: &TypedPrior<N, M>,
        step: usize,
        policy: &mut LinearGaussianPolicy,
        value: &mut ValueFunctions,
    ) -> Result<()> {
        let Dims { n, m, .. } = self.dims;
        let nv = n.value();
        // S⁻¹ + Quu = L_π L_πᵀ (lower triangles).
        self.lp.copy_from(&prior.s_inv);
        self.lp += self.q2.generic_view((nv, nv), (m, m));
        if !cholesky_in_place(&mut self.lp) {
            return Err(Error::not_pd("policy precision S⁻¹ + Quu", Some(step)));
        }
        // Y = L_π⁻¹ B, y = L_π⁻¹ b; K* = L_π⁻ᵀ Y, k* = L_π⁻ᵀ y.
        self.yb.copy_from(&prior.s_inv_gain);
        self.yb -= self.q2.generic_view((nv, 0), (m, n));
        self.yv.copy_from(&prior.s_inv_offset);
        self.yv -= self.q1.generic_view((nv, 0), (m, U1));
        lower_solve(&self.lp, &mut self.yb);
        lower_solve(&self.lp, &mut self.yv);
        self.gain.copy_from(&self.yb);
        lower_tr_solve(&self.lp, &mut self.gain);
        self.offset.copy_from(&self.yv);
        lower_tr_solve(&self.lp, &mut self.offset);
        // Σ* = Zᵀ Z, Z = L_π⁻¹, and its Cholesky factor.
        lower_inverse(&self.lp, &mut self.lp_inv);
        sym_tr_mul(&mut self.cov, 0.0, &self.lp_inv, &self.lp_inv);
        self.cov_chol.copy_from(&self.cov);
        if !cholesky_in_place(&mut self.cov_chol) {
            return Err(Error::not_pd("policy covariance Σ*", Some(step)));
        }
        // V2 = Qxx + KᵀS⁻¹K − YᵀY, V1 = Qx + KᵀS⁻¹k − Yᵀy.
        self.v2.copy_from(&self.q2.generic_view((0, 0), (n, n)));
        self.v2 += &prior.gain_quad;
        sub_gram(&mut self.v2, &self.yb);
        self.v1.copy_from(&self.q1.generic_view((0, 0), (n, U1)));
        self.v1 += &prior.gain_lin;
        self.v1.gemv_tr(-1.0, &self.yb, &self.yv, 1.0);
        policy.set(
            step,
            self.gain.as_slice(),
            self.offset.as_slice(),
            self.cov.as_slice(),
            self.cov_chol.as_slice(),
        );
        value.set(step, self.v2.as_slice(), self.v1.as_slice());
        Ok(())
    }
}
