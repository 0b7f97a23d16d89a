//! Runs the real `apcd` binary on the shipped point-mass example and on broken inputs.

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use tempfile::TempDir;

use crate::common::{apcd, copy_of, files_in, learn, learn_ok, stderr, write_json};
use crate::npy::Npy;

const HORIZON: usize = 50;
const STEPS: usize = HORIZON + 1;
const N: usize = 4;
const M: usize = 2;
const P: usize = 2;
const SEQUENCES: usize = 3;

fn example_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass")
}

/// A temporary directory holding a copy of the example files.
fn workdir() -> TempDir {
    copy_of(
        &example_dir(),
        &["model.json", "demos.json", "demos.npy", "demos.csv"],
    )
}

fn model_value() -> Value {
    serde_json::from_slice(&fs::read(example_dir().join("model.json")).unwrap()).unwrap()
}

fn demos_value() -> Value {
    serde_json::from_slice(&fs::read(example_dir().join("demos.json")).unwrap()).unwrap()
}

fn write_npy(dir: &Path, name: &str, a: &Npy<f64>) {
    crate::npy::write_f64(&dir.join(name), a);
}

/// The example demonstrations as an `(N, T+1, p)` array, NaN for missing.
fn demos_array() -> Npy<f64> {
    let v = demos_value();
    let mut a = Npy::filled(&[SEQUENCES, STEPS, P], f64::NAN);
    for (n, seq) in v["sequences"].as_array().unwrap().iter().enumerate() {
        for (t, row) in seq.as_array().unwrap().iter().enumerate() {
            if let Some(row) = row.as_array() {
                for (i, x) in row.iter().enumerate() {
                    if let Some(x) = x.as_f64() {
                        a.set(&[n, t, i], x);
                    }
                }
            }
        }
    }
    a
}

/// `{"per_step": [m, m, …]}` with `count` copies of `m`.
fn per_step(m: &Value, count: usize) -> Value {
    json!({ "per_step": vec![m.clone(); count] })
}

/// [`crate::common::check_error`] for `apcd learn` (to standard output, a new file, over
/// an existing file).
fn check_error(dir: &Path, args: &[&str], code: i32, fragments: &[&str]) -> String {
    crate::common::check_error(
        dir,
        args,
        code,
        fragments,
        &[None, Some("new-policy.json")],
        "old-policy.json",
    )
}

/// `check_error` for `learn --model model --demos demos --method natural`, exit code 1.
fn check_learn_error(dir: &Path, model: &str, demos: &str, fragments: &[&str]) -> String {
    check_error(
        dir,
        &[
            "learn", "--model", model, "--demos", demos, "--method", "natural",
        ],
        1,
        fragments,
    )
}

// ---------------------------------------------------------------------------------------
// Success

#[test]
fn every_demo_format_gives_the_same_policy() {
    let dir = workdir();
    for method in ["natural", "vanilla"] {
        let json = learn_ok(dir.path(), "model.json", "demos.json", method);
        let npy = learn_ok(dir.path(), "model.json", "demos.npy", method);
        let csv = learn_ok(dir.path(), "model.json", "demos.csv", method);
        assert_eq!(json, npy, "{method}: json vs npy");
        assert_eq!(json, csv, "{method}: json vs csv");
    }
}

fn shape(v: &Value) -> (usize, usize) {
    let rows = v.as_array().expect("matrix");
    let cols = rows[0].as_array().expect("row").len();
    assert!(rows.iter().all(|r| r.as_array().unwrap().len() == cols));
    assert!(rows
        .iter()
        .flat_map(|r| r.as_array().unwrap())
        .all(Value::is_f64));
    (rows.len(), cols)
}

fn len(v: &Value) -> usize {
    let a = v.as_array().expect("vector");
    assert!(a.iter().all(Value::is_f64));
    a.len()
}

