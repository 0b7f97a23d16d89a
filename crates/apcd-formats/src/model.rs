//! Model files (docs/derivation.md §6): JSON, dispatched on an optional `"kind"` field to the readers
//! of [`crate::linear`], [`crate::discrete`] and [`crate::nonlinear`] — the one place a
//! model kind is recognised (the command line and Python read and write every model
//! through [`read_model`] and [`encode_model`]).

use std::path::Path;

use apcd::discrete::DiscreteModel;
use apcd::linear::LinearGaussianModel;
use apcd::nonlinear::NonlinearModel;

use crate::error::{FormatError, Location, Result};
use crate::fields::{location_of_path, Obj};
use crate::json::{self, Json};
use crate::nonlinear::{Nonlinear, NONLINEAR_KINDS};

/// The `"kind"` of a linear-Gaussian model (also the default when `"kind"` is absent).
pub const KIND_LINEAR_GAUSSIAN: &str = "linear_gaussian";
/// The `"kind"` of a discrete (tabular) model (see [`crate::discrete::read_model`]).
pub const KIND_DISCRETE: &str = "discrete";

/// The fields whose values are vectors (a single index into them is an entry, not a row).
const VECTOR_FIELDS: &[&str] = &[
    "initial.mean",
    "transition.f",
    "prior.k",
    "emission.g",
    "links",
    "base",
];

/// A model read from a file: one variant per model kind.
#[derive(Debug, Clone)]
#[non_exhaustive]
// A model is read once per command; boxing the linear-Gaussian variant would only change
// every `match` on it.
#[allow(clippy::large_enum_variant)]
pub enum Model {
    /// `"kind": "linear_gaussian"` (or no `"kind"`): docs/derivation.md §3.
    LinearGaussian(LinearGaussianModel),
    /// `"kind": "discrete"`: finite state, action and feature spaces.
    Discrete(DiscreteModel),
    /// A nonlinear kind (`"planar_arm"`, `"pendulum"`): docs/nonlinear.md §9.
    Nonlinear(Nonlinear),
}

impl Model {
    /// The model's `"kind"` as written in a model file.
    pub fn kind(&self) -> &'static str {
        match self {
            Model::LinearGaussian(_) => KIND_LINEAR_GAUSSIAN,
            Model::Discrete(_) => KIND_DISCRETE,
            Model::Nonlinear(m) => m.kind.name(),
        }
    }

    /// The library's nonlinear model, for a nonlinear kind.
    pub fn as_nonlinear(&self) -> Option<&NonlinearModel> {
        match self {
            Model::Nonlinear(m) => Some(&m.model),
            _ => None,
        }
    }

    /// `T`, the number of transitions.
    pub fn horizon(&self) -> usize {
        match self {
            Model::LinearGaussian(m) => m.horizon(),
            Model::Discrete(m) => m.horizon(),
            Model::Nonlinear(m) => m.model.horizon(),
        }
    }

    /// `p`, the number of features per step (1 for a discrete model: one symbol per step).
    pub fn feature_dim(&self) -> usize {
        match self {
            Model::LinearGaussian(m) => m.feature_dim(),
            Model::Discrete(_) => 1,
            Model::Nonlinear(m) => m.model.feature_dim(),
        }
    }
}

/// Every model kind [`read_model`] accepts, in the order messages list them.
pub fn model_kinds() -> Vec<&'static str> {
    let mut kinds = vec![KIND_LINEAR_GAUSSIAN, KIND_DISCRETE];
    kinds.extend(NONLINEAR_KINDS);
    kinds
}

/// Encodes `model` as its model file, whatever its kind (docs/derivation.md §6,
/// docs/nonlinear.md §9.5), with an optional top-level `"description"`; reading the text
/// back with [`parse_model`] gives the same model bit for bit.
pub fn encode_model(model: &Model, description: Option<&str>) -> String {
    match model {
        Model::LinearGaussian(m) => crate::linear::encode_model(m.params(), description),
        Model::Discrete(m) => crate::discrete::encode_model(m.params(), description),
        Model::Nonlinear(m) => crate::nonlinear::encode_nonlinear_model(m, description),
    }
}

/// Reads a model file (docs/derivation.md §6) and validates the model.
///
/// The optional top-level `"kind"` selects the model kind: absent or
/// `"linear_gaussian"` for a linear-Gaussian model, `"discrete"` for a discrete one (see
/// [`crate::discrete::read_model`] for its fields), `"planar_arm"` or `"pendulum"` for a
/// nonlinear one (docs/nonlinear.md §9.5). Besides the fields of docs/derivation.md §6 a model may carry a
/// top-level `"description"` string; any other unknown field is an error (a misspelt
/// optional field would otherwise silently be zero).
///
/// # Errors
/// An unreadable file ([`FormatError::Read`]), invalid JSON ([`FormatError::Json`], naming
/// the field being read, also for numbers too large for `f64`), a missing, unknown or
/// mistyped field or a ragged matrix ([`FormatError::Invalid`]), a model the library
/// rejects ([`FormatError::Model`]: wrong shape or step count, a covariance that is not
/// symmetric positive (semi)definite, …). Every message names the file, the field and the
/// step, e.g. `model.json: transition.F at step 3: expected 4x6, found 4x5`.
pub fn read_model(path: &Path) -> Result<Model> {
    let bytes = crate::io::read_file(path)?;
    parse_model(&bytes, path)
}

/// Parses the contents of a model file; `path` is only used in error messages.
pub fn parse_model(bytes: &[u8], path: &Path) -> Result<Model> {
    let root = json::parse(bytes).map_err(|e| FormatError::Json {
        path: path.to_path_buf(),
        location: crate::discrete::tensor_location(&e.path)
            .unwrap_or_else(|| location_of_path(&e.path, VECTOR_FIELDS)),
        message: e.message,
    })?;
    let obj = Obj::new(&root, "", path)?;
    let kind = match obj.get("kind") {
        None => KIND_LINEAR_GAUSSIAN,
        Some(Json::String(s)) => s.as_str(),
        Some(other) => {
            return Err(FormatError::invalid(
                path,
                Location::field("kind"),
                format!("expected a string, found {}", other.describe()),
            ))
        }
    };
    match kind {
        KIND_LINEAR_GAUSSIAN => {
            let params = crate::linear::linear_gaussian_params(&obj, path)?;
            LinearGaussianModel::new(params)
                .map(Model::LinearGaussian)
                .map_err(|source| FormatError::Model {
                    path: path.to_path_buf(),
                    source,
                })
        }
        KIND_DISCRETE => crate::discrete::discrete_model(&obj, path).map(Model::Discrete),
        k if NONLINEAR_KINDS.contains(&k) => {
            crate::nonlinear::parse_nonlinear(&obj, k, path).map(Model::Nonlinear)
        }
        other => Err(FormatError::invalid(
            path,
            Location::field("kind"),
            format!(
                "unknown model kind {} (expected one of {})",
                crate::error::quoted(other),
                model_kinds()
                    .iter()
                    .map(|k| format!("\"{k}\""))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )),
    }
}
