//! `apcd learn` on `planar_arm` and `pendulum` model files (docs/nonlinear.md).

use std::fs;
use std::path::Path;

use serde_json::{json, Value};

use crate::common::apcd;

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

fn arm_example() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/arm");
    for f in ["model.json", "demos.json"] {
        fs::copy(src.join(f), dir.path().join(f)).unwrap();
    }
    dir
}

fn ok(args: &[&str], dir: &Path) -> String {
    let out = apcd(args, dir);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{args:?}: {err}");
    err
}

/// The shipped arm example converges with the defaults (issue 23 item 10): both methods
/// with `--require-convergence` and no other option, every V-APCD component converged in
/// a handful of iterations, and nothing on standard error but the summary line.
#[test]
fn the_arm_example_converges_with_the_defaults() {
    let dir = arm_example();
    let d = dir.path();
    for method in ["natural", "vanilla"] {
        let err = ok(
            &[
                "learn",
                "--model",
                "model.json",
                "--demos",
                "demos.json",
                "--method",
                method,
                "--require-convergence",
                "--out",
                "p.json",
            ],
            d,
        );
        assert_eq!(err.lines().count(), 1, "{method}: {err}");
        assert!(err.contains(", converged ->"), "{method}: {err}");
        let p: Value =
            serde_json::from_str(&fs::read_to_string(d.join("p.json")).unwrap()).unwrap();
        let runs = if method == "natural" {
            vec![p.clone()]
        } else {
            p["components"].as_array().unwrap().clone()
        };
        assert_eq!(runs.len(), if method == "natural" { 1 } else { 5 });
        for (k, r) in runs.iter().enumerate() {
            assert_eq!(r["converged"], json!(true), "{method} {k}");
            let it = r["iterations"].as_u64().unwrap();
            assert!((2..=10).contains(&it), "{method} {k}: {it} iterations");
        }
    }
}

/// `apcd rollout` on the arm example: both policies, mean and sampled actions, arrays of
/// the documented shapes, all finite, the same initial states for both policies (common
/// random numbers), and the hand features near the demonstrated circle for both.
#[test]
fn rollout_on_the_arm_example_writes_finite_arrays() {
    let dir = arm_example();
    let d = dir.path();
    ok(
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--out",
            "natural.json",
        ],
        d,
    );
    ok(
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "vanilla",
            "--out",
            "vanilla.json",
        ],
        d,
    );
    let mut first_states = vec![];
    for policy in ["natural.json", "vanilla.json"] {
        for sample in [false, true] {
            let mut args = vec![
                "rollout",
                "--model",
                "model.json",
                "--policy",
                policy,
                "--runs",
                "3",
                "--seed",
                "4",
                "--out",
                "r.npz",
            ];
            if sample {
                args.push("--sample");
            }
            let err = ok(&args, d);
            assert!(
                err.contains("nonlinear)") && err.contains("3 runs x 201 steps"),
                "{err}"
            );
            let r = apcd_formats::linear::read_rollout(&d.join("r.npz")).unwrap();
            assert_eq!(r.states.shape(), [3, 201, 4]);
            assert_eq!(r.actions.shape(), [3, 201, 2]);
            assert_eq!(r.features.shape(), [3, 201, 2]);
            for a in [&r.states, &r.actions, &r.features] {
                assert!(
                    a.data().iter().all(|v| v.is_finite()),
                    "{policy} sample {sample}"
                );
            }
            // With mean actions the hand stays within 5 cm of the demonstrated circle
            // (radius 0.25 m about (1, 1)) for both policies (the V-APCD's used to leave
            // it by 13 cm, its components fitted to the elbow-up branch, issue 23 item
            // 10), and within reach with sampled actions too.
            for run in 0..3 {
                for t in 0..=200 {
                    let (x, y) = (r.features[[run, t, 0]], r.features[[run, t, 1]]);
                    let rad = ((x - 1.0).powi(2) + (y - 1.0).powi(2)).sqrt();
                    assert!(
                        (x * x + y * y).sqrt() <= 1.8 + 0.1,
                        "{policy}: out of reach"
                    );
                    if !sample {
                        assert!(
                            (rad - 0.25).abs() < 0.05,
                            "{policy} run {run} step {t}: radius {rad}"
                        );
                    }
                }
            }
            first_states.push(crate::rollout::initial_states(&r.states));
        }
    }
    assert!(first_states.windows(2).all(|w| w[0] == w[1]));
}

