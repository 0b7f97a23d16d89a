//! Runs the real `apcd` binary on the shipped grid-world example (`"kind": "discrete"`)
//! and on broken discrete inputs: the policy files have exactly the documented layout (README, "Discrete models"),
//! JSON and CSV demonstrations give the same policy, the output is what the library
//! computes, and every bad input is one line naming the file, the field and the step,
//! with nothing written.

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use tempfile::TempDir;

use crate::common::{apcd, copy_of, files_in, learn, learn_ok, read_json, stderr, write_json};

#[allow(dead_code)]
#[path = "../../../apcd-formats/examples/make_grid_world.rs"]
mod make_grid_world;

const HORIZON: usize = 12;
const STEPS: usize = HORIZON + 1;
const X: usize = 20;
const U: usize = 5;
const SEQUENCES: usize = 3;

fn example_dir() -> PathBuf {
    make_grid_world::default_dir()
}

/// A temporary directory holding a copy of the example files.
fn workdir() -> TempDir {
    copy_of(&example_dir(), &["model.json", "demos.json", "demos.csv"])
}

fn model_value() -> Value {
    read_json(&example_dir().join("model.json"))
}

/// A failing `learn` run (standard output, a new `--out` file, over an existing one):
/// exit code 1, one line `apcd: error: …` containing every fragment, nothing written.
fn check_learn_error(
    dir: &Path,
    model: &str,
    demos: &str,
    method: &str,
    fragments: &[&str],
) -> String {
    let args = [
        "learn", "--model", model, "--demos", demos, "--method", method,
    ];
    crate::common::check_error(
        dir,
        &args,
        1,
        fragments,
        &[None, Some("new-policy.json")],
        "old-policy.json",
    )
}

fn keys(v: &Value) -> Vec<&str> {
    let mut k: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
    k.sort();
    k
}

fn sorted<'a>(k: &[&'a str]) -> Vec<&'a str> {
    let mut k = k.to_vec();
    k.sort();
    k
}

/// `[X][U]` probabilities, each row a distribution.
fn check_probabilities(v: &Value) {
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), X);
    for r in rows {
        let r = r.as_array().unwrap();
        assert_eq!(r.len(), U);
        let s: f64 = r.iter().map(|p| p.as_f64().unwrap()).sum();
        assert!((s - 1.0).abs() < 1e-12);
        assert!(r.iter().all(|p| p.as_f64().unwrap() >= 0.0));
    }
}

/// `[X]` values: numbers or `null`.
fn check_values(v: &Value) {
    let a = v.as_array().unwrap();
    assert_eq!(a.len(), X);
    assert!(a
        .iter()
        .all(|x| x.is_null() || x.as_f64().is_some_and(|x| x >= 0.0)));
}

// ---------------------------------------------------------------------------------------
// The example and the output

#[test]
fn shipped_files_are_what_the_generator_writes() {
    for (name, bytes) in make_grid_world::files() {
        let shipped = fs::read(example_dir().join(name))
            .unwrap_or_else(|e| panic!("examples/grid_world/{name}: {e}"));
        assert!(
            shipped == bytes,
            "examples/grid_world/{name} differs from the generator's output; \
             regenerate with `cargo run -p apcd-formats --example make_grid_world`"
        );
    }
    let dir = example_dir();
    let model = apcd_formats::discrete::read_model(&dir.join("model.json")).unwrap();
    assert_eq!(model.params(), &make_grid_world::model_params());
    let want = make_grid_world::demonstrations();
    for name in ["demos.json", "demos.csv"] {
        let path = dir.join(name);
        assert_eq!(
            apcd_formats::discrete::read_demonstrations_for(&path, 5, HORIZON).unwrap(),
            want
        );
    }
    assert_eq!((want.len(), want.steps()), (SEQUENCES, STEPS));
}

#[test]
fn json_and_csv_demonstrations_give_the_same_policy() {
    let dir = workdir();
    for method in ["natural", "vanilla"] {
        assert_eq!(
            learn_ok(dir.path(), "model.json", "demos.json", method),
            learn_ok(dir.path(), "model.json", "demos.csv", method),
            "{method}"
        );
    }
}

