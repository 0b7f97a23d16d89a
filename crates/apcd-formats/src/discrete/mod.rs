//! The files of the discrete (tabular) kind: models, demonstrations of symbols, policies.
//!
//! **Model** (JSON), dispatched from [`crate::read_model`] on `"kind": "discrete"`:
//!
//! ```text
//! {"kind": "discrete", "horizon": T, "states": X, "actions": U, "features": Z,
//!  "initial":    [X],                 p(x_0)
//!  "transition": [X][U][X'],          τ_t(x'|x,u),  or {"per_step": [… T entries]}
//!  "prior":      [X][U],              ρ_t(u|x),     or {"per_step": [… T+1 entries]}
//!  "emission":   [X][U][Z]}           ε_t(z|x,u),   or {"per_step": [… T+1 entries]}
//! ```
//!
//! plus an optional `"description"` string. Every distribution must be non-negative and
//! sum to 1 within [`apcd::discrete::SUM_TOLERANCE`]; zeros are allowed.
//!
//! **Demonstrations**: JSON `{"sequences": [[z_0, …, z_T], …]}` with integer symbols and
//! `null` for a missing step, or CSV with header `sequence,step,z`, one line per step, an
//! empty `z` for a missing step.
//!
//! **Policy** (JSON, written by `apcd learn`), see [`PolicyFile`].

mod demos;
mod model;
mod policy;

pub use crate::sequences::DemoFormat;
pub use demos::{
    encode_demonstrations, parse_demonstrations, read_demonstrations, read_demonstrations_for,
    write_demonstrations, SymbolShape,
};
pub(crate) use model::{discrete_model, tensor_location};
pub use model::{encode_model, read_model, write_model};
pub use policy::{
    parse_policy, read_policy, read_policy_for, write_policy, ComponentFile, ComponentStep, Kind,
    NaturalFile, PolicyFile, Step, VanillaFile,
};

/// A small valid discrete model for the unit tests of this module's files.
#[cfg(test)]
mod fixtures {
    use std::path::Path;

    use apcd::discrete::DiscreteModel;

    use crate::{parse_model, Model, Result};

    /// A valid discrete model: X = 2, U = 2, Z = 2, T = 2.
    pub(super) fn text() -> String {
        r#"{
          "kind": "discrete", "horizon": 2, "states": 2, "actions": 2, "features": 2,
          "initial": [1, 0],
          "transition": [[[1, 0], [0.25, 0.75]], [[0, 1], [0.75, 0.25]]],
          "prior": {"per_step": [[[0.5, 0.5], [0.5, 0.5]], [[0.5, 0.5], [0.5, 0.5]], [[0.9, 0.1], [0.1, 0.9]]]},
          "emission": [[[0.9, 0.1], [0.9, 0.1]], [[0.2, 0.8], [0.2, 0.8]]]
        }"#
        .to_string()
    }

    pub(super) fn parse(s: &str) -> Result<DiscreteModel> {
        match parse_model(s.as_bytes(), Path::new("m.json"))? {
            Model::Discrete(m) => Ok(m),
            other => panic!("not discrete: {}", other.kind()),
        }
    }

    pub(super) fn err(s: &str) -> String {
        parse(s).unwrap_err().to_string()
    }
}
