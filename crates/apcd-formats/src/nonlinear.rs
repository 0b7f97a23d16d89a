//! Nonlinear model files (`"kind": "planar_arm"` and `"kind": "pendulum"`, read by
//! [`crate::read_model`] like every model kind) and the policy files of the nonlinear
//! APCDs (docs/nonlinear.md §9.5).

use std::path::Path;
use std::sync::Arc;

use apcd::linear::{InitialState, LinearGaussianPolicy, Prior, VanillaComponent};
use apcd::nonlinear::{
    ArmFeature, Iteration, ModelFunctions, NonlinearModel, NonlinearNaturalSolution,
    NonlinearParams, NonlinearVanillaComponent, Pendulum, PlanarArm, SerialArm,
};
use apcd::Steps;
use nalgebra::{DMatrix, DVector};

use crate::error::{FormatError, Location, Result};
use crate::fields::{matrix, steps, vector, Obj};
use crate::json::Json;
use crate::linear::model::{matrix_json, steps_json, vector_json};
use crate::linear::{is_npz, read_policy_for, LoadedPolicy, PolicyFile};
use crate::policy_kind::{self, Context, Reader};

/// The `"kind"` of a planar arm model.
pub const KIND_PLANAR_ARM: &str = "planar_arm";
/// The `"kind"` of a pendulum model.
pub const KIND_PENDULUM: &str = "pendulum";
/// The `"kind"` of a serial arm read from a URDF (docs/nonlinear.md §9.9).
pub const KIND_SERIAL_ARM: &str = "serial_arm";

/// A serial arm and the model file's fields that name its URDF chain.
#[derive(Debug, Clone)]
pub struct SerialArmFile {
    /// The arm.
    pub arm: SerialArm,
    /// `"urdf"` as written: a path relative to the model file, or absolute.
    pub urdf: String,
    /// `"base_link"`.
    pub base_link: String,
    /// `"tip_link"`.
    pub tip_link: String,
}

fn model_error(path: &Path) -> impl Fn(apcd::Error) -> FormatError + '_ {
    move |source| FormatError::Model {
        path: path.to_path_buf(),
        source,
    }
}

/// A required number.
fn num(obj: &Obj<'_>, key: &str, path: &Path) -> Result<f64> {
    let v = obj.required(key)?;
    v.as_f64().ok_or_else(|| {
        FormatError::invalid(
            path,
            Location::field(obj.child(key)),
            format!("expected a number, found {}", v.describe()),
        )
    })
}

/// The functions `f_t`, `h_t` of a nonlinear model kind, with the parameters its model file
/// gives them (docs/nonlinear.md §9.5): one variant per `"kind"`. A new nonlinear kind is a
/// new variant here, its parser in [`parse_nonlinear`] and its fields in
/// [`NonlinearKind::file_fields`].
#[derive(Debug, Clone)]
#[non_exhaustive]
pub enum NonlinearKind {
    /// `"kind": "planar_arm"`.
    PlanarArm(PlanarArm),
    /// `"kind": "pendulum"`.
    Pendulum(Pendulum),
    /// `"kind": "serial_arm"`.
    SerialArm(SerialArmFile),
}

impl NonlinearKind {
    /// The `"kind"` of the model file.
    pub fn name(&self) -> &'static str {
        match self {
            NonlinearKind::PlanarArm(_) => KIND_PLANAR_ARM,
            NonlinearKind::Pendulum(_) => KIND_PENDULUM,
            NonlinearKind::SerialArm(_) => KIND_SERIAL_ARM,
        }
    }

    /// The functions, for the library's [`NonlinearModel`].
    pub fn functions(&self) -> Arc<dyn ModelFunctions> {
        match self {
            NonlinearKind::PlanarArm(a) => Arc::new(a.clone()),
            NonlinearKind::Pendulum(p) => Arc::new(p.clone()),
            NonlinearKind::SerialArm(a) => Arc::new(a.arm.clone()),
        }
    }

    /// The model file's fields that are this kind's own, in the order they are written.
    fn file_fields(&self) -> Vec<(&'static str, Json)> {
        let nums = |v: &[f64]| Json::Array(v.iter().map(|&x| Json::number(x)).collect());
        match self {
            NonlinearKind::PlanarArm(a) => vec![
                ("dt", Json::number(a.dt())),
                ("links", nums(a.links())),
                ("base", nums(&a.base())),
            ],
            NonlinearKind::Pendulum(p) => vec![
                ("dt", Json::number(p.dt)),
                ("length", Json::number(p.length)),
                ("mass", Json::number(p.mass)),
                ("gravity", Json::number(p.gravity)),
                ("damping", Json::number(p.damping)),
            ],
            NonlinearKind::SerialArm(a) => vec![
                ("dt", Json::number(a.arm.dt())),
                ("urdf", Json::String(a.urdf.clone())),
                ("base_link", Json::String(a.base_link.clone())),
                ("tip_link", Json::String(a.tip_link.clone())),
                (
                    "features",
                    Json::Array(
                        a.arm
                            .features()
                            .iter()
                            .map(|f| Json::String(f.name().into()))
                            .collect(),
                    ),
                ),
            ],
        }
    }
}

