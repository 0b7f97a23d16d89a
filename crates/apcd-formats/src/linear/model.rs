//! Linear-Gaussian model files (docs/derivation.md §6): the fields of `"kind": "linear_gaussian"` (the
//! default), read through [`crate::read_model`], and their encoding.

use std::path::Path;

use nalgebra::{DMatrix, DVector};

use apcd::linear::{
    Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition,
};
use apcd::Steps;

use crate::atomic::write_atomic;
use crate::error::{FormatError, Location, Result};
use crate::fields::{matrix, steps, vector, Obj};
use crate::json::Json;
use crate::model::{Model, KIND_LINEAR_GAUSSIAN};

/// Reads a model file that must hold a linear-Gaussian model (see [`crate::read_model`]).
pub fn read_model(path: &Path) -> Result<LinearGaussianModel> {
    match crate::read_model(path)? {
        Model::LinearGaussian(m) => Ok(m),
        other => Err(FormatError::invalid(
            path,
            Location::field("kind"),
            format!(
                "expected a \"{KIND_LINEAR_GAUSSIAN}\" model, found \"{}\"",
                other.kind()
            ),
        )),
    }
}

/// The shape of the first step's matrix and whether it is per step (`None` for an empty
/// `per_step` list, which the model's validation reports).
fn first_shape(s: &Steps<DMatrix<f64>>) -> Option<((usize, usize), Option<usize>)> {
    match s {
        Steps::Constant(v) => Some((v.shape(), None)),
        Steps::PerStep(v) => v.first().map(|a| (a.shape(), Some(0))),
    }
}

/// A declared size (`state_dim`, …) must match the array the file gives for it; the message
/// is the model validation's (`initial.mean: expected 3x1, found 4x1`).
fn check_declared(
    path: &Path,
    field: &str,
    expected: (usize, usize),
    found: Option<((usize, usize), Option<usize>)>,
) -> Result<()> {
    let Some((found, step)) = found else {
        return Ok(());
    };
    // Zero is the model validation's to report ("must be at least 1").
    if found == expected || expected.0 == 0 || expected.1 == 0 {
        return Ok(());
    }
    Err(FormatError::invalid(
        path,
        Location::Field {
            field: field.into(),
            step,
            detail: None,
        },
        format!(
            "expected {}x{}, found {}x{}",
            expected.0, expected.1, found.0, found.1
        ),
    ))
}

/// The parameters of a linear-Gaussian model file, checked for structure only (shapes,
/// step counts and definiteness are the library's to check).
pub(crate) fn linear_gaussian_params(obj: &Obj<'_>, path: &Path) -> Result<LinearGaussianParams> {
    obj.check_keys(&[
        "kind",
        "description",
        "horizon",
        "state_dim",
        "action_dim",
        "feature_dim",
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
    let n = obj.usize("state_dim")?;
    let m = obj.usize("action_dim")?;
    let p = obj.usize("feature_dim")?;

    let section = |key: &str, allowed: &[&str]| -> Result<Obj<'_>> {
        let o = Obj::new(obj.required(key)?, key, path)?;
        o.check_keys(allowed)?;
        Ok(o)
    };
    let mats = |o: &Obj<'_>, key: &str| -> Result<Steps<DMatrix<f64>>> {
        steps(o.required(key)?, path, &o.child(key), matrix)
    };
    let opt_mats = |o: &Obj<'_>, key: &str, r: usize, c: usize| -> Result<Steps<DMatrix<f64>>> {
        match o.get(key) {
            Some(v) => steps(v, path, &o.child(key), matrix),
            None => Ok(Steps::Constant(DMatrix::zeros(r, c))),
        }
    };
    let opt_vecs = |o: &Obj<'_>, key: &str, len: usize| -> Result<Steps<DVector<f64>>> {
        match o.get(key) {
            Some(v) => steps(v, path, &o.child(key), vector),
            None => Ok(Steps::Constant(DVector::zeros(len))),
        }
    };

    let ini = section("initial", &["mean", "cov"])?;
    let initial = InitialState {
        mean: vector(ini.required("mean")?, path, "initial.mean", None)?,
        cov: matrix(ini.required("cov")?, path, "initial.cov", None)?,
    };
    // Declared sizes are checked against arrays the file gives before any default (zeros of
    // size n, m, p) is allocated: `"state_dim": 1e15` is an error, not an abort.
    check_declared(
        path,
        "initial.mean",
        (n, 1),
        Some(((initial.mean.len(), 1), None)),
    )?;
    let tr = section("transition", &["F", "f", "Q"])?;
    let transition = Transition {
        matrix: mats(&tr, "F")?,
        offset: opt_vecs(&tr, "f", n)?,
        cov: mats(&tr, "Q")?,
    };
    let pr = section("prior", &["K", "k", "S"])?;
    let prior_cov = mats(&pr, "S")?;
    check_declared(path, "prior.S", (m, m), first_shape(&prior_cov))?;
    let prior = Prior {
        gain: opt_mats(&pr, "K", m, n)?,
        offset: opt_vecs(&pr, "k", m)?,
        cov: prior_cov,
    };
    let em = section("emission", &["G", "g", "R"])?;
    let emission_cov = mats(&em, "R")?;
    check_declared(path, "emission.R", (p, p), first_shape(&emission_cov))?;
    let emission = Emission {
        matrix: mats(&em, "G")?,
        offset: opt_vecs(&em, "g", p)?,
        cov: emission_cov,
    };
    Ok(LinearGaussianParams {
        horizon,
        state_dim: n,
        action_dim: m,
        feature_dim: p,
        initial,
        transition,
        prior,
        emission,
    })
}