fn keys(v: &Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

fn sorted(k: &[&str]) -> Vec<String> {
    let mut k: Vec<String> = k.iter().map(|s| s.to_string()).collect();
    k.sort();
    k
}

fn check_header(p: &Value, method: &str) {
    assert_eq!(p["method"], method);
    assert_eq!(p["horizon"], HORIZON);
    assert_eq!(p["state_dim"], N);
    assert_eq!(p["action_dim"], M);
}

#[test]
fn natural_policy_has_the_spec_layout() {
    let dir = workdir();
    let text = learn_ok(dir.path(), "model.json", "demos.csv", "natural");
    assert!(text.starts_with("{\"method\":\"natural\",\"horizon\":50,"));
    let p: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        keys(&p),
        sorted(&["method", "horizon", "state_dim", "action_dim", "steps"])
    );
    check_header(&p, "natural");
    let steps = p["steps"].as_array().unwrap();
    assert_eq!(steps.len(), STEPS);
    for s in steps {
        assert_eq!(
            keys(s),
            sorted(&["gain", "offset", "cov", "value_hessian", "value_gradient"])
        );
        assert_eq!(shape(&s["gain"]), (M, N));
        assert_eq!(len(&s["offset"]), M);
        assert_eq!(shape(&s["cov"]), (M, M));
        assert_eq!(shape(&s["value_hessian"]), (N, N));
        assert_eq!(len(&s["value_gradient"]), N);
    }
}

#[test]
fn vanilla_policy_has_the_spec_layout() {
    let dir = workdir();
    let text = learn_ok(dir.path(), "model.json", "demos.json", "vanilla");
    let p: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        keys(&p),
        sorted(&["method", "horizon", "state_dim", "action_dim", "components"])
    );
    check_header(&p, "vanilla");
    let comps = p["components"].as_array().unwrap();
    assert_eq!(comps.len(), SEQUENCES);
    for c in comps {
        assert_eq!(keys(c), sorted(&["log_likelihood", "steps"]));
        assert!(c["log_likelihood"].as_f64().unwrap().is_finite());
        let steps = c["steps"].as_array().unwrap();
        assert_eq!(steps.len(), STEPS);
        for s in steps {
            assert_eq!(
                keys(s),
                sorted(&[
                    "gain",
                    "offset",
                    "cov",
                    "state_mean",
                    "state_cov",
                    "value_hessian",
                    "value_gradient"
                ])
            );
            assert_eq!(shape(&s["gain"]), (M, N));
            assert_eq!(len(&s["offset"]), M);
            assert_eq!(shape(&s["cov"]), (M, M));
            assert_eq!(len(&s["state_mean"]), N);
            assert_eq!(shape(&s["state_cov"]), (N, N));
            assert_eq!(shape(&s["value_hessian"]), (N, N));
            assert_eq!(len(&s["value_gradient"]), N);
        }
    }
    // The components differ: each follows its own demonstration to its own goal.
    assert_ne!(
        comps[0]["steps"][HORIZON]["state_mean"],
        comps[1]["steps"][HORIZON]["state_mean"]
    );
}

#[test]
fn the_policy_is_what_the_library_computes() {
    let dir = workdir();
    let model = apcd_formats::linear::read_model(&dir.path().join("model.json")).unwrap();
    let demos =
        apcd_formats::linear::read_demonstrations_for(&dir.path().join("demos.npy"), P, HORIZON)
            .unwrap();
    let natural =
        apcd_formats::linear::PolicyFile::natural(&apcd::linear::natural(&model, &demos).unwrap())
            .unwrap()
            .to_json();
    assert_eq!(
        learn_ok(dir.path(), "model.json", "demos.npy", "natural"),
        natural
    );
    let vanilla =
        apcd_formats::linear::PolicyFile::vanilla(&apcd::linear::vanilla(&model, &demos).unwrap())
            .unwrap()
            .to_json();
    assert_eq!(
        learn_ok(dir.path(), "model.json", "demos.npy", "vanilla"),
        vanilla
    );
}

