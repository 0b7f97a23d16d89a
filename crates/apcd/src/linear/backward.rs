//! The backward steps shared by both linear-Gaussian APCDs (SPEC §3.2–3.3).

use nalgebra::{Cholesky, DMatrix, DVector};

use super::model::PriorTerms;
use super::policy::LinearGaussianStep;
use crate::error::{Error, Result};
use crate::linalg::symmetrize;

/// A quadratic `½ xᵀ H x + gᵀ x (+ const)`: a value function `V_t` or a Q-function `Q_t`.
#[derive(Debug, Clone, PartialEq)]
pub struct Quadratic {
    /// `H` (`V2` or `Q2` in SPEC §3).
    pub hessian: DMatrix<f64>,
    /// `g` (`V1` or `Q1`).
    pub gradient: DVector<f64>,
}

impl Quadratic {
    /// `½ xᵀ H x + gᵀ x`.
    pub fn eval(&self, x: &DVector<f64>) -> f64 {
        0.5 * x.dot(&(&self.hessian * x)) + self.gradient.dot(x)
    }
}

/// Natural backward step (SPEC §3.2, natural row):
///
/// `Q2 = r2 + Fᵀ V2 F`,  `Q1 = r1 + Fᵀ (V2 f + V1)`,
///
/// with `V2, V1` the value at `t + 1` and `(r2, r1)` the (averaged) emission term at `t`.
pub(crate) fn natural_q(
    r2: &DMatrix<f64>,
    r1: &DVector<f64>,
    f_mat: &DMatrix<f64>,
    f_off: &DVector<f64>,
    next: &Quadratic,
) -> Quadratic {
    let v2f = &next.hessian * f_mat;
    let mut q2 = f_mat.tr_mul(&v2f);
    q2 += r2;
    symmetrize(&mut q2);
    let v = &next.hessian * f_off + &next.gradient;
    let q1 = f_mat.tr_mul(&v) + r1;
    Quadratic {
        hessian: q2,
        gradient: q1,
    }
}

/// Vanilla backward step (SPEC §3.2, vanilla row), in the symmetric form valid for
/// singular `V2`: with `Q = L Lᵀ`, `W = V2 L` and `H = I + Lᵀ V2 L`,
///
/// `M V2 = V2 − W H⁻¹ Wᵀ`,  `M v = v − W H⁻¹ Lᵀ v`  (`M = (I + V2 Q)⁻¹`),
///
/// `Q2 = r2 + Fᵀ (M V2) F`,  `Q1 = r1 + Fᵀ M (V2 f + V1)`.
///
/// With `Q = 0` (`L` has no columns) this is the natural step.
pub(crate) fn vanilla_q(
    r2: &DMatrix<f64>,
    r1: &DVector<f64>,
    f_mat: &DMatrix<f64>,
    f_off: &DVector<f64>,
    noise_factor: &DMatrix<f64>,
    next: &Quadratic,
    step: usize,
) -> Result<Quadratic> {
    if noise_factor.ncols() == 0 {
        return Ok(natural_q(r2, r1, f_mat, f_off, next));
    }
    let l = noise_factor;
    let w = &next.hessian * l;
    let mut h = l.tr_mul(&w);
    for i in 0..h.nrows() {
        h[(i, i)] += 1.0;
    }
    symmetrize(&mut h);
    let chol =
        Cholesky::new(h).ok_or_else(|| Error::not_pd("I + Lᵀ V2 L (vanilla step)", Some(step)))?;
    // M V2 = V2 − W H⁻¹ Wᵀ.
    let hinv_wt = chol.solve(&w.transpose());
    let mut mv2 = &next.hessian - &w * &hinv_wt;
    symmetrize(&mut mv2);
    // M v = v − W H⁻¹ Lᵀ v, v = V2 f + V1.
    let v = &next.hessian * f_off + &next.gradient;
    let mv = &v - &w * chol.solve(&l.tr_mul(&v));
    let mut q2 = f_mat.tr_mul(&(&mv2 * f_mat));
    q2 += r2;
    symmetrize(&mut q2);
    let q1 = f_mat.tr_mul(&mv) + r1;
    Ok(Quadratic {
        hessian: q2,
        gradient: q1,
    })
}

/// Policy and value update (SPEC §3.3), the "Bayesian" policy `π = ρ·exp(V − Q)`:
///
/// `Σ* = (S⁻¹ + Quu)⁻¹`,  `K* = Σ* (S⁻¹ K − Qux)`,  `k* = Σ* (S⁻¹ k − Qu)`,
///
/// `V2 = Qxx + Kᵀ S⁻¹ K − K*ᵀ Σ*⁻¹ K*`,  `V1 = Qx + Kᵀ S⁻¹ k − K*ᵀ Σ*⁻¹ k*`.
///
/// `V2` is the Schur complement of the positive semidefinite Hessian of
/// `Q(x,u) − log ρ(u|x)` in `(x, u)`, so it stays positive semidefinite; it is
/// re-symmetrised at every step.
pub(crate) fn policy_and_value(
    q: &Quadratic,
    prior: &PriorTerms,
    state_dim: usize,
    step: usize,
) -> Result<(LinearGaussianStep, Quadratic)> {
    let n = state_dim;
    let m = q.hessian.nrows() - n;
    let quu = q.hessian.view((n, n), (m, m));
    let qux = q.hessian.view((n, 0), (m, n));
    let qxx = q.hessian.view((0, 0), (n, n));
    let mut precision = &prior.s_inv + quu;
    symmetrize(&mut precision);
    let chol = Cholesky::new(precision)
        .ok_or_else(|| Error::not_pd("policy precision S⁻¹ + Quu", Some(step)))?;
    // B = S⁻¹K − Qux, b = S⁻¹k − Qu; K* = Σ*B, k* = Σ*b.
    let b_mat = &prior.s_inv_gain - qux;
    let b_vec = &prior.s_inv_offset - q.gradient.rows(n, m);
    let gain = chol.solve(&b_mat);
    let offset = chol.solve(&b_vec);
    let mut cov = chol.inverse();
    symmetrize(&mut cov);
    // K*ᵀ Σ*⁻¹ K* = K*ᵀ B and K*ᵀ Σ*⁻¹ k* = K*ᵀ b.
    let mut v2 = qxx + &prior.gain_quad - gain.tr_mul(&b_mat);
    symmetrize(&mut v2);
    let v1 = q.gradient.rows(0, n) + &prior.gain_lin - gain.tr_mul(&b_vec);
    let policy = LinearGaussianStep::new(gain, offset, cov)
        .ok_or_else(|| Error::not_pd("policy covariance Σ*", Some(step)))?;
    Ok((
        policy,
        Quadratic {
            hessian: v2,
            gradient: v1,
        },
    ))
}