#[test]
fn natural_policy_has_the_documented_layout() {
    let dir = workdir();
    let text = learn_ok(dir.path(), "model.json", "demos.json", "natural");
    assert!(text.starts_with("{\"method\":\"natural\",\"kind\":\"discrete\",\"steps\":["));
    assert!(text.ends_with("}\n") && text.lines().count() == 1);
    let p: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(keys(&p), sorted(&["method", "kind", "steps"]));
    let steps = p["steps"].as_array().unwrap();
    assert_eq!(steps.len(), STEPS);
    for s in steps {
        assert_eq!(keys(s), sorted(&["probabilities", "value"]));
        check_probabilities(&s["probabilities"]);
        check_values(&s["value"]);
    }
    // The teacher climbs: from the bottom row the most likely action is "up" (0).
    let pi = &steps[0]["probabilities"][make_grid_world::state(0, 1)];
    let pi: Vec<f64> = pi
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_f64().unwrap())
        .collect();
    assert!(pi[0] > 0.5 && pi[1..].iter().all(|&p| p < pi[0]), "{pi:?}");
}

#[test]
fn vanilla_policy_has_the_documented_layout() {
    let dir = workdir();
    let text = learn_ok(dir.path(), "model.json", "demos.csv", "vanilla");
    assert!(text.starts_with("{\"method\":\"vanilla\",\"kind\":\"discrete\",\"steps\":["));
    let p: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(keys(&p), sorted(&["method", "kind", "steps", "components"]));
    let steps = p["steps"].as_array().unwrap();
    assert_eq!(steps.len(), STEPS);
    for s in steps {
        assert_eq!(keys(s), sorted(&["probabilities", "value"]));
        check_probabilities(&s["probabilities"]);
        check_values(&s["value"]);
    }
    let comps = p["components"].as_array().unwrap();
    assert_eq!(comps.len(), SEQUENCES);
    for c in comps {
        assert_eq!(keys(c), sorted(&["log_likelihood", "steps"]));
        let l = c["log_likelihood"].as_f64().unwrap();
        assert!(l.is_finite() && l < 0.0);
        let steps = c["steps"].as_array().unwrap();
        assert_eq!(steps.len(), STEPS);
        for s in steps {
            assert_eq!(
                keys(s),
                sorted(&["probabilities", "state_posterior", "value"])
            );
            check_probabilities(&s["probabilities"]);
            check_values(&s["value"]);
            let post = s["state_posterior"].as_array().unwrap();
            assert_eq!(post.len(), X);
            let total: f64 = post.iter().map(|p| p.as_f64().unwrap()).sum();
            assert!((total - 1.0).abs() < 1e-12);
        }
        // Everyone starts on the bottom row.
        for p in &steps[0]["state_posterior"].as_array().unwrap()[4..] {
            assert_eq!(*p, json!(0.0));
        }
    }
}

#[test]
fn the_policy_is_what_the_library_computes() {
    let dir = workdir();
    let model = apcd_formats::discrete::read_model(&dir.path().join("model.json")).unwrap();
    let demos =
        apcd_formats::discrete::read_demonstrations_for(&dir.path().join("demos.csv"), 5, HORIZON)
            .unwrap();
    let nat = apcd_formats::discrete::PolicyFile::natural(
        &apcd::discrete::natural(&model, &demos).unwrap(),
    )
    .unwrap();
    let text = learn_ok(dir.path(), "model.json", "demos.csv", "natural");
    assert_eq!(text, nat.to_json());
    let van = apcd::discrete::vanilla(&model, &demos).unwrap();
    let file = apcd_formats::discrete::PolicyFile::vanilla(&van).unwrap();
    let text = learn_ok(dir.path(), "model.json", "demos.csv", "vanilla");
    assert_eq!(text, file.to_json());
    // Read back, the file's policy is the library's mixture.
    let back = apcd_formats::discrete::parse_policy(text.as_bytes(), Path::new("p.json")).unwrap();
    assert_eq!(back, file);
    let pi = back.policy().unwrap();
    for t in 0..STEPS {
        for x in 0..X {
            assert_eq!(pi.probabilities(t, x), van.policy.probabilities(t, x));
        }
    }
}

#[test]
fn summary_line_and_out_file() {
    let dir = workdir();
    let out = learn(dir.path(), "model.json", "demos.json", "natural");
    assert!(out.status.success());
    assert_eq!(
        stderr(&out),
        "apcd: natural APCD (discrete), horizon 12, 3 sequences -> stdout\n"
    );
    let to_file = apcd(
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--out",
            "p.json",
        ],
        dir.path(),
    );
    assert!(to_file.status.success());
    assert!(to_file.stdout.is_empty());
    assert_eq!(fs::read(dir.path().join("p.json")).unwrap(), out.stdout);
    assert_eq!(
        stderr(&to_file),
        "apcd: natural APCD (discrete), horizon 12, 3 sequences -> p.json\n"
    );
    // The vanilla mixture reports the (step, state) pairs no run can reach from the
    // bottom row (the top rows early on): the prior there.
    let out = learn(dir.path(), "model.json", "demos.json", "vanilla");
    let msg = stderr(&out);
    assert!(
        msg.starts_with("apcd: vanilla APCD (discrete), horizon 12, 3 sequences, prior policy at ")
            && msg.ends_with(
                " (step, state) pairs unreachable from the initial distribution -> stdout\n"
            ),
        "{msg}"
    );
    assert_eq!(
        files_in(dir.path()),
        vec!["demos.csv", "demos.json", "model.json", "p.json"]
    );
}