/// A nonlinear model read from its file: the kind with its parameters and the library's
/// model built from them (the same functions).
#[derive(Debug, Clone)]
pub struct Nonlinear {
    /// The kind and its parameters.
    pub kind: NonlinearKind,
    /// The validated model.
    pub model: NonlinearModel,
}

impl Nonlinear {
    /// The model of `kind` with the Gaussian parts `params` (whose `functions` are
    /// replaced by the kind's).
    ///
    /// # Errors
    /// What [`NonlinearModel::new`] rejects.
    pub fn new(kind: NonlinearKind, mut params: NonlinearParams) -> apcd::Result<Self> {
        params.functions = kind.functions();
        Ok(Self {
            model: NonlinearModel::new(params)?,
            kind,
        })
    }
}

/// The kinds [`parse_nonlinear`] reads.
pub(crate) const NONLINEAR_KINDS: &[&str] = &[KIND_PLANAR_ARM, KIND_PENDULUM, KIND_SERIAL_ARM];

/// A required string.
fn string(obj: &Obj<'_>, key: &str, path: &Path) -> Result<String> {
    match obj.required(key)? {
        Json::String(s) => Ok(s.clone()),
        other => Err(FormatError::invalid(
            path,
            Location::field(obj.child(key)),
            format!("expected a string, found {}", other.describe()),
        )),
    }
}

/// The serial arm of a `serial_arm` model file (docs/nonlinear.md §9.9): the chain from
/// `"base_link"` to `"tip_link"` of the URDF file `"urdf"` (relative to the model file's
/// directory, or absolute), with the feature blocks `"features"` (default
/// `["position"]`) and `"dt"`.
///
/// # Errors
/// A missing or mistyped field, an unknown feature, an unreadable or invalid URDF (named
/// with its own path and element), a chain the library rejects.
fn serial_arm(obj: &Obj<'_>, path: &Path) -> Result<SerialArmFile> {
    let urdf = string(obj, "urdf", path)?;
    let base_link = string(obj, "base_link", path)?;
    let tip_link = string(obj, "tip_link", path)?;
    let features = match obj.get("features") {
        None => vec![ArmFeature::Position],
        Some(Json::Array(items)) => items
            .iter()
            .enumerate()
            .map(|(i, v)| match v {
                Json::String(s) => ArmFeature::parse(s).ok_or_else(|| {
                    FormatError::invalid(
                        path,
                        Location::field(format!("features[{i}]")),
                        format!(
                            "unknown feature \"{s}\" (expected \"position\", \"axis_z\" or \"joints\")"
                        ),
                    )
                }),
                other => Err(FormatError::invalid(
                    path,
                    Location::field(format!("features[{i}]")),
                    format!("expected a string, found {}", other.describe()),
                )),
            })
            .collect::<Result<_>>()?,
        Some(other) => {
            return Err(FormatError::invalid(
                path,
                Location::field("features"),
                format!("expected a list of feature names, found {}", other.describe()),
            ))
        }
    };
    let file = Path::new(&urdf);
    let resolved = if file.is_absolute() {
        file.to_path_buf()
    } else {
        path.parent().unwrap_or(Path::new("")).join(file)
    };
    let chain = crate::urdf::read_urdf(&resolved)?.chain(&base_link, &tip_link, &resolved)?;
    let arm = SerialArm::new(chain, features, num(obj, "dt", path)?).map_err(model_error(path))?;
    Ok(SerialArmFile {
        arm,
        urdf,
        base_link,
        tip_link,
    })
}

