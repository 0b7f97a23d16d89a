//! Tabular policies, value tables, state marginals and the report of impossible states.

use rand::Rng;

use super::model::SUM_TOLERANCE;
use crate::error::{Error, Result};
use crate::policy::{log_sum_exp, Policy};

/// A time-varying policy over finite spaces, `π_t(u|x)` for `t = 0..=T`, stored as
/// log-probabilities (so that tiny probabilities keep their precision).
///
/// As a [`Policy`] (with `State = Action = usize`): [`Policy::action`] is the most likely
/// action (the smallest one on ties), [`Policy::log_density`] is `log π_t(u|x)` (`−∞` for an
/// impossible action) and [`Policy::sample`] draws `u ~ π_t(·|x)`.
///
/// ```
/// use apcd::discrete::TabularPolicy;
/// use apcd::Policy;
/// use rand::SeedableRng;
///
/// // One step (T = 0), two states, three actions.
/// let pi = TabularPolicy::from_probabilities(2, 3, vec![
///     0.2, 0.5, 0.3,   // π_0(·|x = 0)
///     1.0, 0.0, 0.0,   // π_0(·|x = 1)
/// ])?;
/// assert_eq!(pi.horizon(), 0);
/// assert_eq!(pi.action(0, &0), 1);
/// assert_eq!(pi.probability(0, 0, 2), 0.3);
/// assert_eq!(pi.log_density(0, &1, &2), f64::NEG_INFINITY);
/// let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
/// assert_eq!(pi.sample(0, &1, &mut rng), 0);
/// # Ok::<(), apcd::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct TabularPolicy {
    states: usize,
    actions: usize,
    steps: usize,
    /// `log π_t(u|x)` at `[(t·X + x)·U + u]`.
    log_probs: Vec<f64>,
}

impl TabularPolicy {
    /// A policy from its log-probabilities (not checked).
    pub(crate) fn from_parts(states: usize, actions: usize, log_probs: Vec<f64>) -> Self {
        let xu = states * actions;
        debug_assert!(xu > 0 && log_probs.len() % xu == 0 && !log_probs.is_empty());
        Self {
            states,
            actions,
            steps: log_probs.len() / xu,
            log_probs,
        }
    }

    /// A policy from probabilities `π_t(u|x)` at `[(t·X + x)·U + u]`, `T + 1` steps of
    /// `X·U` entries.
    ///
    /// # Errors
    /// A zero dimension, a length that is not a positive multiple of `X·U`, or a row that
    /// is not a distribution (negative, not finite, not summing to 1 within
    /// [`SUM_TOLERANCE`]) ([`Error::Invalid`] naming the step and the state).
    pub fn from_probabilities(states: usize, actions: usize, probs: Vec<f64>) -> Result<Self> {
        Self::check_shape(states, actions, probs.len())?;
        for (r, row) in probs.chunks(actions).enumerate() {
            let bad = row.iter().find(|p| !p.is_finite() || **p < 0.0);
            let sum: f64 = row.iter().sum();
            if bad.is_some() || (sum - 1.0).abs() > SUM_TOLERANCE {
                return Err(Error::Invalid {
                    what: "policy".into(),
                    step: Some(r / states),
                    message: format!(
                        "state {}: not a distribution (entries non-negative, summing to 1 within {SUM_TOLERANCE:e})",
                        r % states
                    ),
                });
            }
        }
        let log_probs = probs.iter().map(|p| p.ln()).collect();
        Ok(Self::from_parts(states, actions, log_probs))
    }

    /// A policy from log-probabilities `log π_t(u|x)` at `[(t·X + x)·U + u]` (`−∞` for
    /// probability 0).
    ///
    /// # Errors
    /// As [`TabularPolicy::from_probabilities`] (a NaN or `+∞` is not a log-probability).
    pub fn from_log_probabilities(
        states: usize,
        actions: usize,
        log_probs: Vec<f64>,
    ) -> Result<Self> {
        Self::check_shape(states, actions, log_probs.len())?;
        for (r, row) in log_probs.chunks(actions).enumerate() {
            let lse = log_sum_exp(row);
            if row.iter().any(|l| l.is_nan() || *l == f64::INFINITY)
                || (lse.exp() - 1.0).abs() > SUM_TOLERANCE
            {
                return Err(Error::Invalid {
                    what: "policy".into(),
                    step: Some(r / states),
                    message: format!(
                        "state {}: not a distribution (probabilities summing to 1 within {SUM_TOLERANCE:e})",
                        r % states
                    ),
                });
            }
        }
        Ok(Self::from_parts(states, actions, log_probs))
    }

    fn check_shape(states: usize, actions: usize, len: usize) -> Result<()> {
        for (what, v) in [("states", states), ("actions", actions)] {
            if v == 0 {
                return Err(Error::ZeroDimension { what: what.into() });
            }
        }
        let xu = states * actions;
        if len == 0 || len % xu != 0 {
            return Err(Error::Invalid {
                what: "policy".into(),
                step: None,
                message: format!(
                    "expected (T + 1)·states·actions entries (a positive multiple of {xu}), found {len}"
                ),
            });
        }
        Ok(())
    }

