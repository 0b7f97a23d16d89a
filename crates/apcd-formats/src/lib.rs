//! # apcd-formats — the files of apcd
//!
//! Reading and writing the files of docs/derivation.md §6 for the [`apcd`] library (which never opens a
//! file itself), in one module per model kind:
//!
//! - [`linear`]: linear-Gaussian models, demonstrations of real-valued features (JSON,
//!   `.npy`, CSV), N-APCD and V-APCD policies (JSON or `.npz`), rollouts;
//! - [`discrete`]: tabular models, demonstrations of symbols (JSON, CSV), discrete
//!   policies (JSON or `.npz`);
//!
//! and, for both: [`read_model`] / [`parse_model`] → [`Model`], dispatched on the model
//! file's optional `"kind"` (`"linear_gaussian"`, the default, or `"discrete"`);
//! [`DemoFormat`], a demonstration file's format by its extension; [`write_atomic`], a
//! file is either written completely or not at all; [`write_rollout_blocks`], the arrays
//! of a rollout written block of runs by block of runs (bounded memory).
//!
//! Every error is a [`FormatError`] whose message is one line naming the file, the field
//! and the step (or the CSV line), e.g.
//! `model.json: transition.F at step 3: expected 4x6, found 4x5`.
//!
//! ```
//! use std::path::Path;
//! use apcd_formats::linear::{parse_feature_table, PolicyFile};
//! use apcd_formats::{parse_model, DemoFormat, Model};
//!
//! let model = parse_model(br#"{
//!     "horizon": 2, "state_dim": 1, "action_dim": 1, "feature_dim": 1,
//!     "initial": {"mean": [0], "cov": [[1]]},
//!     "transition": {"F": [[1, 1]], "Q": [[0.01]]},
//!     "prior": {"S": [[1]]},
//!     "emission": {"G": [[1, 0]], "R": [[0.1]]}
//! }"#, Path::new("model.json"))?;
//! let Model::LinearGaussian(model) = model else { unreachable!() };
//! let table = parse_feature_table(
//!     b"sequence,step,z0\n0,0,0\n0,1,\n0,2,2\n",
//!     DemoFormat::Csv,
//!     Path::new("demos.csv"),
//!     None,
//! )?;
//! let demos = table.to_demonstrations().unwrap();
//! let sol = apcd::linear::natural(&model, &demos).unwrap();
//! let json = PolicyFile::natural(&sol)?.to_json();
//! assert!(json.starts_with(r#"{"method":"natural","horizon":2,"state_dim":1,"action_dim":1,"steps":["#));
//!
//! let err = parse_model(b"{\"horizon\": 2}", Path::new("model.json")).unwrap_err();
//! assert_eq!(err.to_string(), "model.json: state_dim: missing required field");
//! # Ok::<(), apcd_formats::FormatError>(())
//! ```
#![warn(missing_docs)]

mod atomic;
mod blocks;
pub mod discrete;
mod error;
mod fields;
mod io;
mod json;
pub mod limits;
pub mod linear;
#[cfg(test)]
mod message_tests;
mod model;
pub mod nonlinear;
mod npy;
mod npz;
mod paths;
mod policy_kind;
mod sequences;
pub mod urdf;

pub use atomic::{
    exit_removing_temp_files, remove_pending_temp_files, write_atomic, write_atomic_with,
};
pub use blocks::{write_rollout_blocks, RolloutBlock, RolloutSpec};
pub use error::{FormatError, Location, Result};
pub use model::{
    encode_model, model_kinds, parse_model, read_model, Model, KIND_DISCRETE, KIND_LINEAR_GAUSSIAN,
};
pub use npy::NpyElement;
pub use paths::write_paths_npz;
pub use sequences::DemoFormat;
