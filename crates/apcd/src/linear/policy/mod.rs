//! Linear-Gaussian policies ([`LinearGaussianPolicy`]), the V-APCD mixture
//! ([`MixturePolicy`]) and the contiguous per-step storage of value functions and
//! marginals.

mod gaussian;
mod index;
mod mixture;
mod scaled;
mod storage;

pub use gaussian::{LinearGaussianPolicy, LinearGaussianStep};
pub use mixture::{MixturePolicy, PreparedComponent, VanillaComponent};
pub use scaled::{check_cov_scale, scale_mixture_cov, scale_policy_cov, COV_SCALE};
pub use storage::{Gaussian, Marginals, Quadratic, ValueFunctions};
