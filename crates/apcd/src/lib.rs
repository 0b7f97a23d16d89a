//! # apcd — a posteriori control distributions
//!
//! Imitation learning from **partial observations**: a student that knows its own dynamics
//! and what features its states and actions produce learns a time-varying stochastic
//! policy `π_t(u|x)` from demonstrations that contain features only (no states, no
//! actions). Two methods (T. Lefebvre, *Information-theoretic policy learning from partial
//! observations with fully informed decision makers*, 2022):
//!
//! - the **vanilla** APCD (V-APCD): Bayesian conditioning,
//!   `π*_t(u|x) = p(u_t | x_t, Z)`, a mixture over demonstrations for several of them
//!   ([`linear::vanilla`]);
//! - the **natural** APCD (N-APCD): the entropy-regularised control problem whose cost is
//!   the features' negative log-likelihood, `π•_t = ρ_t exp(V•_t − Q•_t)`
//!   ([`linear::natural`]).
//!
//! Both are exact for linear-Gaussian models ([`linear`]). The library is math on
//! in-memory values: it never opens a file (see the `apcd-formats` crate and the `apcd`
//! command for that).
//!
//! ```
//! use apcd::linear::{natural, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition};
//! use apcd::{Demonstrations, Policy, Steps};
//! use nalgebra::{dmatrix, dvector};
//!
//! // A 1-D mass x = (position, velocity) pushed by a force u; only the position is recorded.
//! let dt = 0.1;
//! let model = LinearGaussianModel::new(LinearGaussianParams {
//!     horizon: 20, state_dim: 2, action_dim: 1, feature_dim: 1,
//!     initial: InitialState { mean: dvector![0.0, 0.0], cov: dmatrix![0.01, 0.0; 0.0, 0.01] },
//!     transition: Transition {
//!         matrix: Steps::Constant(dmatrix![1.0, dt, 0.5 * dt * dt; 0.0, 1.0, dt]),
//!         offset: Steps::Constant(dvector![0.0, 0.0]),
//!         cov: Steps::Constant(dmatrix![1e-4, 0.0; 0.0, 1e-3]),
//!     },
//!     prior: Prior {
//!         gain: Steps::Constant(dmatrix![0.0, 0.0]),
//!         offset: Steps::Constant(dvector![0.0]),
//!         cov: Steps::Constant(dmatrix![100.0]),
//!     },
//!     emission: Emission {
//!         matrix: Steps::Constant(dmatrix![1.0, 0.0, 0.0]),
//!         offset: Steps::Constant(dvector![0.0]),
//!         cov: Steps::Constant(dmatrix![0.01]),
//!     },
//! })?;
//! // One demonstration: the position ramps from 0 to 1.
//! let rows = (0..=20).map(|t| vec![Some(t as f64 / 20.0)]).collect();
//! let demos = Demonstrations::new(1, vec![rows])?;
//! let sol = natural(&model, &demos)?;
//! let u0 = sol.policy.action(0, &dvector![0.0, 0.0]);
//! assert!(u0[0] > 0.0); // accelerate towards the demonstrated path
//! # Ok::<(), apcd::Error>(())
//! ```
#![warn(missing_docs)]

mod demos;
pub mod discrete;
mod error;
pub mod evaluation;
mod linalg;
pub mod linear;
pub mod lqr;
pub mod nonlinear;
mod policy;
mod steps;

pub use demos::Demonstrations;
pub use error::{Error, Result, Step};
pub use policy::{log_sum_exp, Policy};
pub use steps::Steps;
