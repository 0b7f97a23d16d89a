//! The backward steps shared by both linear-Gaussian APCDs (docs/derivation.md §3.2–3.3).
//!
//! [`Backward`] holds the value `V_{t+1}` and the current `Q_t`; each step is one method
//! whose doc states its equation. It is generic over dimension types (see `dims`), so the
//! same code runs on fixed-size and dynamic matrices.

use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector, U1};

use super::dims::{Alloc, Dims};
use super::policy::{LinearGaussianPolicy, ValueFunctions};
use super::solve::{solve_two, Chol};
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
        let v2f = &self.v2 * f;
        self.q2 = f.tr_mul(&v2f) + r2;
        symmetrize(&mut self.q2);
        let v = &self.v2 * f_off + &self.v1;
        self.q1 = f.tr_mul(&v) + r1;
    }

    /// Vanilla backward step (docs/derivation.md §3.2, vanilla row):
    ///
    /// `M = (I + V2 Q)⁻¹`,  `Q2 = r2 + Fᵀ (M V2) F`,  `Q1 = r1 + Fᵀ M (V2 f + V1)`.
    ///
    /// `M V2 = (V2⁻¹ + Q)⁻¹` only when `V2` is invertible, which it often is not
    /// (position-only features), so `M V2` and `M v` are obtained by solving
    /// `(I + V2 Q) [X | y] = [V2 | v]` (`I + V2 Q` has real eigenvalues ≥ 1); `M V2` is
    /// then re-symmetrised. With `Q = 0` (`deterministic`) this is the natural step.
    #[allow(clippy::too_many_arguments)]
    pub fn vanilla_q(
        &mut self,
        r2: &OMatrix<f64, D, D>,
        r1: &OVector<f64, D>,
        f: &OMatrix<f64, N, D>,
        f_off: &OVector<f64, N>,
        q: &OMatrix<f64, N, N>,
        deterministic: bool,
        step: usize,
    ) -> Result<()> {
        if deterministic {
            self.natural_q(r2, r1, f, f_off);
            return Ok(());
        }
        let n = self.dims.n;
        let mut a = &self.v2 * q + OMatrix::<f64, N, N>::identity_generic(n, n);
        let mut mv2 = self.v2.clone();
        let mut mv = &self.v2 * f_off + &self.v1;
        if !solve_two(&mut a, &mut mv2, &mut mv) {
            return Err(Error::not_pd("I + V2 Q (vanilla step)", Some(step)));
        }
        symmetrize(&mut mv2);
        self.q2 = f.tr_mul(&(mv2 * f)) + r2;
        symmetrize(&mut self.q2);
        self.q1 = f.tr_mul(&mv) + r1;
        Ok(())
    }

    /// Policy and value update (docs/derivation.md §3.3), the "Bayesian" policy `π = ρ·exp(V − Q)`:
    ///
    /// `Σ* = (S⁻¹ + Quu)⁻¹`,  `K* = Σ* (S⁻¹ K − Qux)`,  `k* = Σ* (S⁻¹ k − Qu)`,
    ///
    /// `V2 = Qxx + Kᵀ S⁻¹ K − K*ᵀ Σ*⁻¹ K*`,  `V1 = Qx + Kᵀ S⁻¹ k − K*ᵀ Σ*⁻¹ k*`.
    ///
    /// `V2` is the Schur complement of the positive semidefinite Hessian of
    /// `Q(x,u) − log ρ(u|x)` in `(x, u)`, so it stays positive semidefinite; it is
    /// re-symmetrised at every step. The new value replaces `V_{t+1}` in `self`.
    pub fn policy_and_value(
        &mut self,
        prior: &TypedPrior<N, M>,
        step: usize,
        policy: &mut LinearGaussianPolicy,
        value: &mut ValueFunctions,
    ) -> Result<()> {
        let Dims { n, m, .. } = self.dims;
        let nv = n.value();
        let mut prec = &prior.s_inv + self.q2.generic_view((nv, nv), (m, m));
        symmetrize(&mut prec);
        let chol = Chol::new(prec)
            .ok_or_else(|| Error::not_pd("policy precision S⁻¹ + Quu", Some(step)))?;
        // B = S⁻¹K − Qux, b = S⁻¹k − Qu; K* = Σ*B, k* = Σ*b.
        let b_mat = &prior.s_inv_gain - self.q2.generic_view((nv, 0), (m, n));
        let b_vec = &prior.s_inv_offset - self.q1.generic_view((nv, 0), (m, U1));
        let gain = chol.solve(b_mat.clone());
        let offset = chol.solve(b_vec.clone());
        let cov = chol.inverse();
        // K*ᵀ Σ*⁻¹ K* = K*ᵀ B and K*ᵀ Σ*⁻¹ k* = K*ᵀ b.
        self.v2 = self.q2.generic_view((0, 0), (n, n)) + &prior.gain_quad - gain.tr_mul(&b_mat);
        symmetrize(&mut self.v2);
        self.v1 = self.q1.generic_view((0, 0), (n, U1)) + &prior.gain_lin - gain.tr_mul(&b_vec);
        let cov_chol = Chol::new(cov.clone())
            .ok_or_else(|| Error::not_pd("policy covariance Σ*", Some(step)))?
            .l()
            .clone();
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
