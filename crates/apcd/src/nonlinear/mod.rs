//! Both APCDs for nonlinear models by iterated linearisation (docs/nonlinear.md §9).
//!
//! The model is `x_{t+1} = f_t(x_t, u_t) + w_t`, `z_t = h_t(x_t, u_t) + v_t` with the
//! linear-Gaussian prior policy `ρ_t` of the linear case ([`NonlinearModel`]). The
//! vanilla APCD ([`vanilla`]) is the exact linear-Gaussian V-APCD about the MAP trajectory
//! of each demonstration, found by a Gauss–Newton iterated smoother with
//! Levenberg–Marquardt damping; the natural APCD ([`natural`]) is the exact
//! linear-Gaussian N-APCD about a nominal trajectory that an iLQR-like iteration drives to
//! a stationary point of the deterministic problem. Every iteration calls the exact
//! linear recursions of [`crate::linear`] on the linearised model.
//!
//! [`ilqr`] is a teacher for such models: iterative LQR on the deterministic dynamics for
//! a tracking cost in feature space (docs/nonlinear.md §9.7), used by the arm experiment.

mod arm;
mod ilqr;
mod init;
mod joint_limits;
mod model;
mod natural;
mod objective;
mod pendulum;
mod serial_arm;
mod simulate;
mod vanilla;

use nalgebra::{DVector, DVectorView};

use crate::error::Result;

pub use arm::PlanarArm;
pub use ilqr::{ilqr, open_loop_rollout, IlqrSolution, TrackingCost};
pub use joint_limits::{LimitViolations, WorstViolation};
pub use model::{
    finite_difference_jacobians, jacobian_error, Linearisation, ModelFunctions, NonlinearModel,
    NonlinearParams,
};
pub use natural::{natural, NonlinearNaturalSolution};
pub use pendulum::Pendulum;
pub use serial_arm::{rotation_from_rpy, ArmFeature, ChainJoint, JointMotion, SerialArm};
pub use simulate::simulate;
pub use vanilla::{
    vanilla, vanilla_component, NonlinearVanillaComponent, NonlinearVanillaSolution,
};

/// When the iterations stop, and how the vanilla iteration is damped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IterationOptions {
    /// Stop when an iteration changes the objective by less than this, relative to the
    /// objective (`|J_old − J_new| ≤ tolerance · |J_old|`): converged.
    pub tolerance: f64,
    /// At most this many linearised solves (the final one about the result included);
    /// reaching it without meeting the tolerance is reported as not converged.
    pub max_iterations: usize,
    /// V-APCD: the Levenberg–Marquardt damping `λ` of the first iteration (0: start
    /// with plain Gauss–Newton steps).
    pub initial_damping: f64,
    /// V-APCD: the damping after a rejected undamped step.
    pub damping_restart: f64,
    /// V-APCD: `λ` is multiplied by this after a rejected step and divided by it after an
    /// accepted one (and set to 0 once below `damping_restart / damping_factor`).
    pub damping_factor: f64,
    /// N-APCD: the line search halves the feed-forward step at most this many times.
    pub max_halvings: usize,
}

impl Default for IterationOptions {
    fn default() -> Self {
        Self {
            tolerance: 1e-12,
            max_iterations: 100,
            initial_damping: 0.0,
            damping_restart: 1e-3,
            damping_factor: 10.0,
            max_halvings: 30,
        }
    }
}

impl IterationOptions {
    /// Checks the options.
    ///
    /// # Errors
    /// A negative or non-finite tolerance or damping, a damping factor `≤ 1`, no
    /// iterations ([`crate::Error::Invalid`] naming the option).
    pub fn validate(&self) -> crate::Result<()> {
        let bad = |what: &str, message: &str| {
            Err(crate::Error::Invalid {
                what: what.into(),
                step: None,
                message: message.into(),
            })
        };
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return bad("tolerance", "must be finite and non-negative");
        }
        if self.max_iterations == 0 {
            return bad("max_iterations", "must be at least 1");
        }
        if !(self.initial_damping.is_finite() && self.initial_damping >= 0.0) {
            return bad("initial_damping", "must be finite and non-negative");
        }
        if !(self.damping_restart.is_finite() && self.damping_restart > 0.0) {
            return bad("damping_restart", "must be positive and finite");
        }
        if !(self.damping_factor.is_finite() && self.damping_factor > 1.0) {
            return bad("damping_factor", "must be finite and greater than 1");
        }
        Ok(())
    }
}