#[test]
fn stdout_equals_the_out_file_and_the_summary_line() {
    let dir = workdir();
    for method in ["natural", "vanilla"] {
        let out = learn(dir.path(), "model.json", "demos.csv", method);
        assert!(out.status.success());
        assert_eq!(
            stderr(&out),
            format!("apcd: {method} APCD, horizon 50, 3 sequences -> stdout\n")
        );
        let name = format!("{method}.json");
        // Written twice: the second run replaces the first file.
        for _ in 0..2 {
            let to_file = apcd(
                &[
                    "learn",
                    "--model",
                    "model.json",
                    "--demos",
                    "demos.csv",
                    "--method",
                    method,
                    "--out",
                    &name,
                ],
                dir.path(),
            );
            assert!(to_file.status.success(), "{}", stderr(&to_file));
            assert!(to_file.stdout.is_empty());
            assert_eq!(
                stderr(&to_file),
                format!("apcd: {method} APCD, horizon 50, 3 sequences -> {name}\n")
            );
            assert_eq!(fs::read(dir.path().join(&name)).unwrap(), out.stdout);
        }
    }
    let mut want = vec![
        "demos.csv",
        "demos.json",
        "demos.npy",
        "model.json",
        "natural.json",
        "vanilla.json",
    ];
    want.sort();
    assert_eq!(files_in(dir.path()), want, "no temporary file is left");
}

#[test]
fn one_sequence_is_singular() {
    let dir = workdir();
    let mut d = demos_value();
    d["sequences"].as_array_mut().unwrap().truncate(1);
    write_json(dir.path(), "one.json", &d);
    let out = learn(dir.path(), "model.json", "one.json", "vanilla");
    assert!(out.status.success());
    assert_eq!(
        stderr(&out),
        "apcd: vanilla APCD, horizon 50, 1 sequence -> stdout\n"
    );
    let p: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(p["components"].as_array().unwrap().len(), 1);
}

#[test]
fn help_explains_options_and_formats() {
    let dir = workdir();
    let out = apcd(&["--help"], dir.path());
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for word in [
        "learn",
        "per_step",
        ".npy",
        ".csv",
        "sequence,step,z0",
        "null",
        "NaN",
    ] {
        assert!(text.contains(word), "apcd --help lacks {word:?}:\n{text}");
    }
    let out = apcd(&["learn", "--help"], dir.path());
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for word in [
        "--model",
        "--demos",
        "--method",
        "--out",
        "natural",
        "vanilla",
        "value_hessian",
        "state_mean",
        "log_likelihood",
        "atomically",
    ] {
        assert!(
            text.contains(word),
            "apcd learn --help lacks {word:?}:\n{text}"
        );
    }
}

// ---------------------------------------------------------------------------------------
// Command-line usage errors (clap's exit code 2, still one line)

#[test]
fn unknown_method_is_a_usage_error() {
    let dir = workdir();
    let msg = check_error(
        dir.path(),
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.csv",
            "--method",
            "greedy",
        ],
        2,
        &["'greedy'", "--method", "natural", "vanilla"],
    );
    assert!(msg.contains("see 'apcd --help'"), "{msg}");
}

#[test]
fn missing_arguments_and_commands_are_usage_errors() {
    let dir = workdir();
    check_error(
        dir.path(),
        &["learn", "--model", "model.json", "--method", "natural"],
        2,
        &["--demos"],
    );
    check_error(dir.path(), &["teach"], 2, &["'teach'"]);
    let out = apcd(&[], dir.path());
    assert_eq!(out.status.code(), Some(2));
    // The command list grows with the commands (`learn`, `rollout`, …).
    let msg = stderr(&out);
    assert!(
        msg.starts_with("apcd: error: no command given (commands: learn")
            && msg.ends_with("; see 'apcd --help')\n")
            && msg.lines().count() == 1,
        "{msg}"
    );
}

// ---------------------------------------------------------------------------------------
// Bad input files (exit code 1)