    /// `|X|`.
    pub fn state_dim(&self) -> usize {
        self.states
    }

    /// `|U|`.
    pub fn action_dim(&self) -> usize {
        self.actions
    }

    /// `T`: the policy acts at `t = 0..=T`.
    pub fn horizon(&self) -> usize {
        self.steps - 1
    }

    /// `log π_t(·|x)`, `U` entries.
    ///
    /// # Panics
    /// If `t > T` or `x ≥ |X|`.
    pub fn log_probabilities(&self, t: usize, x: usize) -> &[f64] {
        assert!(
            t < self.steps && x < self.states,
            "step or state out of range"
        );
        let start = (t * self.states + x) * self.actions;
        &self.log_probs[start..start + self.actions]
    }

    /// `log π_t(u|x)` for every state and action of step `t`, `[x·U + u]`.
    pub fn log_probabilities_at(&self, t: usize) -> &[f64] {
        let xu = self.states * self.actions;
        &self.log_probs[t * xu..(t + 1) * xu]
    }

    /// `π_t(·|x)`, `U` probabilities.
    pub fn probabilities(&self, t: usize, x: usize) -> Vec<f64> {
        self.log_probabilities(t, x)
            .iter()
            .map(|l| l.exp())
            .collect()
    }

    /// `π_t(u|x)`.
    pub fn probability(&self, t: usize, x: usize, u: usize) -> f64 {
        self.log_probabilities(t, x)[u].exp()
    }

    /// `argmax_u π_t(u|x)`, the smallest such action on ties.
    pub fn most_likely(&self, t: usize, x: usize) -> usize {
        let row = self.log_probabilities(t, x);
        let mut best = 0;
        for (u, &l) in row.iter().enumerate() {
            if l > row[best] {
                best = u;
            }
        }
        best
    }
}

impl Policy for TabularPolicy {
    type State = usize;
    type Action = usize;

    fn horizon(&self) -> usize {
        self.steps - 1
    }

    fn action(&self, t: usize, x: &usize) -> usize {
        self.most_likely(t, *x)
    }

    /// `log π_t(u|x)`; `−∞` for an action out of range.
    fn log_density(&self, t: usize, x: &usize, u: &usize) -> f64 {
        self.log_probabilities(t, *x)
            .get(*u)
            .copied()
            .unwrap_or(f64::NEG_INFINITY)
    }

    fn sample(&self, t: usize, x: &usize, rng: &mut dyn Rng) -> usize {
        sample_log_probabilities(self.log_probabilities(t, *x), rng)
    }
}

/// Draws an index from log-probabilities by inverse CDF (never an index of probability 0).
pub(crate) fn sample_log_probabilities(row: &[f64], rng: &mut dyn Rng) -> usize {
    let r: f64 = rand::RngExt::random(rng);
    let mut acc = 0.0;
    let mut last = 0;
    for (i, &l) in row.iter().enumerate() {
        if l == f64::NEG_INFINITY {
            continue;
        }
        acc += l.exp();
        last = i;
        if r < acc {
            return i;
        }
    }
    last
}

/// Draws an index from probabilities by inverse CDF (never an index of probability 0).
pub(crate) fn sample_probabilities(row: &[f64], rng: &mut dyn Rng) -> usize {
    let r: f64 = rand::RngExt::random(rng);
    let mut acc = 0.0;
    let mut last = 0;
    for (i, &p) in row.iter().enumerate() {
        if p <= 0.0 {
            continue;
        }
        acc += p;
        last = i;
        if r < acc {
            return i;
        }
    }
    last
}

/// The value functions of a backward pass, `Q_t(x,u)` and `V_t(x)` for `t = 0..=T`, stored
/// contiguously; `+∞` where the demonstration(s) are impossible.
///
/// Both are costs (negative log-likelihoods, `≥ 0`): for the V-APCD
/// `V*_t(x) = l(z_t..z_T | x_t = x)` and `Q*_t(x,u) = l(z_t..z_T | x_t = x, u_t = u)` under the
/// prior; for the N-APCD the soft-optimal cost-to-go of the averaged feature cost. The
/// policy is `π_t(u|x) = ρ_t(u|x) exp(V_t(x) − Q_t(x,u))` wherever `V_t(x) < ∞`.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueTables {
    states: usize,
    actions: usize,
    /// `Q_t(x,u)` at `[(t·X + x)·U + u]`.
    q: Vec<f64>,
    /// `V_t(x)` at `[t·X + x]`.
    v: Vec<f64>,
}

impl ValueTables {
    pub(crate) fn new(states: usize, actions: usize, q: Vec<f64>, v: Vec<f64>) -> Self {
        Self {
            states,
            actions,
            q,
            v,
        }
    }

    /// The number of steps, `T + 1`.
    pub fn len(&self) -> usize {
        self.v.len() / self.states
    }

    /// Always `false`: a pass has at least one step.
    pub fn is_empty(&self) -> bool {
        self.v.is_empty()
    }

    /// `Q_t(x,u)` for every state and action, `[x·U + u]`.
    pub fn q(&self, t: usize) -> &[f64] {
        let xu = self.states * self.actions;
        &self.q[t * xu..(t + 1) * xu]
    }

