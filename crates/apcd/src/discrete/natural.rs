//! The natural APCD (N-APCD, I-projection) for finite spaces (docs/derivation.md §2).

use super::demos::SymbolDemonstrations;
use super::kernels::{add_expectation, policy_and_value};
use super::model::DiscreteModel;
use super::policy::{ImpossibleStates, TabularPolicy, ValueTables};
use super::vanilla::impossible_sequence;
use crate::error::Result;

/// The N-APCD: the policy, its value tables `Q•_t`, `V•_t` and the states where it is the
/// prior.
#[derive(Debug, Clone)]
pub struct NaturalSolution {
    /// `π•_t(u|x) = ρ_t(u|x) exp(V•_t(x) − Q•_t(x,u))`, `t = 0..=T`; `ρ_t(·|x)` where
    /// `V•_t(x) = ∞`.
    pub policy: TabularPolicy,
    /// `Q•_t(x,u)` and `V•_t(x)`, `+∞` where some demonstration is impossible whatever the
    /// policy does from there.
    pub value: ValueTables,
    /// The `(t, x)` with `V•_t(x) = ∞`, where the policy is the prior.
    pub impossible: ImpossibleStates,
}

impl NaturalSolution {
    /// `E_{p(x_0)}[V•_0(x_0)] = min_π E_π[(1/N) Σ_n l(Z^n|Ξ) + Σ_t log π_t/ρ_t]`, the
    /// N-APCD's objective: `Σ_n KL(p(Ξ;π•) ‖ p(Ξ|Z^n)) = N·expected_cost + Σ_n log p(Z^n)`.
    /// `+∞` iff every policy has an infinite objective (some initial state of positive
    /// probability has `V•_0 = ∞`).
    pub fn expected_cost(&self, model: &DiscreteModel) -> f64 {
        model
            .initial()
            .iter()
            .zip(self.value.v(0))
            .filter(|(&p, _)| p > 0.0)
            .map(|(p, v)| p * v)
            .sum()
    }
}

