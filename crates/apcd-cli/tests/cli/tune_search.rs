//! `apcd tune` where coordinate search went wrong: a parameter the evidence does not
//! depend on is reported flat and left as the model has it (it was "tuned" to the middle
//! of its range), and two parameters that act alike give the same answer in either order of
//! `--params` (σ² was 47.6 in one order and 97.7 in the other on the point-mass example),
//! with the ridge reported.

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::common::{apcd, read_json, stderr};

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples/point_mass")
        .join(name)
}

/// Runs `apcd tune` on the point-mass model with `demos` and `params`; returns the line
/// on standard error and the report.
fn tune(dir: &Path, demos: &Path, params: &str) -> (String, Value) {
    let model = example("model.json");
    let out = apcd(
        &[
            "tune",
            "--model",
            model.to_str().unwrap(),
            "--demos",
            demos.to_str().unwrap(),
            "--params",
            params,
            "--out",
            "tuned.json",
            "--report",
            "report.json",
        ],
        dir,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    (stderr(&out), read_json(&dir.join("report.json")))
}

#[test]
fn a_parameter_the_evidence_does_not_depend_on_is_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let mut demos = read_json(&example("demos.json"));
    for seq in demos["sequences"].as_array_mut().unwrap() {
        for row in seq.as_array_mut().unwrap() {
            *row = serde_json::json!([null, null]);
        }
    }
    let nothing = dir.path().join("nothing.json");
    fs::write(&nothing, demos.to_string()).unwrap();
    let (line, report) = tune(dir.path(), &nothing, "sigma2");
    assert!(
        line.contains("tuned nothing")
            && line.contains("does not depend on sigma2: left as in the model"),
        "{line}"
    );
    assert_eq!(report["flat"], serde_json::json!(["sigma2"]));
    assert_eq!(report["params"], serde_json::json!({}));
    let tuned = read_json(&dir.path().join("tuned.json"));
    let original = read_json(&example("model.json"));
    assert_eq!(tuned["prior"], original["prior"], "S is the model's own");
}

#[test]
fn the_order_of_the_parameters_does_not_change_the_answer() {
    let dir = tempfile::tempdir().unwrap();
    let demos = example("demos.json");
    let (line_a, a) = tune(dir.path(), &demos, "sigma2,process_scale");
    let (_, b) = tune(dir.path(), &demos, "process_scale,sigma2");
    let (sa, sb) = (
        a["params"]["sigma2"].as_f64().unwrap(),
        b["params"]["sigma2"].as_f64().unwrap(),
    );
    assert!((sa / sb - 1.0).abs() < 0.01, "sigma2 {sa} vs {sb}");
    let (ea, eb) = (
        a["log_evidence"].as_f64().unwrap(),
        b["log_evidence"].as_f64().unwrap(),
    );
    assert!((ea - eb).abs() < 1e-6 * ea.abs(), "{ea} vs {eb}");
    // process_scale below ~1e-5 changes nothing: it is reported as not identified.
    for r in [&a, &b] {
        let ridges = r["ridges"].as_array().unwrap();
        assert_eq!(ridges.len(), 1, "{r}");
        assert!(
            ridges[0]["process_scale"].as_f64().unwrap().abs() > 0.9,
            "{r}"
        );
    }
    assert!(
        line_a.contains("not identified by the demonstrations: process_scale"),
        "{line_a}"
    );
    // The evidence in short scientific notation.
    assert!(line_a.contains("log evidence 8.1502e2"), "{line_a}");
}