/// The smallest relative change of an objective that its evaluation resolves,
/// `256 ε ≈ 5.7·10⁻¹⁴` (docs/nonlinear.md §9.4, "How an iteration ends"): the objectives
/// are sums over the `T + 1` steps (and the demonstrations) of terms each rounded to
/// `ε = 2.2·10⁻¹⁶` relative, and at the optimum of the arm example steps that change
/// nothing else move them by up to `3·10⁻¹⁵`. An iteration whose step changes the objective by less than this (relative)
/// has *stalled at the floor of rounding*: a tolerance below it cannot be met, and no
/// further progress is possible.
pub const ROUNDING_FLOOR: f64 = 256.0 * f64::EPSILON;

/// How a nonlinear iteration ended (docs/nonlinear.md §9.4, "How an iteration ends"),
/// from [`Iteration::outcome`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The relative change of the objective fell within the tolerance.
    Converged,
    /// Stopped before the iteration limit without meeting the tolerance because no step
    /// lowers the objective by more than its rounding any more ([`ROUNDING_FLOOR`]; the
    /// N-APCD and iLQR line search also when no step down to `2^-max_halvings` of the full
    /// one lowers it): the tolerance is finer than float64 resolves here.
    Stalled,
    /// The iteration limit was reached before either.
    IterationLimit,
}

impl Outcome {
    /// The name in policy files: `converged`, `stalled`, `iteration_limit`.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Converged => "converged",
            Outcome::Stalled => "stalled",
            Outcome::IterationLimit => "iteration_limit",
        }
    }

    /// The outcome of a [`Outcome::name`]; `None` for any other text.
    pub fn parse(name: &str) -> Option<Self> {
        [
            Outcome::Converged,
            Outcome::Stalled,
            Outcome::IterationLimit,
        ]
        .into_iter()
        .find(|o| o.name() == name)
    }
}

/// Whether a step from objective `old` to `new` ends the iteration, and how: converged
/// when the relative change is within `tolerance` ([`small_change`]), stalled when it is
/// within [`ROUNDING_FLOOR`] but not the (finer) tolerance; `None` otherwise.
pub(crate) fn stop_outcome(old: f64, new: f64, tolerance: f64) -> Option<Outcome> {
    if small_change(old, new, tolerance) {
        Some(Outcome::Converged)
    } else if small_change(old, new, ROUNDING_FLOOR) {
        Some(Outcome::Stalled)
    } else {
        None
    }
}

/// The trajectory a nonlinear iteration ended at, and how it went: the part the N-APCD
/// ([`NonlinearNaturalSolution`]), each V-APCD component ([`NonlinearVanillaComponent`])
/// and the iLQR teacher ([`IlqrSolution`]) share. Each of them says what its nominal
/// trajectory, its iterations and its objective are.
#[derive(Debug, Clone, PartialEq)]
pub struct Iteration {
    /// The nominal states `x̄_t`, `t = 0..=T`.
    pub nominal_state: Vec<DVector<f64>>,
    /// The nominal actions `ū_t`, `t = 0..=T`.
    pub nominal_action: Vec<DVector<f64>>,
    /// The number of linearised solves run, the final one about the nominal included.
    pub iterations: usize,
    /// Whether the relative change of the objective fell below the tolerance.
    pub converged: bool,
    /// The objective at the nominal.
    pub objective: f64,
    /// The objective at the initial nominal and after every accepted step
    /// (non-increasing).
    pub objective_trace: Vec<f64>,
}

impl Iteration {
    /// How the iteration ended, for the `max_iterations` it ran with
    /// ([`IterationOptions::max_iterations`]): [`Outcome::Converged`] if it converged;
    /// otherwise [`Outcome::IterationLimit`] if it used all `max_iterations` solves (the
    /// iterations count them one way: every linearised solve run, the final one about the
    /// result included), and [`Outcome::Stalled`] if it stopped before (it does so only
    /// when no step lowers the objective beyond its rounding).
    pub fn outcome(&self, max_iterations: usize) -> Outcome {
        if self.converged {
            Outcome::Converged
        } else if self.iterations >= max_iterations {
            Outcome::IterationLimit
        } else {
            Outcome::Stalled
        }
    }
}