#[test]
fn unreadable_files() {
    let dir = workdir();
    check_learn_error(
        dir.path(),
        "missing.json",
        "demos.csv",
        &["missing.json: cannot read: "],
    );
    check_learn_error(
        dir.path(),
        "model.json",
        "missing.npy",
        &["missing.npy: cannot read: "],
    );
    fs::create_dir(dir.path().join("sub.json")).unwrap();
    check_learn_error(
        dir.path(),
        "sub.json",
        "demos.csv",
        &["sub.json: cannot read: "],
    );
    fs::remove_dir(dir.path().join("sub.json")).unwrap();
}

#[test]
fn unknown_demo_extension() {
    let dir = workdir();
    fs::copy(dir.path().join("demos.csv"), dir.path().join("demos.txt")).unwrap();
    let msg = check_learn_error(dir.path(), "model.json", "demos.txt", &[]);
    assert_eq!(
        msg,
        "apcd: error: demos.txt: unknown demonstration format '.txt' (expected a .json, .npy or .csv file)"
    );
}

#[test]
fn malformed_json() {
    let dir = workdir();
    let text = fs::read_to_string(dir.path().join("model.json")).unwrap();
    fs::write(dir.path().join("cut.json"), &text[..text.len() / 2]).unwrap();
    check_learn_error(
        dir.path(),
        "cut.json",
        "demos.csv",
        &["cut.json: ", "invalid JSON: EOF while parsing"],
    );
    fs::write(
        dir.path().join("comma.json"),
        text.replacen("\"horizon\": 50,", "\"horizon\": 50,,", 1),
    )
    .unwrap();
    check_learn_error(
        dir.path(),
        "comma.json",
        "demos.csv",
        &["comma.json: ", "invalid JSON: ", "line 3"],
    );
    fs::write(dir.path().join("d.json"), "{\"sequences\": [[[1, 2]]").unwrap();
    check_learn_error(
        dir.path(),
        "model.json",
        "d.json",
        &["d.json: ", "invalid JSON: EOF while parsing"],
    );
    // A CSV file is not a model.
    check_learn_error(
        dir.path(),
        "demos.csv",
        "demos.csv",
        &["demos.csv: invalid JSON: expected value at line 1 column 1"],
    );
}

#[test]
fn missing_unknown_and_mistyped_fields() {
    let dir = workdir();
    let mut m = model_value();
    m["emission"].as_object_mut().unwrap().remove("R");
    write_json(dir.path(), "m.json", &m);
    let msg = check_learn_error(dir.path(), "m.json", "demos.csv", &[]);
    assert_eq!(
        msg,
        "apcd: error: m.json: emission.R: missing required field"
    );

    let mut m = model_value();
    m["prior"]["s"] = m["prior"]["S"].clone();
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: prior.s: unknown field"],
    );

    let mut m = model_value();
    m["horizon"] = json!("50");
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: horizon: expected a non-negative integer"],
    );

    let mut m = model_value();
    m["transition"]["Q"][1][2] = json!("0");
    write_json(dir.path(), "m.json", &m);
    let msg = check_learn_error(dir.path(), "m.json", "demos.csv", &[]);
    assert_eq!(
        msg,
        "apcd: error: m.json: transition.Q, row 1, column 2: expected a number, found the string \"0\""
    );

    let mut m = model_value();
    m["transition"]["F"][2].as_array_mut().unwrap().pop();
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: transition.F, row 2: ragged matrix"],
    );
}

#[test]
fn kind_dispatch() {
    let dir = workdir();
    let mut m = model_value();
    m["kind"] = json!("linear_gaussian");
    write_json(dir.path(), "lg.json", &m);
    assert!(learn(dir.path(), "lg.json", "demos.csv", "natural")
        .status
        .success());
    // A linear-Gaussian model relabelled "discrete" is read as a discrete model, and its
    // first linear-Gaussian field is rejected by name.
    m["kind"] = json!("discrete");
    write_json(dir.path(), "m.json", &m);
    let msg = check_learn_error(dir.path(), "m.json", "demos.csv", &[]);
    assert!(
        msg.starts_with("apcd: error: m.json: action_dim: unknown field"),
        "{msg}"
    );
    m["kind"] = json!("tabular");
    write_json(dir.path(), "k.json", &m);
    let msg = check_learn_error(dir.path(), "k.json", "demos.csv", &[]);
    assert!(msg.contains("kind") && msg.contains("tabular"), "{msg}");
}

