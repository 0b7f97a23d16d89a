//! The scores of demonstrations under a policy acting in a nonlinear model
//! (docs/nonlinear.md §9.10): the report of the linear case ([`DemoScore`]) for the
//! nonlinear closed loop.

use nalgebra::DVector;

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::evaluation::closed_loop::{feature_rmse, observed_steps};
use crate::evaluation::cv::{DemoScore, EvalPolicy};
use crate::evaluation::particle::ParticleSettings;
use crate::nonlinear::NonlinearModel;
use crate::policy::Policy;

use super::particle::nonlinear_particle_log_likelihood;
use super::start::initial_state_map;

/// A path of a closed loop: the states `x_0..x_T` and the actions `u_0..u_T`.
pub type StatesActions = (Vec<DVector<f64>>, Vec<DVector<f64>>);

/// The noise-free closed loop of a policy in the nonlinear model from `x_0`:
/// `u_t = π.action(t, x_t)` (the mean action), `x_{t+1} = f_t(x_t, u_t)`
/// (docs/nonlinear.md §9.10); returns the states `x_0..x_T` and actions `u_0..u_T`.
///
/// # Errors
/// A non-finite transition or action ([`Error::NotFinite`] naming the step): the closed
/// loop diverged.
pub fn nonlinear_closed_loop<P>(
    model: &NonlinearModel,
    policy: &P,
    x0: &DVector<f64>,
) -> Result<StatesActions>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    let (n, m) = (model.state_dim(), model.action_dim());
    let mut xs = Vec::with_capacity(model.horizon() + 1);
    let mut us = Vec::with_capacity(model.horizon() + 1);
    let mut x = x0.clone();
    for t in 0..=model.horizon() {
        let u = policy.action(t, &x);
        if u.iter().any(|v| !v.is_finite()) {
            return Err(Error::NotFinite {
                what: "closed-loop action".into(),
                step: Some(t),
            });
        }
        if t < model.horizon() {
            let xi = DVector::from_iterator(n + m, x.iter().chain(u.iter()).copied());
            let mut next = DVector::zeros(n);
            model.transition(t, xi.as_slice(), next.as_mut_slice())?;
            xs.push(std::mem::replace(&mut x, next));
        } else {
            xs.push(x.clone());
        }
        us.push(u);
    }
    Ok((xs, us))
}

/// The noise-free features `h_t(x_t, u_t)` of a path of states and actions.
///
/// # Errors
/// A non-finite feature ([`Error::NotFinite`] naming the step).
pub fn nonlinear_feature_path(
    model: &NonlinearModel,
    states: &[DVector<f64>],
    actions: &[DVector<f64>],
) -> Result<Vec<DVector<f64>>> {
    let (n, m, p) = (model.state_dim(), model.action_dim(), model.feature_dim());
    states
        .iter()
        .zip(actions)
        .enumerate()
        .map(|(t, (x, u))| {
            let xi = DVector::from_iterator(n + m, x.iter().chain(u.iter()).copied());
            let mut z = DVector::zeros(p);
            model.feature(t, xi.as_slice(), z.as_mut_slice())?;
            Ok(z)
        })
        .collect()
}

/// The RMSE of the noise-free nonlinear closed loop from `x0` against demonstration `seq`;
/// `None` when nothing of it is observed.
fn rmse_from<P>(
    model: &NonlinearModel,
    policy: &P,
    x0: &DVector<f64>,
    demos: &Demonstrations,
    seq: usize,
) -> Result<Option<f64>>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    if observed_steps(demos, seq) == 0 {
        return Ok(None);
    }
    let (xs, us) = nonlinear_closed_loop(model, policy, x0)?;
    let path = nonlinear_feature_path(model, &xs, &us)?;
    Ok(Some(feature_rmse(&path, demos, seq)))
}

/// The state and action dimensions of a policy, `(n, m)`.
fn policy_dims(policy: EvalPolicy<'_>) -> Option<(usize, usize)> {
    match policy {
        EvalPolicy::Linear(p) => Some((p.state_dim(), p.action_dim())),
        EvalPolicy::Mixture(p) => p.components().first().map(|c| {
            let pol = &c.component().policy;
            (pol.state_dim(), pol.action_dim())
        }),
    }
}

/// [`evaluate_nonlinear`] without a progress report.
///
/// # Errors
/// As [`evaluate_nonlinear_with_progress`].
pub fn evaluate_nonlinear(
    model: &NonlinearModel,
    policy: EvalPolicy<'_>,
    demos: &Demonstrations,
    particles: ParticleSettings,
) -> Result<Vec<DemoScore>> {
    evaluate_nonlinear_with_progress(model, policy, demos, particles, &|_, _| {})
}

/// Scores every demonstration under a policy acting in a nonlinear model
/// (docs/nonlinear.md §9.10), with the fields of the linear case: `log_likelihood` the
/// particle-filter estimate of `log p(Z; π)` in the nonlinear closed loop
/// ([`nonlinear_particle_log_likelihood`], for a natural policy too: no filter is exact
/// here) with `log_likelihood_se` its standard error; `rmse_mean_path` the RMSE of the
/// features of the noise-free closed loop from `m_0` ([`nonlinear_closed_loop`]);
/// `rmse_from_start` the same from the MAP of `x_0` given `z_0` ([`initial_state_map`]);
/// `steps` the observed steps. `progress(done, total)` is called after each
/// particle-filter replica (`total` = demonstrations × replicas).
///
/// # Errors
/// Demonstrations or a policy that do not fit the model; a closed loop or particle that
/// leaves the finite numbers (naming the step); the particle filter's errors.
pub fn evaluate_nonlinear_with_progress(
    model: &NonlinearModel,
    policy: EvalPolicy<'_>,
    demos: &Demonstrations,
    particles: ParticleSettings,
    progress: &dyn Fn(u64, u64),
) -> Result<Vec<DemoScore>> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let (n, m) = (model.state_dim(), model.action_dim());
    if let Some((pn, pm)) = policy_dims(policy) {
        if (pn, pm) != (n, m) {
            return Err(Error::Invalid {
                what: "policy".into(),
                step: None,
                message: format!(
                    "acts on {pn} states with {pm} actions, the model has {n} and {m}"
                ),
            });
        }
    }
    let m0 = &model.params().initial.mean;
    let total = demos.len() as u64 * particles.replicas as u64;
    let done = std::cell::Cell::new(0u64);
    let tick = || {
        done.set(done.get() + 1);
        progress(done.get(), total);
    };
    let score = |p: &dyn Policy<State = DVector<f64>, Action = DVector<f64>>, seq: usize| {
        let start = initial_state_map(model, demos, seq)?;
        let est = nonlinear_particle_log_likelihood(model, p, demos, seq, particles, &tick)?;
        Ok(DemoScore {
            log_likelihood: est.log_likelihood,
            log_likelihood_se: est.standard_error,
            rmse_mean_path: rmse_from(model, p, m0, demos, seq)?,
            rmse_from_start: rmse_from(model, p, &start, demos, seq)?,
            steps: observed_steps(demos, seq),
        })
    };
    (0..demos.len())
        .map(|seq| match policy {
            EvalPolicy::Linear(p) => score(p, seq),
            EvalPolicy::Mixture(p) => score(p, seq),
        })
        .collect()
}