#[test]
fn impossible_states_have_null_values_and_the_prior() {
    // Read the row without error: a state on another row than the reading is impossible.
    let dir = workdir();
    let mut m = model_value();
    let exact: Vec<Value> = (0..X)
        .map(|x| {
            let row: Vec<f64> = (0..5).map(|z| if z == x / 4 { 1.0 } else { 0.0 }).collect();
            json!(vec![row; U])
        })
        .collect();
    m["emission"] = json!(exact);
    write_json(dir.path(), "exact.json", &m);
    // Only the first reading: (with slips, no policy could make a climb certain, so
    // the N-APCD would find every state impossible from a longer demonstration).
    fs::write(
        dir.path().join("d.json"),
        r#"{"sequences": [[0, null, null, null, null, null, null, null, null, null, null, null, null]]}"#,
    )
    .unwrap();
    for method in ["natural", "vanilla"] {
        let p: Value =
            serde_json::from_str(&learn_ok(dir.path(), "exact.json", "d.json", method)).unwrap();
        let step = &p["steps"][0];
        // Row 0 is possible at t = 0, the other rows are not (V = ∞: null, the prior).
        for x in 0..X {
            if x < 4 {
                assert!(step["value"][x].is_f64(), "{method}: {x}");
            } else {
                assert!(step["value"][x].is_null(), "{method}: {x}");
                assert_eq!(step["probabilities"][x], json!([0.2, 0.2, 0.2, 0.2, 0.2]));
            }
        }
    }
}

#[test]
fn help_describes_the_discrete_formats() {
    let dir = workdir();
    let out = apcd(&["learn", "--help"], dir.path());
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for word in [
        "discrete",
        "probabilities",
        "state_posterior",
        "sequence,step,z",
        "null",
    ] {
        assert!(
            text.contains(word),
            "apcd learn --help lacks {word:?}:\n{text}"
        );
    }
}

// ---------------------------------------------------------------------------------------
// Bad input

#[test]
fn distributions_that_do_not_sum_to_one() {
    let dir = workdir();
    let mut m = model_value();
    let t = m["transition"].clone();
    let mut steps = vec![t; HORIZON];
    steps[3][2][0][6] = json!(0.5); // state 2, action 0: 0.75 → 0.5
    m["transition"] = json!({ "per_step": steps });
    write_json(dir.path(), "m.json", &m);
    let msg = check_learn_error(dir.path(), "m.json", "demos.json", "natural", &[]);
    assert_eq!(
        msg,
        "apcd: error: m.json: transition at step 3: state 2, action 0: sums to 0.75, not 1 (tolerance 1e-9)"
    );
    let mut m = model_value();
    m["prior"][7][4] = json!(-0.2);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.json",
        "vanilla",
        &["m.json: prior: state 7, action 4: negative probability -0.2"],
    );
    let mut m = model_value();
    m["initial"][0] = json!(0.5);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.json",
        "natural",
        &["m.json: initial: sums to 1.25, not 1 (tolerance 1e-9)"],
    );
}

#[test]
fn wrong_shapes_and_step_counts() {
    let dir = workdir();
    let mut m = model_value();
    m["emission"][3][1].as_array_mut().unwrap().pop();
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.json",
        "natural",
        &["m.json: emission, state 3, action 1: expected 5 entries (one per symbol), found 4"],
    );
    let mut m = model_value();
    m["prior"] = json!({ "per_step": vec![m["prior"].clone(); HORIZON] });
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.json",
        "natural",
        &["m.json: prior: expected 13 per-step entries, found 12"],
    );
    let mut m = model_value();
    m["states"] = json!(0);
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.json",
        "natural",
        &["m.json: states: must be at least 1"],
    );
    let mut m = model_value();
    m.as_object_mut().unwrap().remove("emission");
    write_json(dir.path(), "m.json", &m);
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.json",
        "natural",
        &["m.json: emission: missing required field"],
    );
    // A number JSON cannot hold, inside a per-step tensor.
    let text = fs::read_to_string(example_dir().join("model.json"))
        .unwrap()
        .replacen("\"prior\": [", "\"prior\": {\"per_step\": [[", 1);
    let text = text.replacen("\n  ],\n  \"emission\"", "\n  ]]},\n  \"emission\"", 1);
    let text = text.replacen(
        "[0.2, 0.2, 0.2, 0.2, 0.2]",
        "[0.2, 0.2, 1e999, 0.2, 0.2]",
        1,
    );
    fs::write(dir.path().join("m.json"), text).unwrap();
    check_learn_error(
        dir.path(),
        "m.json",
        "demos.json",
        "natural",
        &["m.json: prior at step 0, state 0, action 2: invalid JSON: number out of range"],
    );
}

