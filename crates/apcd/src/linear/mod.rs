//! Exact APCDs for linear-Gaussian models (docs/derivation.md §3).
//!
//! With linear-Gaussian dynamics, prior and emission, every APCD step is linear-Gaussian:
//! `π_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)`, and `Q_t`, `V_t` are quadratics. The entry
//! points are [`natural`] (N-APCD) and [`vanilla`] (V-APCD).

mod backward;
pub(crate) mod dims;
mod emission;
pub(crate) mod kernels;
mod model;
mod natural;
mod policy;
mod simulate;
mod solve;
mod square_root;
mod typed;
mod vanilla;

/// The demonstrations the linear-Gaussian APCDs learn from (also at the crate root, since the
/// nonlinear models use them too); the discrete counterpart is
/// [`crate::discrete::SymbolDemonstrations`].
pub use crate::demos::Demonstrations;
pub use model::{
    Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition,
};
pub use natural::{natural, NaturalSolution};
pub use policy::{
    check_cov_scale, scale_mixture_cov, scale_policy_cov, Gaussian, LinearGaussianPolicy,
    LinearGaussianStep, Marginals, MixturePolicy, PreparedComponent, Quadratic, ValueFunctions,
    VanillaComponent, COV_SCALE,
};
pub(crate) use simulate::check_inputs as check_simulation_inputs;
pub use simulate::{
    simulate, tracking_costs, ActionDraws, ActionMode, BatchPolicy, Noise, PerColumn, Rollout,
    RunShape, Simulator,
};
pub use vanilla::{
    vanilla, vanilla_component, vanilla_component_square_root, vanilla_component_standard,
    VanillaSolution, CANCELLATION_LIMIT,
};

#[cfg(test)]
mod fixed_vs_dyn;