/// Reads the object `obj` of a model file whose `"kind"` is `kind`, one of
/// [`NONLINEAR_KINDS`]; `path` is only used in messages.
///
/// `{"kind": "planar_arm", "horizon", "dt", "links": [l_1, l_2(, l_3)], "base": [b_x, b_y],
/// "initial": {"mean", "cov"}, "process_cov", "prior": {"K", "k", "S"}, "feature_cov"}`,
/// `{"kind": "pendulum", "horizon", "dt", "length", "mass", "gravity", "damping",
/// "initial", "process_cov", "prior", "feature_cov"}`; each matrix constant or
/// `{"per_step": […]}` (`T` entries for `process_cov`, `T + 1` for the prior and
/// `feature_cov`); `K` and `k` may be left out (zeros); an optional `"description"`.
///
/// # Errors
/// A missing, unknown or mistyped field, or a model the library rejects (wrong shapes or
/// step counts, a covariance that is not positive (semi)definite, a non-positive length,
/// …), each naming the field and the step.
pub(crate) fn parse_nonlinear(obj: &Obj<'_>, kind: &str, path: &Path) -> Result<Nonlinear> {
    let common = [
        "kind",
        "description",
        "horizon",
        "dt",
        "initial",
        "process_cov",
        "prior",
        "feature_cov",
    ];
    let kind = match kind {
        KIND_PLANAR_ARM => {
            let mut keys = common.to_vec();
            keys.extend(["links", "base"]);
            obj.check_keys(&keys)?;
            let links = vector(obj.required("links")?, path, "links", None)?;
            let base = vector(obj.required("base")?, path, "base", None)?;
            if base.len() != 2 {
                return Err(FormatError::invalid(
                    path,
                    Location::field("base"),
                    format!("expected 2 numbers, found {}", base.len()),
                ));
            }
            NonlinearKind::PlanarArm(
                PlanarArm::new(
                    links.as_slice().to_vec(),
                    [base[0], base[1]],
                    num(obj, "dt", path)?,
                )
                .map_err(model_error(path))?,
            )
        }
        KIND_PENDULUM => {
            let mut keys = common.to_vec();
            keys.extend(["length", "mass", "gravity", "damping"]);
            obj.check_keys(&keys)?;
            NonlinearKind::Pendulum(
                Pendulum::new(
                    num(obj, "dt", path)?,
                    num(obj, "length", path)?,
                    num(obj, "mass", path)?,
                    num(obj, "gravity", path)?,
                    num(obj, "damping", path)?,
                )
                .map_err(model_error(path))?,
            )
        }
        KIND_SERIAL_ARM => {
            let mut keys = common.to_vec();
            keys.extend(["urdf", "base_link", "tip_link", "features"]);
            obj.check_keys(&keys)?;
            NonlinearKind::SerialArm(serial_arm(obj, path)?)
        }
        other => unreachable!("parse_nonlinear called for kind {other:?}"),
    };
    let functions = kind.functions();
    let (n, m) = (functions.state_dim(), functions.action_dim());
    let horizon = obj.horizon()?;
    let ini = Obj::new(obj.required("initial")?, "initial", path)?;
    ini.check_keys(&["mean", "cov"])?;
    let initial = InitialState {
        mean: vector(ini.required("mean")?, path, "initial.mean", None)?,
        cov: matrix(ini.required("cov")?, path, "initial.cov", None)?,
    };
    let pr = Obj::new(obj.required("prior")?, "prior", path)?;
    pr.check_keys(&["K", "k", "S"])?;
    let prior = Prior {
        gain: match pr.get("K") {
            Some(v) => steps(v, path, "prior.K", matrix)?,
            None => Steps::Constant(DMatrix::zeros(m, n)),
        },
        offset: match pr.get("k") {
            Some(v) => steps(v, path, "prior.k", vector)?,
            None => Steps::Constant(DVector::zeros(m)),
        },
        cov: steps(pr.required("S")?, path, "prior.S", matrix)?,
    };
    let process_cov = steps(obj.required("process_cov")?, path, "process_cov", matrix)?;
    let feature_cov = steps(obj.required("feature_cov")?, path, "feature_cov", matrix)?;
    let params = NonlinearParams {
        horizon,
        functions,
        initial,
        process_cov,
        prior,
        feature_cov,
    };
    Nonlinear::new(kind, params).map_err(model_error(path))
}

