//! Issue 23, item 17 (the formats' part): one-line messages that say what is wrong in the
//! terms of the file the user wrote, for a policy file of another kind or method than the
//! reader's, a horizon beyond the limit, and a UTF-8 byte-order mark (read in JSON as in
//! CSV).

use std::path::Path;

use serde_json::{json, Value};

use crate::linear::{self, PolicyArrays};
use crate::{discrete, nonlinear, parse_model, DemoFormat, Model};

/// The linear-Gaussian test model (n = 2, m = 1, p = 1, T = 2).
const LINEAR_MODEL: &str = r#"{
  "horizon": 2, "state_dim": 2, "action_dim": 1, "feature_dim": 1,
  "initial": {"mean": [0, 0], "cov": [[1, 0], [0, 1]]},
  "transition": {"F": [[1, 0.1, 0], [0, 1, 0.1]], "Q": [[0.01, 0], [0, 0.01]]},
  "prior": {"S": [[1]]},
  "emission": {"G": [[1, 0, 0]], "R": [[0.1]]}
}"#;

/// The discrete test model (2 states, 2 actions, 2 symbols, T = 2).
const DISCRETE_MODEL: &str = r#"{"kind": "discrete", "horizon": 2, "states": 2, "actions": 2, "features": 2,
 "initial": [0.5, 0.5],
 "transition": [[[0.9, 0.1], [0.1, 0.9]], [[0.5, 0.5], [0.2, 0.8]]],
 "prior": [[0.5, 0.5], [0.5, 0.5]],
 "emission": [[[0.8, 0.2], [0.8, 0.2]], [[0.1, 0.9], [0.1, 0.9]]]}"#;

const PENDULUM_MODEL: &str = r#"{"kind": "pendulum", "horizon": 2, "dt": 0.05, "length": 1,
    "mass": 1, "gravity": 9.81, "damping": 0.1,
    "initial": {"mean": [0.5, 0], "cov": [[0.01,0],[0,0.01]]},
    "process_cov": [[1e-4,0],[0,1e-4]],
    "prior": {"S": [[1]]},
    "feature_cov": [[0.01,0],[0,0.01]]}"#;

fn linear_model() -> apcd::linear::LinearGaussianModel {
    match parse_model(LINEAR_MODEL.as_bytes(), Path::new("m.json")).unwrap() {
        Model::LinearGaussian(m) => m,
        _ => unreachable!(),
    }
}

fn discrete_model() -> apcd::discrete::DiscreteModel {
    match parse_model(DISCRETE_MODEL.as_bytes(), Path::new("m.json")).unwrap() {
        Model::Discrete(m) => m,
        _ => unreachable!(),
    }
}

/// The linear policy files: natural and vanilla, as JSON text.
fn linear_policies() -> (String, String) {
    let m = linear_model();
    let d = apcd::Demonstrations::new(1, vec![vec![vec![Some(0.0)], vec![Some(0.1)], vec![None]]])
        .unwrap();
    let nat = PolicyArrays::natural(&apcd::linear::natural(&m, &d).unwrap()).unwrap();
    let van = PolicyArrays::vanilla(&apcd::linear::vanilla(&m, &d).unwrap()).unwrap();
    (nat.to_json(), van.to_json())
}

/// The discrete policy files: natural and vanilla, as JSON text.
fn discrete_policies() -> (String, String) {
    let m = discrete_model();
    let d =
        apcd::discrete::SymbolDemonstrations::new(2, vec![vec![Some(0), Some(1), None]]).unwrap();
    let nat = discrete::PolicyFile::natural(&apcd::discrete::natural(&m, &d).unwrap()).unwrap();
    let van = discrete::PolicyFile::vanilla(&apcd::discrete::vanilla(&m, &d).unwrap()).unwrap();
    (nat.to_json(), van.to_json())
}

/// A linear natural policy file with the fields a nonlinear model's `learn` adds.
fn nonlinear_natural(linear_natural: &str) -> String {
    let mut v: Value = serde_json::from_str(linear_natural).unwrap();
    v["iterations"] = json!(7);
    v["converged"] = json!(true);
    for s in v["steps"].as_array_mut().unwrap() {
        s["nominal_state"] = json!([0.0, 0.0]);
        s["nominal_action"] = json!([0.0]);
    }
    v.to_string()
}

