//! Held-out scores of a policy acting in a nonlinear model (docs/nonlinear.md §9.10): the
//! same report as for a linear-Gaussian model ([`super::DemoScore`]), with each number
//! computed for the nonlinear closed loop.
//!
//! - [`particle`]: a bootstrap particle-filter estimate of `log p(Z; π)` in the nonlinear
//!   closed loop, with its standard error (for natural and vanilla policies alike: no
//!   filter is exact here);
//! - [`start`]: the MAP of `(x_0, u_0)` given `z_0` by Gauss–Newton (iterated extended
//!   Kalman update), the start of `rmse_from_start`;
//! - [`scores`]: noise-free closed loops through `f_t`, their features `h_t`, and the
//!   scores of every demonstration;
//! - [`cv`]: cross-validation (learn on the other folds by iterated linearisation, score
//!   the held-out fold).

pub mod cv;
pub mod particle;
pub mod scores;
pub mod start;

pub use cv::{cross_validate_nonlinear, NonlinearHeldOut};
pub use particle::nonlinear_particle_log_likelihood;
pub use scores::{
    evaluate_nonlinear, evaluate_nonlinear_with_progress, nonlinear_closed_loop,
    nonlinear_feature_path, StatesActions,
};
pub use start::initial_state_map;
