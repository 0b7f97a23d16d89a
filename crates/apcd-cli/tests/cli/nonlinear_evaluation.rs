//! `apcd evaluate`, `apcd cv` and `apcd tune` on nonlinear models (docs/nonlinear.md
//! §9.10), and the joint-limit counts of a `serial_arm` in `apcd rollout` and `apcd
//! evaluate` (§9.11), on the real binary.

use std::fs;
use std::path::Path;

use serde_json::{json, Value};

use crate::common::{apcd, read_json, stderr};

/// A 2-link arm with 1 cm feature noise.
fn arm_model(horizon: usize) -> Value {
    json!({"kind": "planar_arm", "horizon": horizon, "dt": 0.05,
        "links": [1.0, 0.8], "base": [0.0, 0.0],
        "initial": {"mean": [0.3, 0.5, 0.0, 0.0], "cov": [[0.01,0,0,0],[0,0.01,0,0],[0,0,0.01,0],[0,0,0,0.01]]},
        "process_cov": [[1e-4,0,0,0],[0,1e-4,0,0],[0,0,1e-3,0],[0,0,0,1e-3]],
        "prior": {"S": [[4.0,0],[0,4.0]]},
        "feature_cov": [[1e-4,0],[0,1e-4]]})
}

/// The hand of the arm with its angles moving linearly, three demonstrations.
fn arm_demos(horizon: usize) -> Value {
    let seq = |phase: f64| -> Vec<Value> {
        (0..=horizon)
            .map(|t| {
                let (a, b) = (0.3 + 0.05 * t as f64 + phase, 0.5 - 0.03 * t as f64);
                json!([a.cos() + 0.8 * (a + b).cos(), a.sin() + 0.8 * (a + b).sin()])
            })
            .collect()
    };
    json!({"sequences": [seq(0.0), seq(0.02), seq(-0.03)]})
}

fn run_ok(args: &[&str], dir: &Path) -> String {
    let out = apcd(args, dir);
    let err = stderr(&out);
    assert!(out.status.success(), "{args:?}: {err}");
    err
}

/// The report fields of `apcd evaluate` for every model kind.
const REPORT_KEYS: [&str; 6] = [
    "demos",
    "exact",
    "mean_log_likelihood_per_step",
    "mean_rmse",
    "mean_rmse_mean_path",
    "method",
];
const DEMO_KEYS: [&str; 5] = [
    "log_likelihood",
    "log_likelihood_se",
    "rmse_from_start",
    "rmse_mean_path",
    "steps",
];

fn keys(v: &Value) -> Vec<String> {
    let mut k: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
    k.sort();
    k
}