impl Iteration {
    /// The nominal trajectory `ξ̄_t = (x̄_t, ū_t)`, `t = 0..=T`, stacked as the
    /// linearisation takes it ([`NonlinearModel::linearise`]).
    pub fn nominal(&self) -> Vec<DVector<f64>> {
        self.nominal_state
            .iter()
            .zip(&self.nominal_action)
            .map(|(x, u)| {
                DVector::from_iterator(x.len() + u.len(), x.iter().chain(u.iter()).copied())
            })
            .collect()
    }

    /// The iteration that ended at `nominal` (`ξ̄_t = (x̄_t, ū_t)`, `x̄_t` its first `n`
    /// entries).
    pub(crate) fn new(
        nominal: &[DVector<f64>],
        n: usize,
        iterations: usize,
        converged: bool,
        objective: f64,
        objective_trace: Vec<f64>,
    ) -> Self {
        let d = nominal[0].len();
        Self {
            nominal_state: nominal.iter().map(|v| v.rows(0, n).into_owned()).collect(),
            nominal_action: nominal
                .iter()
                .map(|v| v.rows(n, d - n).into_owned())
                .collect(),
            iterations,
            converged,
            objective,
            objective_trace,
        }
    }
}

/// `|J_old − J_new| ≤ tol · |J_old|` (with `J_old = 0` only an exact tie counts).
pub(crate) fn small_change(old: f64, new: f64, tol: f64) -> bool {
    (old - new).abs() <= tol * old.abs()
}

/// The closed-loop rollout about a nominal trajectory `ξ̄_{0:T}` (`ξ̄_t = (x̄_t, ū_t)`)
/// that the line searches of the N-APCD and of the iLQR teacher try (docs/nonlinear.md
/// §9.4, §9.7): `x_0 = m_0`, `u_t = action(t, x̄_t, ū_t, x_t)`, `x_{t+1} = f_t(x_t, u_t)`;
/// returns `ξ_{0:T}`.
///
/// # Errors
/// A non-finite transition.
pub(crate) fn rollout_about(
    model: &NonlinearModel,
    nominal: &[DVector<f64>],
    mut action: impl FnMut(
        usize,
        DVectorView<'_, f64>,
        DVectorView<'_, f64>,
        &DVector<f64>,
    ) -> DVector<f64>,
) -> Result<Vec<DVector<f64>>> {
    let n = model.state_dim();
    let d = nominal[0].len();
    let mut x = model.params().initial.mean.clone();
    let mut out = Vec::with_capacity(nominal.len());
    for (t, nom) in nominal.iter().enumerate() {
        let u = action(t, nom.rows(0, n), nom.rows(n, d - n), &x);
        let xi = DVector::from_iterator(d, x.iter().chain(u.iter()).copied());
        if t + 1 < nominal.len() {
            model.transition(t, xi.as_slice(), x.as_mut_slice())?;
        }
        out.push(xi);
    }
    Ok(out)
}

/// The result of one line search ([`backtrack`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Search {
    /// A step lowered the objective; iterate on.
    Accepted,
    /// The full step's change ended the iteration ([`stop_outcome`]: converged or
    /// stalled); the candidate was kept if it is no worse.
    Stop(Outcome),
    /// No step lowered the objective: stalled.
    NothingLower,
}

/// The backtracking line search on the feed-forward step size shared by the N-APCD
/// iteration and the iLQR teacher (docs/nonlinear.md §9.4, §9.7): tries `α = 1, ½, ¼, …`
/// (`max_halvings` halvings at most); `candidate(nominal, α)` gives the rolled-out
/// trajectory and
/// its objective, or `None` if it left the finite numbers (rejected like a worse one).
/// At `α = 1` a relative change within `tolerance` is convergence and one within
/// [`ROUNDING_FLOOR`] a stall ([`stop_outcome`]), the candidate kept if it is no worse;
/// otherwise the first candidate with a lower objective is accepted. An accepted candidate
/// replaces `nominal` and `j` and its objective is appended to `trace`.
pub(crate) fn backtrack<T>(
    nominal: &mut T,
    j: &mut f64,
    trace: &mut Vec<f64>,
    tolerance: f64,
    max_halvings: usize,
    mut candidate: impl FnMut(&T, f64) -> Option<(T, f64)>,
) -> Search {
    let mut alpha = 1.0;
    for _ in 0..=max_halvings {
        let Some((cand, j_new)) = candidate(nominal, alpha) else {
            alpha *= 0.5;
            continue;
        };
        let stop = if alpha == 1.0 {
            stop_outcome(*j, j_new, tolerance)
        } else {
            None
        };
        if stop.is_some() || j_new < *j {
            if j_new <= *j {
                *nominal = cand;
                *j = j_new;
                trace.push(j_new);
            }
            return stop.map_or(Search::Accepted, Search::Stop);
        }
        alpha *= 0.5;
    }
    Search::NothingLower
}