#[test]
fn wrong_dimensions() {
    let dir = workdir();
    // transition.F per step, with a 4x5 matrix at step 3.
    let mut m = model_value();
    let f = m["transition"]["F"].clone();
    let mut ps = per_step(&f, HORIZON);
    for row in ps["per_step"][3].as_array_mut().unwrap() {
        row.as_array_mut().unwrap().pop();
    }
    m["transition"]["F"] = ps;
    write_json(dir.path(), "m.json", &m);
    let msg = check_learn_error(dir.path(), "m.json", "demos.csv", &[]);
    assert_eq!(
        msg,
        "apcd: error: m.json: transition.F at step 3: expected 4x6, found 4x5"
    );

    // A declared dimension that does not match the arrays.
    let mut m = model_value();
    m["state_dim"] = json!(3);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: initial.mean: expected 3x1, found 4x1"],
    );

    // emission.G with a wrong width, constant.
    let mut m = model_value();
    m["emission"]["G"] = json!([[1, 0, 0, 0], [0, 1, 0, 0]]);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: emission.G: expected 2x6, found 2x4"],
    );
}

#[test]
fn wrong_per_step_counts() {
    let dir = workdir();
    let mut m = model_value();
    m["emission"]["R"] = per_step(&m["emission"]["R"].clone(), HORIZON);
    write_json(dir.path(), "m.json", &m);
    let msg = check_learn_error(dir.path(), "m.json", "demos.csv", &[]);
    assert_eq!(
        msg,
        "apcd: error: m.json: emission.R: expected 51 per-step entries, found 50"
    );

    let mut m = model_value();
    m["transition"]["Q"] = per_step(&m["transition"]["Q"].clone(), STEPS);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: transition.Q: expected 50 per-step entries, found 51"],
    );
}

#[test]
fn covariances_that_are_not_positive_definite() {
    let dir = workdir();
    // prior.S per step, indefinite at step 17.
    let mut m = model_value();
    let mut ps = per_step(&m["prior"]["S"].clone(), STEPS);
    ps["per_step"][17] = json!([[100.0, 0.0], [0.0, -1.0]]);
    m["prior"]["S"] = ps;
    write_json(dir.path(), "m.json", &m);
    let msg = check_learn_error(dir.path(), "m.json", "demos.csv", &[]);
    assert_eq!(
        msg,
        "apcd: error: m.json: prior.S at step 17: not positive definite"
    );

    // emission.R singular (positive semidefinite is not enough).
    let mut m = model_value();
    m["emission"]["R"] = json!([[1e-4, 0.0], [0.0, 0.0]]);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: emission.R: not positive definite"],
    );

    // Not symmetric.
    let mut m = model_value();
    m["emission"]["R"] = json!([[1e-4, 1e-5], [0.0, 1e-4]]);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: emission.R: not symmetric"],
    );

    // initial.cov with a negative eigenvalue.
    let mut m = model_value();
    m["initial"]["cov"][2][2] = json!(-0.01);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: initial.cov: not positive semidefinite"],
    );
}

#[test]
fn process_noise_that_is_not_positive_semidefinite() {
    let dir = workdir();
    let mut m = model_value();
    let mut ps = per_step(&m["transition"]["Q"].clone(), HORIZON);
    ps["per_step"][5][3][3] = json!(-0.02);
    m["transition"]["Q"] = ps;
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.csv",
        &["m.json: transition.Q at step 5: not positive semidefinite (smallest eigenvalue -"],
    );
    // A singular (zero) Q is allowed: deterministic dynamics.
    let mut m = model_value();
    m["transition"]["Q"] = json!([[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]);
    write_json(dir.path(), "zero-q.json", &m);
    assert!(learn(dir.path(), "zero-q.json", "demos.csv", "vanilla")
        .status
        .success());
}