pub(crate) fn matrix_json(a: &DMatrix<f64>) -> Json {
    Json::Array(
        (0..a.nrows())
            .map(|r| Json::Array((0..a.ncols()).map(|c| Json::number(a[(r, c)])).collect()))
            .collect(),
    )
}

pub(crate) fn vector_json(v: &DVector<f64>) -> Json {
    Json::Array(v.iter().map(|&x| Json::number(x)).collect())
}

pub(crate) fn steps_json<T>(s: &Steps<T>, one: fn(&T) -> Json) -> Json {
    match s {
        Steps::Constant(v) => one(v),
        Steps::PerStep(vs) => Json::Object(vec![(
            "per_step".into(),
            Json::Array(vs.iter().map(one).collect()),
        )]),
    }
}

/// Whether an optional field can be left out (it is the constant zero).
fn is_zero<T>(s: &Steps<T>, values: fn(&T) -> &[f64]) -> bool {
    matches!(s, Steps::Constant(v) if values(v).iter().all(|&x| x == 0.0))
}

fn mat_values(a: &DMatrix<f64>) -> &[f64] {
    a.as_slice()
}

fn vec_values(v: &DVector<f64>) -> &[f64] {
    v.as_slice()
}

/// Encodes linear-Gaussian model parameters as a model file (docs/derivation.md §6): one matrix row per
/// line, constant parameters as one value, per-step ones as `{"per_step": [...]}`, and the
/// optional `f`, `k`, `g`, `K` left out when they are the constant zero. Reading the text
/// back with [`crate::parse_model`] gives the same parameters bit for bit.
///
/// `description`, if given, is written as the top-level `"description"` field.
pub fn encode_model(params: &LinearGaussianParams, description: Option<&str>) -> String {
    let mut top: Vec<(String, Json)> = Vec::new();
    if let Some(d) = description {
        top.push(("description".into(), Json::String(d.into())));
    }
    top.push(("horizon".into(), Json::UInt(params.horizon as u64)));
    top.push(("state_dim".into(), Json::UInt(params.state_dim as u64)));
    top.push(("action_dim".into(), Json::UInt(params.action_dim as u64)));
    top.push(("feature_dim".into(), Json::UInt(params.feature_dim as u64)));
    top.push((
        "initial".into(),
        Json::Object(vec![
            ("mean".into(), vector_json(&params.initial.mean)),
            ("cov".into(), matrix_json(&params.initial.cov)),
        ]),
    ));
    let section = |fields: Vec<(&str, Json, bool)>| {
        Json::Object(
            fields
                .into_iter()
                .filter(|(_, _, keep)| *keep)
                .map(|(k, v, _)| (k.to_string(), v))
                .collect(),
        )
    };
    let tr = &params.transition;
    top.push((
        "transition".into(),
        section(vec![
            ("F", steps_json(&tr.matrix, matrix_json), true),
            (
                "f",
                steps_json(&tr.offset, vector_json),
                !is_zero(&tr.offset, vec_values),
            ),
            ("Q", steps_json(&tr.cov, matrix_json), true),
        ]),
    ));
    let pr = &params.prior;
    top.push((
        "prior".into(),
        section(vec![
            (
                "K",
                steps_json(&pr.gain, matrix_json),
                !is_zero(&pr.gain, mat_values),
            ),
            (
                "k",
                steps_json(&pr.offset, vector_json),
                !is_zero(&pr.offset, vec_values),
            ),
            ("S", steps_json(&pr.cov, matrix_json), true),
        ]),
    ));
    let em = &params.emission;
    top.push((
        "emission".into(),
        section(vec![
            ("G", steps_json(&em.matrix, matrix_json), true),
            (
                "g",
                steps_json(&em.offset, vector_json),
                !is_zero(&em.offset, vec_values),
            ),
            ("R", steps_json(&em.cov, matrix_json), true),
        ]),
    ));
    Json::Object(top).pretty()
}

