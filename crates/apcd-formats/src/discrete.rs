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
//! **Policy** (JSON, written by `apcd learn`), see [`DiscretePolicyFile`].

use std::path::Path;

use serde::{Deserialize, Serialize};

use apcd::discrete::{
    DiscreteModel, DiscreteParams, NaturalSolution, SymbolDemonstrations, TabularPolicy,
    VanillaSolution,
};
use apcd::Steps;

use crate::atomic::write_atomic;
use crate::demos::DemoFormat;
use crate::error::{FormatError, Location, Result};
use crate::fields::{at, Obj};
use crate::json::{Json, Seg};
use crate::sequences::{at_line, demo_at, read_csv, read_json};

/// The index names of each tensor of a discrete model file.
fn index_names(field: &str) -> Option<&'static [&'static str]> {
    Some(match field {
        "initial" => &["state"],
        "transition" => &["state", "action", "next state"],
        "prior" => &["state", "action"],
        "emission" => &["state", "action", "symbol"],
        _ => return None,
    })
}

/// `state 1, action 0, next state 2`.
fn entry_name(names: &[&str], index: &[usize]) -> String {
    names
        .iter()
        .zip(index)
        .map(|(n, i)| format!("{n} {i}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The location of a JSON parse failure inside a discrete tensor
/// (`transition at step 3, state 1, action 0, next state 2`), `None` for any other path.
pub(crate) fn tensor_location(path: &[Seg]) -> Option<Location> {
    let (Seg::Key(field), mut rest) = path.split_first()? else {
        return None;
    };
    let names = index_names(field)?;
    let mut step = None;
    if let [Seg::Key(k), Seg::Index(t), tail @ ..] = rest {
        if k == "per_step" && field != "initial" {
            step = Some(*t);
            rest = tail;
        }
    }
    let idx: Vec<usize> = rest
        .iter()
        .map(|s| match s {
            Seg::Index(i) => Some(*i),
            Seg::Key(_) => None,
        })
        .collect::<Option<_>>()?;
    if step.is_none() && idx.is_empty() {
        return None;
    }
    let detail = (!idx.is_empty()).then(|| entry_name(names, &idx));
    Some(at(field, step, detail))
}

/// A nested array of numbers of exactly the shape `dims`, flattened row-major.
fn tensor(
    v: &Json,
    file: &Path,
    field: &str,
    step: Option<usize>,
    dims: &[usize],
) -> Result<Vec<f64>> {
    let names = index_names(field).expect("a tensor field");
    // No capacity from `dims`: they come from the file and may be absurd (`"states": 1e15`);
    // `fill` stops at the first entry that does not fit, so the array given bounds the size.
    let mut out = Vec::new();
    let mut index = Vec::with_capacity(dims.len());
    fill(v, file, field, step, dims, names, &mut index, &mut out)?;
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
fn fill(
    v: &Json,
    file: &Path,
    field: &str,
    step: Option<usize>,
    dims: &[usize],
    names: &[&str],
    index: &mut Vec<usize>,
    out: &mut Vec<f64>,
) -> Result<()> {
    let here = || {
        at(
            field,
            step,
            (!index.is_empty()).then(|| entry_name(names, index)),
        )
    };
    let Some((&len, inner)) = dims.split_first() else {
        return match v.as_f64() {
            Some(x) => {
                out.push(x);
                Ok(())
            }
            None => Err(FormatError::invalid(
                file,
                here(),
                format!("expected a probability (a number), found {}", v.describe()),
            )),
        };
    };
    let what = names[index.len()];
    let Json::Array(items) = v else {
        return Err(FormatError::invalid(
            file,
            here(),
            format!(
                "expected an array of {len} entries (one per {what}), found {}",
                v.describe()
            ),
        ));
    };
    if items.len() != len {
        return Err(FormatError::invalid(
            file,
            here(),
            format!(
                "expected {len} entries (one per {what}), found {}",
                items.len()
            ),
        ));
    }
    for (i, item) in items.iter().enumerate() {
        index.push(i);
        fill(item, file, field, step, inner, names, index, out)?;
        index.pop();
    }
    Ok(())
}

/// A tensor that is constant or `{"per_step": [...]}`.
fn tensor_steps(
    obj: &Obj<'_>,
    file: &Path,
    field: &str,
    dims: &[usize],
) -> Result<Steps<Vec<f64>>> {
    crate::fields::steps(obj.required(field)?, file, field, |v, file, field, step| {
        tensor(v, file, field, step, dims)
    })
}

/// The parameters of a discrete model file, checked for structure and shape (the
/// distributions are the library's to check).
fn discrete_params(obj: &Obj<'_>, path: &Path) -> Result<DiscreteParams> {
    obj.check_keys(&[
        "kind",
        "description",
        "horizon",
        "states",
        "actions",
        "features",
        "initial",
        "transition",
        "prior",
        "emission",
    ])?;
    if let Some(d) = obj.get("description") {
        if !matches!(d, Json::String(_)) {
            return Err(FormatError::invalid(
                path,
                Location::field("description"),
                format!("expected a string, found {}", d.describe()),
            ));
        }
    }
    let horizon = obj.usize("horizon")?;
    let x = obj.usize("states")?;
    let u = obj.usize("actions")?;
    let z = obj.usize("features")?;
    for (what, n) in [("states", x), ("actions", u), ("features", z)] {
        if n == 0 {
            return Err(FormatError::Model {
                path: path.to_path_buf(),
                source: apcd::Error::ZeroDimension { what: what.into() },
            });
        }
    }
    Ok(DiscreteParams {
        horizon,
        states: x,
        actions: u,
        features: z,
        initial: tensor(obj.required("initial")?, path, "initial", None, &[x])?,
        transition: tensor_steps(obj, path, "transition", &[x, u, x])?,
        prior: tensor_steps(obj, path, "prior", &[x, u])?,
        emission: tensor_steps(obj, path, "emission", &[x, u, z])?,
    })
}

/// Reads a discrete model from the root object of a model file (`"kind": "discrete"`).
pub(crate) fn discrete_model(obj: &Obj<'_>, path: &Path) -> Result<DiscreteModel> {
    let params = discrete_params(obj, path)?;
    DiscreteModel::new(params).map_err(|source| FormatError::Model {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a model file that must hold a discrete model (see [`crate::read_model`]).
///
/// # Errors
/// As [`crate::read_model`]; a model of another kind is [`FormatError::Invalid`] naming
/// the field `kind`.
pub fn read_discrete_model(path: &Path) -> Result<DiscreteModel> {
    match crate::read_model(path)? {
        crate::Model::Discrete(m) => Ok(m),
        other => Err(FormatError::invalid(
            path,
            Location::field("kind"),
            format!(
                "expected a \"{}\" model, found \"{}\"",
                crate::KIND_DISCRETE,
                other.kind()
            ),
        )),
    }
}

fn flat_json(values: &[f64], dims: &[usize]) -> Json {
    match dims.split_first() {
        None => Json::number(values[0]),
        Some((&n, inner)) => {
            let size: usize = inner.iter().product();
            Json::Array(
                (0..n)
                    .map(|i| flat_json(&values[i * size..(i + 1) * size], inner))
                    .collect(),
            )
        }
    }
}

fn steps_json(s: &Steps<Vec<f64>>, dims: &[usize]) -> Json {
    match s {
        Steps::Constant(v) => flat_json(v, dims),
        Steps::PerStep(vs) => Json::Object(vec![(
            "per_step".into(),
            Json::Array(vs.iter().map(|v| flat_json(v, dims)).collect()),
        )]),
    }
}

/// Encodes discrete model parameters as a model file: `"kind": "discrete"`, the sizes,
/// then the tensors as nested arrays (innermost distributions on one line), constant
/// ones as one value, per-step ones as `{"per_step": [...]}`. Reading the text back with
/// [`crate::parse_model`] gives the same parameters bit for bit.
///
/// # Panics
/// If a tensor does not have the size the parameters' dimensions give.
pub fn encode_discrete_model(params: &DiscreteParams, description: Option<&str>) -> String {
    let (x, u, z) = (params.states, params.actions, params.features);
    let mut top: Vec<(String, Json)> = vec![("kind".into(), Json::String("discrete".into()))];
    if let Some(d) = description {
        top.push(("description".into(), Json::String(d.into())));
    }
    for (k, n) in [
        ("horizon", params.horizon),
        ("states", x),
        ("actions", u),
        ("features", z),
    ] {
        top.push((k.into(), Json::UInt(n as u64)));
    }
    assert_eq!(params.initial.len(), x, "initial has X entries");
    for (what, s, size) in [
        ("transition", &params.transition, x * u * x),
        ("prior", &params.prior, x * u),
        ("emission", &params.emission, x * u * z),
    ] {
        assert!(
            s.entries().all(|(_, v)| v.len() == size),
            "{what} has {size} entries per step"
        );
    }
    top.push(("initial".into(), flat_json(&params.initial, &[x])));
    top.push((
        "transition".into(),
        steps_json(&params.transition, &[x, u, x]),
    ));
    top.push(("prior".into(), steps_json(&params.prior, &[x, u])));
    top.push(("emission".into(), steps_json(&params.emission, &[x, u, z])));
    Json::Object(top).pretty()
}

/// Writes a discrete model file atomically (see [`encode_discrete_model`]).
///
/// # Errors
/// [`FormatError::Write`].
pub fn write_discrete_model(
    path: &Path,
    params: &DiscreteParams,
    description: Option<&str>,
) -> Result<()> {
    write_atomic(path, encode_discrete_model(params, description).as_bytes())
}

// ---------------------------------------------------------------------------------------
// Demonstrations

/// The shape symbol demonstrations must have to fit a discrete model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SymbolShape {
    /// `|Z|`, the number of feature symbols.
    pub features: usize,
    /// `T`: every sequence has `T + 1` steps.
    pub horizon: usize,
}

fn symbol_range(expect: Option<SymbolShape>) -> String {
    match expect {
        Some(e) => format!("an integer 0..={}", e.features - 1),
        None => "a non-negative integer".into(),
    }
}

fn out_of_range(z: u64, features: usize) -> String {
    format!(
        "symbol {z} is out of range (the model has {features} feature symbols: 0..={})",
        features - 1
    )
}

/// A symbol `< features` (with a model), as read from a file.
fn symbol(
    z: u64,
    expect: Option<SymbolShape>,
    error: impl Fn(String) -> FormatError,
) -> Result<usize> {
    match expect {
        Some(e) if z >= e.features as u64 => Err(error(out_of_range(z, e.features))),
        _ => usize::try_from(z).map_err(|_| error("symbol too large".into())),
    }
}

fn parse_json(
    bytes: &[u8],
    path: &Path,
    expect: Option<SymbolShape>,
) -> Result<Vec<Vec<Option<usize>>>> {
    let step = |_: &(), n: usize, t: usize, v: &Json| match v {
        Json::Null => Ok(None),
        Json::UInt(z) => symbol(*z, expect, |m| {
            FormatError::invalid(path, demo_at(n, Some(t), None), m)
        })
        .map(Some),
        other => {
            let hint = if matches!(other, Json::Array(_)) {
                " (discrete demonstrations hold one symbol per step, not a row)"
            } else {
                ""
            };
            Err(FormatError::invalid(
                path,
                demo_at(n, Some(t), None),
                format!(
                    "expected a symbol ({}) or null, found {}{hint}",
                    symbol_range(expect),
                    other.describe()
                ),
            ))
        }
    };
    let steps = expect.map(|e| e.horizon + 1);
    Ok(read_json(bytes, path, false, "symbols", steps, |_| (), step)?.1)
}

fn parse_csv(
    bytes: &[u8],
    path: &Path,
    expect: Option<SymbolShape>,
) -> Result<Vec<Vec<Option<usize>>>> {
    let header = |names: &[&str]| {
        if names != ["sequence", "step", "z"] {
            return Err(at_line(
                path,
                1,
                None,
                format!(
                    "the header must be sequence,step,z (one feature symbol per step), found {}",
                    crate::error::quoted(&names.join(","))
                ),
            ));
        }
        Ok(())
    };
    let row = |_: &(), record: &csv::StringRecord, line: u64| {
        let field = &record[2];
        if field.is_empty() {
            return Ok(None);
        }
        match field.parse::<u64>() {
            Ok(z) => symbol(z, expect, |m| at_line(path, line, Some("z"), m)).map(Some),
            Err(_) => Err(at_line(
                path,
                line,
                Some("z"),
                format!(
                    "expected a symbol ({}) or an empty field, found {}",
                    symbol_range(expect),
                    crate::error::quoted(field)
                ),
            )),
        }
    };
    let steps = expect.map(|e| e.horizon + 1);
    let empty = "empty file: expected a header sequence,step,z";
    Ok(read_csv(bytes, path, empty, steps, header, row)?.1)
}

/// Parses symbol demonstrations (JSON or CSV, see the module documentation); `path` is
/// only used in error messages. With `expect`, every sequence must have `horizon + 1`
/// steps and every symbol be `< features`, and a mismatch is reported where it is found;
/// without, the number of symbols is the largest symbol plus one.
///
/// # Errors
/// [`FormatError::Json`] and [`FormatError::Invalid`] naming the sequence and the step
/// (JSON) or the line and column (CSV); [`FormatError::UnknownFormat`] for `.npy` (not a
/// format of the discrete kind); [`FormatError::Demonstrations`] for a file without
/// sequences.
///
/// ```
/// use std::path::Path;
/// use apcd_formats::{parse_symbol_demonstrations, DemoFormat, SymbolShape};
///
/// let shape = SymbolShape { features: 3, horizon: 2 };
/// let d = parse_symbol_demonstrations(
///     b"sequence,step,z\nrun,0,0\nrun,1,\nrun,2,2\n", DemoFormat::Csv, Path::new("d.csv"), Some(shape))?;
/// assert_eq!(d.sequence(0), vec![Some(0), None, Some(2)]);
/// let e = parse_symbol_demonstrations(
///     br#"{"sequences": [[0, 1, 3]]}"#, DemoFormat::Json, Path::new("d.json"), Some(shape)).unwrap_err();
/// assert_eq!(e.to_string(),
///     "d.json: sequence 0 at step 2: symbol 3 is out of range (the model has 3 feature symbols: 0..=2)");
/// # Ok::<(), apcd_formats::FormatError>(())
/// ```
pub fn parse_symbol_demonstrations(
    bytes: &[u8],
    format: DemoFormat,
    path: &Path,
    expect: Option<SymbolShape>,
) -> Result<SymbolDemonstrations> {
    let seqs =
        match format {
            DemoFormat::Json => parse_json(bytes, path, expect)?,
            DemoFormat::Csv => parse_csv(bytes, path, expect)?,
            DemoFormat::Npy => return Err(FormatError::invalid(
                path,
                Location::File,
                "discrete demonstrations are .json or .csv files (.npy holds real-valued features)",
            )),
        };
    let features = match expect {
        Some(e) => e.features,
        None => seqs.iter().flatten().flatten().max().map_or(1, |m| m + 1),
    };
    SymbolDemonstrations::new(features, seqs).map_err(|source| FormatError::Demonstrations {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads symbol demonstrations for a discrete model with `features` symbols and horizon
/// `horizon` (see [`parse_symbol_demonstrations`]).
///
/// # Errors
/// As [`parse_symbol_demonstrations`]; [`FormatError::Read`]; [`FormatError::UnknownFormat`]
/// for an extension other than `.json`, `.csv` (or `.npy`).
pub fn read_symbol_demonstrations_for(
    path: &Path,
    features: usize,
    horizon: usize,
) -> Result<SymbolDemonstrations> {
    read_symbols(path, Some(SymbolShape { features, horizon }))
}

/// Reads symbol demonstrations, inferring their shape (see
/// [`parse_symbol_demonstrations`]).
///
/// # Errors
/// As [`read_symbol_demonstrations_for`].
pub fn read_symbol_demonstrations(path: &Path) -> Result<SymbolDemonstrations> {
    read_symbols(path, None)
}

fn read_symbols(path: &Path, expect: Option<SymbolShape>) -> Result<SymbolDemonstrations> {
    let format = DemoFormat::from_path(path)?;
    let bytes = std::fs::read(path).map_err(|source| FormatError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_symbol_demonstrations(&bytes, format, path, expect)
}

/// Encodes symbol demonstrations as JSON (one sequence per line) or CSV (sequences
/// labelled `0..N-1`); reading the bytes back gives the same demonstrations.
///
/// # Panics
/// For [`DemoFormat::Npy`], not a format of the discrete kind.
pub fn encode_symbol_demonstrations(demos: &SymbolDemonstrations, format: DemoFormat) -> Vec<u8> {
    match format {
        DemoFormat::Json => {
            let seqs = (0..demos.len())
                .map(|n| {
                    Json::Array(
                        demos
                            .sequence(n)
                            .into_iter()
                            .map(|z| z.map_or(Json::Null, |z| Json::UInt(z as u64)))
                            .collect(),
                    )
                })
                .collect();
            Json::Object(vec![("sequences".into(), Json::Array(seqs))])
                .pretty()
                .into_bytes()
        }
        DemoFormat::Csv => {
            let mut out = String::from("sequence,step,z\n");
            for n in 0..demos.len() {
                for (t, z) in demos.sequence(n).into_iter().enumerate() {
                    out.push_str(&format!("{n},{t},"));
                    if let Some(z) = z {
                        out.push_str(&z.to_string());
                    }
                    out.push('\n');
                }
            }
            out.into_bytes()
        }
        DemoFormat::Npy => panic!("discrete demonstrations are .json or .csv files"),
    }
}

/// Writes symbol demonstrations atomically, in the format of the file's extension.
///
/// # Errors
/// [`FormatError::UnknownFormat`] (also for `.npy`), [`FormatError::Write`].
pub fn write_symbol_demonstrations(path: &Path, demos: &SymbolDemonstrations) -> Result<()> {
    let format = match DemoFormat::from_path(path)? {
        DemoFormat::Npy => {
            return Err(FormatError::UnknownFormat {
                path: path.to_path_buf(),
            })
        }
        f => f,
    };
    write_atomic(path, &encode_symbol_demonstrations(demos, format))
}

// ---------------------------------------------------------------------------------------
// Policies

/// The `"kind"` of a discrete policy file: always `"discrete"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum DiscreteKind {
    /// `"discrete"`.
    #[serde(rename = "discrete")]
    Discrete,
}

/// A policy file of the discrete kind, as written by `apcd learn`:
///
/// ```text
/// {"method": "natural", "kind": "discrete",
///  "steps": [{"probabilities": [X][U], "value": [X]}, … T+1]}
///
/// {"method": "vanilla", "kind": "discrete",
///  "steps": [{"probabilities": [X][U], "value": [X]}, … T+1],          the mixture
///  "components": [{"log_likelihood": x,
///                  "steps": [{"probabilities": [X][U], "state_posterior": [X],
///                             "value": [X]}, … T+1]}, … N]}
/// ```
///
/// `probabilities[x][u] = π_t(u|x)`; `value[x] = V_t(x)`, `null` where it is infinite (the
/// demonstration is impossible from `x`; the policy there is the prior). For the
/// natural APCD `V_t = V•_t`; for the vanilla mixture `V̄_t(x) = −log((1/N) Σ_n
/// exp(−V*^n_t(x)))`, for a component `V*^n_t`. `state_posterior[x] = p(x_t = x | Z^n)`
/// and `log_likelihood = log p(Z^n)`, under the prior closed loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "lowercase")]
pub enum DiscretePolicyFile {
    /// The N-APCD.
    Natural(DiscreteNaturalFile),
    /// The V-APCD: the mixture and its components.
    Vanilla(DiscreteVanillaFile),
}

/// The N-APCD policy `π•_t(u|x)` and its value `V•_t(x)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscreteNaturalFile {
    /// `"discrete"`.
    pub kind: DiscreteKind,
    /// Steps `t = 0..=T`.
    pub steps: Vec<DiscreteStep>,
}

/// The V-APCD: the mixture policy, then one component per demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscreteVanillaFile {
    /// `"discrete"`.
    pub kind: DiscreteKind,
    /// The mixture `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)`, `t = 0..=T`.
    pub steps: Vec<DiscreteStep>,
    /// The components, in the order of the demonstrations.
    pub components: Vec<DiscreteComponentFile>,
}

/// One step of a discrete policy: `π_t(u|x)` and `V_t(x)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscreteStep {
    /// `probabilities[x][u] = π_t(u|x)`.
    pub probabilities: Vec<Vec<f64>>,
    /// `V_t(x)`, `None` (`null`) where infinite.
    pub value: Vec<Option<f64>>,
}

/// One V-APCD component: the policy conditioned on one demonstration `Z^n`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscreteComponentFile {
    /// `log p(Z^n)` under the prior closed loop.
    pub log_likelihood: f64,
    /// Steps `t = 0..=T`.
    pub steps: Vec<DiscreteComponentStep>,
}

/// One step of a V-APCD component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscreteComponentStep {
    /// `probabilities[x][u] = π*^n_t(u|x)`.
    pub probabilities: Vec<Vec<f64>>,
    /// `p(x_t = x | Z^n)`.
    pub state_posterior: Vec<f64>,
    /// `V*^n_t(x)`, `None` (`null`) where infinite.
    pub value: Vec<Option<f64>>,
}

fn probability_rows(p: &TabularPolicy, t: usize) -> Vec<Vec<f64>> {
    (0..p.states()).map(|x| p.probabilities(t, x)).collect()
}

/// Values with `null` for `+∞`; a NaN is an error.
fn values(v: &[f64], component: Option<usize>, step: usize) -> Result<Vec<Option<f64>>> {
    v.iter()
        .map(|&x| {
            if x.is_nan() {
                Err(FormatError::NonFinitePolicy {
                    field: "value",
                    component,
                    step,
                })
            } else {
                Ok(x.is_finite().then_some(x))
            }
        })
        .collect()
}

impl DiscretePolicyFile {
    /// The file of a discrete N-APCD solution.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] if a value is NaN.
    pub fn natural(sol: &NaturalSolution) -> Result<Self> {
        let steps = (0..=sol.policy.horizon())
            .map(|t| {
                Ok(DiscreteStep {
                    probabilities: probability_rows(&sol.policy, t),
                    value: values(sol.values.v(t), None, t)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(DiscretePolicyFile::Natural(DiscreteNaturalFile {
            kind: DiscreteKind::Discrete,
            steps,
        }))
    }

    /// The file of a discrete V-APCD solution: the mixture, then per component its
    /// policy, smoothing marginals, value and `log p(Z^n)`.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] if a value is NaN or a log-likelihood is not
    /// finite.
    pub fn vanilla(sol: &VanillaSolution) -> Result<Self> {
        let steps = (0..=sol.policy.horizon())
            .map(|t| {
                Ok(DiscreteStep {
                    probabilities: probability_rows(&sol.policy, t),
                    value: values(sol.value(t), None, t)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let components = sol
            .components
            .iter()
            .enumerate()
            .map(|(n, c)| {
                if !c.log_likelihood.is_finite() {
                    return Err(FormatError::NonFinitePolicy {
                        field: "log_likelihood",
                        component: Some(n),
                        step: 0,
                    });
                }
                let steps = (0..=c.policy.horizon())
                    .map(|t| {
                        Ok(DiscreteComponentStep {
                            probabilities: probability_rows(&c.policy, t),
                            state_posterior: c.posterior.probabilities(t),
                            value: values(c.values.v(t), Some(n), t)?,
                        })
                    })
                    .collect::<Result<Vec<_>>>()?;
                Ok(DiscreteComponentFile {
                    log_likelihood: c.log_likelihood,
                    steps,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(DiscretePolicyFile::Vanilla(DiscreteVanillaFile {
            kind: DiscreteKind::Discrete,
            steps,
            components,
        }))
    }

    /// `"natural"` or `"vanilla"`.
    pub fn method(&self) -> &'static str {
        match self {
            DiscretePolicyFile::Natural(_) => "natural",
            DiscretePolicyFile::Vanilla(_) => "vanilla",
        }
    }

    /// The steps of the policy that acts (the mixture for the V-APCD).
    pub fn steps(&self) -> &[DiscreteStep] {
        match self {
            DiscretePolicyFile::Natural(p) => &p.steps,
            DiscretePolicyFile::Vanilla(p) => &p.steps,
        }
    }

    /// The policy that acts (the mixture for the V-APCD) as a [`TabularPolicy`], e.g. to
    /// simulate a learned policy read back from its file.
    ///
    /// # Errors
    /// Steps of different shapes or rows that are not distributions ([`apcd::Error`]).
    pub fn policy(&self) -> apcd::Result<TabularPolicy> {
        let steps = self.steps();
        let states = steps.first().map_or(0, |s| s.probabilities.len());
        let actions = steps
            .first()
            .and_then(|s| s.probabilities.first())
            .map_or(0, Vec::len);
        let mut probs = Vec::with_capacity(steps.len() * states * actions);
        for (t, s) in steps.iter().enumerate() {
            if s.probabilities.len() != states || s.probabilities.iter().any(|r| r.len() != actions)
            {
                return Err(apcd::Error::Invalid {
                    what: "policy".into(),
                    step: Some(t),
                    message: format!("expected {states}×{actions} probabilities"),
                });
            }
            probs.extend(s.probabilities.iter().flatten());
        }
        TabularPolicy::from_probabilities(states, actions, probs)
    }

    /// The policy as compact JSON on one line, ending with a newline (numbers as the
    /// shortest decimals that read back exactly).
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string(self).expect("a policy serializes");
        s.push('\n');
        s
    }
}

/// Parses a discrete policy file (its structure and types; shapes are not checked).
///
/// # Errors
/// [`FormatError::Json`] with the parser's line and column.
pub fn parse_discrete_policy(bytes: &[u8], path: &Path) -> Result<DiscretePolicyFile> {
    serde_json::from_slice(bytes).map_err(|e| FormatError::Json {
        path: path.to_path_buf(),
        location: Location::File,
        message: e.to_string(),
    })
}

/// Reads a discrete policy file (see [`parse_discrete_policy`]).
///
/// # Errors
/// [`FormatError::Read`], [`FormatError::Json`].
pub fn read_discrete_policy(path: &Path) -> Result<DiscretePolicyFile> {
    let bytes = std::fs::read(path).map_err(|source| FormatError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_discrete_policy(&bytes, path)
}

/// Writes a discrete policy file atomically (compact JSON, see
/// [`DiscretePolicyFile::to_json`]).
///
/// # Errors
/// [`FormatError::Write`].
pub fn write_discrete_policy(path: &Path, policy: &DiscretePolicyFile) -> Result<()> {
    write_atomic(path, policy.to_json().as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{parse_model, Model};

    /// A valid discrete model: X = 2, U = 2, Z = 2, T = 2.
    fn text() -> String {
        r#"{
          "kind": "discrete", "horizon": 2, "states": 2, "actions": 2, "features": 2,
          "initial": [1, 0],
          "transition": [[[1, 0], [0.25, 0.75]], [[0, 1], [0.75, 0.25]]],
          "prior": {"per_step": [[[0.5, 0.5], [0.5, 0.5]], [[0.5, 0.5], [0.5, 0.5]], [[0.9, 0.1], [0.1, 0.9]]]},
          "emission": [[[0.9, 0.1], [0.9, 0.1]], [[0.2, 0.8], [0.2, 0.8]]]
        }"#
        .to_string()
    }

    fn parse(s: &str) -> Result<DiscreteModel> {
        match parse_model(s.as_bytes(), Path::new("m.json"))? {
            Model::Discrete(m) => Ok(m),
            other => panic!("not discrete: {}", other.kind()),
        }
    }

    fn err(s: &str) -> String {
        parse(s).unwrap_err().to_string()
    }

    #[test]
    fn reads_a_discrete_model() {
        let m = parse(&text()).unwrap();
        assert_eq!(
            (m.horizon(), m.states(), m.actions(), m.features()),
            (2, 2, 2, 2)
        );
        assert_eq!(m.transition_row(0, 0, 1), &[0.25, 0.75]);
        assert_eq!(m.prior_row(2, 1), &[0.1, 0.9]);
        assert_eq!(m.emission_row(1, 1, 0), &[0.2, 0.8]);
        assert!(m.params().prior.entries().count() == 3);
    }

    #[test]
    fn encode_round_trips_exactly() {
        let m = parse(&text()).unwrap();
        let mut params = m.params().clone();
        params.emission = Steps::PerStep(vec![params.emission.at(0).clone(); 3]);
        params.initial = vec![1.0 / 3.0, 2.0 / 3.0];
        let s = encode_discrete_model(&params, Some("two states"));
        assert!(s.starts_with("{\n  \"kind\": \"discrete\",\n  \"description\": \"two states\","));
        assert!(s.contains("[0.25, 0.75]"), "{s}");
        let back = parse(&s).unwrap();
        assert_eq!(back.params(), &params);
        assert_eq!(encode_discrete_model(back.params(), Some("two states")), s);
    }

    #[test]
    fn structure_errors_name_field_step_and_entry() {
        assert_eq!(
            err(&text().replace("\"states\": 2", "\"state_dim\": 2")),
            "m.json: state_dim: unknown field (expected \"kind\", \"description\", \"horizon\", \"states\", \"actions\", \"features\", \"initial\", \"transition\", \"prior\" or \"emission\")"
        );
        assert_eq!(
            err(&text().replace("\"features\": 2,", "")),
            "m.json: features: missing required field"
        );
        assert_eq!(
            err(&text().replace("\"initial\": [1, 0]", "\"initial\": [1, 0, 0]")),
            "m.json: initial: expected 2 entries (one per state), found 3"
        );
        assert_eq!(
            err(&text().replace("[[0, 1], [0.75, 0.25]]", "[[0, 1], [0.75]]")),
            "m.json: transition, state 1, action 1: expected 2 entries (one per next state), found 1"
        );
        assert_eq!(
            err(&text().replace("[[0.9, 0.1], [0.1, 0.9]]", "[[0.9, 0.1], [0.1, \"x\"]]")),
            "m.json: prior at step 2, state 1, action 1: expected a probability (a number), found the string \"x\""
        );
        assert_eq!(
            err(&text().replace("[[[0.9, 0.1], [0.9, 0.1]], [[0.2, 0.8], [0.2, 0.8]]]", "[[0.9, 0.1], [0.9, 0.1]]")),
            "m.json: emission, state 0, action 0: expected an array of 2 entries (one per symbol), found the number 0.9"
        );
        assert_eq!(
            err(&text().replace("\"states\": 2", "\"states\": 0")),
            "m.json: states: must be at least 1"
        );
        let e = err(&text().replace("[0.25, 0.75]", "[0.25, 1e999]"));
        assert!(
            e.starts_with("m.json: transition, state 0, action 1, next state 1: invalid JSON: number out of range"),
            "{e}"
        );
        let e = err(&text().replace("[[0.9, 0.1], [0.1, 0.9]]", "[[0.9, 0.1], [0.1, NaN]]"));
        assert!(
            e.starts_with("m.json: prior at step 2, state 1, action 1: invalid JSON"),
            "{e}"
        );
    }

    #[test]
    fn library_errors_name_field_step_and_entry() {
        assert_eq!(
            err(&text().replace("[[0.9, 0.1], [0.1, 0.9]]", "[[0.9, 0.1], [0.1, 0.8]]")),
            "m.json: prior at step 2: state 1: sums to 0.9, not 1 (tolerance 1e-9)"
        );
        assert_eq!(
            err(&text().replace("[0.25, 0.75]", "[-0.25, 1.25]")),
            "m.json: transition: state 0, action 1, next state 0: negative probability -0.25"
        );
        assert_eq!(
            err(&text().replace(
                "\"transition\": [[[1, 0], [0.25, 0.75]], [[0, 1], [0.75, 0.25]]]",
                "\"transition\": {\"per_step\": [[[[1, 0], [0.25, 0.75]], [[0, 1], [0.75, 0.25]]]]}"
            )),
            "m.json: transition: expected 2 per-step entries, found 1"
        );
    }

    #[test]
    fn demonstrations_in_both_formats() {
        let shape = SymbolShape {
            features: 3,
            horizon: 2,
        };
        let d = SymbolDemonstrations::new(
            3,
            vec![vec![Some(0), None, Some(2)], vec![None, None, Some(1)]],
        )
        .unwrap();
        for f in [DemoFormat::Json, DemoFormat::Csv] {
            let bytes = encode_symbol_demonstrations(&d, f);
            let name = format!("d.{}", f.extension());
            let back = parse_symbol_demonstrations(&bytes, f, Path::new(&name), Some(shape));
            assert_eq!(back.unwrap(), d, "{f:?}");
            let inferred = parse_symbol_demonstrations(&bytes, f, Path::new(&name), None).unwrap();
            assert_eq!(inferred, d, "{f:?}");
        }
        assert_eq!(
            String::from_utf8(encode_symbol_demonstrations(&d, DemoFormat::Json)).unwrap(),
            "{\n  \"sequences\": [\n    [0, null, 2],\n    [null, null, 1]\n  ]\n}\n"
        );
        assert_eq!(
            String::from_utf8(encode_symbol_demonstrations(&d, DemoFormat::Csv)).unwrap(),
            "sequence,step,z\n0,0,0\n0,1,\n0,2,2\n1,0,\n1,1,\n1,2,1\n"
        );
    }

    fn demo_err(text: &str, format: DemoFormat) -> String {
        let shape = SymbolShape {
            features: 3,
            horizon: 2,
        };
        let name = format!("d.{}", format.extension());
        parse_symbol_demonstrations(text.as_bytes(), format, Path::new(&name), Some(shape))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_demonstrations_are_located() {
        let j = |t: &str| demo_err(t, DemoFormat::Json);
        assert_eq!(
            j(r#"{"sequences": []}"#),
            "d.json: demonstrations: no sequences"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, 1]]}"#),
            "d.json: sequence 0: has 2 steps, the model needs horizon + 1 = 3"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, 1, 2], [0, 3, 1]]}"#),
            "d.json: sequence 1 at step 1: symbol 3 is out of range (the model has 3 feature symbols: 0..=2)"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, 1.5, 2]]}"#),
            "d.json: sequence 0 at step 1: expected a symbol (an integer 0..=2) or null, found the number 1.5"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, [1], 2]]}"#),
            "d.json: sequence 0 at step 1: expected a symbol (an integer 0..=2) or null, found an array (discrete demonstrations hold one symbol per step, not a row)"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, -1, 2]]}"#),
            "d.json: sequence 0 at step 1: expected a symbol (an integer 0..=2) or null, found the number -1"
        );
        assert!(j(r#"{"sequences": [[0, 1, 2]"#).starts_with("d.json: sequence 1: invalid JSON"));
        let c = |t: &str| demo_err(t, DemoFormat::Csv);
        assert_eq!(
            c("sequence,step,z0\n"),
            "d.csv: line 1: the header must be sequence,step,z (one feature symbol per step), found \"sequence,step,z0\""
        );
        assert_eq!(
            c("sequence,step,z\na,0,0\na,1,x\n"),
            "d.csv: line 3, column z: expected a symbol (an integer 0..=2) or an empty field, found \"x\""
        );
        assert_eq!(
            c("sequence,step,z\na,0,0\na,1,5\n"),
            "d.csv: line 3, column z: symbol 5 is out of range (the model has 3 feature symbols: 0..=2)"
        );
        assert_eq!(
            c("sequence,step,z\na,0,0\na,2,1\n"),
            "d.csv: line 3, column step: sequence \"a\": expected step 1, found 2 (steps must be 0, 1, ... in order)"
        );
        assert_eq!(
            c("sequence,step,z\na,0,0\na,1,1\n"),
            "d.csv: line 3: sequence \"a\" ends at step 1: has 2 steps, the model needs horizon + 1 = 3"
        );
        assert_eq!(
            c("sequence,step,z\n"),
            "d.csv: demonstrations: no sequences"
        );
        assert_eq!(
            demo_err("", DemoFormat::Npy),
            "d.npy: discrete demonstrations are .json or .csv files (.npy holds real-valued features)"
        );
    }

    #[test]
    fn policy_files_have_the_issue_layout() {
        let m = parse(&text()).unwrap();
        let d = SymbolDemonstrations::new(2, vec![vec![Some(0), Some(1), Some(1)]]).unwrap();
        let nat = apcd::discrete::natural(&m, &d).unwrap();
        let file = DiscretePolicyFile::natural(&nat).unwrap();
        let json = file.to_json();
        assert!(json.starts_with(
            "{\"method\":\"natural\",\"kind\":\"discrete\",\"steps\":[{\"probabilities\":[["
        ));
        let back = parse_discrete_policy(json.as_bytes(), Path::new("p.json")).unwrap();
        assert_eq!(back, file);
        assert_eq!(back.policy().unwrap().horizon(), 2);
        let van = apcd::discrete::vanilla(&m, &d).unwrap();
        let file = DiscretePolicyFile::vanilla(&van).unwrap();
        let v: serde_json::Value = serde_json::from_str(&file.to_json()).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys.len(), 4);
        for k in ["method", "kind", "steps", "components"] {
            assert!(keys.contains(&k));
        }
        let c = &v["components"][0];
        assert!(c["log_likelihood"].as_f64().unwrap() < 0.0);
        assert_eq!(
            c["steps"][0]["state_posterior"],
            serde_json::json!([1.0, 0.0])
        );
        assert!(parse_discrete_policy(
            b"{\"method\":\"natural\",\"kind\":\"linear\",\"steps\":[]}",
            Path::new("p.json")
        )
        .is_err());
    }

    #[test]
    fn infinite_values_are_null() {
        // Deterministic emission z = x: a state that cannot emit z_t has V_t = ∞.
        let s = text()
            .replace(
                "\"emission\": [[[0.9, 0.1], [0.9, 0.1]], [[0.2, 0.8], [0.2, 0.8]]]",
                "\"emission\": [[[1, 0], [1, 0]], [[0, 1], [0, 1]]]",
            )
            .replace("[0.25, 0.75]", "[0, 1]");
        let m = parse(&s).unwrap();
        let d = SymbolDemonstrations::new(2, vec![vec![Some(0), Some(1), Some(1)]]).unwrap();
        let file = DiscretePolicyFile::natural(&apcd::discrete::natural(&m, &d).unwrap()).unwrap();
        let v: serde_json::Value = serde_json::from_str(&file.to_json()).unwrap();
        assert_eq!(v["steps"][0]["value"][1], serde_json::Value::Null);
        assert!(v["steps"][0]["value"][0].is_f64());
        assert_eq!(
            v["steps"][0]["probabilities"][1],
            serde_json::json!([0.5, 0.5])
        );
    }

    #[test]
    fn tensor_locations_of_parse_failures() {
        use Seg::{Index as I, Key as K};
        let loc = |p: Vec<Seg>| tensor_location(&p).map(|l| l.to_string());
        assert_eq!(
            loc(vec![
                K("transition".into()),
                K("per_step".into()),
                I(3),
                I(1),
                I(0),
                I(2)
            ]),
            Some("transition at step 3, state 1, action 0, next state 2".into())
        );
        assert_eq!(
            loc(vec![K("initial".into()), I(1)]),
            Some("initial, state 1".into())
        );
        assert_eq!(loc(vec![K("initial".into()), K("mean".into()), I(1)]), None);
        assert_eq!(loc(vec![K("transition".into()), K("F".into())]), None);
        assert_eq!(loc(vec![K("horizon".into())]), None);
    }
}
