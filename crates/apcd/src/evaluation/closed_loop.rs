//! The closed loop of a linear-Gaussian policy: exact `log p(Z; π)` by a Kalman filter on
//! the augmented `ξ_t = (x_t, u_t)` (docs/derivation.md §8.1), the prior evidence, the
//! posterior mean of `x_0` given the first features, and noise-free closed loops.

use nalgebra::{DMatrix, DVector};

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::{symmetrize, LN_2PI};
use crate::linear::{LinearGaussianModel, LinearGaussianPolicy, LinearGaussianStep};
use crate::policy::Policy;

/// A Gaussian belief `N(m, P)` about `x_t` or `ξ_t`.
#[derive(Debug, Clone)]
struct Belief {
    mean: DVector<f64>,
    cov: DMatrix<f64>,
}

/// Augments the belief `N(m, P)` about `x_t` with the policy's action
/// `u_t = K x_t + k + e`, `e ~ N(0, Σ)` (docs/derivation.md §8.1):
///
/// `m_ξ = (m, K m + k)`, `P_ξ = [[P, P Kᵀ], [K P, K P Kᵀ + Σ]]`.
fn augment(x: &Belief, gain: &DMatrix<f64>, offset: &DVector<f64>, cov: &DMatrix<f64>) -> Belief {
    let n = x.mean.len();
    let m = offset.len();
    let mut mean = DVector::zeros(n + m);
    mean.rows_mut(0, n).copy_from(&x.mean);
    mean.rows_mut(n, m).copy_from(&(gain * &x.mean + offset));
    let pk = &x.cov * gain.transpose();
    let mut c = DMatrix::zeros(n + m, n + m);
    c.view_mut((0, 0), (n, n)).copy_from(&x.cov);
    c.view_mut((0, n), (n, m)).copy_from(&pk);
    c.view_mut((n, 0), (m, n)).copy_from(&pk.transpose());
    c.view_mut((n, n), (m, m)).copy_from(&(gain * &pk + cov));
    symmetrize(&mut c);
    Belief { mean, cov: c }
}

/// Conditions the belief about `ξ_t` on the observed entries `o` of `z_t` and returns the
/// prediction-error term (docs/derivation.md §8.1):
///
/// `y = z_o − G_o m_ξ − g_o`, `S_y = G_o P_ξ G_oᵀ + R_oo`,
/// `log N(y; 0, S_y)`; `m_ξ += P_ξ G_oᵀ S_y⁻¹ y`, `P_ξ −= P_ξ G_oᵀ S_y⁻¹ G_o P_ξ`.
///
/// With no observed entry nothing changes and the term is 0.
fn condition(
    xi: &mut Belief,
    model: &LinearGaussianModel,
    t: usize,
    observed: &[usize],
    row: &[f64],
    what: &dyn Fn() -> String,
) -> Result<f64> {
    if observed.is_empty() {
        return Ok(0.0);
    }
    let em = &model.params().emission;
    let g_full = em.matrix.at(t);
    let g_off = em.offset.at(t);
    let r_full = em.cov.at(t);
    let k = observed.len();
    let d = xi.mean.len();
    let g = DMatrix::from_fn(k, d, |i, j| g_full[(observed[i], j)]);
    let r = DMatrix::from_fn(k, k, |i, j| r_full[(observed[i], observed[j])]);
    let y = DVector::from_fn(k, |i, _| row[observed[i]] - g_off[observed[i]]) - &g * &xi.mean;
    let pg = &xi.cov * g.transpose();
    let mut s = &g * &pg + r;
    symmetrize(&mut s);
    let chol = s.cholesky().ok_or_else(|| Error::not_pd(what(), Some(t)))?;
    let log_det = 2.0 * chol.l().diagonal().iter().map(|v| v.ln()).sum::<f64>();
    let sy = chol.solve(&y);
    let term = -0.5 * (k as f64 * LN_2PI + log_det + y.dot(&sy));
    xi.mean += &pg * sy;
    xi.cov -= &pg * chol.solve(&pg.transpose());
    symmetrize(&mut xi.cov);
    Ok(term)
}

