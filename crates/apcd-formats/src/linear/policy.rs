//! Policy files (docs/derivation.md §6), as written by `apcd learn`.

use std::path::Path;

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use serde::{Deserialize, Serialize};

use apcd::linear::{
    Gaussian, LinearGaussianModel, LinearGaussianPolicy, LinearGaussianStep, Marginals,
    MixturePolicy, NaturalSolution, Quadratic, ValueFunctions, VanillaComponent, VanillaSolution,
};

use super::policy_arrays::PolicyArrays;
use super::policy_read::{read_bytes, read_path, Target};
use crate::atomic::write_atomic_with;
use crate::error::{FormatError, Location, Result};
use crate::policy_kind::{self, Context, Reader};

/// A policy file: `{"method": "natural", …}` or `{"method": "vanilla", …}` (docs/derivation.md §6).
///
/// Serializing gives exactly the layout of docs/derivation.md §6, keys in that order:
///
/// ```text
/// {"method": "natural", "horizon": T, "state_dim": n, "action_dim": m,
///  "steps": [{"gain", "offset", "cov", "value_hessian", "value_gradient"}, … T+1]}
/// {"method": "vanilla", "horizon": T, "state_dim": n, "action_dim": m,
///  "components": [{"log_likelihood": x,
///                  "steps": [{"gain", "offset", "cov", "state_mean", "state_cov",
///                             "value_hessian", "value_gradient"}, … T+1]}, … N]}
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "lowercase")]
pub enum PolicyFile {
    /// The N-APCD.
    Natural(NaturalPolicyFile),
    /// The V-APCD, one component per demonstration.
    Vanilla(VanillaPolicyFile),
}

/// The N-APCD policy `π•_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)` and its value `V•_t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NaturalPolicyFile {
    /// `T`.
    pub horizon: usize,
    /// `n`.
    pub state_dim: usize,
    /// `m`.
    pub action_dim: usize,
    /// `c`, the factor on every `Σ*_t` a reader applies (docs/derivation.md §8.6; absent:
    /// 1, as files written before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cov_scale: Option<f64>,
    /// Steps `t = 0..=T`.
    pub steps: Vec<NaturalStep>,
}

/// One step of an N-APCD policy file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NaturalStep {
    /// `K*_t` (`m × n`, rows).
    pub gain: Vec<Vec<f64>>,
    /// `k*_t` (length `m`).
    pub offset: Vec<f64>,
    /// `Σ*_t` (`m × m`).
    pub cov: Vec<Vec<f64>>,
    /// `V2` at step `t` (`n × n`).
    pub value_hessian: Vec<Vec<f64>>,
    /// `V1` at step `t` (length `n`).
    pub value_gradient: Vec<f64>,
}

/// The V-APCD mixture: one component per demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VanillaPolicyFile {
    /// `T`.
    pub horizon: usize,
    /// `n`.
    pub state_dim: usize,
    /// `m`.
    pub action_dim: usize,
    /// `c`, the factor on every `Σ*_t` a reader applies (docs/derivation.md §8.6; absent:
    /// 1, as files written before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cov_scale: Option<f64>,
    /// Components `n = 0..N-1`, in the order of the demonstrations.
    pub components: Vec<VanillaComponentFile>,
}

/// One V-APCD component: the policy conditioned on one demonstration `Z^n`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VanillaComponentFile {
    /// `log p(Z^n)` under the prior closed loop.
    pub log_likelihood: f64,
    /// Steps `t = 0..=T`.
    pub steps: Vec<VanillaStep>,
}

/// One step of a V-APCD component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VanillaStep {
    /// `K*_t` (`m × n`).
    pub gain: Vec<Vec<f64>>,
    /// `k*_t` (length `m`).
    pub offset: Vec<f64>,
    /// `Σ*_t` (`m × m`).
    pub cov: Vec<Vec<f64>>,
    /// `μ_t`, the mean of the smoothing marginal `p(x_t | Z^n)` (length `n`).
    pub state_mean: Vec<f64>,
    /// `C_t`, its covariance (`n × n`).
    pub state_cov: Vec<Vec<f64>>,
    /// `V2` at step `t` (`n × n`).
    pub value_hessian: Vec<Vec<f64>>,
    /// `V1` at step `t` (length `n`).
    pub value_gradient: Vec<f64>,
}

impl PolicyFile {
    /// The file of an N-APCD solution.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] if the solution holds a NaN or an infinity.
    pub fn natural(sol: &NaturalSolution) -> Result<Self> {
        Ok(PolicyArrays::natural(sol)?.to_file())
    }

    /// The file of a V-APCD solution: per component the policy, the smoothing marginals
    /// (`state_mean`, `state_cov`), the value and `log_likelihood`.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] if the solution holds a NaN or an infinity.
    pub fn vanilla(sol: &VanillaSolution) -> Result<Self> {
        Ok(PolicyArrays::vanilla(sol)?.to_file())
    }

    /// `"natural"` or `"vanilla"`.
    pub fn method(&self) -> &'static str {
        match self {
            PolicyFile::Natural(_) => "natural",
            PolicyFile::Vanilla(_) => "vanilla",
        }
    }

    /// `T`.
    pub fn horizon(&self) -> usize {
        match self {
            PolicyFile::Natural(p) => p.horizon,
            PolicyFile::Vanilla(p) => p.horizon,
        }
    }

    /// The policy as compact JSON on one line, ending with a newline. Numbers are written
    /// as the shortest decimals that read back exactly.
    pub fn to_json(&self) -> String {
        crate::io::json_line(self)
    }
}

/// Parses a policy file (its structure and types; matrix shapes are not checked). As
/// model and demonstration files, a policy file has exactly the fields of its layout: an
/// unknown field (a misspelling, a field of another kind of file) is an error naming it.
///
/// # Errors
/// [`FormatError::Json`] with the parser's line and column.
pub fn parse_policy(bytes: &[u8], path: &Path) -> Result<PolicyFile> {
    parse_policy_in(bytes, path, Context::File)
}

/// [`parse_policy`]; a file of another kind (discrete, a nonlinear model's) or whose
/// method disagrees with its layout is refused saying so, in `context`.
fn parse_policy_in(bytes: &[u8], path: &Path, context: Context) -> Result<PolicyFile> {
    crate::io::from_json(bytes, path).map_err(|e| {
        policy_kind::diagnose(bytes, path, Reader::LinearGaussian, context).unwrap_or(e)
    })
}

/// Reads a policy file: a `.npz` archive by its extension ([`PolicyArrays::from_npz`]),
/// JSON otherwise ([`parse_policy`]).
///
/// # Errors
/// [`FormatError::Read`], [`FormatError::Json`], [`FormatError::Invalid`] for a
/// malformed `.npz` file or a policy file of another kind (`"kind": "discrete"`, a
/// nonlinear model's), named as such.
pub fn read_policy(path: &Path) -> Result<PolicyFile> {
    read_policy_in(path, Context::File)
}

/// [`read_policy`], with messages in `context`.
pub(crate) fn read_policy_in(path: &Path, context: Context) -> Result<PolicyFile> {
    let bytes = crate::io::read_file(path)?;
    if is_npz(path) {
        Ok(PolicyArrays::from_npz(&bytes, path)?.to_file())
    } else {
        parse_policy_in(&bytes, path, context)
    }
}