/// Writes a model file atomically (see [`encode_model`] and [`write_atomic`]).
pub fn write_model(
    path: &Path,
    params: &LinearGaussianParams,
    description: Option<&str>,
) -> Result<()> {
    write_atomic(path, encode_model(params, description).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{parse_model, Model};
    use nalgebra::{dmatrix, dvector};

    /// A valid model with n = 2, m = 1, p = 1, T = 2.
    fn text() -> String {
        r#"{
          "horizon": 2, "state_dim": 2, "action_dim": 1, "feature_dim": 1,
          "initial": {"mean": [0, 0], "cov": [[1, 0], [0, 1]]},
          "transition": {"F": [[1, 0.1, 0], [0, 1, 0.1]], "Q": [[0.01, 0], [0, 0.01]]},
          "prior": {"S": [[1]]},
          "emission": {"G": [[1, 0, 0]], "R": [[0.1]]}
        }"#
        .to_string()
    }

    fn parse(s: &str) -> Result<Model> {
        parse_model(s.as_bytes(), Path::new("m.json"))
    }

    fn err(s: &str) -> String {
        parse(s).unwrap_err().to_string()
    }

    #[test]
    fn reads_a_model_with_defaults() {
        let Model::LinearGaussian(m) = parse(&text()).unwrap() else {
            panic!("a linear-Gaussian model")
        };
        let p = m.params();
        assert_eq!(
            (p.horizon, p.state_dim, p.action_dim, p.feature_dim),
            (2, 2, 1, 1)
        );
        assert_eq!(p.transition.offset, Steps::Constant(dvector![0.0, 0.0]));
        assert_eq!(p.prior.gain, Steps::Constant(dmatrix![0.0, 0.0]));
        assert_eq!(p.prior.offset, Steps::Constant(dvector![0.0]));
        assert_eq!(p.emission.offset, Steps::Constant(dvector![0.0]));
        assert_eq!(
            p.transition.matrix,
            Steps::Constant(dmatrix![1.0, 0.1, 0.0; 0.0, 1.0, 0.1])
        );
    }

    #[test]
    fn kinds() {
        let with_kind = |k: &str| text().replacen('{', &format!("{{\"kind\": {k},"), 1);
        assert!(parse(&with_kind("\"linear_gaussian\"")).is_ok());
        // A linear-Gaussian model's fields are not those of a discrete one.
        assert!(err(&with_kind("\"discrete\"")).starts_with("m.json: state_dim: unknown field"));
        assert_eq!(
            err(&with_kind("\"tabular\"")),
            "m.json: kind: unknown model kind \"tabular\" (expected one of \"linear_gaussian\", \"discrete\", \"planar_arm\", \"pendulum\", \"serial_arm\")"
        );
        assert_eq!(
            err(&with_kind("3")),
            "m.json: kind: expected a string, found the number 3"
        );
    }

    #[test]
    fn structural_errors_name_the_field() {
        assert_eq!(
            err(&text().replace("\"horizon\": 2,", "")),
            "m.json: horizon: missing required field"
        );
        assert_eq!(
            err(&text().replace("\"prior\": {\"S\": [[1]]}", "\"prior\": {\"s\": [[1]]}")),
            "m.json: prior.s: unknown field (expected \"K\", \"k\" or \"S\")"
        );
        assert_eq!(
            err(&text().replace("\"prior\"", "\"priors\"")),
            "m.json: priors: unknown field (expected \"kind\", \"description\", \"horizon\", \"state_dim\", \"action_dim\", \"feature_dim\", \"initial\", \"transition\", \"prior\" or \"emission\")"
        );
        assert_eq!(
            err(&text().replace("[[1, 0.1, 0], [0, 1, 0.1]]", "[[1, 0.1, 0], [0, 1]]")),
            "m.json: transition.F, row 1: ragged matrix: row 1 has length 2, row 0 has length 3"
        );
        assert_eq!(
            err(&text().replace("\"mean\": [0, 0]", "\"mean\": [0, \"0\"]")),
            "m.json: initial.mean, entry 1: expected a number, found the string \"0\""
        );
        assert_eq!(err("[1, 2]"), "m.json: expected an object, found an array");
        assert_eq!(
            err(&text().replace("\"state_dim\": 2", "\"state_dim\": \"2\"")),
            "m.json: state_dim: expected a non-negative integer, found the string \"2\""
        );
        assert_eq!(
            err(&text().replace("\"initial\": {", "\"initial\": 1, \"x\": {")),
            "m.json: x: unknown field (expected \"kind\", \"description\", \"horizon\", \"state_dim\", \"action_dim\", \"feature_dim\", \"initial\", \"transition\", \"prior\" or \"emission\")"
        );
    }

    #[test]
    fn json_errors_name_the_field() {
        let e = err(&text().replace("[[0.01, 0], [0, 0.01]]", "[[0.01, 0], [0, 1e999]]"));
        assert!(
            e.starts_with(
                "m.json: transition.Q, row 1, column 1: invalid JSON: number out of range at line"
            ),
            "{e}"
        );
        let e = err(&text().replace(
            "\"R\": [[0.1]]",
            "\"R\": {\"per_step\": [[[0.1]], [[NaN]]]}",
        ));
        assert!(
            e.starts_with("m.json: emission.R at step 1, row 0, column 0: invalid JSON: expected value at line"),
            "{e}"
        );
        let e = err(&text().replace("\"mean\": [0, 0]", "\"mean\": [0, -1e400]"));
        assert!(
            e.starts_with("m.json: initial.mean, entry 1: invalid JSON"),
            "{e}"
        );
        let e = err("{\"horizon\": 2,");
        assert!(
            e.starts_with("m.json: invalid JSON: EOF while parsing"),
            "{e}"
        );
    }

    #[test]
    fn library_errors_name_the_field_and_step() {
        assert_eq!(
            err(&text().replace(
                "\"F\": [[1, 0.1, 0], [0, 1, 0.1]]",
                "\"F\": {\"per_step\": [[[1, 0.1, 0], [0, 1, 0.1]], [[1, 0.1], [0, 1]]]}"
            )),
            "m.json: transition.F at step 1: expected 2x3, found 2x2"
        );
        assert_eq!(
            err(&text().replace(
                "\"R\": [[0.1]]",
                "\"R\": {\"per_step\": [[[0.1]], [[0.1]]]}"
            )),
            "m.json: emission.R: expected 3 per-step entries, found 2"
        );
        assert_eq!(
            err(&text().replace(
                "\"R\": [[0.1]]",
                "\"R\": {\"per_step\": [[[0.1]], [[0.1]], [[-0.1]]]}"
            )),
            "m.json: emission.R at step 2: not positive definite"
        );
        assert!(
            err(&text().replace("[[0.01, 0], [0, 0.01]]", "[[0.01, 0], [0, -0.01]]"))
                .starts_with("m.json: transition.Q: not positive semidefinite")
        );
        assert_eq!(
            err(&text().replace("\"state_dim\": 2", "\"state_dim\": 0")),
            "m.json: state_dim: must be at least 1"
        );
    }

    #[test]
    fn encode_round_trips_exactly() {
        let Model::LinearGaussian(m) = parse(&text()).unwrap() else {
            panic!("a linear-Gaussian model")
        };
        let mut params = m.params().clone();
        params.emission.offset =
            Steps::PerStep(vec![dvector![0.1], dvector![1.0 / 3.0], dvector![-2e-7]]);
        params.prior.cov = Steps::PerStep(vec![dmatrix![1.0], dmatrix![2.0], dmatrix![3.5]]);
        let s = encode_model(&params, Some("test model"));
        assert!(s.contains("\"description\": \"test model\""));
        assert!(!s.contains("\"K\""), "zero K is left out:\n{s}");
        let Model::LinearGaussian(back) = parse(&s).unwrap() else {
            panic!("a linear-Gaussian model")
        };
        assert_eq!(back.params(), &params);
        assert_eq!(encode_model(back.params(), Some("test model")), s);
    }
}