/// A policy that drives the arm to infinity stops the rollout with one line naming the
/// run and the step, and writes nothing.
#[test]
fn a_diverging_rollout_is_one_error_line() {
    let dir = arm_example();
    let d = dir.path();
    ok(
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--out",
            "natural.json",
        ],
        d,
    );
    let mut p: Value =
        serde_json::from_str(&fs::read_to_string(d.join("natural.json")).unwrap()).unwrap();
    // u_t = 1e200 · q_1 at step 0: x_1 has entries ~1e196, h(x_1) is finite, u_1 ~ 1e396 = ∞.
    p["steps"][0]["gain"] = json!([[1e200, 0, 0, 0], [0, 0, 0, 0]]);
    p["steps"][1]["gain"] = json!([[1e200, 0, 0, 0], [0, 0, 0, 0]]);
    fs::write(d.join("bad.json"), p.to_string()).unwrap();
    let out = apcd(
        &[
            "rollout",
            "--model",
            "model.json",
            "--policy",
            "bad.json",
            "--runs",
            "2",
            "--seed",
            "1",
            "--out",
            "r.npz",
        ],
        d,
    );
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.starts_with("apcd: error: ")
            && err.contains("run 0 at step 1: the action is not finite"),
        "{err}"
    );
    assert!(!d.join("r.npz").exists());
}

/// The shipped arm example with a broad initial covariance (issue 23 item 8,
/// docs/derivation.md §3.7): `P_0 = 10⁸ I` and `10⁶ I` both converge with
/// `--require-convergence` (before the square-root form of the V-APCD, 10⁸ stopped at the
/// iteration limit: the standard filter loses ~`ε·P_0/R` of its precision), and their
/// smoothed initial states agree to what the math says. Changing the prior precision by
/// `δ = 10⁻⁶ − 10⁻⁸` moves the posterior mean by `C_0 δ (m_0 − μ_0)` to first order
/// (≈ 2·10⁻⁸ here), and each run stops within its tolerance: a relative change of `10⁻¹²`
/// in `J ≤ 250` (177–209 here, docs/nonlinear.md §9.3) allows `‖δμ‖ ≤ √(2·10⁻¹²·J·λ_max(C_0)) ≈ 5·10⁻⁶`. So `|Δμ_0|` must be
/// below the sum of the two (checked per component, with `C_0`, `μ_0` of the 10⁸ run).
#[test]
fn the_arm_example_learns_with_a_broad_initial_covariance() {
    let dir = arm_example();
    let d = dir.path();
    let model: Value =
        serde_json::from_str(&fs::read_to_string(d.join("model.json")).unwrap()).unwrap();
    let m0: Vec<f64> = model["initial"]["mean"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let n = m0.len();
    let mut runs = vec![];
    for k in [6, 8] {
        let mut m = model.clone();
        let p0: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| if i == j { 10f64.powi(k) } else { 0.0 })
                    .collect()
            })
            .collect();
        m["initial"]["cov"] = json!(p0);
        let (file, out) = (format!("m{k}.json"), format!("p{k}.json"));
        fs::write(d.join(&file), m.to_string()).unwrap();
        let err = ok(
            &[
                "learn",
                "--model",
                &file,
                "--demos",
                "demos.json",
                "--method",
                "vanilla",
                "--require-convergence",
                "--out",
                &out,
            ],
            d,
        );
        assert!(err.contains(", converged ->"), "P0 = 1e{k} I: {err}");
        let p: Value = serde_json::from_str(&fs::read_to_string(d.join(&out)).unwrap()).unwrap();
        runs.push(p);
    }
    let vec = |v: &Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let delta = 1e-6 - 1e-8;
    let comps = |r: &Value| r["components"].as_array().unwrap().clone();
    let (c6, c8) = (comps(&runs[0]), comps(&runs[1]));
    assert_eq!((c6.len(), c8.len()), (5, 5));
    for (k, (a, b)) in c6.iter().zip(&c8).enumerate() {
        let (s6, s8) = (&a["steps"][0], &b["steps"][0]);
        let (mu6, mu8) = (vec(&s6["state_mean"]), vec(&s8["state_mean"]));
        let c: Vec<Vec<f64>> = s8["state_cov"]
            .as_array()
            .unwrap()
            .iter()
            .map(vec)
            .collect();
        let first_order = (0..n)
            .map(|i| (delta * (0..n).map(|j| c[i][j] * (m0[j] - mu8[j])).sum::<f64>()).abs())
            .fold(0.0, f64::max);
        // λ_max(C_0) ≤ its trace.
        let lam = (0..n).map(|i| c[i][i]).sum::<f64>();
        let stop = (2e-12 * 250.0 * lam).sqrt();
        let diff = (0..n).map(|i| (mu6[i] - mu8[i]).abs()).fold(0.0, f64::max);
        assert!(
            diff <= first_order + stop,
            "component {k}: |Δμ_0| = {diff:e} > {first_order:e} + {stop:e}"
        );
    }
}