/// Learns the natural APCD (N-APCD) from `N ≥ 1` demonstrations (docs/derivation.md §2), exactly:
///
/// `Q•_t(x,u) = (1/N) Σ_n l(z^n_t|x,u) + Σ_{x'} τ_t(x'|x,u) V•_{t+1}(x')`  (no `V•_{T+1}` term),
/// `V•_t(x) = −log Σ_u ρ_t(u|x) exp(−Q•_t(x,u))`,
/// `π•_t(u|x) = ρ_t(u|x) exp(V•_t(x) − Q•_t(x,u))`,
///
/// with `l(z|ξ) = −log ε_t(z|ξ)`; a missing `z^n_t` adds 0 to the sum but still counts in
/// `N`. This is the entropy-regularised MDP with cost `l(z|ξ)`; the policy minimises
/// `Σ_n KL(p(Ξ;π) ‖ p(Ξ|Z^n))` over all policies. A state from which every action
/// makes some demonstration impossible has `V•_t(x) = ∞`, keeps the prior and is
/// reported in [`NaturalSolution::impossible`]. Cost `O(T·X·U·X + T·N)`.
///
/// The objective is finite iff [`NaturalSolution::expected_cost`] is: when from some
/// initial state every policy risks a trajectory that cannot emit some demonstration
/// (e.g. the demonstrations reveal the initial state, or contradict each other), it is
/// infinite for every policy, and the returned policy is the optimal one from every
/// `(t, x)` where `V•_t(x) < ∞`, the prior elsewhere.
///
/// # Errors
/// Demonstrations that do not fit the model ([`crate::Error::DemonstrationMismatch`]); a
/// demonstration impossible under the model (`p(Z^n) = 0` under the prior closed loop,
/// so impossible under every policy), [`crate::Error::Invalid`] naming the sequence and the
/// first step that cannot be emitted.
///
/// ```
/// use apcd::discrete::{natural, DiscreteModel, DiscreteParams, SymbolDemonstrations};
/// use apcd::{Policy, Steps};
///
/// // A ring of 3 states; action 0 stays, action 1 moves to the next state (with a 10 %
/// // chance of staying); the feature is the state, read correctly 80 % of the time.
/// let (x, u) = (3, 2);
/// let mut tau = vec![0.0; x * u * x];
/// let mut eps = vec![0.0; x * u * x];
/// for s in 0..x {
///     tau[(s * u) * x + s] = 1.0;
///     tau[(s * u + 1) * x + (s + 1) % x] = 0.9;
///     tau[(s * u + 1) * x + s] = 0.1;
///     for a in 0..u {
///         for z in 0..x {
///             eps[(s * u + a) * x + z] = if z == s { 0.8 } else { 0.1 };
///         }
///     }
/// }
/// let model = DiscreteModel::new(DiscreteParams {
///     horizon: 4, state_dim: x, action_dim: u, feature_dim: x,
///     initial: vec![1.0, 0.0, 0.0],
///     transition: Steps::Constant(tau),
///     prior: Steps::Constant(vec![0.5; x * u]),
///     emission: Steps::Constant(eps),
/// })?;
/// // The demonstrator walks around the ring (one reading is missing).
/// let demos = SymbolDemonstrations::new(3, vec![vec![Some(0), Some(1), None, Some(0), Some(1)]])?;
/// let sol = natural(&model, &demos)?;
/// assert_eq!(sol.policy.action(0, &0), 1); // move on
/// assert!(sol.value.v_at(0, 0).is_finite());
/// assert!(sol.impossible.is_empty());
/// # Ok::<(), apcd::Error>(())
/// ```
pub fn natural(model: &DiscreteModel, demos: &SymbolDemonstrations) -> Result<NaturalSolution> {
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let (nx, nu, horizon) = (model.state_dim(), model.action_dim(), model.horizon());
    let xu = nx * nu;
    let steps = horizon + 1;
    let inv_n = 1.0 / demos.len() as f64;

    let mut q = vec![0.0; steps * xu];
    let mut v = vec![0.0; steps * nx];
    let mut log_pi = vec![0.0; steps * xu];
    let mut impossible = ImpossibleStates::with_steps(steps);
    let mut counts = vec![0usize; model.feature_dim()];
    let mut used: Vec<usize> = Vec::new();
    let mut vfin = vec![0.0; nx];
    let mut inf_states = Vec::new();
    let mut imp = Vec::new();

    for t in (0..=horizon).rev() {
        // (1/N) Σ_n l(z^n_t|ξ), sequences grouped by symbol.
        used.clear();
        for n in 0..demos.len() {
            if let Some(z) = demos.get(n, t) {
                if counts[z] == 0 {
                    used.push(z);
                }
                counts[z] += 1;
            }
        }
        let q_t = &mut q[t * xu..(t + 1) * xu];
        q_t.fill(0.0);
        for &z in &used {
            let c = counts[z] as f64 * inv_n;
            counts[z] = 0;
            for (qr, &le) in q_t.iter_mut().zip(model.log_emission_of(t, z)) {
                *qr -= c * le; // le = −∞ ⇒ +∞; every term ≥ 0, so no ∞ − ∞
            }
        }
        if t < horizon {
            let v_next = &v[(t + 1) * nx..(t + 2) * nx];
            add_expectation(model.transition(t), v_next, &mut vfin, &mut inf_states, q_t);
        }
        policy_and_value(
            model.log_prior(t),
            q_t,
            nu,
            None,
            &mut v[t * nx..(t + 1) * nx],
            &mut log_pi[t * xu..(t + 1) * xu],
            &mut imp,
        );
        impossible.set(t, &imp);
    }

    // A demonstration impossible under the model makes V•_0 infinite on every initial
    // state; only then is it worth looking for one (one forward pass per sequence).
    let finite_start = model
        .initial()
        .iter()
        .zip(&v[..nx])
        .any(|(&p, &v0)| p > 0.0 && v0 < f64::INFINITY);
    if !finite_start {
        for n in 0..demos.len() {
            if let Some(e) = impossible_sequence(model, demos, n) {
                return Err(e);
            }
        }
    }

    Ok(NaturalSolution {
        policy: TabularPolicy::from_parts(nx, nu, log_pi),
        value: ValueTables::new(nx, nu, q, v),
        impossible,
    })
}
