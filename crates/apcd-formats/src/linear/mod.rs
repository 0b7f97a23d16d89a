//! The files of the linear-Gaussian kind: models, demonstrations of real-valued features,
//! policies and rollouts.
//!
//! - **models** (JSON, `"kind": "linear_gaussian"` or no `"kind"`): [`read_model`],
//!   [`encode_model`], [`write_model`] (any kind: [`crate::read_model`]);
//! - **demonstrations**, by file extension ([`DemoFormat`]): JSON
//!   `{"sequences": [[row_0, …, row_T], …]}` with `null` for missing, `.npy` float64 or
//!   float32 of shape `(N, T+1, p)` with NaN for missing, CSV with header
//!   `sequence,step,z0,…` and empty fields for missing; [`read_demonstrations_for`],
//!   [`read_feature_table`], [`encode_demonstrations`], [`write_demonstrations`];
//! - **policies** (JSON or `.npz`, by extension): [`PolicyFile`] from an N-APCD or V-APCD
//!   solution, [`write_policy`], [`read_policy`], and back into the library's policies
//!   for a model with [`PolicyFile::to_policy`] / [`read_policy_for`];
//! - **rollouts** (`.npz` or a directory of `.npy` files): [`write_rollout`],
//!   [`read_rollout`].

mod cov_scale;
mod demos;
pub(crate) mod model;
pub(crate) mod policy;
mod policy_arrays;
pub(crate) mod policy_read;
pub use policy_read::{peek_policy_file, PolicyPeek};
mod rollout;

pub use crate::sequences::DemoFormat;
pub use cov_scale::COV_SCALE_FIELD;
pub use demos::{
    encode_demonstrations, encode_feature_table, parse_feature_table, read_demonstrations,
    read_demonstrations_for, read_feature_table, write_demonstrations, DemoShape, FeatureTable,
};
pub(crate) use model::linear_gaussian_params;
pub use model::{encode_model, read_model, write_model};
pub use policy::{
    is_npz, parse_policy, read_policy, read_policy_bytes_for, read_policy_bytes_parts,
    read_policy_for, read_policy_parts, read_policy_parts_for, write_policy, LoadedPolicy,
    NaturalPolicyFile, NaturalStep, PolicyFile, PolicyParts, VanillaComponentFile,
    VanillaPolicyFile, VanillaStep,
};
pub use policy_arrays::{ComponentSlots, PolicyArrays, PolicyMethod};
pub use rollout::{
    encode_npy, encode_rollout_npz, read_rollout, write_rollout, write_rollout_arrays,
    RolloutArray, RolloutArrays, RolloutLayout, ROLLOUT_ARRAYS,
};