#[test]
fn evaluate_and_cv_score_a_planar_arm_with_the_linear_report_fields() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    let horizon = 10;
    fs::write(p.join("arm.json"), arm_model(horizon).to_string()).unwrap();
    fs::write(p.join("demos.json"), arm_demos(horizon).to_string()).unwrap();
    for method in ["natural", "vanilla"] {
        run_ok(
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
            p,
        );
        let err = run_ok(
            &[
                "evaluate",
                "--model",
                "arm.json",
                "--policy",
                "p.json",
                "--demos",
                "demos.json",
                "--out",
                "r.json",
                "--particles",
                "300",
            ],
            p,
        );
        assert!(
            err.contains("particle estimate") && err.contains("planar_arm"),
            "{err}"
        );
        let r = read_json(&p.join("r.json"));
        assert_eq!(keys(&r), REPORT_KEYS, "{method}");
        assert_eq!(r["method"], method);
        assert_eq!(r["exact"], false, "no filter is exact in a nonlinear model");
        let demos = r["demos"].as_array().unwrap();
        assert_eq!(demos.len(), 3);
        if method == "natural" {
            // The converged N-APCD's noise-free closed loop from m_0 is its nominal
            // trajectory (docs/nonlinear.md §9.4): its hand, by the arm's own formula,
            // against each demonstration gives rmse_mean_path.
            let policy = read_json(&p.join("p.json"));
            let want = arm_demos(horizon);
            for (n, d) in demos.iter().enumerate() {
                let mut sum = 0.0;
                for (t, step) in policy["steps"].as_array().unwrap().iter().enumerate() {
                    let q: Vec<f64> = step["nominal_state"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_f64().unwrap())
                        .collect();
                    let (a, b) = (q[0], q[0] + q[1]);
                    let hand = [a.cos() + 0.8 * b.cos(), a.sin() + 0.8 * b.sin()];
                    for (i, h) in hand.iter().enumerate() {
                        sum += (h - want["sequences"][n][t][i].as_f64().unwrap()).powi(2);
                    }
                }
                let rmse = (sum / (2.0 * (horizon + 1) as f64)).sqrt();
                let got = d["rmse_mean_path"].as_f64().unwrap();
                assert!((got - rmse).abs() < 1e-6, "demo {n}: {got} vs {rmse}");
            }
        }
        for d in demos {
            assert_eq!(keys(d), DEMO_KEYS);
            let se = d["log_likelihood_se"].as_f64().unwrap();
            assert!(se > 0.0 && se < 1.0, "{method}: se {se}");
            assert!(d["log_likelihood"].as_f64().unwrap().is_finite());
            assert_eq!(d["steps"], horizon + 1);
            for k in ["rmse_mean_path", "rmse_from_start"] {
                let e = d[k].as_f64().unwrap();
                assert!(e > 0.0 && e < 0.1, "{method}: {k} = {e}");
            }
        }
        let out = apcd(
            &[
                "cv",
                "--model",
                "arm.json",
                "--demos",
                "demos.json",
                "--method",
                method,
                "--out",
                "cv.json",
                "--particles",
                "200",
            ],
            p,
        );
        assert!(out.status.success(), "{}", stderr(&out));
        let cv = read_json(&p.join("cv.json"));
        assert_eq!(cv["folds"], 3);
        assert_eq!(cv["method"], method);
        for (i, d) in cv["demos"].as_array().unwrap().iter().enumerate() {
            assert_eq!(d["demo"], i);
            assert_eq!(d["fold"], i);
            assert_eq!(d["converged"], true);
            assert!(d["iterations"].as_u64().unwrap() >= 2);
            let e = d["rmse_from_start"].as_f64().unwrap();
            assert!(e > 0.0 && e < 0.1, "{method}: held-out rmse {e}");
        }
    }
}

#[test]
fn tune_refuses_a_nonlinear_model_saying_why() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    fs::write(p.join("arm.json"), arm_model(5).to_string()).unwrap();
    fs::write(p.join("demos.json"), arm_demos(5).to_string()).unwrap();
    let out = apcd(
        &[
            "tune",
            "--model",
            "arm.json",
            "--demos",
            "demos.json",
            "--params",
            "sigma2",
            "--out",
            "t.json",
        ],
        p,
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("needs a linear-Gaussian model")
            && err.contains("found \"planar_arm\"")
            && err.contains("no closed form")
            && err.contains("apcd cv"),
        "{err}"
    );
    let out = apcd(
        &[
            "cv",
            "--model",
            "arm.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--tune",
            "sigma2",
            "--out",
            "c.json",
        ],
        p,
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("--tune needs a linear-Gaussian model") && err.contains("planar_arm"),
        "{err}"
    );
    // --calibrate is refused the same way (it would otherwise be ignored).
    let out = apcd(
        &[
            "cv",
            "--model",
            "arm.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--calibrate",
            "--out",
            "c.json",
        ],
        p,
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("--calibrate needs a linear-Gaussian model") && err.contains("planar_arm"),
        "{err}"
    );
    for objective in [
        &[
            "--calibrate",
            "--method",
            "natural",
            "--policy-out",
            "p.json",
        ][..],
        &[
            "--objective",
            "heldout",
            "--method",
            "natural",
            "--params",
            "sigma2",
        ][..],
    ] {
        let mut a = vec![
            "tune",
            "--model",
            "arm.json",
            "--demos",
            "demos.json",
            "--out",
            "t.json",
        ];
        a.extend_from_slice(objective);
        let out = apcd(&a, p);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{objective:?}: {err}");
        assert!(
            err.contains("needs a linear-Gaussian model"),
            "{objective:?}: {err}"
        );
    }
    assert!(!p.join("t.json").exists() && !p.join("c.json").exists() && !p.join("p.json").exists());
}

/// A revolute joint limited to ±1.05 rad and 2.05 rad/s, a prismatic one to [0, 0.2] m,
/// a fixed one: a 2-joint chain.
const URDF: &str = r#"<?xml version="1.0"?>
<robot name="limited">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="tip"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
    <limit lower="-1.05" upper="1.05" velocity="2.05" effort="10"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="l1"/><child link="l2"/><origin xyz="0.3 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.2" effort="10" velocity="1"/>
  </joint>
  <joint name="wrist" type="fixed">
    <parent link="l2"/><child link="tip"/><origin xyz="0.1 0 0"/>
  </joint>