/// Encodes a nonlinear model as its model file (docs/nonlinear.md §9.5): `"kind"`, an
/// optional `"description"`, `"horizon"`, the kind's own fields, `initial`, `process_cov`,
/// `prior` (`K`, `k`, `S`), `feature_cov`, one matrix row per line, per-step parameters as
/// `{"per_step": [...]}`. Reading the text back with [`crate::parse_model`] gives the same
/// model bit for bit.
pub fn encode_nonlinear_model(model: &Nonlinear, description: Option<&str>) -> String {
    let p = model.model.params();
    let mut top: Vec<(String, Json)> =
        vec![("kind".into(), Json::String(model.kind.name().into()))];
    if let Some(d) = description {
        top.push(("description".into(), Json::String(d.into())));
    }
    top.push(("horizon".into(), Json::UInt(p.horizon as u64)));
    for (k, v) in model.kind.file_fields() {
        top.push((k.into(), v));
    }
    top.push((
        "initial".into(),
        obj(vec![
            ("mean", vector_json(&p.initial.mean)),
            ("cov", matrix_json(&p.initial.cov)),
        ]),
    ));
    top.push((
        "process_cov".into(),
        steps_json(&p.process_cov, matrix_json),
    ));
    top.push((
        "prior".into(),
        obj(vec![
            ("K", steps_json(&p.prior.gain, matrix_json)),
            ("k", steps_json(&p.prior.offset, vector_json)),
            ("S", steps_json(&p.prior.cov, matrix_json)),
        ]),
    ));
    top.push((
        "feature_cov".into(),
        steps_json(&p.feature_cov, matrix_json),
    ));
    Json::Object(top).pretty()
}

fn obj(fields: Vec<(&str, Json)>) -> Json {
    Json::Object(
        fields
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
    )
}

fn policy_step(p: &LinearGaussianPolicy, t: usize) -> Vec<(&'static str, Json)> {
    let s = p.step(t);
    vec![
        ("gain", matrix_json(s.gain())),
        ("offset", vector_json(s.offset())),
        ("cov", matrix_json(s.cov())),
    ]
}

/// The N-APCD policy file of a nonlinear model: the linear natural policy file (about the
/// final linearisation) plus per step `nominal_state`, `nominal_action`, and at the top
/// level `iterations`, `converged`. (Without the run's `max_iterations` the outcome of a
/// run that did not converge is not known: [`encode_nonlinear_natural_with_outcome`]
/// writes it.)
pub fn encode_nonlinear_natural(sol: &NonlinearNaturalSolution) -> String {
    natural_json(sol, None)
}

/// [`encode_nonlinear_natural`] for a run with `max_iterations`, plus, after
/// `converged`, the `outcome` of a run that did not converge (`"stalled"` or
/// `"iteration_limit"`, [`Iteration::outcome`]); a converged run's file has no `outcome`
/// (it is the file [`encode_nonlinear_natural`] writes), and a file without one reads as
/// before.
pub fn encode_nonlinear_natural_with_outcome(
    sol: &NonlinearNaturalSolution,
    max_iterations: usize,
) -> String {
    natural_json(sol, Some(max_iterations))
}

/// `iterations`, `converged` and, for a run of known `max_iterations` that did not
/// converge, `outcome`.
fn run_fields(it: &Iteration, max_iterations: Option<usize>) -> Vec<(&'static str, Json)> {
    let mut f = vec![
        ("iterations", Json::UInt(it.iterations as u64)),
        ("converged", Json::Bool(it.converged)),
    ];
    if let Some(max) = max_iterations.filter(|_| !it.converged) {
        f.push(("outcome", Json::String(it.outcome(max).name().into())));
    }
    f
}

