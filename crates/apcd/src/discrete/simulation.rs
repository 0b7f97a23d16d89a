//! Simulation of the discrete closed loop.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::demos::SymbolDemonstrations;
use super::model::DiscreteModel;
use super::policy::sample_probabilities;
use crate::error::{Error, Result};
use crate::policy::Policy;

/// One run of the closed loop, steps `t = 0..=T`: `x_t`, `u_t` and the emitted `z_t`.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Trajectory {
    /// `x_0..x_T`.
    pub states: Vec<usize>,
    /// `u_0..u_T`.
    pub actions: Vec<usize>,
    /// `z_0..z_T`.
    pub features: Vec<usize>,
}

impl Trajectory {
    /// The features as a demonstration sequence (every step observed).
    pub fn demonstration(&self) -> Vec<Option<usize>> {
        self.features.iter().map(|&z| Some(z)).collect()
    }

    /// `log p(x_{0:T}, u_{0:T}, z_{0:T}; π)` of the closed loop
    /// `p(x_0) Π_t π_t(u_t|x_t) ε_t(z_t|x_t,u_t) Π_{t<T} τ_t(x_{t+1}|x_t,u_t)`.
    ///
    /// # Panics
    /// If the trajectory does not have `T + 1` steps or an index is out of range.
    pub fn log_probability<P>(&self, model: &DiscreteModel, policy: &P) -> f64
    where
        P: Policy<State = usize, Action = usize> + ?Sized,
    {
        let steps = model.horizon() + 1;
        assert!(
            self.states.len() == steps
                && self.actions.len() == steps
                && self.features.len() == steps,
            "a trajectory of the model has horizon + 1 steps"
        );
        let mut l = model.initial()[self.states[0]].ln();
        for t in 0..steps {
            let (x, u, z) = (self.states[t], self.actions[t], self.features[t]);
            l += policy.log_density(t, &x, &u) + model.emission_row(t, x, u)[z].ln();
            if t + 1 < steps {
                l += model.transition_row(t, x, u)[self.states[t + 1]].ln();
            }
        }
        l
    }
}

/// Runs the closed loop of `model` under `policy` once:
///
/// `x_0 ~ p(x_0)`,  `u_t ~ π_t(·|x_t)`,  `z_t ~ ε_t(·|x_t,u_t)`,  `x_{t+1} ~ τ_t(·|x_t,u_t)`.
///
/// Use [`DiscreteModel::prior_policy`] for the prior closed loop, or a learned policy.
///
/// # Errors
/// [`Error::StepCount`] if the policy's horizon is not the model's (as the linear
/// [`crate::linear::simulate`]); [`Error::Invalid`] if the policy returns an action out of
/// range.
///
/// ```
/// use apcd::discrete::{natural, simulate, DiscreteModel, DiscreteParams, SymbolDemonstrations};
/// use apcd::Steps;
/// use rand::SeedableRng;
///
/// let model = DiscreteModel::new(DiscreteParams {
///     horizon: 5, state_dim: 2, action_dim: 2, feature_dim: 2,
///     initial: vec![1.0, 0.0],
///     transition: Steps::Constant(vec![1.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]),
///     prior: Steps::Constant(vec![0.5; 4]),
///     emission: Steps::Constant(vec![0.9, 0.1, 0.9, 0.1, 0.1, 0.9, 0.1, 0.9]),
/// })?;
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
/// let run = simulate(&model, &model.prior_policy(), &mut rng)?;
/// assert_eq!(run.states.len(), 6);
/// assert_eq!(run.states[0], 0);
/// // Learn from the run's features and replay the learned policy.
/// let demos = SymbolDemonstrations::new(2, vec![run.demonstration()])?;
/// let sol = natural(&model, &demos)?;
/// let replay = simulate(&model, &sol.policy, &mut rng)?;
/// assert!(replay.log_probability(&model, &sol.policy).is_finite());
/// # Ok::<(), apcd::Error>(())
/// ```
pub fn simulate<P>(model: &DiscreteModel, policy: &P, rng: &mut dyn Rng) -> Result<Trajectory>
where
    P: Policy<State = usize, Action = usize> + ?Sized,
{
    if policy.horizon() != model.horizon() {
        return Err(Error::StepCount {
            what: "policy".into(),
            expected: model.horizon() + 1,
            found: policy.horizon() + 1,
        });
    }
    let steps = model.horizon() + 1;
    let mut run = Trajectory {
        states: Vec::with_capacity(steps),
        actions: Vec::with_capacity(steps),
        features: Vec::with_capacity(steps),
    };
    let mut x = sample_probabilities(model.initial(), rng);
    for t in 0..steps {
        let u = policy.sample(t, &x, rng);
        if u >= model.action_dim() {
            return Err(Error::Invalid {
                what: "policy action".into(),
                step: Some(t),
                message: format!("{u} is not one of the {} actions", model.action_dim()),
            });
        }
        let z = sample_probabilities(model.emission_row(t, x, u), rng);
        run.states.push(x);
        run.actions.push(u);
        run.features.push(z);
        if t + 1 < steps {
            x = sample_probabilities(model.transition_row(t, x, u), rng);
        }
    }
    Ok(run)
}

