//! The start of `rmse_from_start` for a nonlinear model: the MAP of `(x_0, u_0)` given the
//! first features `z_0` (docs/nonlinear.md §9.10).

use nalgebra::{DMatrix, DVector};

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::symmetrize;
use crate::nonlinear::NonlinearModel;

/// Gauss–Newton iterations of [`initial_state_map`] at most.
const MAX_ITERATIONS: usize = 100;
/// Step halvings of its line search at most.
const MAX_HALVINGS: usize = 40;
/// It stops when a step changes the objective by at most this, relative.
const TOLERANCE: f64 = 1e-14;

/// The prior of `ξ_0 = (x_0, u_0)` under `x_0 ~ N(m_0, P_0)` and `u_0 ~ ρ_0`:
/// `m_ξ = (m_0, K_0 m_0 + k_0)`, `P_ξ = [[P_0, P_0 K_0ᵀ], [K_0 P_0, K_0 P_0 K_0ᵀ + S_0]]`.
fn initial_prior(model: &NonlinearModel) -> (DVector<f64>, DMatrix<f64>) {
    let p = model.params();
    let (n, m) = (model.state_dim(), model.action_dim());
    let (k, k0, s) = (p.prior.gain.at(0), p.prior.offset.at(0), p.prior.cov.at(0));
    let m0 = &p.initial.mean;
    let p0 = &p.initial.cov;
    let mut mean = DVector::zeros(n + m);
    mean.rows_mut(0, n).copy_from(m0);
    mean.rows_mut(n, m).copy_from(&(k * m0 + k0));
    let kp = k * p0;
    let mut cov = DMatrix::zeros(n + m, n + m);
    cov.view_mut((0, 0), (n, n)).copy_from(p0);
    cov.view_mut((n, 0), (m, n)).copy_from(&kp);
    cov.view_mut((0, n), (n, m)).copy_from(&kp.transpose());
    cov.view_mut((n, n), (m, m))
        .copy_from(&(&kp * k.transpose() + s));
    symmetrize(&mut cov);
    (mean, cov)
}

/// `E[x_0 | z_0]` for a nonlinear model, approximated by the mode: the first `n` entries
/// of the MAP of `ξ_0 = (x_0, u_0)` under the prior `N(m_ξ, P_ξ)` of `x_0 ~ N(m_0, P_0)`,
/// `u_0 ~ ρ_0` and `z_{0,o} = h_{0,o}(ξ_0) + v`, `v ~ N(0, R_{0,oo})` (docs/nonlinear.md
/// §9.10), i.e. the minimiser over `ξ = m_ξ + P_ξ a` of
///
/// `J(a) = ½ aᵀ P_ξ a + ½ ‖z_o − h_o(m_ξ + P_ξ a)‖²_{R_oo⁻¹}`
///
/// (`½ (ξ − m_ξ)ᵀ P_ξ⁺ (ξ − m_ξ)` for the prior term, so a singular `P_0` is allowed). Each
/// Gauss–Newton step is the iterated extended Kalman update (Bell & Cathey 1993): with
/// `G = ∂h_o(ξ_i)`, `S = G P_ξ Gᵀ + R_oo`, the minimiser of the linearised `J` is
/// `a = Gᵀ S⁻¹ (z_o − h_o(ξ_i) − G (m_ξ − ξ_i))`; a backtracking line search on the step
/// from `a_i` keeps `J` non-increasing. It stops when a step changes `J` by at most
/// `10⁻¹⁴` relative, when no halving lowers it, or after 100 steps. For a linear `h` the first step
/// is exact and this is the Kalman posterior mean of the linear case
/// (docs/derivation.md §8.2). With `z_0` fully missing it is `m_0`.
///
/// # Errors
/// Demonstrations that do not fit the model; a non-finite feature or Jacobian; an
/// innovation covariance `S` that is not positive definite.
pub fn initial_state_map(
    model: &NonlinearModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<DVector<f64>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    let n = model.state_dim();
    let (mean, cov) = initial_prior(model);
    let obs = demos.observed(seq, 0);
    if obs.is_empty() {
        return Ok(mean.rows(0, n).into_owned());
    }
    let row = demos.row(seq, 0);
    let z = DVector::from_fn(obs.len(), |i, _| row[obs[i]]);
    let rf = model.params().feature_cov.at(0);
    let r = DMatrix::from_fn(obs.len(), obs.len(), |i, j| rf[(obs[i], obs[j])]);
    let r_chol = r
        .clone()
        .cholesky()
        .ok_or_else(|| Error::not_pd("feature_cov", Some(0)))?;
    let mut h = vec![0.0; model.feature_dim()];
    // The residual z_o − h_o(ξ) at ξ.
    let mut residual = |xi: &DVector<f64>| -> Result<DVector<f64>> {
        model.feature(0, xi.as_slice(), &mut h)?;
        Ok(DVector::from_fn(obs.len(), |i, _| z[i] - h[obs[i]]))
    };
    let objective = |a: &DVector<f64>, res: &DVector<f64>| -> f64 {
        0.5 * a.dot(&(&cov * a)) + 0.5 * res.dot(&r_chol.solve(res))
    };
    let mut a = DVector::zeros(mean.len());
    let mut xi = mean.clone();
    let mut res = residual(&xi)?;
    let mut j = objective(&a, &res);
    for _ in 0..MAX_ITERATIONS {
        let (_, gj) = model.jacobians(0, xi.as_slice())?;
        let g = DMatrix::from_fn(obs.len(), xi.len(), |i, c| gj[(obs[i], c)]);
        let pg = &cov * g.transpose();
        let mut s = &g * &pg + &r;
        symmetrize(&mut s);
        let chol = s.cholesky().ok_or_else(|| {
            Error::not_pd(
                format!("innovation covariance of the initial-state MAP (sequence {seq})"),
                Some(0),
            )
        })?;
        let target = g.transpose() * chol.solve(&(&res - &g * (&mean - &xi)));
        let step = target - &a;
        let mut alpha = 1.0;
        let mut accepted = None;
        for _ in 0..=MAX_HALVINGS {
            let a_new = &a + &step * alpha;
            let xi_new = &mean + &cov * &a_new;
            if let Ok(res_new) = residual(&xi_new) {
                let j_new = objective(&a_new, &res_new);
                if j_new <= j {
                    accepted = Some((a_new, xi_new, res_new, j_new));
                    break;
                }
            }
            alpha *= 0.5;
        }
        let Some((a_new, xi_new, res_new, j_new)) = accepted else {
            break;
        };
        let done = (j - j_new).abs() <= TOLERANCE * j.abs();
        (a, xi, res, j) = (a_new, xi_new, res_new, j_new);
        if done {
            break;
        }
    }
    Ok(xi.rows(0, n).into_owned())
}