fn natural_json(sol: &NonlinearNaturalSolution, max_iterations: Option<usize>) -> String {
    let p = &sol.policy;
    let steps = (0..=p.horizon())
        .map(|t| {
            let mut f = policy_step(p, t);
            let v = sol.value.at(t);
            f.push(("value_hessian", matrix_json(&v.hessian)));
            f.push(("value_gradient", vector_json(&v.gradient)));
            f.push((
                "nominal_state",
                vector_json(&sol.iteration.nominal_state[t]),
            ));
            f.push((
                "nominal_action",
                vector_json(&sol.iteration.nominal_action[t]),
            ));
            obj(f)
        })
        .collect();
    let mut top = vec![
        ("method", Json::String("natural".into())),
        ("horizon", Json::UInt(p.horizon() as u64)),
        ("state_dim", Json::UInt(p.state_dim() as u64)),
        ("action_dim", Json::UInt(p.action_dim() as u64)),
    ];
    top.extend(run_fields(&sol.iteration, max_iterations));
    top.push(("steps", Json::Array(steps)));
    obj(top).pretty()
}

fn component_json(c: &VanillaComponent, it: &Iteration, max_iterations: Option<usize>) -> Json {
    let steps = (0..=c.policy.horizon())
        .map(|t| {
            let mut f = policy_step(&c.policy, t);
            let g = c.marginals.at(t);
            f.push(("state_mean", vector_json(&g.mean)));
            f.push(("state_cov", matrix_json(&g.cov)));
            let v = c.value.at(t);
            f.push(("value_hessian", matrix_json(&v.hessian)));
            f.push(("value_gradient", vector_json(&v.gradient)));
            f.push(("nominal_state", vector_json(&it.nominal_state[t])));
            f.push(("nominal_action", vector_json(&it.nominal_action[t])));
            obj(f)
        })
        .collect();
    let mut fields = vec![("log_likelihood", Json::number(c.log_likelihood))];
    fields.extend(run_fields(it, max_iterations));
    fields.push(("steps", Json::Array(steps)));
    obj(fields)
}

/// The V-APCD policy file of a nonlinear model: the linear vanilla policy file plus per
/// step `nominal_state`, `nominal_action` (the smoothed means of `x_t`, `u_t`) and per
/// component `iterations`, `converged`, of the components of a solution
/// ([`apcd::nonlinear::NonlinearVanillaSolution::components`]; the file holds no more than
/// they do).
///
/// # Panics
/// If `components` is empty (a solution has one per demonstration, at least one).
pub fn encode_nonlinear_vanilla(components: &[NonlinearVanillaComponent]) -> String {
    vanilla_json(components, None)
}

/// [`encode_nonlinear_vanilla`] for a run with `max_iterations`, plus the `outcome` of
/// each component that did not converge, as [`encode_nonlinear_natural_with_outcome`].
///
/// # Panics
/// If `components` is empty.
pub fn encode_nonlinear_vanilla_with_outcome(
    components: &[NonlinearVanillaComponent],
    max_iterations: usize,
) -> String {
    vanilla_json(components, Some(max_iterations))
}

fn vanilla_json(components: &[NonlinearVanillaComponent], max_iterations: Option<usize>) -> String {
    let first = &components[0].component.policy;
    let comps = components
        .iter()
        .map(|c| component_json(&c.component, &c.iteration, max_iterations))
        .collect();
    obj(vec![
        ("method", Json::String("vanilla".into())),
        ("horizon", Json::UInt(first.horizon() as u64)),
        ("state_dim", Json::UInt(first.state_dim() as u64)),
        ("action_dim", Json::UInt(first.action_dim() as u64)),
        ("components", Json::Array(comps)),
    ])
    .pretty()
}

/// Reads a policy file written by `apcd learn` for a nonlinear model and converts it for
/// `model`: the affine `gain`, `offset`, `cov` per step (about the final linearisation)
/// and, for V-APCD, each component's `state_mean`, `state_cov` for the mixture weights,
/// exactly as a linear policy file ([`crate::linear::read_policy_for`] against the
/// model's horizon and dimensions). The nonlinear extras (`nominal_state`,
/// `nominal_action`, `iterations`, `converged`, `outcome`) describe how the policy was
/// found and are not needed to act; a linear policy file of the right dimensions is read as well.
///
/// # Errors
/// As [`crate::linear::read_policy_for`]: an unreadable or malformed file, or a policy
/// whose horizon or dimensions are not the model's, naming the field and the step.
pub fn read_nonlinear_policy(path: &Path, model: &NonlinearModel) -> Result<LoadedPolicy> {
    if is_npz(path) {
        return read_policy_for(path, model.gaussian_parts());
    }
    read_nonlinear_policy_file_in(path, Context::Model)?.to_policy(model.gaussian_parts(), path)
}