#[test]
fn non_finite_numbers_in_the_model() {
    // JSON has no NaN or infinity: a literal NaN is a syntax error, and a number too large
    // for f64 (serde_json refuses to round it to infinity) is "number out of range"; both
    // name the field being read.
    let dir = workdir();
    let mut m = model_value();
    m["transition"]["Q"][0][0] = json!(123456789.25);
    let text = serde_json::to_string_pretty(&m).unwrap();
    assert!(text.contains("123456789.25"));
    fs::write(
        dir.path().join("big.json"),
        text.replace("123456789.25", "1e999"),
    )
    .unwrap();
    check_learn_error(
        dir.path(),
        "big.json",
        "demos.csv",
        &["big.json: transition.Q, row 0, column 0: invalid JSON: number out of range at line"],
    );
    fs::write(
        dir.path().join("neg.json"),
        text.replace("123456789.25", "-1e999"),
    )
    .unwrap();
    check_learn_error(
        dir.path(),
        "neg.json",
        "demos.csv",
        &["neg.json: transition.Q, row 0, column 0: invalid JSON: number out of range"],
    );

    let mut m = model_value();
    m["emission"]["R"] = per_step(&m["emission"]["R"].clone(), STEPS);
    m["emission"]["R"]["per_step"][17][1][1] = json!(123456789.25);
    let text = serde_json::to_string_pretty(&m).unwrap();
    fs::write(
        dir.path().join("nan.json"),
        text.replace("123456789.25", "NaN"),
    )
    .unwrap();
    check_learn_error(
        dir.path(),
        "nan.json",
        "demos.csv",
        &["nan.json: emission.R at step 17, row 1, column 1: invalid JSON: expected value at line"],
    );
}

#[test]
fn non_finite_demonstrations_in_npy() {
    let dir = workdir();
    let mut a = demos_array();
    a.set(&[1, 7, 0], f64::INFINITY);
    write_npy(dir.path(), "inf.npy", &a);
    let msg = check_learn_error(dir.path(), "model.json", "inf.npy", &[]);
    assert_eq!(
        msg,
        "apcd: error: inf.npy: sequence 1 at step 7, feature 0: not a finite number (inf); a missing entry is NaN"
    );
    // In CSV too.
    let csv = fs::read_to_string(dir.path().join("demos.csv")).unwrap();
    let bad: Vec<String> = csv
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 5 {
                "0,4,-inf,0.1".to_string()
            } else {
                l.to_string()
            }
        })
        .collect();
    fs::write(dir.path().join("inf.csv"), bad.join("\n")).unwrap();
    check_learn_error(
        dir.path(),
        "model.json",
        "inf.csv",
        &["inf.csv: line 6, column z0: not a finite number"],
    );
}

#[test]
fn demonstrations_of_the_wrong_length() {
    let dir = workdir();
    // JSON: sequence 1 has one step too few.
    let mut d = demos_value();
    d["sequences"][1].as_array_mut().unwrap().pop();
    write_json(dir.path(), "short.json", &d);
    let msg = check_learn_error(dir.path(), "model.json", "short.json", &[]);
    assert_eq!(
        msg,
        "apcd: error: short.json: sequence 1: has 50 steps, the model needs horizon + 1 = 51"
    );
    // npy: every sequence one step too long.
    let a = demos_array();
    let mut long = Npy::filled(&[SEQUENCES, STEPS + 1, P], f64::NAN);
    for n in 0..SEQUENCES {
        for t in 0..STEPS {
            for i in 0..P {
                long.set(&[n, t, i], a.at(&[n, t, i]));
            }
        }
    }
    write_npy(dir.path(), "long.npy", &long);
    check_learn_error(
        dir.path(),
        "model.json",
        "long.npy",
        &["long.npy: array of shape (3, 52, 2): the model needs (N, 51, 2)"],
    );
    // CSV: sequence 0 stops at step 49.
    let csv = fs::read_to_string(dir.path().join("demos.csv")).unwrap();
    let cut: String = csv
        .lines()
        .filter(|l| !l.starts_with("0,50,"))
        .map(|l| format!("{l}\n"))
        .collect();
    fs::write(dir.path().join("short.csv"), cut).unwrap();
    let msg = check_learn_error(dir.path(), "model.json", "short.csv", &[]);
    assert_eq!(
        msg,
        "apcd: error: short.csv: line 51: sequence \"0\" ends at step 49: has 50 steps, the model needs horizon + 1 = 51"
    );
    // CSV: a step skipped.
    let gap: String = csv
        .lines()
        .filter(|l| !l.starts_with("2,17,"))
        .map(|l| format!("{l}\n"))
        .collect();
    fs::write(dir.path().join("gap.csv"), gap).unwrap();
    let msg = check_learn_error(dir.path(), "model.json", "gap.csv", &[]);
    assert_eq!(
        msg,
        "apcd: error: gap.csv: line 121, column step: sequence \"2\": expected step 17, found 18 (steps must be 0, 1, ... in order)"
    );
}