/// Whether a policy file is a `.npz` archive (by its extension, in any case) rather
/// than JSON.
pub fn is_npz(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npz"))
}

/// A policy file read back into the library's policies ([`PolicyFile::to_policy`]).
#[derive(Debug, Clone)]
pub enum LoadedPolicy {
    /// An N-APCD file: `π•_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)`.
    Natural(LinearGaussianPolicy),
    /// A V-APCD file: the mixture of its components.
    Vanilla(MixturePolicy),
}

impl LoadedPolicy {
    /// `"natural"` or `"vanilla"`.
    pub fn method(&self) -> &'static str {
        match self {
            LoadedPolicy::Natural(_) => "natural",
            LoadedPolicy::Vanilla(_) => "vanilla",
        }
    }

    /// The number of mixture components (1 for a natural policy).
    pub fn components(&self) -> usize {
        match self {
            LoadedPolicy::Natural(_) => 1,
            LoadedPolicy::Vanilla(m) => m.components().len(),
        }
    }
}

/// Relative tolerance for the symmetry of covariances read back (as for model files).
pub(super) const SYMMETRY_RTOL: f64 = 1e-9;

/// Reads the fields of one component (or of a natural policy) back, with errors naming
/// the field, the step and the component. This is the one validation of a policy file,
/// JSON or `.npz` ([`PolicyFile::to_policy`]): shapes against the model, finite numbers
/// (a `.npz` array can hold NaN or infinity, JSON cannot), symmetric positive definite
/// `cov`, symmetric positive semidefinite `state_cov`.
pub(super) struct Back<'a> {
    pub(super) path: &'a Path,
    /// The vanilla component, `None` for a natural policy.
    pub(super) component: Option<usize>,
    /// Whether the file is a `.npz` archive: fields are then named by their array
    /// (`gain at step 2, component 1`), in JSON by their path (`components[1].gain at
    /// step 2`).
    pub(super) npz: bool,
    pub(super) n: usize,
    pub(super) m: usize,
}

/// The first entry of `values` that is not a finite number, with its index.
fn first_non_finite(values: impl IntoIterator<Item = f64>) -> Option<(usize, f64)> {
    values.into_iter().enumerate().find(|(_, x)| !x.is_finite())
}

