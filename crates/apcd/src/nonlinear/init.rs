//! Initial trajectories for the iterations (docs/nonlinear.md §9.3, §9.4).

use nalgebra::{Cholesky, DMatrix, DVector};

use super::model::NonlinearModel;
use super::natural::natural;
use super::IterationOptions;
use crate::demos::Demonstrations;
use crate::error::{Error, Result};

/// The filtered means `E[ξ_t | z_0..z_t]` of an extended Kalman filter of the prior closed
/// loop on sequence `seq` (docs/nonlinear.md §9.3): with `x_t ~ N(m, P)` predicted,
///
/// `m_ξ = (m, K m + k)`,  `P_ξ = [[P, P Kᵀ], [K P, K P Kᵀ + S]]`;
/// `h` linearised at `m_ξ` (`G = ∂h(m_ξ)`), for the observed entries `o`:
/// `m_ξ ← m_ξ + P_ξ G_oᵀ Σ⁻¹ (z_o − h_o(m_ξ))`, `P_ξ ← P_ξ − P_ξ G_oᵀ Σ⁻¹ G_o P_ξ`,
/// `Σ = G_o P_ξ G_oᵀ + R_oo`; then `m ← f(m_ξ)`, `P ← F P_ξ Fᵀ + Q` with `F = ∂f(m_ξ)`.
///
/// # Errors
/// A non-finite model evaluation, or an innovation covariance that is not positive
/// definite (naming the step).
pub(crate) fn ekf_means(
    model: &NonlinearModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<Vec<DVector<f64>>> {
    let p = model.params();
    let (n, m, pd) = (model.state_dim(), model.action_dim(), model.feature_dim());
    let d = n + m;
    let mut mean = p.initial.mean.clone();
    let mut cov = p.initial.cov.clone();
    let mut out = Vec::with_capacity(model.horizon() + 1);
    let mut h = vec![0.0; pd];
    for t in 0..=model.horizon() {
        let k = p.prior.gain.at(t);
        let mut mx = DVector::zeros(d);
        mx.rows_mut(0, n).copy_from(&mean);
        mx.rows_mut(n, m)
            .copy_from(&(k * &mean + p.prior.offset.at(t)));
        let kp = k * &cov;
        let mut px = DMatrix::zeros(d, d);
        px.view_mut((0, 0), (n, n)).copy_from(&cov);
        px.view_mut((n, 0), (m, n)).copy_from(&kp);
        px.view_mut((0, n), (n, m)).copy_from(&kp.transpose());
        px.view_mut((n, n), (m, m))
            .copy_from(&(&kp * k.transpose() + p.prior.cov.at(t)));
        let obs = demos.observed(seq, t);
        if !obs.is_empty() {
            let (_, gj) = model.jacobians(t, mx.as_slice())?;
            model.feature(t, mx.as_slice(), &mut h)?;
            let z = demos.row(seq, t);
            let r = p.feature_cov.at(t);
            let go = DMatrix::from_fn(obs.len(), d, |i, j| gj[(obs[i], j)]);
            let y = DVector::from_fn(obs.len(), |i, _| z[obs[i]] - h[obs[i]]);
            let roo = DMatrix::from_fn(obs.len(), obs.len(), |i, j| r[(obs[i], obs[j])]);
            let pg = &px * go.transpose();
            let s = &go * &pg + roo;
            let s = (&s + s.transpose()) * 0.5;
            let chol = Cholesky::new(s).ok_or_else(|| {
                Error::not_pd(
                    "innovation covariance of the initial extended Kalman filter",
                    Some(t),
                )
            })?;
            mx += &pg * chol.solve(&y);
            px -= &pg * chol.solve(&pg.transpose());
            px = (&px + px.transpose()) * 0.5;
        }
        if t < model.horizon() {
            let (fj, _) = model.jacobians(t, mx.as_slice())?;
            model.transition(t, mx.as_slice(), mean.as_mut_slice())?;
            cov = &fj * &px * fj.transpose() + p.process_cov.at(t);
            cov = (&cov + cov.transpose()) * 0.5;
        }
        out.push(mx);
    }
    Ok(out)
}

/// One sequence whose entry `(t, i)` is the mean over the sequences observing it
/// (missing where none does): for fully observed demonstrations the averaged feature cost
/// of the N-APCD equals that of this sequence up to a constant (docs/derivation.md §3.6).
pub(crate) fn mean_sequence(demos: &Demonstrations) -> Result<Demonstrations> {
    let p = demos.feature_dim();
    let rows = (0..demos.steps())
        .map(|t| {
            (0..p)
                .map(|i| {
                    let vals: Vec<f64> = (0..demos.len())
                        .filter_map(|n| demos.get(n, t, i))
                        .collect();
                    (!vals.is_empty()).then(|| vals.iter().sum::<f64>() / vals.len() as f64)
                })
                .collect()
        })
        .collect();
    Demonstrations::new(p, vec![rows])
}

/// The nominal trajectory of the N-APCD of demonstration `seq` alone, as a starting
/// trajectory of its V-APCD component (docs/nonlinear.md §9.3, "Starting point"): the
/// stationary point `ξ̄_{0:T}` of
///
/// `C(ξ) = Σ_t [ ½‖z_{t,o} − h_{t,o}(ξ_t)‖²_{R_{t,oo}⁻¹} + ½‖u_t − K_t x_t − k_t‖²_{S_t⁻¹} ]`
/// s.t. `x_0 = m_0`, `x_{t+1} = f_t(ξ_t)` (§9.4 with `N = 1`),
///
/// which is the negative log-posterior `J` of §9.3 restricted to the trajectories without
/// initial or process noise, where its first two terms vanish. It is found by the N-APCD
/// iteration with `options` (converged or not, its nominal is only a start).
///
/// # Errors
/// As [`natural`].
pub(crate) fn natural_nominal(
    model: &NonlinearModel,
    demos: &Demonstrations,
    seq: usize,
    options: &IterationOptions,
) -> Result<Vec<DVector<f64>>> {
    Ok(natural(model, &demos.select(&[seq])?, options)?
        .iteration
        .nominal())
}
