//! Exact APCDs for finite state, action and feature spaces (docs/derivation.md §2 with every space
//! finite): tabular models such as grid worlds, discretised robots, dialogue or inventory
//! models.
//!
//! A [`DiscreteModel`] holds `p(x_0)`, `τ_t(x'|x,u)`, `ρ_t(u|x)` and `ε_t(z|x,u)` as
//! tables; demonstrations are sequences of feature symbols with missing steps
//! ([`SymbolDemonstrations`]). With `l(z|ξ) = −log ε_t(z|ξ)` both recursions are exact:
//!
//! - [`vanilla`] (V-APCD, M-projection), per demonstration
//!   `Q*_t(ξ) = l(z_t|ξ) − log Σ_{x'} τ_t(x'|ξ) exp(−V*_{t+1}(x'))`,
//!   `V*_t(x) = −log Σ_u ρ_t(u|x) exp(−Q*_t(x,u))`, `π*_t = ρ_t exp(V*_t − Q*_t)`
//!   `= p(u_t | x_t, z_t..z_T)`; for `N` demonstrations the mixture
//!   `Σ_n w_{n,t}(x) π*^n_t(u|x)` with `w_{n,t}(x) ∝ p(x_t = x | Z^n)` from forward–backward
//!   smoothing under the prior closed loop, and `log p(Z^n)`;
//! - [`natural`] (N-APCD, I-projection), for `N ≥ 1` demonstrations
//!   `Q•_t(ξ) = (1/N) Σ_n l(z^n_t|ξ) + Σ_{x'} τ_t(x'|ξ) V•_{t+1}(x')`,
//!   `V•_t(x) = −log Σ_u ρ_t(u|x) exp(−Q•_t(x,u))`, `π•_t = ρ_t exp(V•_t − Q•_t)`.
//!
//! Everything runs in log space (log-sum-exp, with dense shifted contractions and an exact
//! fallback, see the kernels), so long horizons and tiny probabilities neither underflow
//! nor give NaN; the cost is `O(T·X·U·X)` per backward or forward pass. Where the
//! demonstrations make a state impossible the formulas are `0/0`: the policy there is the
//! prior and the state is reported ([`ImpossibleStates`]). Learned policies are
//! [`TabularPolicy`] values (probabilities, sampling, most likely action through
//! [`crate::Policy`]); [`simulate`] runs the closed loop.
//!
//! ```
//! use apcd::discrete::{natural, simulate, vanilla, DiscreteModel, DiscreteParams, SymbolDemonstrations};
//! use apcd::{Policy, Steps};
//! use rand::SeedableRng;
//!
//! // A corridor of 4 cells; actions: 0 = left, 1 = stay, 2 = right (a move fails 10 % of
//! // the time); the feature is "which half am I in", read correctly 90 % of the time.
//! let (nx, nu, nz) = (4, 3, 2);
//! let mut tau = vec![0.0; nx * nu * nx];
//! let mut eps = vec![0.0; nx * nu * nz];
//! for x in 0..nx {
//!     for u in 0..nu {
//!         let target = (x as i64 + u as i64 - 1).clamp(0, nx as i64 - 1) as usize;
//!         let row = (x * nu + u) * nx;
//!         tau[row + target] += if u == 1 { 1.0 } else { 0.9 };
//!         if u != 1 {
//!             tau[row + x] += 0.1;
//!         }
//!         eps[(x * nu + u) * nz + x / 2] = 0.9;
//!         eps[(x * nu + u) * nz + 1 - x / 2] = 0.1;
//!     }
//! }
//! let model = DiscreteModel::new(DiscreteParams {
//!     horizon: 6, state_dim: nx, action_dim: nu, feature_dim: nz,
//!     initial: vec![1.0, 0.0, 0.0, 0.0],
//!     transition: Steps::Constant(tau),
//!     prior: Steps::Constant(vec![1.0 / 3.0; nx * nu]),
//!     emission: Steps::Constant(eps),
//! })?;
//! // Seen: the left half for three steps, then the right half (step 4 not recorded).
//! let z = |h| Some(h);
//! let demos = SymbolDemonstrations::new(nz, vec![vec![z(0), z(0), z(0), None, z(1), z(1), z(1)]])?;
//! let nat = natural(&model, &demos)?;
//! let van = vanilla(&model, &demos)?;
//! assert!(van.components()[0].log_likelihood < 0.0);
//! assert_eq!(nat.policy.action(2, &1), 2); // head right
//! assert_eq!(van.policy.action(2, &1), 2);
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
//! let run = simulate(&model, &nat.policy, &mut rng)?;
//! assert_eq!(run.states.len(), 7);
//! # Ok::<(), apcd::Error>(())
//! ```

mod demos;
mod kernels;
mod model;
mod natural;
mod policy;
mod simulation;
mod vanilla;

pub use demos::SymbolDemonstrations;
pub use model::{DiscreteModel, DiscreteParams, SUM_TOLERANCE};
pub use natural::{natural, NaturalSolution};
pub use policy::{ImpossibleStates, StateMarginals, TabularPolicy, ValueTables};
pub use simulation::{run_rng, sample_demonstrations, simulate, simulate_runs, Trajectory};
pub use vanilla::{vanilla, vanilla_component, VanillaComponent, VanillaSolution};