/// The generator of run `run` of an experiment seeded with `seed`:
/// `ChaCha8Rng::seed_from_u64(seed)` switched to stream `run` (`ChaCha8Rng::set_stream`),
/// so every run has its own draws whatever the number of runs, the order or the blocks in
/// which they are simulated ([`simulate_runs`]).
pub fn run_rng(seed: u64, run: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(run as u64);
    rng
}

/// The runs `first_run..first_run + runs` of the closed loop of `model` under `policy`
/// ([`simulate`]), run `r` drawn from its own generator [`run_rng`]`(seed, r)`: the same
/// seed gives the same runs, and the runs of a block are those of the whole experiment
/// (`simulate_runs(.., 0, 10)` = `simulate_runs(.., 0, 4)` followed by
/// `simulate_runs(.., 4, 6)`), so `apcd rollout` can write many runs block by block.
///
/// # Errors
/// As [`simulate`] (the first failing run's error).
///
/// ```
/// use apcd::discrete::{simulate_runs, DiscreteModel, DiscreteParams};
/// use apcd::Steps;
///
/// let model = DiscreteModel::new(DiscreteParams {
///     horizon: 4, state_dim: 2, action_dim: 2, feature_dim: 2,
///     initial: vec![0.5, 0.5],
///     transition: Steps::Constant(vec![0.9, 0.1, 0.2, 0.8, 0.3, 0.7, 0.6, 0.4]),
///     prior: Steps::Constant(vec![0.5; 4]),
///     emission: Steps::Constant(vec![0.8, 0.2, 0.7, 0.3, 0.1, 0.9, 0.4, 0.6]),
/// })?;
/// let prior = model.prior_policy();
/// let all = simulate_runs(&model, &prior, 7, 0, 10)?;
/// let tail = simulate_runs(&model, &prior, 7, 4, 6)?;
/// assert_eq!(&all[4..], &tail[..]);
/// # Ok::<(), apcd::Error>(())
/// ```
pub fn simulate_runs<P>(
    model: &DiscreteModel,
    policy: &P,
    seed: u64,
    first_run: usize,
    runs: usize,
) -> Result<Vec<Trajectory>>
where
    P: Policy<State = usize, Action = usize> + ?Sized,
{
    (first_run..first_run + runs)
        .map(|r| simulate(model, policy, &mut run_rng(seed, r)))
        .collect()
}

/// `count` independent runs of the closed loop under `policy`, as demonstrations of their
/// features (every step observed).
///
/// # Errors
/// [`crate::Error::NoSequences`] for `count = 0`; as [`simulate`].
pub fn sample_demonstrations<P>(
    model: &DiscreteModel,
    policy: &P,
    count: usize,
    rng: &mut dyn Rng,
) -> Result<SymbolDemonstrations>
where
    P: Policy<State = usize, Action = usize> + ?Sized,
{
    let sequences = (0..count)
        .map(|_| simulate(model, policy, rng).map(|run| run.demonstration()))
        .collect::<Result<_>>()?;
    SymbolDemonstrations::new(model.feature_dim(), sequences)
}