/// Propagates the belief about `ξ_t` through the transition (docs/derivation.md §8.1):
/// `m' = F m_ξ + f`, `P' = F P_ξ Fᵀ + Q`.
fn predict(xi: &Belief, model: &LinearGaussianModel, t: usize) -> Belief {
    let tr = &model.params().transition;
    let f = tr.matrix.at(t);
    let mean = f * &xi.mean + tr.offset.at(t);
    let mut cov = f * &xi.cov * f.transpose() + tr.cov.at(t);
    symmetrize(&mut cov);
    Belief { mean, cov }
}

fn check_policy(model: &LinearGaussianModel, policy: &LinearGaussianPolicy) -> Result<()> {
    let checks = [
        ("policy horizon", model.horizon(), policy.horizon()),
        (
            "policy state dimension",
            model.state_dim(),
            policy.state_dim(),
        ),
        (
            "policy action dimension",
            model.action_dim(),
            policy.action_dim(),
        ),
    ];
    for (what, expected, found) in checks {
        if expected != found {
            return Err(Error::Invalid {
                what: what.into(),
                step: None,
                message: format!("is {found}, the model has {expected}"),
            });
        }
    }
    Ok(())
}

/// `log p(Z^seq; π)`: the exact log-likelihood of demonstration `seq` under the closed
/// loop of the linear-Gaussian policy `π` in `model` (docs/derivation.md §8.1).
///
/// The forward filter starts from `x_0 ~ N(m_0, P_0)`; at every step it augments the
/// belief with `u_t ~ π_t(·|x_t)` ([`augment`]), conditions on the observed entries of
/// `z_t` ([`condition`], adding the prediction-error term) and propagates through `τ_t`
/// ([`predict`]). Missing entries are marginalised; a fully missing step adds nothing.
///
/// # Errors
/// Demonstrations or a policy that do not fit the model; an innovation covariance that is
/// not positive definite (naming the step).
pub fn closed_loop_log_likelihood(
    model: &LinearGaussianModel,
    policy: &LinearGaussianPolicy,
    demos: &Demonstrations,
    seq: usize,
) -> Result<f64> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    check_policy(model, policy)?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    let what = || format!("closed-loop innovation covariance (sequence {seq})");
    let init = &model.params().initial;
    let mut x = Belief {
        mean: init.mean.clone(),
        cov: init.cov.clone(),
    };
    let mut total = 0.0;
    for t in 0..=model.horizon() {
        let gain = policy.gain(t).into_owned();
        let offset = policy.offset(t).into_owned();
        let cov = policy.cov(t).into_owned();
        let mut xi = augment(&x, &gain, &offset, &cov);
        total += condition(
            &mut xi,
            model,
            t,
            demos.observed(seq, t),
            demos.row(seq, t),
            &what,
        )?;
        if t < model.horizon() {
            x = predict(&xi, model, t);
        }
    }
    Ok(total)
}

/// The model's prior `ρ_t(u|x) = N(u; K_t x + k_t, S_t)` as a policy.
pub fn prior_policy(model: &LinearGaussianModel) -> LinearGaussianPolicy {
    let pr = &model.params().prior;
    let steps = (0..=model.horizon())
        .map(|t| {
            LinearGaussianStep::new(
                pr.gain.at(t).clone(),
                pr.offset.at(t).clone(),
                pr.cov.at(t).clone(),
            )
            .expect("a validated prior covariance is positive definite")
        })
        .collect();
    LinearGaussianPolicy::new(steps)
}

/// `log p(Z^n)` of every demonstration under the prior closed loop (`u ~ ρ`): the
/// evidence that `apcd tune` maximises (docs/derivation.md §8.1, §8.3).
///
/// # Errors
/// As [`closed_loop_log_likelihood`].
pub fn log_evidence(model: &LinearGaussianModel, demos: &Demonstrations) -> Result<Vec<f64>> {
    let prior = prior_policy(model);
    (0..demos.len())
        .map(|n| closed_loop_log_likelihood(model, &prior, demos, n))
        .collect()
}

