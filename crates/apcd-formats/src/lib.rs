//! # apcd-formats — the files of apcd
//!
//! Reading and writing the files of SPEC §6 for the [`apcd`] library (which never opens a
//! file itself):
//!
//! - **models** (JSON): [`read_model`] → [`Model`], dispatched on an optional `"kind"`
//!   (`"linear_gaussian"`, the default, or `"discrete"`: tabular models, see
//!   [`read_discrete_model`]); [`encode_model`], [`write_model`],
//!   [`encode_discrete_model`], [`write_discrete_model`];
//! - **demonstrations**, by file extension ([`DemoFormat`]): JSON
//!   `{"sequences": [[row_0, …, row_T], …]}` with `null` for missing, `.npy` float64 or
//!   float32 of shape `(N, T+1, p)` with NaN for missing, CSV with header
//!   `sequence,step,z0,…` and empty fields for missing; [`read_demonstrations_for`],
//!   [`read_feature_table`], [`encode_demonstrations`], [`write_demonstrations`];
//! - **demonstrations of symbols** (discrete kind): JSON `{"sequences": [[z_0, …], …]}`
//!   with `null` for missing, CSV `sequence,step,z`; [`read_symbol_demonstrations_for`],
//!   [`encode_symbol_demonstrations`]; discrete policies: [`DiscretePolicyFile`];
//! - **policies** (JSON): [`PolicyFile`] from an N-APCD or V-APCD solution,
//!   [`write_policy`], [`read_policy`], and back into the library's policies for a model
//!   with [`PolicyFile::to_policy`] / [`read_policy_for`];
//! - **rollouts** (`.npz` or a directory of `.npy` files): [`write_rollout`],
//!   [`read_rollout`];
//! - [`write_atomic`]: a file is either written completely or not at all.
//!
//! Every error is a [`FormatError`] whose message is one line naming the file, the field
//! and the step (or the CSV line), e.g.
//! `model.json: transition.F at step 3: expected 4x6, found 4x5`.
//!
//! ```
//! use std::path::Path;
//! use apcd_formats::{parse_feature_table, parse_model, DemoFormat, Model, PolicyFile};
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
mod demos;
mod discrete;
mod error;
mod fields;
mod json;
mod model;
mod nonlinear;
mod policy;
mod rollout;
mod sequences;

pub use atomic::{write_atomic, write_atomic_with};
pub use demos::{
    encode_demonstrations, encode_feature_table, parse_feature_table, read_demonstrations,
    read_demonstrations_for, read_feature_table, write_demonstrations, DemoFormat, DemoShape,
    FeatureTable,
};
pub use discrete::{
    encode_discrete_model, encode_symbol_demonstrations, parse_discrete_policy,
    parse_symbol_demonstrations, read_discrete_model, read_discrete_policy,
    read_symbol_demonstrations, read_symbol_demonstrations_for, write_discrete_model,
    write_discrete_policy, write_symbol_demonstrations, DiscreteComponentFile,
    DiscreteComponentStep, DiscreteKind, DiscreteNaturalFile, DiscretePolicyFile, DiscreteStep,
    DiscreteVanillaFile, SymbolShape,
};
pub use error::{FormatError, Location, Result};
pub use model::{
    encode_model, parse_model, read_linear_gaussian_model, read_model, write_model, Model,
    KIND_DISCRETE, KIND_LINEAR_GAUSSIAN,
};
pub use nonlinear::{
    encode_nonlinear_natural, encode_nonlinear_vanilla, parse_nonlinear_model,
    read_nonlinear_model, KIND_PENDULUM, KIND_PLANAR_ARM,
};
pub use policy::{
    parse_policy, read_policy, read_policy_for, write_policy, LoadedPolicy, NaturalPolicyFile,
    NaturalStep, PolicyFile, VanillaComponentFile, VanillaPolicyFile, VanillaStep,
};
pub use rollout::{
    encode_npy, encode_rollout_npz, read_rollout, write_rollout, RolloutArrays, RolloutLayout,
    ROLLOUT_ARRAYS,
};