</robot>"#;

const T: usize = 20;

fn limited_dir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    fs::write(p.join("limited.urdf"), URDF).unwrap();
    let tiny = |n: usize| -> Vec<Vec<f64>> {
        (0..n)
            .map(|i| (0..n).map(|j| if i == j { 1e-12 } else { 0.0 }).collect())
            .collect()
    };
    let model = json!({"kind": "serial_arm", "horizon": T, "dt": 0.1, "urdf": "limited.urdf",
        "base_link": "base", "tip_link": "tip", "features": ["position"],
        "initial": {"mean": [0.0, 0.1, 0.0, 0.0], "cov": tiny(4)},
        "process_cov": tiny(4), "prior": {"S": [[1.0, 0.0], [0.0, 1.0]]},
        "feature_cov": [[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4]]});
    fs::write(p.join("model.json"), model.to_string()).unwrap();
    // A policy that accelerates the shoulder at 2 rad/s² from rest: q = 0.01 t², q̇ = 0.2 t
    // (Δt = 0.1), past 1.05 rad and 2.05 rad/s from step 11 on (1.21 rad, 2.2 rad/s) up to
    // step 20 (4 rad, 4 rad/s); the slide stays at 0.1 m, inside its limits.
    let step = json!({"gain": [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]], "offset": [2.0, 0.0],
        "cov": [[1.0, 0.0], [0.0, 1.0]], "value_hessian": vec![vec![0.0; 4]; 4],
        "value_gradient": [0.0, 0.0, 0.0, 0.0]});
    let policy = json!({"method": "natural", "horizon": T, "state_dim": 4, "action_dim": 2,
        "steps": vec![step; T + 1]});
    fs::write(p.join("push.json"), policy.to_string()).unwrap();
    // The hand at rest where the arm starts, (0.5, 0, 0.1).
    let demos = json!({"sequences": [vec![[0.5, 0.0, 0.1]; T + 1], vec![[0.5, 0.01, 0.1]; T + 1]]});
    fs::write(p.join("demos.json"), demos.to_string()).unwrap();
    dir
}

/// The counts of one path of the pushing policy: steps 11..=20 beyond both shoulder
/// limits, the worst at step 20 (4 − 1.05 rad, 4 − 2.05 rad/s) within `tol` (the noise of
/// a rollout, standard deviation 10⁻⁶ per step, moves it by a few 10⁻⁶).
fn check_one_path(v: &Value, tol: f64, ctx: &str) {
    assert_eq!(v["violating_steps"], 10, "{ctx}: {v}");
    assert_eq!(v["position_violations"], 10, "{ctx}: {v}");
    assert_eq!(v["velocity_violations"], 10, "{ctx}: {v}");
    let w = &v["worst_position"];
    assert_eq!(w["joint"], "shoulder", "{ctx}: {v}");
    assert_eq!(w["joint_index"], 0);
    assert_eq!(w["step"], 20);
    assert!(
        (w["excess"].as_f64().unwrap() - (4.0 - 1.05)).abs() < tol,
        "{ctx}: {w}"
    );
    let w = &v["worst_velocity"];
    assert_eq!(
        (w["joint"].as_str(), w["step"].as_u64()),
        (Some("shoulder"), Some(20))
    );
    assert!(
        (w["excess"].as_f64().unwrap() - (4.0 - 2.05)).abs() < tol,
        "{ctx}: {w}"
    );
}