impl Back<'_> {
    pub(super) fn err(
        &self,
        field: &str,
        step: Option<usize>,
        message: impl Into<String>,
    ) -> FormatError {
        let location = match (self.component, self.npz) {
            (Some(c), true) => Location::Field {
                field: field.to_string(),
                step,
                detail: Some(format!("component {c}")),
            },
            (Some(c), false) => Location::Field {
                field: format!("components[{c}].{field}"),
                step,
                detail: None,
            },
            (None, _) => Location::Field {
                field: field.to_string(),
                step,
                detail: None,
            },
        };
        FormatError::invalid(self.path, location, message)
    }

    /// Refuses a NaN or an infinity in a field, naming the entry (`at` gives its position
    /// from its index).
    fn finite(
        &self,
        field: &str,
        t: Option<usize>,
        values: impl IntoIterator<Item = f64>,
        at: impl Fn(usize) -> String,
    ) -> Result<()> {
        match first_non_finite(values) {
            None => Ok(()),
            Some((i, x)) => {
                Err(self.err(field, t, format!("not a finite number ({x:?}{})", at(i))))
            }
        }
    }

    /// `log p(Z^n)` of a vanilla component: a finite number.
    fn log_likelihood(&self, x: f64) -> Result<()> {
        self.finite("log_likelihood", None, [x], |_| String::new())
    }

    fn matrix(
        &self,
        field: &str,
        t: usize,
        rows: &[Vec<f64>],
        shape: (usize, usize),
        dims: &str,
    ) -> Result<DMatrix<f64>> {
        let (r, c) = shape;
        let found_cols = rows.first().map_or(0, Vec::len);
        if let Some(i) = rows.iter().position(|row| row.len() != found_cols) {
            return Err(self.err(
                field,
                Some(t),
                format!(
                    "ragged matrix: row {i} has {} entries, row 0 has {found_cols}",
                    rows[i].len()
                ),
            ));
        }
        if rows.len() != r || found_cols != c {
            return Err(self.err(
                field,
                Some(t),
                format!(
                    "expected {r}x{c} ({dims} of the model), found {}x{found_cols}",
                    rows.len()
                ),
            ));
        }
        let flat: Vec<f64> = rows.iter().flatten().copied().collect();
        self.finite(field, Some(t), flat.iter().copied(), |i| {
            format!(" at row {}, column {}", i / c, i % c)
        })?;
        Ok(DMatrix::from_row_slice(r, c, &flat))
    }

    fn vector(
        &self,
        field: &str,
        t: usize,
        v: &[f64],
        len: usize,
        dim: &str,
    ) -> Result<DVector<f64>> {
        if v.len() != len {
            return Err(self.err(
                field,
                Some(t),
                format!(
                    "expected {len} entries ({dim} of the model), found {}",
                    v.len()
                ),
            ));
        }
        self.finite(field, Some(t), v.iter().copied(), |i| {
            format!(" at entry {i}")
        })?;
        Ok(DVector::from_column_slice(v))
    }

    fn symmetric(&self, field: &str, t: usize, a: &DMatrix<f64>) -> Result<()> {
        let scale = a.amax().max(1.0);
        for i in 0..a.nrows() {
            for j in 0..i {
                let d = (a[(i, j)] - a[(j, i)]).abs();
                if d > SYMMETRY_RTOL * scale {
                    return Err(self.err(
                        field,
                        Some(t),
                        format!("not symmetric (largest asymmetry {d:.3e})"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// `gain`, `offset`, `cov` of step `t` as a policy step (`cov` symmetric positive
    /// definite).
    fn policy_step(
        &self,
        t: usize,
        gain: &[Vec<f64>],
        offset: &[f64],
        cov: &[Vec<f64>],
    ) -> Result<LinearGaussianStep> {
        let (n, m) = (self.n, self.m);
        let gain = self.matrix("gain", t, gain, (m, n), "action_dim x state_dim")?;
        let offset = self.vector("offset", t, offset, m, "action_dim")?;
        let cov = self.matrix("cov", t, cov, (m, m), "action_dim x action_dim")?;
        self.symmetric("cov", t, &cov)?;
        let cov = (&cov + cov.transpose()) * 0.5;
        LinearGaussianStep::new(gain, offset, cov)
            .ok_or_else(|| self.err("cov", Some(t), "not positive definite"))
    }

    fn value(&self, t: usize, hessian: &[Vec<f64>], gradient: &[f64]) -> Result<Quadratic> {
        let n = self.n;
        Ok(Quadratic {
            hessian: self.matrix("value_hessian", t, hessian, (n, n), "state_dim x state_dim")?,
            gradient: self.vector("value_gradient", t, gradient, n, "state_dim")?,
        })
    }

    /// `state_mean`, `state_cov` (symmetric positive semidefinite) of step `t`.
    fn marginal(&self, t: usize, mean: &[f64], cov: &[Vec<f64>]) -> Result<Gaussian> {
        let n = self.n;
        let mean = self.vector("state_mean", t, mean, n, "state_dim")?;
        let cov = self.matrix("state_cov", t, cov, (n, n), "state_dim x state_dim")?;
        self.symmetric("state_cov", t, &cov)?;
        let cov = (&cov + cov.transpose()) * 0.5;
        let eig = SymmetricEigen::new(cov.clone()).eigenvalues;
        let tol = 100.0 * n as f64 * f64::EPSILON * eig.amax();
        if eig.min() < -tol {
            return Err(self.err(
                "state_cov",
                Some(t),
                format!(
                    "not positive semidefinite (smallest eigenvalue {:.3e})",
                    eig.min()
                ),
            ));
        }
        Ok(Gaussian { mean, cov })
    }

    pub(super) fn step_count(&self, found: usize, horizon: usize) -> Result<()> {
        if found != horizon + 1 {
            return Err(self.err(
                "steps",
                None,
                format!(
                    "expected {} steps (horizon {horizon} + 1), found {found}",
                    horizon + 1
                ),
            ));
        }
        Ok(())
    }
}

impl PolicyFile {
    /// The policy of the file as the library's policy, for acting in `model`:
    /// a [`LinearGaussianPolicy`] for `"natural"`, the [`MixturePolicy`] of the components
    /// for `"vanilla"` (the inverse of [`PolicyFile::natural`] and
    /// [`PolicyFile::vanilla`]: numbers read back bit for bit).
    ///
    /// # Errors
    /// [`FormatError::Invalid`] naming `path`, the field, the step and (for vanilla) the
    /// component, if the horizon or a dimension differs from the model's (a policy learned
    /// for another model), a step count is not `horizon + 1`, a matrix or vector has the
    /// wrong shape, a `cov` is not symmetric positive definite, a `state_cov` not
    /// symmetric positive semidefinite, or a vanilla file has no components.
    ///
    /// ```
    /// # use std::path::Path;
    /// # use apcd_formats::linear::{parse_policy, LoadedPolicy, PolicyFile};
    /// # use apcd_formats::{parse_model, Model};
    /// # let Model::LinearGaussian(model) = parse_model(br#"{
    /// #     "horizon": 1, "state_dim": 1, "action_dim": 1, "feature_dim": 1,
    /// #     "initial": {"mean": [0], "cov": [[1]]},
    /// #     "transition": {"F": [[1, 1]], "Q": [[0.01]]},
    /// #     "prior": {"S": [[1]]},
    /// #     "emission": {"G": [[1, 0]], "R": [[0.1]]}
    /// # }"#, Path::new("model.json"))? else { unreachable!() };
    /// let file = parse_policy(br#"{"method": "natural", "horizon": 1, "state_dim": 1,
    ///     "action_dim": 1, "steps": [
    ///     {"gain": [[-0.5]], "offset": [0.1], "cov": [[0.2]], "value_hessian": [[1]], "value_gradient": [0]},
    ///     {"gain": [[0]], "offset": [0], "cov": [[1]], "value_hessian": [[1]], "value_gradient": [0]}]}"#,
    ///     Path::new("policy.json"))?;
    /// let LoadedPolicy::Natural(policy) = file.to_policy(&model, Path::new("policy.json"))? else {
    ///     unreachable!()
    /// };
    /// assert_eq!(policy.gain(0)[(0, 0)], -0.5);
    /// # Ok::<(), apcd_formats::FormatError>(())
    /// ```
    pub fn to_policy(&self, model: &LinearGaussianModel, path: &Path) -> Result<LoadedPolicy> {
        let (horizon, n, m) = match self {
            PolicyFile::Natural(p) => (p.horizon, p.state_dim, p.action_dim),
            PolicyFile::Vanilla(p) => (p.horizon, p.state_dim, p.action_dim),
        };
        for (field, found, want) in [
            ("horizon", horizon, model.horizon()),
            ("state_dim", n, model.state_dim()),
            ("action_dim", m, model.action_dim()),
        ] {
            if found != want {
                return Err(FormatError::invalid(
                    path,
                    Location::field(field),
                    format!(
                        "{found} does not match the model's {field} {want} (a policy for another model?)"
                    ),
                ));
            }
        }
        let npz = is_npz(path);
        let back = |component: Option<usize>| Back {
            path,
            component,
            npz,
            n,
            m,
        };
        match self {
            PolicyFile::Natural(p) => {
                let b = back(None);
                b.step_count(p.steps.len(), horizon)?;
                let steps = p
                    .steps
                    .iter()
                    .enumerate()
                    .map(|(t, s)| {
                        b.value(t, &s.value_hessian, &s.value_gradient)?;
                        b.policy_step(t, &s.gain, &s.offset, &s.cov)
                    })
                    .collect::<Result<Vec<_>>>()?;
                let policy = LoadedPolicy::Natural(LinearGaussianPolicy::new(steps));
                super::cov_scale::apply(path, policy, p.cov_scale)
            }
            PolicyFile::Vanilla(p) => {
                if p.components.is_empty() {
                    return Err(FormatError::invalid(
                        path,
                        Location::field("components"),
                        "a vanilla policy needs at least one component",
                    ));
                }
                let components = p
                    .components
                    .iter()
                    .enumerate()
                    .map(|(c, comp)| {
                        let b = back(Some(c));
                        b.step_count(comp.steps.len(), horizon)?;
                        let mut steps = Vec::with_capacity(comp.steps.len());
                        let mut values = Vec::with_capacity(comp.steps.len());
                        let mut marginals = Vec::with_capacity(comp.steps.len());
                        for (t, s) in comp.steps.iter().enumerate() {
                            steps.push(b.policy_step(t, &s.gain, &s.offset, &s.cov)?);
                            values.push(b.value(t, &s.value_hessian, &s.value_gradient)?);
                            marginals.push(b.marginal(t, &s.state_mean, &s.state_cov)?);
                        }
                        b.log_likelihood(comp.log_likelihood)?;
                        Ok(VanillaComponent {
                            policy: LinearGaussianPolicy::new(steps),
                            value: ValueFunctions::from_quadratics(&values),
                            marginals: Marginals::from_gaussians(&marginals),
                            log_likelihood: comp.log_likelihood,
                        })
                    })
                    .collect::<Result<Vec<_>>>()?;
                let policy = LoadedPolicy::Vanilla(MixturePolicy::new(components));
                super::cov_scale::apply(path, policy, p.cov_scale)
            }
        }
    }
}

/// Reads a policy file and converts it for `model`: the result, the checks and the
/// messages of [`read_policy`] followed by [`PolicyFile::to_policy`], read in one pass
/// straight into the policy's arrays (a `.npz` archive member by member, JSON streamed step
/// by step; docs/derivation.md §6.1): at its peak the reader holds the policy and a few
/// fixed buffers, not the file nor a tree of its numbers.
///
/// # Errors
/// As [`read_policy`] and [`PolicyFile::to_policy`].
pub fn read_policy_for(path: &Path, model: &LinearGaussianModel) -> Result<LoadedPolicy> {
    match read_path(path, &Target::Model(model), false, Context::Model)? {
        Some(r) => Ok(r.policy),
        // Not reached: read for a model, the sizes are the model's.
        None => read_policy_in(path, Context::Model)?.to_policy(model, path),
    }
}

/// [`read_policy_for`] of the bytes of a policy file (`path` names it in messages and, by
/// its extension, tells a `.npz` archive).
///
/// # Errors
/// As [`read_policy_for`].
pub fn read_policy_bytes_for(
    bytes: &[u8],
    path: &Path,
    model: &LinearGaussianModel,
) -> Result<LoadedPolicy> {
    match read_bytes(bytes, path, &Target::Model(model), false, Context::Model)? {
        Some(r) => Ok(r.policy),
        None => read_bytes_as_tree(bytes, path, Context::Model)?.to_policy(model, path),
    }
}

/// [`read_policy_for`], keeping the value functions of a natural policy.
///
/// # Errors
/// As [`read_policy_for`].
pub fn read_policy_parts_for(path: &Path, model: &LinearGaussianModel) -> Result<PolicyParts> {
    match read_path(path, &Target::Model(model), true, Context::Model)? {
        Some(r) => Ok(PolicyParts {
            policy: r.policy,
            value: r.value,
        }),
        None => tree_parts(read_policy_in(path, Context::Model)?, path, &|_, _, _| {
            Ok(model.clone())
        }),
    }
}

/// A policy file read by itself in one pass ([`read_policy_parts`]): the library's policy
/// and, for a natural policy, its value functions `V•_t`.
#[derive(Debug, Clone)]
pub struct PolicyParts {
    /// The policy.
    pub policy: LoadedPolicy,
    /// `V•_t` of a natural policy (`None` for a vanilla one: each component has its own).
    pub value: Option<ValueFunctions>,
}

/// Reads a policy file by itself (no model): its own horizon and dimensions are checked by
/// `sizes` (e.g. that a model of them can exist; an error of `sizes` is reported after
/// the file's structure, before its numbers), then every check of [`read_policy_for`]
/// against those sizes. Read in one pass as [`read_policy_for`]; a JSON file whose
/// `horizon`, `state_dim` and `action_dim` come after its steps (not as `apcd learn`
/// writes them) is read as a tree ([`read_policy`], then [`PolicyFile::to_policy`]).
///
/// # Errors
/// As [`read_policy_for`], and those of `sizes`.
pub fn read_policy_parts(
    path: &Path,
    sizes: &dyn Fn(usize, usize, usize) -> Result<()>,
    model_of: &dyn Fn(usize, usize, usize) -> Result<LinearGaussianModel>,
) -> Result<PolicyParts> {
    if let Some(r) = read_path(path, &Target::File(sizes), true, Context::File)? {
        return Ok(PolicyParts {
            policy: r.policy,
            value: r.value,
        });
    }
    tree_parts(read_policy_in(path, Context::File)?, path, model_of)
}

/// [`read_policy_parts`] of the bytes of a policy file.
///
/// # Errors
/// As [`read_policy_parts`].
pub fn read_policy_bytes_parts(
    bytes: &[u8],
    path: &Path,
    sizes: &dyn Fn(usize, usize, usize) -> Result<()>,
    model_of: &dyn Fn(usize, usize, usize) -> Result<LinearGaussianModel>,
) -> Result<PolicyParts> {
    if let Some(r) = read_bytes(bytes, path, &Target::File(sizes), true, Context::File)? {
        return Ok(PolicyParts {
            policy: r.policy,
            value: r.value,
        });
    }
    tree_parts(
        read_bytes_as_tree(bytes, path, Context::File)?,
        path,
        model_of,
    )
}

/// The bytes of a policy file as a [`PolicyFile`].
fn read_bytes_as_tree(bytes: &[u8], path: &Path, context: Context) -> Result<PolicyFile> {
    if is_npz(path) {
        Ok(PolicyArrays::from_npz(bytes, path)?.to_file())
    } else {
        parse_policy_in(bytes, path, context)
    }
}

/// [`PolicyParts`] of a file read as a tree, for the model `model_of` gives of its sizes.
fn tree_parts(
    file: PolicyFile,
    path: &Path,
    model_of: &dyn Fn(usize, usize, usize) -> Result<LinearGaussianModel>,
) -> Result<PolicyParts> {
    let (h, n, m) = match &file {
        PolicyFile::Natural(p) => (p.horizon, p.state_dim, p.action_dim),
        PolicyFile::Vanilla(p) => (p.horizon, p.state_dim, p.action_dim),
    };
    let model = model_of(h, n, m)?;
    let policy = file.to_policy(&model, path)?;
    let value = match &file {
        PolicyFile::Natural(f) => {
            let quads: Vec<Quadratic> = f
                .steps
                .iter()
                .map(|s| Quadratic {
                    hessian: DMatrix::from_fn(n, n, |i, j| s.value_hessian[i][j]),
                    gradient: DVector::from_vec(s.value_gradient.clone()),
                })
                .collect();
            Some(ValueFunctions::from_quadratics(&quads))
        }
        PolicyFile::Vanilla(_) => None,
    };
    Ok(PolicyParts { policy, value })
}

/// Writes a policy file atomically: a `.npz` archive if `path` ends in `.npz`
/// ([`PolicyArrays::to_npz`]), compact JSON otherwise (streamed,
/// [`PolicyArrays::write_json`]).
///
/// # Errors
/// [`FormatError::Write`]; [`FormatError::Invalid`] for a `.npz` file over 4 GiB.
pub fn write_policy(path: &Path, policy: &PolicyArrays) -> Result<()> {
    if is_npz(path) {
        policy.write_npz(path)
    } else {
        write_atomic_with(path, |w| policy.write_json(w))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use apcd::linear::{
        natural, vanilla, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior,
        Transition, VanillaComponent,
    };
    use apcd::{Demonstrations, Steps};
    use nalgebra::{dmatrix, dvector, DMatrix};

    pub(super) fn model() -> LinearGaussianModel {
        LinearGaussianModel::new(LinearGaussianParams {
            horizon: 3,
            state_dim: 2,
            action_dim: 1,
            feature_dim: 1,
            initial: InitialState {
                mean: dvector![0.0, 0.0],
                cov: dmatrix![0.1, 0.0; 0.0, 0.1],
            },
            transition: Transition {
                matrix: Steps::Constant(dmatrix![1.0, 0.1, 0.0; 0.0, 1.0, 0.1]),
                offset: Steps::Constant(dvector![0.0, 0.0]),
                cov: Steps::Constant(dmatrix![1e-3, 0.0; 0.0, 1e-3]),
            },
            prior: Prior {
                gain: Steps::Constant(dmatrix![0.0, 0.0]),
                offset: Steps::Constant(dvector![0.0]),
                cov: Steps::Constant(dmatrix![10.0]),
            },
            emission: Emission {
                matrix: Steps::Constant(dmatrix![1.0, 0.0, 0.0]),
                offset: Steps::Constant(dvector![0.0]),
                cov: Steps::Constant(dmatrix![0.01]),
            },
        })
        .unwrap()
    }

    pub(super) fn demos() -> Demonstrations {
        Demonstrations::new(
            1,
            vec![
                vec![
                    vec![Some(0.0)],
                    vec![Some(0.1)],
                    vec![None],
                    vec![Some(0.3)],
                ],
                vec![
                    vec![Some(0.0)],
                    vec![Some(-0.1)],
                    vec![Some(-0.2)],
                    vec![None],
                ],
            ],
        )
        .unwrap()
    }

    /// Every entry of the arrays is where the module's layout says, for a model whose gains
    /// are not square (`m = 2`, `n = 3`), so that a transposed matrix would show.
    #[test]
    fn arrays_are_row_major_in_every_field() {
        let model = LinearGaussianModel::new(LinearGaussianParams {
            horizon: 3,
            state_dim: 3,
            action_dim: 2,
            feature_dim: 1,
            initial: InitialState {
                mean: dvector![0.1, -0.2, 0.3],
                cov: DMatrix::identity(3, 3) * 0.1,
            },
            transition: Transition {
                matrix: Steps::Constant(dmatrix![
                    1.0, 0.1, 0.0, 0.2, 0.0;
                    0.0, 1.0, 0.1, 0.0, 0.3;
                    0.1, 0.0, 1.0, 0.1, 0.1
                ]),
                offset: Steps::Constant(dvector![0.0, 0.01, 0.0]),
                cov: Steps::Constant(DMatrix::identity(3, 3) * 1e-3),
            },
            prior: Prior {
                gain: Steps::Constant(dmatrix![0.1, -0.3, 0.2; 0.4, 0.0, -0.1]),
                offset: Steps::Constant(dvector![0.05, -0.02]),
                cov: Steps::Constant(dmatrix![2.0, 0.3; 0.3, 1.0]),
            },
            emission: Emission {
                matrix: Steps::Constant(dmatrix![1.0, 0.5, 0.0, 0.2, 0.0]),
                offset: Steps::Constant(dvector![0.0]),
                cov: Steps::Constant(dmatrix![0.01]),
            },
        })
        .unwrap();
        let (n, m, steps) = (3, 2, 4);
        let nat = natural(&model, &demos()).unwrap();
        let a = PolicyArrays::natural(&nat).unwrap();
        for t in 0..steps {
            let (gain, val) = (nat.policy.gain(t), nat.value.hessian(t));
            for r in 0..m {
                for c in 0..n {
                    assert_eq!(
                        a.gain[(t * m + r) * n + c],
                        gain[(r, c)],
                        "gain ({t}, {r}, {c})"
                    );
                }
                assert_eq!(a.offset[t * m + r], nat.policy.offset(t)[r]);
                for c in 0..m {
                    assert_eq!(a.cov[(t * m + r) * m + c], nat.policy.cov(t)[(r, c)]);
                }
            }
            for r in 0..n {
                for c in 0..n {
                    assert_eq!(a.value_hessian[(t * n + r) * n + c], val[(r, c)]);
                }
                assert_eq!(a.value_gradient[t * n + r], nat.value.gradient(t)[r]);
            }
        }
        assert!((0..steps).any(|t| nat.policy.gain(t)[(0, 1)] != nat.policy.gain(t)[(1, 0)]));
        let van = vanilla(&model, &demos()).unwrap();
        let a = PolicyArrays::vanilla(&van).unwrap();
        for (k, comp) in van.components().iter().enumerate() {
            for t in 0..steps {
                let at = k * steps + t;
                for r in 0..m {
                    for c in 0..n {
                        assert_eq!(a.gain[(at * m + r) * n + c], comp.policy.gain(t)[(r, c)]);
                    }
                }
                for r in 0..n {
                    assert_eq!(a.state_mean[at * n + r], comp.marginals.mean(t)[r]);
                    for c in 0..n {
                        let cov = comp.marginals.cov(t)[(r, c)];
                        assert_eq!(a.state_cov[(at * n + r) * n + c], cov);
                    }
                }
            }
            assert_eq!(a.log_likelihood[k], comp.log_likelihood);
        }
    }

    #[test]
    fn natural_layout_matches_the_spec() {
        let sol = natural(&model(), &demos()).unwrap();
        let file = PolicyFile::natural(&sol).unwrap();
        let text = file.to_json();
        assert!(text.ends_with('\n') && text.lines().count() == 1);
        assert!(text.starts_with(
            "{\"method\":\"natural\",\"horizon\":3,\"state_dim\":2,\"action_dim\":1,\"steps\":[{\"gain\":[["
        ), "{text}");
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let steps = v["steps"].as_array().unwrap();
        assert_eq!(steps.len(), 4);
        let mut keys: Vec<&str> = steps[0]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        keys.sort();
        let mut want = vec!["gain", "offset", "cov", "value_hessian", "value_gradient"];
        want.sort();
        assert_eq!(keys, want);
        assert_eq!(steps[2]["gain"][0].as_array().unwrap().len(), 2);
        assert_eq!(
            steps[2]["gain"][0][1].as_f64().unwrap(),
            sol.policy.step(2).gain()[(0, 1)]
        );
        assert_eq!(parse_policy(text.as_bytes(), Path::new("p")).unwrap(), file);
    }

    #[test]
    fn vanilla_layout_matches_the_spec() {
        let sol = vanilla(&model(), &demos()).unwrap();
        let file = PolicyFile::vanilla(&sol).unwrap();
        assert_eq!(file.method(), "vanilla");
        assert_eq!(file.horizon(), 3);
        let text = file.to_json();
        assert!(text.starts_with(
            "{\"method\":\"vanilla\",\"horizon\":3,\"state_dim\":2,\"action_dim\":1,\"components\":[{\"log_likelihood\":"
        ), "{text}");
        let PolicyFile::Vanilla(v) = &file else {
            panic!()
        };
        assert_eq!(v.components.len(), 2);
        let c = &sol.components()[1];
        assert_eq!(v.components[1].log_likelihood, c.log_likelihood);
        let s = &v.components[1].steps[2];
        assert_eq!(s.state_mean[1], c.marginals.mean(2)[1]);
        assert_eq!(s.state_cov[0][1], c.marginals.cov(2)[(0, 1)]);
        assert_eq!(s.value_gradient[0], c.value.gradient(2)[0]);
        assert_eq!(parse_policy(text.as_bytes(), Path::new("p")).unwrap(), file);
        let e = parse_policy(b"{\"method\": \"other\"}", Path::new("p")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("p: invalid JSON: unknown variant"),
            "{e}"
        );
    }

    #[test]
    fn policies_read_back_bit_for_bit() {
        use apcd::linear::BatchPolicy;
        let (model, path) = (model(), Path::new("p.json"));
        let sol = natural(&model, &demos()).unwrap();
        let text = PolicyFile::natural(&sol).unwrap().to_json();
        let file = parse_policy(text.as_bytes(), path).unwrap();
        let LoadedPolicy::Natural(p) = file.to_policy(&model, path).unwrap() else {
            panic!()
        };
        for t in 0..=3 {
            assert_eq!(p.gain(t), sol.policy.gain(t));
            assert_eq!(p.offset(t), sol.policy.offset(t));
            assert_eq!(p.cov(t), sol.policy.cov(t));
        }
        let sol = vanilla(&model, &demos()).unwrap();
        let text = PolicyFile::vanilla(&sol).unwrap().to_json();
        let loaded = parse_policy(text.as_bytes(), path)
            .unwrap()
            .to_policy(&model, path)
            .unwrap();
        assert_eq!((loaded.method(), loaded.components()), ("vanilla", 2));
        let LoadedPolicy::Vanilla(mix) = loaded else {
            panic!()
        };
        for (a, b) in mix.components().iter().zip(sol.components()) {
            assert_eq!(a.marginals, b.marginals);
            assert_eq!(a.value, b.value);
            assert_eq!(a.log_likelihood, b.log_likelihood);
            assert_eq!(a.policy.gain(2), b.policy.gain(2));
        }
        let xs = dmatrix![0.1, -0.2, 0.3; 0.0, 0.5, -1.0];
        let (mut u1, mut u2) = (DMatrix::zeros(1, 3), DMatrix::zeros(1, 3));
        BatchPolicy::mean_actions(&mix, 1, &xs, &mut u1);
        BatchPolicy::mean_actions(&sol.policy, 1, &xs, &mut u2);
        assert_eq!(u1, u2);
    }

    #[test]
    fn reading_back_checks_against_the_model() {
        let (model, path) = (model(), Path::new("p.json"));
        let sol = natural(&model, &demos()).unwrap();
        let good = PolicyFile::natural(&sol).unwrap();
        let err = |f: &PolicyFile| f.to_policy(&model, path).unwrap_err().to_string();
        let mut f = good.clone();
        if let PolicyFile::Natural(p) = &mut f {
            p.horizon = 5;
        }
        assert_eq!(
            err(&f),
            "p.json: horizon: 5 does not match the model's horizon 3 (a policy for another model?)"
        );
        let mut f = good.clone();
        if let PolicyFile::Natural(p) = &mut f {
            p.steps.pop();
        }
        assert_eq!(
            err(&f),
            "p.json: steps: expected 4 steps (horizon 3 + 1), found 3"
        );
        let mut f = good.clone();
        if let PolicyFile::Natural(p) = &mut f {
            p.steps[2].gain[0].pop();
        }
        assert_eq!(
            err(&f),
            "p.json: gain at step 2: expected 1x2 (action_dim x state_dim of the model), found 1x1"
        );
        let mut f = good.clone();
        if let PolicyFile::Natural(p) = &mut f {
            p.steps[1].cov = vec![vec![-1.0]];
        }
        assert_eq!(err(&f), "p.json: cov at step 1: not positive definite");
        let mut f = good.clone();
        if let PolicyFile::Natural(p) = &mut f {
            p.steps[0].value_gradient.push(0.0);
        }
        assert_eq!(
            err(&f),
            "p.json: value_gradient at step 0: expected 2 entries (state_dim of the model), found 3"
        );

        let vsol = vanilla(&model, &demos()).unwrap();
        let vgood = PolicyFile::vanilla(&vsol).unwrap();
        let mut f = vgood.clone();
        if let PolicyFile::Vanilla(p) = &mut f {
            p.components[1].steps[3].state_cov[0][1] += 1.0;
        }
        assert!(
            err(&f).starts_with("p.json: components[1].state_cov at step 3: not symmetric"),
            "{}",
            err(&f)
        );
        let mut f = vgood.clone();
        if let PolicyFile::Vanilla(p) = &mut f {
            p.components[0].steps[1].state_cov = vec![vec![1.0, 0.0], vec![0.0, -1.0]];
        }
        assert!(
            err(&f).starts_with(
                "p.json: components[0].state_cov at step 1: not positive semidefinite"
            ),
            "{}",
            err(&f)
        );
        let mut f = vgood.clone();
        if let PolicyFile::Vanilla(p) = &mut f {
            p.components.clear();
        }
        assert_eq!(
            err(&f),
            "p.json: components: a vanilla policy needs at least one component"
        );
        let mut f = vgood;
        if let PolicyFile::Vanilla(p) = &mut f {
            p.state_dim = 3;
        }
        assert_eq!(
            err(&f),
            "p.json: state_dim: 3 does not match the model's state_dim 2 (a policy for another model?)"
        );
    }

    /// `policy` (of the test model's horizon 3) with its offset at step 2 replaced by NaN.
    fn with_nan_offset_at_step_2(policy: &LinearGaussianPolicy) -> LinearGaussianPolicy {
        let mut steps: Vec<_> = (0..=3).map(|t| policy.step(t)).collect();
        steps[2] = LinearGaussianStep::new(
            steps[2].gain().clone_owned(),
            dvector![f64::NAN],
            steps[2].cov().clone_owned(),
        )
        .unwrap();
        LinearGaussianPolicy::new(steps)
    }

    #[test]
    fn non_finite_numbers_are_refused() {
        let mut sol = natural(&model(), &demos()).unwrap();
        sol.policy = with_nan_offset_at_step_2(&sol.policy);
        let e = PolicyFile::natural(&sol).unwrap_err();
        assert_eq!(
            e.to_string(),
            "learned policy: offset at step 2: not a finite number"
        );
    }

    #[test]
    fn vanilla_slots_filled_in_any_order_are_the_serial_arrays_and_name_a_bad_component() {
        let sol = vanilla(&model(), &demos()).unwrap();
        let comps: Vec<VanillaComponent> = sol
            .components()
            .iter()
            .map(|c| c.component().clone())
            .collect();
        assert!(comps.len() >= 2);
        let serial = PolicyArrays::vanilla(&sol).unwrap();
        let p = &comps[0].policy;
        let zeroed = || {
            PolicyArrays::zeroed(
                super::super::PolicyMethod::Vanilla,
                p.horizon(),
                p.state_dim(),
                p.action_dim(),
                comps.len(),
            )
        };
        // Last component first, as threads may finish them.
        let mut a = zeroed();
        for (slots, c) in a.component_slots().iter_mut().zip(&comps).rev() {
            slots.fill(c).unwrap();
        }
        assert_eq!(a, serial);
        // A NaN in the second component's offset at step 2, and a non-finite evidence.
        let mut bad = comps[1].clone();
        bad.policy = with_nan_offset_at_step_2(&bad.policy);
        let e = zeroed().component_slots()[1].fill(&bad).unwrap_err();
        assert_eq!(
            e.to_string(),
            "learned policy: offset at step 2 of component 1: not a finite number"
        );
        let mut bad = comps[1].clone();
        bad.log_likelihood = f64::INFINITY;
        let e = zeroed().component_slots()[1].fill(&bad).unwrap_err();
        assert_eq!(
            e.to_string(),
            "learned policy: log_likelihood at step 0 of component 1: not a finite number"
        );
    }

    #[test]
    fn streamed_json_is_the_serialized_file_and_npz_reads_back_the_same() {
        let dir = tempfile::tempdir().unwrap();
        let (m, d) = (model(), demos());
        for arrays in [
            PolicyArrays::natural(&natural(&m, &d).unwrap()).unwrap(),
            PolicyArrays::vanilla(&vanilla(&m, &d).unwrap()).unwrap(),
        ] {
            let file = arrays.to_file();
            assert_eq!(arrays.to_json(), file.to_json());
            let (json, npz) = (dir.path().join("p.json"), dir.path().join("p.NPZ"));
            write_policy(&json, &arrays).unwrap();
            write_policy(&npz, &arrays).unwrap();
            // Streamed into the file: the bytes of the archive assembled in memory.
            assert!(std::fs::read(&npz).unwrap() == arrays.to_npz(&npz).unwrap());
            assert_eq!(read_policy(&json).unwrap(), file);
            assert_eq!(read_policy(&npz).unwrap(), file);
            let bytes = std::fs::read(&npz).unwrap();
            assert_eq!(PolicyArrays::from_npz(&bytes, &npz).unwrap(), arrays);
        }
    }

    #[test]
    fn bad_npz_files_give_one_line_errors() {
        use crate::npy;
        use crate::npz::{npy_strings, zip_stored};
        let (m, d) = (model(), demos());
        let arrays = PolicyArrays::vanilla(&vanilla(&m, &d).unwrap()).unwrap();
        let path = Path::new("p.npz");
        let good = arrays.to_npz(path).unwrap();
        let entries = crate::npz::unzip_stored(&good).unwrap();
        type Edit<'a> = &'a dyn Fn(&str, &[u8]) -> Option<Vec<u8>>;
        let rebuild = |f: Edit<'_>| {
            let e: Vec<(String, Vec<u8>)> = entries
                .iter()
                .filter_map(|(n, b)| f(n, b).map(|b| (n.clone(), b)))
                .collect();
            zip_stored(&e).unwrap()
        };
        let err = |bytes: &[u8]| {
            let e = PolicyArrays::from_npz(bytes, path).unwrap_err().to_string();
            assert!(!e.contains('\n'), "{e}");
            e
        };
        assert_eq!(err(b"not a zip"), "p.npz: not a valid .npz (zip) file");
        assert_eq!(
            err(&rebuild(&|n, b| (n != "cov.npy").then(|| b.to_vec()))),
            "p.npz: no array 'cov'"
        );
        assert_eq!(
            err(&rebuild(&|n, b| Some(if n == "meta.npy" {
                npy_strings(&["other", "linear_gaussian"])
            } else {
                b.to_vec()
            }))),
            "p.npz: meta: expected the method \"natural\" or \"vanilla\", found \"other\""
        );
        assert_eq!(
            err(&rebuild(&|n, b| Some(if n == "meta.npy" {
                npy_strings(&["natural", "discrete"])
            } else {
                b.to_vec()
            }))),
            "p.npz: meta: expected the kind \"linear_gaussian\", found \"discrete\" (a policy of another kind?)"
        );
        assert_eq!(
            err(&rebuild(&|n, b| Some(if n == "offset.npy" {
                npy::encode(&[2, 4, 2], &[0.0; 16])
            } else {
                b.to_vec()
            }))),
            "p.npz: offset: expected shape (2, 4, 1), found [2, 4, 2]"
        );
        assert_eq!(
            err(&rebuild(&|n, b| Some(if n == "log_likelihood.npy" {
                npy_strings(&["x"])
            } else {
                b.to_vec()
            })))
            .split(':')
            .take(3)
            .collect::<Vec<_>>(),
            ["p.npz", " log_likelihood", " not a float64 array"]
        );
        // A natural file read back is checked against the model like a JSON one.
        let nat = PolicyArrays::natural(&natural(&m, &d).unwrap()).unwrap();
        let mut short = nat.clone();
        short.horizon = 2;
        for v in [
            &mut short.gain,
            &mut short.offset,
            &mut short.cov,
            &mut short.value_hessian,
            &mut short.value_gradient,
        ] {
            let keep = v.len() / 4 * 3;
            v.truncate(keep);
        }
        let file = PolicyArrays::from_npz(&short.to_npz(path).unwrap(), path)
            .unwrap()
            .to_file();
        assert_eq!(
            file.to_policy(&m, path).unwrap_err().to_string(),
            "p.npz: horizon: 2 does not match the model's horizon 3 (a policy for another model?)"
        );
    }

    #[test]
    fn unknown_fields_and_arrays_are_refused() {
        use crate::npy;
        use crate::npz::{unzip_stored, zip_stored};
        let (m, d) = (model(), demos());
        let nat = PolicyArrays::natural(&natural(&m, &d).unwrap()).unwrap();
        let van = PolicyArrays::vanilla(&vanilla(&m, &d).unwrap()).unwrap();
        let path = Path::new("p.json");
        type Edit = fn(&mut serde_json::Value);
        let cases: [(&PolicyArrays, Edit, &str); 5] = [
            (
                &nat,
                |v| v["model"] = "m.json".into(),
                "unknown field `model`",
            ),
            (
                &nat,
                |v| v["steps"][2]["gian"] = 1.into(),
                "unknown field `gian`",
            ),
            (&van, |v| v["weights"] = 1.into(), "unknown field `weights`"),
            (
                &van,
                |v| v["components"][1]["prior"] = 1.into(),
                "unknown field `prior`",
            ),
            (
                &van,
                |v| v["components"][0]["steps"][3]["state_var"] = 1.into(),
                "unknown field `state_var`",
            ),
        ];
        for (arrays, edit, fragment) in cases {
            let good = arrays.to_json();
            assert!(parse_policy(good.as_bytes(), path).is_ok());
            let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
            edit(&mut v);
            let e = parse_policy(v.to_string().as_bytes(), path)
                .unwrap_err()
                .to_string();
            assert!(e.starts_with("p.json: ") && e.contains(fragment), "{e}");
            assert!(!e.contains('\n'), "{e}");
        }
        // An .npz with an array that is not the method's.
        let npz = Path::new("p.npz");
        for (arrays, extra) in [(&nat, "state_mean"), (&van, "weights"), (&nat, "notes")] {
            let good = arrays.to_npz(npz).unwrap();
            assert!(PolicyArrays::from_npz(&good, npz).is_ok());
            let mut entries: Vec<(String, Vec<u8>)> = unzip_stored(&good)
                .unwrap()
                .into_iter()
                .map(|(n, b)| (n, b.to_vec()))
                .collect();
            entries.push((format!("{extra}.npy"), npy::encode(&[1], &[0.0])));
            let e = PolicyArrays::from_npz(&zip_stored(&entries).unwrap(), npz)
                .unwrap_err()
                .to_string();
            assert!(
                e.starts_with(&format!(
                    "p.npz: unknown array '{extra}' (expected 'meta', 'gain'"
                )),
                "{e}"
            );
        }
    }
}

#[cfg(test)]
mod npz_validation_tests {
    //! Issue 23, item 4: a `.npz` policy is read with the checks of a JSON policy
    //! (finite numbers, symmetric positive (semi)definite covariances), naming the array,
    //! the step and the component.
    use super::tests::{demos, model};
    use super::*;
    use apcd::linear::{natural, vanilla};

    /// `arrays` with `array[index] = value`, written as `.npz` and read back for the model.
    fn read_edited(
        arrays: &PolicyArrays,
        edit: impl Fn(&mut PolicyArrays),
    ) -> std::result::Result<LoadedPolicy, String> {
        let mut a = arrays.clone();
        edit(&mut a);
        let path = Path::new("p.npz");
        let bytes = a.to_npz(path).unwrap();
        PolicyArrays::from_npz(&bytes, path)
            .and_then(|a| a.to_file().to_policy(&model(), path))
            .map_err(|e| e.to_string())
    }

    #[test]
    fn npz_policies_with_non_finite_numbers_are_refused_naming_array_step_and_component() {
        let (m, d) = (model(), demos());
        let nat = PolicyArrays::natural(&natural(&m, &d).unwrap()).unwrap();
        let van = PolicyArrays::vanilla(&vanilla(&m, &d).unwrap()).unwrap();
        assert!(read_edited(&nat, |_| {}).is_ok());
        assert!(read_edited(&van, |_| {}).is_ok());
        // Natural: n = 2, m = 1, 4 steps. gain (4, 1, 2): entry (2, 0, 1) is index 5.
        assert_eq!(
            read_edited(&nat, |a| a.gain[5] = f64::NAN).unwrap_err(),
            "p.npz: gain at step 2: not a finite number (NaN at row 0, column 1)"
        );
        assert_eq!(
            read_edited(&nat, |a| a.offset[3] = f64::INFINITY).unwrap_err(),
            "p.npz: offset at step 3: not a finite number (inf at entry 0)"
        );
        assert_eq!(
            read_edited(&nat, |a| a.cov[1] = f64::NAN).unwrap_err(),
            "p.npz: cov at step 1: not a finite number (NaN at row 0, column 0)"
        );
        assert_eq!(
            read_edited(&nat, |a| a.value_hessian[4 + 3] = f64::NEG_INFINITY).unwrap_err(),
            "p.npz: value_hessian at step 1: not a finite number (-inf at row 1, column 1)"
        );
        assert_eq!(
            read_edited(&nat, |a| a.value_gradient[0] = f64::NAN).unwrap_err(),
            "p.npz: value_gradient at step 0: not a finite number (NaN at entry 0)"
        );
        // Vanilla: 2 components of 4 steps; component 1, step 2 is block 6.
        assert_eq!(
            read_edited(&van, |a| a.gain[6 * 2 + 1] = f64::NAN).unwrap_err(),
            "p.npz: gain at step 2, component 1: not a finite number (NaN at row 0, column 1)"
        );
        assert_eq!(
            read_edited(&van, |a| a.state_mean[6 * 2] = f64::NAN).unwrap_err(),
            "p.npz: state_mean at step 2, component 1: not a finite number (NaN at entry 0)"
        );
        assert_eq!(
            read_edited(&van, |a| a.state_cov[3 * 4 + 1] = f64::NAN).unwrap_err(),
            "p.npz: state_cov at step 3, component 0: not a finite number (NaN at row 0, column 1)"
        );
        assert_eq!(
            read_edited(&van, |a| a.log_likelihood[1] = f64::NAN).unwrap_err(),
            "p.npz: log_likelihood, component 1: not a finite number (NaN)"
        );
        // The covariance checks of a JSON policy, named the same way.
        assert_eq!(
            read_edited(&van, |a| a.cov[5] = -1.0).unwrap_err(),
            "p.npz: cov at step 1, component 1: not positive definite"
        );
        let e = read_edited(&van, |a| a.state_cov[4 + 1] += 1.0).unwrap_err();
        assert!(
            e.starts_with("p.npz: state_cov at step 1, component 0: not symmetric"),
            "{e}"
        );
        let e = read_edited(&van, |a| {
            a.state_cov[4..8].copy_from_slice(&[1.0, 0.0, 0.0, -1.0]);
        })
        .unwrap_err();
        assert!(
            e.starts_with("p.npz: state_cov at step 1, component 0: not positive semidefinite"),
            "{e}"
        );
    }
}

#[cfg(test)]
mod npz_shape_tests {
    //! Issue 23, item 17: a `.npz` whose arrays disagree on a size names the array that
    //! disagrees with the others (in the documented order), not the first one read after
    //! the gain.
    use super::tests::{demos, model};
    use super::*;
    use crate::npy;
    use crate::npz::{unzip_stored, zip_stored};
    use apcd::linear::{natural, vanilla};

    /// The archive of `arrays` with array `name` replaced by `shape` (zeros).
    fn with_shape(arrays: &PolicyArrays, name: &str, shape: &[usize]) -> String {
        let path = Path::new("p.npz");
        let good = arrays.to_npz(path).unwrap();
        let entries: Vec<(String, Vec<u8>)> = unzip_stored(&good)
            .unwrap()
            .into_iter()
            .map(|(n, b)| {
                if n == format!("{name}.npy") {
                    let zeros = vec![0.0; shape.iter().product()];
                    (n, npy::encode(shape, &zeros))
                } else {
                    (n, b.to_vec())
                }
            })
            .collect();
        PolicyArrays::from_npz(&zip_stored(&entries).unwrap(), path)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn the_array_that_disagrees_with_the_others_is_named() {
        let (m, d) = (model(), demos());
        let nat = PolicyArrays::natural(&natural(&m, &d).unwrap()).unwrap();
        let van = PolicyArrays::vanilla(&vanilla(&m, &d).unwrap()).unwrap();
        // Vanilla: N = 2 components, T + 1 = 4 steps, m = 1, n = 2.
        assert_eq!(
            with_shape(&van, "gain", &[1, 4, 1, 2]),
            "p.npz: gain: expected shape (2, 4, 1, 2), found [1, 4, 1, 2]"
        );
        assert_eq!(
            with_shape(&van, "offset", &[3, 4, 1]),
            "p.npz: offset: expected shape (2, 4, 1), found [3, 4, 1]"
        );
        assert_eq!(
            with_shape(&van, "log_likelihood", &[3]),
            "p.npz: log_likelihood: expected shape (2), found [3]"
        );
        assert_eq!(
            with_shape(&van, "gain", &[2, 3, 1, 2]),
            "p.npz: gain: expected shape (2, 4, 1, 2), found [2, 3, 1, 2]"
        );
        assert_eq!(
            with_shape(&van, "value_hessian", &[2, 4, 3, 3]),
            "p.npz: value_hessian: expected shape (2, 4, 2, 2), found [2, 4, 3, 3]"
        );
        // Natural: T + 1 = 4 steps.
        assert_eq!(
            with_shape(&nat, "gain", &[3, 1, 2]),
            "p.npz: gain: expected shape (4, 1, 2), found [3, 1, 2]"
        );
        assert_eq!(
            with_shape(&nat, "gain", &[4, 1, 3]),
            "p.npz: gain: expected shape (4, 1, 2), found [4, 1, 3]"
        );
        // A tie (m is in gain, offset and cov: two against one of the three arrays'
        // four entries, cov counting twice) goes to the earliest array's size.
        assert_eq!(
            with_shape(&nat, "cov", &[4, 2, 2]),
            "p.npz: cov: expected shape (4, 1, 1), found [4, 2, 2]"
        );
        // Empty arrays of a huge number of steps: a policy needs m, n >= 1 (so that the
        // steps are bounded by the data), refused before anything of their size exists.
        let steps = 1_000_000_000_000usize;
        let mut entries = vec![(
            "meta.npy".to_string(),
            crate::npz::npy_strings(&["natural", "linear_gaussian"]),
        )];
        for (name, shape) in [
            ("gain", vec![steps, 0, 0]),
            ("offset", vec![steps, 0]),
            ("cov", vec![steps, 0, 0]),
            ("value_hessian", vec![steps, 0, 0]),
            ("value_gradient", vec![steps, 0]),
        ] {
            entries.push((format!("{name}.npy"), npy::encode::<f64>(&shape, &[])));
        }
        let path = Path::new("p.npz");
        let e = PolicyArrays::from_npz(&zip_stored(&entries).unwrap(), path).unwrap_err();
        assert_eq!(
            e.to_string(),
            "p.npz: gain: a policy needs action_dim and state_dim of at least 1, found shape [1000000000000, 0, 0]"
        );
        // A wrong number of dimensions is named as before.
        assert_eq!(
            with_shape(&van, "state_cov", &[2, 4, 4]),
            "p.npz: state_cov: expected shape (_, _, _, _), found [2, 4, 4]"
        );
    }
}