/// Reads the linear part of a policy file written by `apcd learn` for a nonlinear model,
/// without a model: the file with the nonlinear extras (`nominal_state`,
/// `nominal_action`, `iterations`, `converged`, `outcome`) set aside and the rest read as strictly
/// as a linear policy file ([`crate::linear::read_policy`]; a `.npz` file is read as
/// one). A linear policy file is read as well. For callers that need the file's own
/// fields (a library binding listing them); [`read_nonlinear_policy`] checks it against
/// a model.
///
/// # Errors
/// [`FormatError::Read`], [`FormatError::Json`] (an unknown field other than the
/// extras is one, named), [`FormatError::Invalid`] for a malformed `.npz` file.
pub fn read_nonlinear_policy_file(path: &Path) -> Result<PolicyFile> {
    read_nonlinear_policy_file_in(path, Context::File)
}

/// [`read_nonlinear_policy_file`]; a file of another kind (discrete) or whose method
/// disagrees with its layout is refused saying so, in `context`.
fn read_nonlinear_policy_file_in(path: &Path, context: Context) -> Result<PolicyFile> {
    if is_npz(path) {
        return crate::linear::policy::read_policy_in(path, context);
    }
    let bytes = crate::io::read_file(path)?;
    let diagnosed =
        |e| policy_kind::diagnose(&bytes, path, Reader::Nonlinear, context).unwrap_or(e);
    let mut value: serde_json::Value = crate::io::from_json(&bytes, path).map_err(diagnosed)?;
    strip_nonlinear_extras(&mut value);
    serde_json::from_value(value).map_err(|e| {
        diagnosed(FormatError::Json {
            path: path.to_path_buf(),
            location: Location::File,
            message: e.to_string(),
        })
    })
}

/// The fields a nonlinear policy file adds to a linear one: at the top level (natural)
/// or per component (vanilla), and per step.
const NONLINEAR_RUN_FIELDS: [&str; 3] = ["iterations", "converged", "outcome"];
const NONLINEAR_STEP_FIELDS: [&str; 2] = ["nominal_state", "nominal_action"];

