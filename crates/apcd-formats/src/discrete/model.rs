//! Discrete model files: `{"kind": "discrete", …}`, see [the module](super).

use std::path::Path;

use apcd::discrete::{DiscreteModel, DiscreteParams};
use apcd::Steps;

use crate::atomic::write_atomic;
use crate::error::{FormatError, Location, Result};
use crate::fields::{at, Obj};
use crate::json::{Json, Seg};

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
    let horizon = obj.horizon()?;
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
        state_dim: x,
        action_dim: u,
        feature_dim: z,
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
pub fn read_model(path: &Path) -> Result<DiscreteModel> {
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
pub fn encode_model(params: &DiscreteParams, description: Option<&str>) -> String {
    let (x, u, z) = (params.state_dim, params.action_dim, params.feature_dim);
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

/// Writes a discrete model file atomically (see [`encode_model`]).
///
/// # Errors
/// [`FormatError::Write`].
pub fn write_model(path: &Path, params: &DiscreteParams, description: Option<&str>) -> Result<()> {
    write_atomic(path, encode_model(params, description).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::super::fixtures::{err, parse, text};
    use super::*;

    #[test]
    fn reads_a_discrete_model() {
        let m = parse(&text()).unwrap();
        assert_eq!(
            (m.horizon(), m.state_dim(), m.action_dim(), m.feature_dim()),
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
        let s = encode_model(&params, Some("two states"));
        assert!(s.starts_with("{\n  \"kind\": \"discrete\",\n  \"description\": \"two states\","));
        assert!(s.contains("[0.25, 0.75]"), "{s}");
        let back = parse(&s).unwrap();
        assert_eq!(back.params(), &params);
        assert_eq!(encode_model(back.params(), Some("two states")), s);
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