#[test]
fn rollout_counts_a_serial_arm_driven_past_its_limits_without_clipping() {
    let dir = limited_dir();
    let p = dir.path();
    for out in ["runs", "runs.npz"] {
        let err = run_ok(
            &[
                "rollout",
                "--model",
                "model.json",
                "--policy",
                "push.json",
                "--runs",
                "3",
                "--seed",
                "1",
                "--out",
                out,
            ],
            p,
        );
        let note: Vec<&str> = err.lines().filter(|l| l.contains("joint limits")).collect();
        assert_eq!(note.len(), 1, "{err}");
        assert!(
            note[0].starts_with("apcd: note: joint limits (rollout): 30 of 3 runs × 21 steps")
                && note[0].contains("shoulder 2.9500 beyond its position limit at step 20 of run ")
                && note[0].contains("not clipped"),
            "{}",
            note[0]
        );
        let report = if out.ends_with(".npz") {
            p.join("runs.joint_limits.json")
        } else {
            p.join("runs").join("joint_limits.json")
        };
        let r = read_json(&report);
        assert_eq!(
            (r["runs"].as_u64(), r["steps"].as_u64()),
            (Some(3), Some(21))
        );
        assert_eq!(r["violating_steps"], 30);
        assert_eq!(r["position_violations"], 30);
        assert!(r["worst_position"]["run"].as_u64().unwrap() < 3);
        assert_eq!(r["runs_violating"], 3);
        let runs = r["violating"].as_array().unwrap();
        assert_eq!(runs.len(), 3);
        for (i, v) in runs.iter().enumerate() {
            assert_eq!(v["run"], i);
            check_one_path(v, 1e-4, &format!("{out} run {i}"));
        }
    }
    // Not clipped: the shoulder's states go on to 4 rad.
    let states = apcd_formats::linear::read_rollout(&p.join("runs"))
        .unwrap()
        .states;
    let q_end = states.data()[(T * 4)..(T * 4 + 1)][0];
    assert!((q_end - 4.0).abs() < 1e-4, "{q_end}");
}

#[test]
fn evaluate_counts_the_joint_limits_of_the_closed_loops() {
    let dir = limited_dir();
    let p = dir.path();
    let err = run_ok(
        &[
            "evaluate",
            "--model",
            "model.json",
            "--policy",
            "push.json",
            "--demos",
            "demos.json",
            "--out",
            "r.json",
            "--particles",
            "50",
        ],
        p,
    );
    let note: Vec<&str> = err.lines().filter(|l| l.contains("joint limits")).collect();
    assert_eq!(note.len(), 1, "{err}");
    assert!(
        note[0].contains("20 of 2 demonstrations × 21 steps") && note[0].contains("shoulder"),
        "{}",
        note[0]
    );
    let r = read_json(&p.join("r.json"));
    for (i, d) in r["demos"].as_array().unwrap().iter().enumerate() {
        check_one_path(
            &d["joint_limits"]["mean_path"],
            1e-9,
            &format!("demo {i} mean path"),
        );
        check_one_path(
            &d["joint_limits"]["from_start"],
            1e-6,
            &format!("demo {i} from start"),
        );
    }
    for path in ["mean_path", "from_start"] {
        let t = &r["joint_limits"][path];
        assert_eq!(t["demos"], 2);
        assert_eq!(t["violating_steps"], 20);
        assert_eq!(t["velocity_violations"], 20);
        assert_eq!(t["violating"].as_array().unwrap().len(), 2);
    }
    // Models without limits report none of this.
    let d2 = tempfile::tempdir().unwrap();
    fs::write(d2.path().join("arm.json"), arm_model(5).to_string()).unwrap();
    fs::write(d2.path().join("demos.json"), arm_demos(5).to_string()).unwrap();
    run_ok(
        &[
            "learn",
            "--model",
            "arm.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--out",
            "p.json",
        ],
        d2.path(),
    );
    let err = run_ok(
        &[
            "rollout", "--model", "arm.json", "--policy", "p.json", "--runs", "2", "--seed", "0",
            "--out", "runs",
        ],
        d2.path(),
    );
    assert!(
        !err.contains("joint limits") && !d2.path().join("runs/joint_limits.json").exists(),
        "{err}"
    );
}

/// `evaluate --paths` on a nonlinear model is refused in one line before any work (the
/// path metrics and the paths file are built for linear-Gaussian models only), rather
/// than ignored: no report, no paths file.
#[test]
fn evaluate_refuses_paths_for_a_nonlinear_model() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    fs::write(p.join("arm.json"), arm_model(5).to_string()).unwrap();
    fs::write(p.join("demos.json"), arm_demos(5).to_string()).unwrap();
    run_ok(
        &[
            "learn",
            "--model",
            "arm.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--out",
            "p.json",
        ],
        p,
    );
    let out = apcd(
        &[
            "evaluate",
            "--model",
            "arm.json",
            "--policy",
            "p.json",
            "--demos",
            "demos.json",
            "--out",
            "r.json",
            "--paths",
            "paths.npz",
        ],
        p,
    );
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("--paths") && err.contains("planar_arm"),
        "{err}"
    );
    assert!(!p.join("r.json").exists() && !p.join("paths.npz").exists());
}