/// `dir/name` holding `text`.
fn file(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn one_line(e: crate::FormatError) -> String {
    let s = e.to_string();
    assert!(!s.contains('\n'), "{s}");
    s
}

#[test]
fn a_policy_file_of_another_kind_says_which_kind_it_is() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let (lin_nat, lin_van) = linear_policies();
    let (dis_nat, dis_van) = discrete_policies();
    let nonlin = nonlinear_natural(&lin_nat);
    let lm = linear_model();
    let dm = discrete_model();
    let shown = |p: &Path| p.display().to_string();

    // Read for a linear-Gaussian model (`rollout`, `evaluate`).
    for (name, text, what) in [
        (
            "dn.json",
            &dis_nat,
            "a discrete policy file (\"kind\": \"discrete\")",
        ),
        (
            "dv.json",
            &dis_van,
            "a discrete policy file (\"kind\": \"discrete\")",
        ),
        (
            "nn.json",
            &nonlin,
            "a nonlinear model's policy file (it has \"iterations\")",
        ),
    ] {
        let p = file(d, name, text);
        assert_eq!(
            one_line(linear::read_policy_for(&p, &lm).unwrap_err()),
            format!("{}: {what}; the model is linear-Gaussian", shown(&p))
        );
        // Without a model (a library reading the file by itself).
        assert_eq!(
            one_line(linear::parse_policy(text.as_bytes(), Path::new("p.json")).unwrap_err()),
            format!("p.json: {what}; expected a linear-Gaussian policy file")
        );
    }
    // Read for a discrete model.
    for (name, text, what) in [
        (
            "ln.json",
            &lin_nat,
            "a linear-Gaussian policy file (it has \"horizon\")",
        ),
        (
            "lv.json",
            &lin_van,
            "a linear-Gaussian policy file (it has \"horizon\")",
        ),
        (
            "nn.json",
            &nonlin,
            "a nonlinear model's policy file (it has \"iterations\")",
        ),
    ] {
        let p = file(d, name, text);
        assert_eq!(
            one_line(discrete::read_policy_for(&p, &dm).unwrap_err()),
            format!("{}: {what}; the model is discrete", shown(&p))
        );
        assert_eq!(
            one_line(discrete::parse_policy(text.as_bytes(), Path::new("p.json")).unwrap_err()),
            format!("p.json: {what}; expected a discrete policy file")
        );
    }
    // Read for a nonlinear model.
    let pendulum = parse_model(PENDULUM_MODEL.as_bytes(), Path::new("m.json")).unwrap();
    let pendulum = pendulum.as_nonlinear().unwrap();
    let p = file(d, "dn.json", &dis_nat);
    assert_eq!(
        one_line(nonlinear::read_nonlinear_policy(&p, pendulum).unwrap_err()),
        format!(
            "{}: a discrete policy file (\"kind\": \"discrete\"); the model is nonlinear",
            shown(&p)
        )
    );
}

#[test]
fn a_policy_file_whose_method_disagrees_with_its_layout_says_so() {
    let (lin_nat, lin_van) = linear_policies();
    let (dis_nat, dis_van) = discrete_policies();
    let path = Path::new("p.json");
    let swap = |text: &str, method: &str| {
        let mut v: Value = serde_json::from_str(text).unwrap();
        v["method"] = json!(method);
        v.to_string()
    };
    assert_eq!(
        one_line(linear::parse_policy(swap(&lin_nat, "vanilla").as_bytes(), path).unwrap_err()),
        "p.json: method: \"vanilla\", but the layout of a natural policy file (\"steps\", no \"components\")"
    );
    assert_eq!(
        one_line(linear::parse_policy(swap(&lin_van, "natural").as_bytes(), path).unwrap_err()),
        "p.json: method: \"natural\", but the layout of a vanilla policy file (\"components\", no \"steps\")"
    );
    assert_eq!(
        one_line(discrete::parse_policy(swap(&dis_van, "natural").as_bytes(), path).unwrap_err()),
        "p.json: method: \"natural\", but the layout of a vanilla policy file (\"components\")"
    );
    assert_eq!(
        one_line(discrete::parse_policy(swap(&dis_nat, "vanilla").as_bytes(), path).unwrap_err()),
        "p.json: method: \"vanilla\", but the layout of a natural policy file (no \"components\")"
    );
    // Any other mistake keeps the parser's message, naming the field.
    let mut v: Value = serde_json::from_str(&lin_nat).unwrap();
    v["steps"][1]["gian"] = json!(1);
    let e = one_line(linear::parse_policy(v.to_string().as_bytes(), path).unwrap_err());
    assert!(e.contains("unknown field `gian`"), "{e}");
}