/// `E[x_0 | z_0]`: the posterior mean of the initial state given demonstration `seq`'s
/// first features, under `x_0 ~ N(m_0, P_0)` and the prior action `u_0 ~ ρ_0`
/// (docs/derivation.md §8.2). With `z_0` fully missing it is `m_0`.
///
/// # Errors
/// As [`closed_loop_log_likelihood`].
pub fn posterior_initial_mean(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    seq: usize,
) -> Result<DVector<f64>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    assert!(seq < demos.len(), "sequence {seq} out of range");
    let p = model.params();
    let x = Belief {
        mean: p.initial.mean.clone(),
        cov: p.initial.cov.clone(),
    };
    let mut xi = augment(
        &x,
        p.prior.gain.at(0),
        p.prior.offset.at(0),
        p.prior.cov.at(0),
    );
    let what = || format!("initial-state posterior (sequence {seq})");
    condition(
        &mut xi,
        model,
        0,
        demos.observed(seq, 0),
        demos.row(seq, 0),
        &what,
    )?;
    Ok(xi.mean.rows(0, model.state_dim()).into_owned())
}

/// The noise-free closed loop from `x_0`: `u_t = π.action(t, x_t)` (the mean action),
/// `x_{t+1} = F_t ξ_t + f_t`; returns the states `x_0..x_T` and actions `u_0..u_T`.
///
/// For a linear-Gaussian policy started at `m_0` this is the closed loop's mean path.
pub fn noise_free_closed_loop<P>(
    model: &LinearGaussianModel,
    policy: &P,
    x0: &DVector<f64>,
) -> (Vec<DVector<f64>>, Vec<DVector<f64>>)
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    let n = model.state_dim();
    let m = model.action_dim();
    let tr = &model.params().transition;
    let mut xs = Vec::with_capacity(model.horizon() + 1);
    let mut us = Vec::with_capacity(model.horizon() + 1);
    let mut x = x0.clone();
    for t in 0..=model.horizon() {
        let u = policy.action(t, &x);
        if t < model.horizon() {
            let mut xi = DVector::zeros(n + m);
            xi.rows_mut(0, n).copy_from(&x);
            xi.rows_mut(n, m).copy_from(&u);
            let next = tr.matrix.at(t) * &xi + tr.offset.at(t);
            xs.push(std::mem::replace(&mut x, next));
        } else {
            xs.push(x.clone());
        }
        us.push(u);
    }
    (xs, us)
}

/// The noise-free features `G_t ξ_t + g_t` of a path of states and actions.
pub fn feature_path(
    model: &LinearGaussianModel,
    states: &[DVector<f64>],
    actions: &[DVector<f64>],
) -> Vec<DVector<f64>> {
    let em = &model.params().emission;
    let n = model.state_dim();
    let m = model.action_dim();
    states
        .iter()
        .zip(actions)
        .enumerate()
        .map(|(t, (x, u))| {
            let mut xi = DVector::zeros(n + m);
            xi.rows_mut(0, n).copy_from(x);
            xi.rows_mut(n, m).copy_from(u);
            em.matrix.at(t) * xi + em.offset.at(t)
        })
        .collect()
}

/// `√(mean (ẑ_{t,i} − z_{t,i})²)` over the observed entries of demonstration `seq`
/// (NaN if nothing is observed).
pub fn feature_rmse(path: &[DVector<f64>], demos: &Demonstrations, seq: usize) -> f64 {
    let mut sum = 0.0;
    let mut count = 0usize;
    for (t, z) in path.iter().enumerate() {
        let row = demos.row(seq, t);
        for &i in demos.observed(seq, t) {
            sum += (z[i] - row[i]).powi(2);
            count += 1;
        }
    }
    (sum / count as f64).sqrt()
}

/// The number of steps of demonstration `seq` with at least one observed entry.
pub fn observed_steps(demos: &Demonstrations, seq: usize) -> usize {
    (0..demos.steps())
        .filter(|&t| !demos.observed(seq, t).is_empty())
        .count()
}