/// Removes the nonlinear extras where [`encode_nonlinear_natural`] and
/// [`encode_nonlinear_vanilla`] put them, so that the rest is read as strictly as a linear
/// policy file (any other unknown field is an error).
fn strip_nonlinear_extras(v: &mut serde_json::Value) {
    fn strip_steps(v: &mut serde_json::Value) {
        if let Some(steps) = v.get_mut("steps").and_then(|s| s.as_array_mut()) {
            for step in steps.iter_mut().filter_map(|s| s.as_object_mut()) {
                for k in NONLINEAR_STEP_FIELDS {
                    step.remove(k);
                }
            }
        }
    }
    let Some(top) = v.as_object_mut() else {
        return;
    };
    for k in NONLINEAR_RUN_FIELDS {
        top.remove(k);
    }
    strip_steps(v);
    if let Some(comps) = v.get_mut("components").and_then(|c| c.as_array_mut()) {
        for c in comps.iter_mut() {
            if let Some(o) = c.as_object_mut() {
                for k in NONLINEAR_RUN_FIELDS {
                    o.remove(k);
                }
            }
            strip_steps(c);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: &str = r#"{"kind": "planar_arm", "horizon": 3, "dt": 0.1,
        "links": [1.0, 0.8], "base": [0, 0],
        "initial": {"mean": [0.3, 0.5, 0, 0], "cov": [[0.01,0,0,0],[0,0.01,0,0],[0,0,0.01,0],[0,0,0,0.01]]},
        "process_cov": [[1e-4,0,0,0],[0,1e-4,0,0],[0,0,1e-3,0],[0,0,0,1e-3]],
        "prior": {"S": [[4,0],[0,4]]},
        "feature_cov": [[0.01,0],[0,0.01]]}"#;

    const PENDULUM: &str = r#"{"kind": "pendulum", "horizon": 2, "dt": 0.05, "length": 1,
        "mass": 1, "gravity": 9.81, "damping": 0.1,
        "initial": {"mean": [0.5, 0], "cov": [[0.01,0],[0,0.01]]},
        "process_cov": {"per_step": [[[1e-4,0],[0,1e-4]], [[1e-4,0],[0,1e-4]]]},
        "prior": {"K": [[-0.5, 0]], "k": [0.1], "S": [[1]]},
        "feature_cov": [[0.01,0],[0,0.01]]}"#;

    fn err(text: &str) -> String {
        crate::parse_model(text.as_bytes(), Path::new("m.json"))
            .unwrap_err()
            .to_string()
    }

    /// The nonlinear model of a model file's text.
    fn parse_nonlinear_model(text: &[u8], path: &Path) -> Result<NonlinearModel> {
        match crate::parse_model(text, path)? {
            crate::Model::Nonlinear(m) => Ok(m.model),
            other => panic!("a {} model", other.kind()),
        }
    }

    #[test]
    fn encoded_models_read_back_bit_for_bit() {
        // The encoder against the parser (an independent path: the parsed file's numbers,
        // not the encoder's), for both kinds, constant and per-step parameters.
        for text in [ARM, PENDULUM] {
            let Ok(crate::Model::Nonlinear(a)) =
                crate::parse_model(text.as_bytes(), Path::new("m.json"))
            else {
                panic!("not nonlinear")
            };
            let encoded = encode_nonlinear_model(&a, Some("d"));
            let Ok(crate::Model::Nonlinear(b)) =
                crate::parse_model(encoded.as_bytes(), Path::new("e.json"))
            else {
                panic!("{encoded}")
            };
            assert_eq!(a.kind.name(), b.kind.name());
            assert_eq!(format!("{:?}", a.kind), format!("{:?}", b.kind));
            let (pa, pb) = (a.model.params(), b.model.params());
            assert_eq!(pa.horizon, pb.horizon);
            assert_eq!(pa.initial, pb.initial);
            assert_eq!(pa.process_cov, pb.process_cov);
            assert_eq!(pa.prior, pb.prior);
            assert_eq!(pa.feature_cov, pb.feature_cov);
            // Encoding is a fixed point.
            assert_eq!(encode_nonlinear_model(&b, Some("d")), encoded);
        }
    }

    #[test]
    fn reads_both_kinds() {
        let arm = parse_nonlinear_model(ARM.as_bytes(), Path::new("m.json")).unwrap();
        assert_eq!(
            (arm.horizon(), arm.state_dim(), arm.action_dim()),
            (3, 4, 2)
        );
        let pend = parse_nonlinear_model(PENDULUM.as_bytes(), Path::new("m.json")).unwrap();
        assert_eq!(
            (pend.horizon(), pend.state_dim(), pend.action_dim()),
            (2, 2, 1)
        );
        assert_eq!(pend.params().prior.offset.at(0)[0], 0.1);
    }

    #[test]
    fn errors_name_the_field_and_step() {
        let e = err(&PENDULUM.replace("[[1e-4,0],[0,1e-4]]]}", "[[1e-4,0],[0,-1]]]}"));
        assert!(e.starts_with("m.json: process_cov at step 1"), "{e}");
        let e = err(&ARM.replace("\"links\": [1.0, 0.8]", "\"links\": [1.0]"));
        assert!(e.contains("links"), "{e}");
        let e = err(&ARM.replace("\"dt\": 0.1", "\"dt\": \"x\""));
        assert!(e.starts_with("m.json: dt: expected a number"), "{e}");
        let e = err(&ARM.replace("\"base\"", "\"bas\""));
        assert!(e.starts_with("m.json: bas: unknown field"), "{e}");
        let e = err(&ARM.replace("planar_arm", "robot"));
        assert!(e.contains("unknown model kind \"robot\""), "{e}");
        let e = err(&PENDULUM.replace("\"length\": 1", "\"length\": 0"));
        assert!(e.contains("length"), "{e}");
    }

    #[test]
    fn policy_files_carry_the_nominal_and_the_iterations() {
        let pend = parse_nonlinear_model(PENDULUM.as_bytes(), Path::new("m.json")).unwrap();
        let demos =
            apcd::Demonstrations::new(2, vec![vec![vec![Some(0.45), Some(-0.88)]; 3]]).unwrap();
        let o = apcd::nonlinear::IterationOptions::default();
        let nat = apcd::nonlinear::natural(&pend, &demos, &o).unwrap();
        let text = encode_nonlinear_natural(&nat);
        let v = crate::json::parse(text.as_bytes()).unwrap();
        let Json::Object(top) = &v else { panic!() };
        let keys: Vec<&str> = top.iter().map(|(k, _)| k.as_str()).collect();
        assert!(
            keys.contains(&"iterations") && keys.contains(&"converged"),
            "{keys:?}"
        );
        assert!(text.contains("\"nominal_state\"") && text.contains("\"nominal_action\""));
        let van = apcd::nonlinear::vanilla(&pend, &demos, &o).unwrap();
        let text = encode_nonlinear_vanilla(van.components());
        let dir = std::env::temp_dir().join(format!("apcd-nl-policy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("natural.json");
        std::fs::write(&file, encode_nonlinear_natural(&nat)).unwrap();
        let LoadedPolicy::Natural(back) = read_nonlinear_policy(&file, &pend).unwrap() else {
            panic!("not natural")
        };
        for t in 0..=pend.horizon() {
            let (a, b) = (back.step(t), nat.policy.step(t));
            assert_eq!(
                (a.gain(), a.offset(), a.cov()),
                (b.gain(), b.offset(), b.cov())
            );
        }
        std::fs::write(&file, &text).unwrap();
        let LoadedPolicy::Vanilla(back) = read_nonlinear_policy(&file, &pend).unwrap() else {
            panic!("not vanilla")
        };
        let want = &van.components()[0].component;
        let got = &back.components()[0];
        for t in 0..=pend.horizon() {
            let (a, b) = (got.policy.step(t), want.policy.step(t));
            assert_eq!(
                (a.gain(), a.offset(), a.cov()),
                (b.gain(), b.offset(), b.cov())
            );
            assert_eq!(got.marginals.at(t), want.marginals.at(t));
        }
        let arm = parse_nonlinear_model(ARM.as_bytes(), Path::new("m.json")).unwrap();
        let e = read_nonlinear_policy(&file, &arm).unwrap_err().to_string();
        assert!(e.contains("does not match the model's horizon"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
        for k in [
            "state_mean",
            "nominal_state",
            "nominal_action",
            "iterations",
            "converged",
        ] {
            assert!(text.contains(&format!("\"{k}\"")), "{k} missing");
        }
    }

    #[test]
    fn policy_files_are_strict_beyond_the_nonlinear_extras() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.json");
        std::fs::write(&path, PENDULUM).unwrap();
        let model = crate::read_model(&path)
            .unwrap()
            .as_nonlinear()
            .unwrap()
            .clone();
        // A natural policy file of the pendulum (T = 2, n = 2, m = 1) with the extras.
        let step = serde_json::json!({"gain": [[-1.0, -0.5]], "offset": [0.1], "cov": [[0.5]],
            "value_hessian": [[1.0, 0.0], [0.0, 1.0]], "value_gradient": [0.0, 0.0],
            "nominal_state": [0.5, 0.0], "nominal_action": [0.0]});
        let good = serde_json::json!({"method": "natural", "horizon": 2, "state_dim": 2,
            "action_dim": 1, "iterations": 4, "converged": true,
            "steps": [step.clone(), step.clone(), step]});
        let p = dir.path().join("p.json");
        let read = |v: &serde_json::Value| {
            std::fs::write(&p, v.to_string()).unwrap();
            read_nonlinear_policy(&p, &model).map(|_| ())
        };
        read(&good).unwrap();
        let mut v = good.clone();
        v["steps"][1]["nominal_states"] = serde_json::json!([0.0, 0.0]);
        let e = read(&v).unwrap_err().to_string();
        assert!(e.contains("unknown field `nominal_states`"), "{e}");
        let mut v = good.clone();
        v["kind"] = "pendulum".into();
        let e = read(&v).unwrap_err().to_string();
        assert!(e.contains("unknown field `kind`"), "{e}");
    }
}