/// The outer iteration shared by the N-APCD and the iLQR teacher (docs/nonlinear.md §9.4,
/// §9.7), from the nominal `ξ̄_{0:T}` of objective `j`: `solve` about the nominal (the
/// linearised N-APCD, the backward pass), then the line search [`backtrack`] on
/// `candidate(solution, ξ̄, α)`; repeated until the line search converges, stalls or
/// accepts nothing (stalled), or `max_iterations − 1` solves have run; then a final
/// `solve` about the result (so that an iteration stopped by the limit has run exactly
/// `max_iterations` solves, [`Iteration::outcome`]). Returns that final solution and the [`Iteration`] (`x̄_t` the first `n` entries
/// of `ξ̄_t`).
///
/// # Errors
/// The first error of `solve`.
pub(crate) fn iterate_line_search<S>(
    n: usize,
    mut nominal: Vec<DVector<f64>>,
    mut j: f64,
    options: &IterationOptions,
    mut solve: impl FnMut(&[DVector<f64>]) -> Result<S>,
    mut candidate: impl FnMut(&S, &[DVector<f64>], f64) -> Option<(Vec<DVector<f64>>, f64)>,
) -> Result<(S, Iteration)> {
    let mut trace = vec![j];
    let mut iterations = 0;
    let mut converged = false;
    while iterations + 1 < options.max_iterations {
        let solution = solve(&nominal)?;
        iterations += 1;
        let search = backtrack(
            &mut nominal,
            &mut j,
            &mut trace,
            options.tolerance,
            options.max_halvings,
            |nominal, alpha| candidate(&solution, nominal, alpha),
        );
        converged = search == Search::Stop(Outcome::Converged);
        if search != Search::Accepted {
            break;
        }
    }
    let solution = solve(&nominal)?;
    iterations += 1;
    let iteration = Iteration::new(&nominal, n, iterations, converged, j, trace);
    Ok((solution, iteration))
}

#[cfg(test)]
mod tests {
    use super::{stop_outcome, Iteration, IterationOptions, Outcome, ROUNDING_FLOOR};
    use nalgebra::DVector;

    #[test]
    fn a_change_within_rounding_is_a_stall_unless_the_tolerance_admits_it() {
        let j = 219.0;
        let tiny = j * (1.0 + 4.0 * f64::EPSILON);
        assert_eq!(stop_outcome(j, tiny, 1e-12), Some(Outcome::Converged));
        assert_eq!(stop_outcome(j, tiny, 0.0), Some(Outcome::Stalled));
        assert_eq!(stop_outcome(j, j * (1.0 - 1e-12), 1e-300), None);
        assert_eq!(stop_outcome(j, j, 0.0), Some(Outcome::Converged));
        // The default tolerance is above the floor: default runs stop as converged.
        assert!(ROUNDING_FLOOR < IterationOptions::default().tolerance);
    }

    #[test]
    fn the_outcome_counts_iterations_against_the_limit() {
        let nominal = vec![DVector::from_vec(vec![0.0, 1.0]); 3];
        let it = |iterations, converged| {
            Iteration::new(&nominal, 1, iterations, converged, 1.0, vec![1.0])
        };
        assert_eq!(it(20, false).outcome(20), Outcome::IterationLimit);
        assert_eq!(it(4, false).outcome(300), Outcome::Stalled);
        assert_eq!(it(20, true).outcome(20), Outcome::Converged);
        for o in [
            Outcome::Converged,
            Outcome::Stalled,
            Outcome::IterationLimit,
        ] {
            assert_eq!(Outcome::parse(o.name()), Some(o));
        }
        assert_eq!(Outcome::parse("done"), None);
    }
}