#[test]
fn bad_demonstrations() {
    let dir = workdir();
    let write = |name: &str, text: &str| fs::write(dir.path().join(name), text).unwrap();
    write(
        "d.json",
        r#"{"sequences": [[0, 1, 2, 3, 4, 4, 4, 4, 4, 4, 4, 4, 5]]}"#,
    );
    check_learn_error(
        dir.path(),
        "model.json",
        "d.json",
        "natural",
        &["d.json: sequence 0 at step 12: symbol 5 is out of range (the model has 5 feature symbols: 0..=4)"],
    );
    write("d.json", r#"{"sequences": [[0, 1, 2]]}"#);
    check_learn_error(
        dir.path(),
        "model.json",
        "d.json",
        "vanilla",
        &["d.json: sequence 0: has 3 steps, the model needs horizon + 1 = 13"],
    );
    write(
        "d.json",
        r#"{"sequences": [[0, 1, 2, 3, 4, 4, 4, 4, 4.5, 4, 4, 4, 4]]}"#,
    );
    check_learn_error(
        dir.path(),
        "model.json",
        "d.json",
        "natural",
        &["d.json: sequence 0 at step 8: expected a symbol (an integer 0..=4) or null, found the number 4.5"],
    );
    write("d.json", r#"{"sequences": []}"#);
    check_learn_error(
        dir.path(),
        "model.json",
        "d.json",
        "natural",
        &["d.json: demonstrations: no sequences"],
    );
    write("d.csv", "sequence,step,z\na,0,0\na,1,9\n");
    check_learn_error(
        dir.path(),
        "model.json",
        "d.csv",
        "natural",
        &["d.csv: line 3, column z: symbol 9 is out of range"],
    );
    write("d.csv", "sequence,step,z0\n");
    check_learn_error(
        dir.path(),
        "model.json",
        "d.csv",
        "natural",
        &["d.csv: line 1: the header must be sequence,step,z"],
    );
    write("d.npy", "");
    check_learn_error(
        dir.path(),
        "model.json",
        "d.npy",
        "natural",
        &["d.npy: discrete demonstrations are .json or .csv files"],
    );
    // Real-valued rows (a linear-Gaussian demonstration file).
    write("d.json", r#"{"sequences": [[[0.5], [1.0]]]}"#);
    check_learn_error(
        dir.path(),
        "model.json",
        "d.json",
        "natural",
        &["d.json: sequence 0"],
    );
    check_learn_error(
        dir.path(),
        "model.json",
        "missing.json",
        "natural",
        &["missing.json: cannot read"],
    );
}

#[test]
fn a_demonstration_impossible_under_the_model() {
    // Exact row readings: the reading jumps from row 0 to row 3 in one step.
    let dir = workdir();
    let mut m = model_value();
    let exact: Vec<Value> = (0..X)
        .map(|x| {
            let row: Vec<f64> = (0..5).map(|z| if z == x / 4 { 1.0 } else { 0.0 }).collect();
            json!(vec![row; U])
        })
        .collect();
    m["emission"] = json!(exact);
    write_json(dir.path(), "exact.json", &m);
    fs::write(
        dir.path().join("d.json"),
        r#"{"sequences": [[0, 1, 2, 3, 4, 4, 4, 4, 4, 4, 4, 4, 4], [0, 3, null, 4, 4, 4, 4, 4, 4, 4, 4, 4, 4]]}"#,
    )
    .unwrap();
    for method in ["natural", "vanilla"] {
        let msg = check_learn_error(dir.path(), "exact.json", "d.json", method, &[]);
        assert_eq!(
            msg,
            format!(
                "apcd: error: {method} APCD of exact.json from d.json: demonstrations: sequence 1 at step 1: \
                 impossible under the model: no state and action reachable under the prior emits symbol 3 here \
                 (p(z_0..z_1) = 0)"
            )
        );
    }
}
