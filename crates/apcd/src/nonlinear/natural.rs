//! The N-APCD for nonlinear models: an iLQR-like iteration (docs/nonlinear.md §9.4).

use nalgebra::DVector;

use super::init;
use super::model::NonlinearModel;
use super::objective::{FeatureGroups, Objective};
use super::{iterate_line_search, rollout_about, Iteration, IterationOptions};
use crate::demos::Demonstrations;
use crate::error::Result;
use crate::linear::{self, LinearGaussianPolicy, ValueFunctions};

/// The N-APCD of a nonlinear model: the exact linear-Gaussian N-APCD about the final
/// nominal trajectory, and how the iteration went.
#[derive(Debug, Clone)]
pub struct NonlinearNaturalSolution {
    /// `π•_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)` of the model linearised about the nominal.
    pub policy: LinearGaussianPolicy,
    /// `V•_t` of the linearised model.
    pub value: ValueFunctions,
    /// The nominal trajectory (`x̄_0 = m_0`, `x̄_{t+1} = f_t(x̄_t, ū_t)`) and how the
    /// iteration went: `iterations` counts the linearised N-APCD solves (the final one
    /// about the nominal included), `converged` says whether the relative change of the
    /// cost fell below the tolerance, `objective` is the deterministic cost at the nominal
    /// and `objective_trace` the cost at the initial nominal and after every accepted step.
    pub iteration: Iteration,
}

/// Rolls the mean policy through the nonlinear dynamics with the feed-forward step scaled
/// by `α` (docs/nonlinear.md §9.4):
///
/// `x_0 = m_0`,  `u_t = ū_t + α δk_t + K*_t (x_t − x̄_t)`,  `δk_t = K*_t x̄_t + k*_t − ū_t`,
/// `x_{t+1} = f_t(x_t, u_t)`;
///
/// `α = 1` is the mean policy itself, `α = 0` reproduces the nominal.
fn rollout(
    model: &NonlinearModel,
    policy: &LinearGaussianPolicy,
    nominal: &[DVector<f64>],
    alpha: f64,
) -> Result<Vec<DVector<f64>>> {
    rollout_about(model, nominal, |t, xbar, ubar, x| {
        let gain = policy.gain(t);
        let dk = gain * xbar + policy.offset(t) - ubar;
        ubar + dk * alpha + gain * (x - xbar)
    })
}

/// The N-APCD of a nonlinear model (docs/nonlinear.md §9.4).
///
/// From the prior's mean rollout as the nominal, repeat: linearise `f_t`, `h_t` about the
/// nominal, solve the exact linear-Gaussian N-APCD of the averaged feature cost, and roll
/// its mean policy through the nonlinear dynamics from `m_0` with a backtracking line
/// search on the feed-forward term (`α = 1, ½, ¼, …`), accepting the first rollout that
/// lowers the deterministic cost
/// `Σ_t [ (1/N) Σ_n ½‖z^n_t − h_t(ξ_t)‖²_{R_t⁻¹} + ½‖u_t − K_t x_t − k_t‖²_{S_t⁻¹} ]`.
/// Stop when the cost changes by less than `tolerance` relative (converged), by no more
/// than its rounding or not at all under any step (stalled, [`super::ROUNDING_FLOOR`]), or
/// after `max_iterations` solves, the final one included ([`Iteration::outcome`]). The
/// result is the linear N-APCD about the final nominal; at convergence the
/// nominal is a stationary point of the deterministic problem (for a linear model, the
/// exact N-APCD's mean trajectory).
///
/// # Errors
/// Invalid options; demonstrations that do not fit; a non-finite model evaluation; a
/// linearised recursion that fails (naming the step).
pub fn natural(
    model: &NonlinearModel,
    demos: &Demonstrations,
    options: &IterationOptions,
) -> Result<NonlinearNaturalSolution> {
    options.validate()?;
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let objective = Objective::new(model);
    let groups = FeatureGroups::new(model, demos);
    // Start from the better of the prior's mean rollout and the rollout of the linear
    // N-APCD about the extended Kalman filter's means of the mean sequence.
    let mut nominal = model.prior_rollout()?;
    let mut j = objective.control_cost(&nominal, &groups)?;
    // (Only a starting point: if any part of it fails, the prior's rollout is used.)
    let start = || -> Result<(Vec<DVector<f64>>, f64)> {
        let ekf = init::ekf_means(model, &init::mean_sequence(demos)?, 0)?;
        let sol = linear::natural(&model.linear_model(model.linearise(&ekf)?)?, demos)?;
        let cand = rollout(model, &sol.policy, &ekf, 1.0)?;
        let j_cand = objective.control_cost(&cand, &groups)?;
        Ok((cand, j_cand))
    };
    if let Ok((cand, j_cand)) = start() {
        if j_cand < j {
            nominal = cand;
            j = j_cand;
        }
    }
    let (sol, iteration) = iterate_line_search(
        model.state_dim(),
        nominal,
        j,
        options,
        |nominal| linear::natural(&model.linear_model(model.linearise(nominal)?)?, demos),
        // A rollout that leaves the finite numbers is rejected like a worse one.
        |sol, nominal, alpha| {
            let cand = rollout(model, &sol.policy, nominal, alpha).ok()?;
            let j_new = objective
                .control_cost(&cand, &groups)
                .unwrap_or(f64::INFINITY);
            Some((cand, j_new))
        },
    )?;
    Ok(NonlinearNaturalSolution {
        policy: sol.policy,
        value: sol.value,
        iteration,
    })
}