    /// `V_t(x)` for every state.
    pub fn v(&self, t: usize) -> &[f64] {
        &self.v[t * self.states..(t + 1) * self.states]
    }

    /// `Q_t(x,u)`.
    pub fn q_at(&self, t: usize, x: usize, u: usize) -> f64 {
        self.q(t)[x * self.actions + u]
    }

    /// `V_t(x)`.
    pub fn v_at(&self, t: usize, x: usize) -> f64 {
        self.v(t)[x]
    }
}

/// Distributions over states for `t = 0..=T`, stored as log-probabilities: the smoothing
/// marginals `p(x_t | Z^n)` of a V-APCD component.
#[derive(Debug, Clone, PartialEq)]
pub struct StateMarginals {
    states: usize,
    /// `log p(x_t = x)` at `[t·X + x]`.
    log_probs: Vec<f64>,
}

impl StateMarginals {
    pub(crate) fn new(states: usize, log_probs: Vec<f64>) -> Self {
        Self { states, log_probs }
    }

    /// The number of steps, `T + 1`.
    pub fn len(&self) -> usize {
        self.log_probs.len() / self.states
    }

    /// Always `false`.
    pub fn is_empty(&self) -> bool {
        self.log_probs.is_empty()
    }

    /// `log p(x_t = ·)`, `X` entries.
    pub fn log_probabilities(&self, t: usize) -> &[f64] {
        &self.log_probs[t * self.states..(t + 1) * self.states]
    }

    /// `p(x_t = ·)`, `X` probabilities.
    pub fn probabilities(&self, t: usize) -> Vec<f64> {
        self.log_probabilities(t).iter().map(|l| l.exp()).collect()
    }

    /// `p(x_t = x)`.
    pub fn probability(&self, t: usize, x: usize) -> f64 {
        self.log_probabilities(t)[x].exp()
    }
}

/// The states, per step, where a learned policy could not be defined from the
/// demonstrations and is the prior `ρ_t(·|x)` instead (docs/derivation.md §2 leaves `0/0` there):
///
/// - N-APCD: `V•_t(x) = ∞` — from `x` every action makes some demonstration impossible;
/// - V-APCD component `n`: `V*^n_t(x) = ∞` — `z^n_t..z^n_T` is impossible from `x`;
/// - V-APCD mixture: `p(x_t = x | Z^n) = 0` for every `n` — no demonstration passes
///   through `x` at step `t`.
///
/// ```
/// # use apcd::discrete::{DiscreteModel, DiscreteParams, SymbolDemonstrations};
/// # use apcd::Steps;
/// // The feature is the state, read without error; the state follows the action.
/// let model = DiscreteModel::new(DiscreteParams {
///     horizon: 1, state_dim: 2, action_dim: 2, feature_dim: 2,
///     initial: vec![0.5, 0.5],
///     transition: Steps::Constant(vec![1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0]),
///     prior: Steps::Constant(vec![0.5; 4]),
///     emission: Steps::Constant(vec![1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 1.0]),
/// })?;
/// let demos = SymbolDemonstrations::new(2, vec![vec![Some(0), Some(1)]])?;
/// let sol = apcd::discrete::natural(&model, &demos)?;
/// // At t = 0 the demonstration says x = 0: state 1 is impossible and keeps the prior.
/// assert_eq!(sol.impossible.at(0), &[1]);
/// assert_eq!(sol.policy.probabilities(0, 1), vec![0.5, 0.5]);
/// assert_eq!(sol.policy.most_likely(0, 0), 1); // go to state 1
/// # Ok::<(), apcd::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ImpossibleStates {
    /// The impossible states of each step, increasing (an empty step allocates nothing).
    steps: Vec<Vec<u32>>,
}

impl ImpossibleStates {
    pub(crate) fn with_steps(steps: usize) -> Self {
        Self {
            steps: vec![Vec::new(); steps],
        }
    }

    /// Records the impossible states of step `t`, increasing.
    pub(crate) fn set(&mut self, t: usize, states: &[u32]) {
        self.steps[t] = states.to_vec();
    }

    /// The number of steps, `T + 1`.
    pub fn steps(&self) -> usize {
        self.steps.len()
    }

    /// The impossible states of step `t`, increasing.
    pub fn at(&self, t: usize) -> &[u32] {
        &self.steps[t]
    }

    /// Whether state `x` is impossible at step `t`.
    pub fn contains(&self, t: usize, x: usize) -> bool {
        self.at(t).binary_search(&(x as u32)).is_ok()
    }

    /// The total number of impossible (step, state) pairs.
    pub fn count(&self) -> usize {
        self.steps.iter().map(Vec::len).sum()
    }

    /// Whether no state is impossible at any step.
    pub fn is_empty(&self) -> bool {
        self.steps.iter().all(Vec::is_empty)
    }

    /// Every impossible `(t, x)`, by step then state.
    pub fn iter(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.steps
            .iter()
            .enumerate()
            .flat_map(|(t, s)| s.iter().map(move |&x| (t, x as usize)))
    }
}
