//! `apcd learn` on `planar_arm` and `pendulum` model files (docs/nonlinear.md).

use std::fs;
use std::path::Path;
use std::process::{Command, Output};

use serde_json::{json, Value};

fn apcd(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_apcd"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run apcd")
}

fn arm_model(horizon: usize) -> Value {
    json!({"kind": "planar_arm", "horizon": horizon, "dt": 0.05,
        "links": [1.0, 0.8], "base": [0.0, 0.0],
        "initial": {"mean": [0.3, 0.5, 0.0, 0.0], "cov": [[0.01,0,0,0],[0,0.01,0,0],[0,0,0.01,0],[0,0,0,0.01]]},
        "process_cov": [[1e-4,0,0,0],[0,1e-4,0,0],[0,0,1e-3,0],[0,0,0,1e-3]],
        "prior": {"S": [[4.0,0],[0,4.0]]},
        "feature_cov": [[0.01,0],[0,0.01]]})
}

/// The hand of the arm with angles moving linearly, as demonstrations.
fn arm_demos(horizon: usize) -> Value {
    let seq = |phase: f64| -> Vec<Value> {
        (0..=horizon)
            .map(|t| {
                let (a, b) = (0.3 + 0.05 * t as f64 + phase, 0.5 - 0.03 * t as f64);
                json!([a.cos() + 0.8 * (a + b).cos(), a.sin() + 0.8 * (a + b).sin()])
            })
            .collect()
    };
    json!({"sequences": [seq(0.0), seq(0.02)]})
}

fn setup(horizon: usize) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("arm.json"), arm_model(horizon).to_string()).unwrap();
    fs::write(
        dir.path().join("demos.json"),
        arm_demos(horizon).to_string(),
    )
    .unwrap();
    dir
}

#[test]
fn learn_writes_the_nominal_and_the_iterations() {
    let dir = setup(10);
    for method in ["natural", "vanilla"] {
        let out = apcd(
            &[
                "learn",
                "--model",
                "arm.json",
                "--demos",
                "demos.json",
                "--method",
                method,
                "--out",
                "p.json",
            ],
            dir.path(),
        );
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let p: Value =
            serde_json::from_str(&fs::read_to_string(dir.path().join("p.json")).unwrap()).unwrap();
        let steps = if method == "natural" {
            assert_eq!(p["converged"], json!(true));
            assert!(p["iterations"].as_u64().unwrap() >= 2);
            p["steps"].as_array().unwrap().clone()
        } else {
            let c = p["components"].as_array().unwrap();
            assert_eq!(c.len(), 2);
            assert_eq!(c[0]["converged"], json!(true));
            assert!(c[0]["steps"][0]["state_mean"].is_array());
            c[0]["steps"].as_array().unwrap().clone()
        };
        assert_eq!(steps.len(), 11);
        assert_eq!(steps[3]["nominal_state"].as_array().unwrap().len(), 4);
        assert_eq!(steps[3]["nominal_action"].as_array().unwrap().len(), 2);
        assert_eq!(steps[3]["gain"].as_array().unwrap().len(), 2);
    }
}

#[test]
fn non_convergence_is_a_warning_unless_required() {
    let dir = setup(10);
    let args = [
        "learn",
        "--model",
        "arm.json",
        "--demos",
        "demos.json",
        "--method",
        "vanilla",
        "--max-iterations",
        "1",
    ];
    let out = apcd(&args, dir.path());
    assert!(out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("did not converge"), "{err}");
    let p: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(p["components"][0]["converged"], json!(false));

    let mut strict = args.to_vec();
    strict.extend(["--require-convergence", "--out", "strict.json"]);
    let out = apcd(&strict, dir.path());
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.starts_with("apcd: error: ") && err.contains("did not converge"),
        "{err}"
    );
    assert!(!dir.path().join("strict.json").exists());
}

#[test]
fn bad_nonlinear_files_name_the_field_and_step() {
    let dir = setup(10);
    let mut m = arm_model(10);
    m["process_cov"] =
        json!({"per_step": vec![json!([[1e-4,0,0,0],[0,1e-4,0,0],[0,0,1e-3,0],[0,0,0,1e-3]]); 9]});
    fs::write(dir.path().join("bad.json"), m.to_string()).unwrap();
    let out = apcd(
        &[
            "learn",
            "--model",
            "bad.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
        ],
        dir.path(),
    );
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.starts_with("apcd: error: ") && err.contains("process_cov"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}