#[test]
fn a_horizon_beyond_the_limit_is_an_error_naming_it_and_the_limit() {
    let limit = crate::fields::MAX_HORIZON;
    let with =
        |text: &str, h: String| text.replacen("\"horizon\": 2", &format!("\"horizon\": {h}"), 1);
    for text in [LINEAR_MODEL, DISCRETE_MODEL] {
        for h in [u64::MAX.to_string(), (limit as u64 + 1).to_string()] {
            let e = one_line(
                parse_model(with(text, h.clone()).as_bytes(), Path::new("m.json")).unwrap_err(),
            );
            assert_eq!(
                e,
                format!("m.json: horizon: {h} is beyond the limit of {limit} steps")
            );
        }
    }
    let e = parse_model(
        with(PENDULUM_MODEL, u64::MAX.to_string()).as_bytes(),
        Path::new("m.json"),
    )
    .unwrap_err();
    assert_eq!(
        one_line(e),
        format!(
            "m.json: horizon: {} is beyond the limit of {limit} steps",
            u64::MAX
        )
    );
    // The limit itself is a horizon like any other.
    let Model::LinearGaussian(m) = parse_model(
        with(LINEAR_MODEL, limit.to_string()).as_bytes(),
        Path::new("m.json"),
    )
    .unwrap() else {
        unreachable!()
    };
    assert_eq!(m.horizon(), limit);
}

const BOM: &[u8] = b"\xEF\xBB\xBF";

fn with_bom(text: &str) -> Vec<u8> {
    [BOM, text.as_bytes()].concat()
}

#[test]
fn json_files_with_a_byte_order_mark_are_read_as_csv_files_are() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let path = Path::new("f.json");
    // Models of every kind.
    for text in [LINEAR_MODEL, DISCRETE_MODEL] {
        let a = parse_model(text.as_bytes(), path).unwrap();
        let b = parse_model(&with_bom(text), path).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }
    parse_model(&with_bom(PENDULUM_MODEL), path).unwrap();
    // Demonstrations: JSON (the located reader and the fast path for a model), CSV.
    let demos = r#"{"sequences": [[[0.5], null, [1.5]], [[1], [2], [3]]]}"#;
    let table =
        linear::parse_feature_table(demos.as_bytes(), DemoFormat::Json, path, None).unwrap();
    assert_eq!(
        linear::parse_feature_table(&with_bom(demos), DemoFormat::Json, path, None).unwrap(),
        table
    );
    let p = d.join("d.json");
    std::fs::write(&p, with_bom(demos)).unwrap();
    assert_eq!(
        linear::read_demonstrations_for(&p, 1, 2).unwrap(),
        table.to_demonstrations().unwrap()
    );
    let csv = "sequence,step,z0\n0,0,0.5\n0,1,\n0,2,1.5\n1,0,1\n1,1,2\n1,2,3\n";
    assert_eq!(
        linear::parse_feature_table(&with_bom(csv), DemoFormat::Csv, Path::new("d.csv"), None)
            .unwrap(),
        table
    );
    let symbols = r#"{"sequences": [[0, null, 1]]}"#;
    assert_eq!(
        discrete::parse_demonstrations(&with_bom(symbols), DemoFormat::Json, path, None).unwrap(),
        discrete::parse_demonstrations(symbols.as_bytes(), DemoFormat::Json, path, None).unwrap()
    );
    // Policies of every kind.
    let (lin_nat, lin_van) = linear_policies();
    for text in [&lin_nat, &lin_van] {
        assert_eq!(
            linear::parse_policy(&with_bom(text), path).unwrap(),
            linear::parse_policy(text.as_bytes(), path).unwrap()
        );
    }
    let (dis_nat, _) = discrete_policies();
    assert_eq!(
        discrete::parse_policy(&with_bom(&dis_nat), path).unwrap(),
        discrete::parse_policy(dis_nat.as_bytes(), path).unwrap()
    );
    let p = d.join("nn.json");
    std::fs::write(&p, with_bom(&nonlinear_natural(&lin_nat))).unwrap();
    assert_eq!(
        nonlinear::read_nonlinear_policy_file(&p).unwrap(),
        linear::parse_policy(lin_nat.as_bytes(), path).unwrap()
    );
    // Only at the start: a mark anywhere else is not whitespace in JSON.
    let late = [b" ", BOM, LINEAR_MODEL.as_bytes()].concat();
    assert!(parse_model(&late, path).is_err());
}