#[test]
fn demonstrations_of_the_wrong_width() {
    let dir = workdir();
    let mut d = demos_value();
    d["sequences"][2][9]
        .as_array_mut()
        .unwrap()
        .push(json!(0.5));
    write_json(dir.path(), "wide.json", &d);
    let msg = check_learn_error(dir.path(), "model.json", "wide.json", &[]);
    assert_eq!(
        msg,
        "apcd: error: wide.json: sequence 2 at step 9: has 3 features, the model has feature_dim 2"
    );
    let a = Npy::filled(&[SEQUENCES, STEPS, 3], 0.0);
    write_npy(dir.path(), "wide.npy", &a);
    check_learn_error(
        dir.path(),
        "model.json",
        "wide.npy",
        &["wide.npy: array of shape (3, 51, 3): the model needs (N, 51, 2)"],
    );
    let csv = fs::read_to_string(dir.path().join("demos.csv")).unwrap();
    let wide: String = csv
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 0 {
                format!("{l},z2\n")
            } else {
                format!("{l},1\n")
            }
        })
        .collect();
    fs::write(dir.path().join("wide.csv"), wide).unwrap();
    check_learn_error(
        dir.path(),
        "model.json",
        "wide.csv",
        &["wide.csv: line 1: the header has 3 feature columns, the model has feature_dim 2"],
    );
    // A CSV line with a field too few.
    let narrow: String = csv
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i == 30 {
                "0,29,0.5\n".to_string()
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    fs::write(dir.path().join("narrow.csv"), narrow).unwrap();
    check_learn_error(
        dir.path(),
        "model.json",
        "narrow.csv",
        &["narrow.csv: line 31: has 3 fields, the header has 4"],
    );
}

#[test]
fn zero_sequences() {
    let dir = workdir();
    fs::write(dir.path().join("none.json"), "{\"sequences\": []}").unwrap();
    fs::write(dir.path().join("none.csv"), "sequence,step,z0,z1\n").unwrap();
    write_npy(dir.path(), "none.npy", &Npy::filled(&[0, STEPS, P], 0.0));
    for name in ["none.json", "none.csv", "none.npy"] {
        let msg = check_learn_error(dir.path(), "model.json", name, &[]);
        assert_eq!(
            msg,
            format!("apcd: error: {name}: demonstrations: no sequences")
        );
    }
}

#[test]
fn bad_out_targets() {
    let dir = workdir();
    let out = apcd(
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.csv",
            "--method",
            "natural",
            "--out",
            "no/such/dir/p.json",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(
        stderr(&out),
        "apcd: error: no/such/dir/p.json: cannot write: the directory no/such/dir does not exist\n"
    );
    fs::create_dir(dir.path().join("taken")).unwrap();
    let out = apcd(
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.csv",
            "--method",
            "natural",
            "--out",
            "taken",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).starts_with("apcd: error: taken: cannot write: "));
    assert!(files_in(&dir.path().join("taken")).is_empty());
    assert_eq!(files_in(dir.path()).len(), 5, "{:?}", files_in(dir.path()));
}
