//! `apcd tune`, `learn`, `evaluate` and `cv` on a real recorded letter
//! (`data/helloworld/h.npy`, every 10th point, a point-mass student built here).

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::{json, Value};

use crate::npy::{read_f64, write_f64, Npy};

fn apcd(args: &[&str], cwd: &Path) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_apcd"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run apcd");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(out.status.success(), "{args:?}: {err}");
    err
}

/// The planar point mass, dt = 0.1, positions observed with 1 mm noise.
fn student(horizon: usize, m0: [f64; 2]) -> Value {
    let dt: f64 = 0.1;
    let q = 0.01;
    let (a, b, c) = (q * dt.powi(3) / 3.0, q * dt * dt / 2.0, q * dt);
    json!({
        "horizon": horizon, "state_dim": 4, "action_dim": 2, "feature_dim": 2,
        "initial": {"mean": [m0[0], m0[1], 0.0, 0.0],
                    "cov": [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 0.01, 0], [0, 0, 0, 0.01]]},
        "transition": {
            "F": [[1, 0, dt, 0, dt * dt / 2.0, 0], [0, 1, 0, dt, 0, dt * dt / 2.0],
                  [0, 0, 1, 0, dt, 0], [0, 0, 0, 1, 0, dt]],
            "Q": [[a, 0, b, 0], [0, a, 0, b], [b, 0, c, 0], [0, b, 0, c]]},
        "prior": {"S": [[1.0, 0], [0, 1.0]]},
        "emission": {"G": [[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]], "R": [[0.01, 0], [0, 0.01]]}
    })
}

#[test]
fn a_recorded_letter_is_tuned_learned_evaluated_and_cross_validated() {
    let data = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/helloworld/h.npy");
    let full = read_f64(&data);
    assert_eq!(full.shape, [8, 1000, 2]);
    // Every 10th point of the sequences `seqs`.
    let every_10th = |seqs: std::ops::Range<usize>| {
        let mut y = Npy::filled(&[seqs.len(), 100, 2], 0.0);
        for (k, n) in seqs.enumerate() {
            for t in 0..100 {
                for i in 0..2 {
                    y.set(&[k, t, i], full.at(&[n, 10 * t, i]));
                }
            }
        }
        y
    };
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    write_f64(&p.join("train.npy"), &every_10th(1..8));
    write_f64(&p.join("test.npy"), &every_10th(0..1));
    write_f64(&p.join("all.npy"), &every_10th(0..8));
    let m0 = [full.at(&[1, 0, 0]), full.at(&[1, 0, 1])];
    fs::write(p.join("student.json"), student(99, m0).to_string()).unwrap();

    let line = apcd(
        &[
            "tune",
            "--model",
            "student.json",
            "--demos",
            "train.npy",
            "--params",
            "sigma2",
            "--out",
            "tuned.json",
            "--report",
            "tune.json",
        ],
        p,
    );
    let rep: Value =
        serde_json::from_str(&fs::read_to_string(p.join("tune.json")).unwrap()).unwrap();
    let s2 = rep["params"]["sigma2"].as_f64().unwrap();
    assert!(rep["at_bound"].as_array().unwrap().is_empty(), "{line}");
    assert!(s2 > 1e-3 && s2 < 1e6, "{line}");

    apcd(
        &[
            "learn",
            "--model",
            "tuned.json",
            "--demos",
            "train.npy",
            "--method",
            "natural",
            "--out",
            "natural.json",
        ],
        p,
    );
    apcd(
        &[
            "evaluate",
            "--model",
            "tuned.json",
            "--policy",
            "natural.json",
            "--demos",
            "test.npy",
            "--out",
            "eval.json",
        ],
        p,
    );
    let ev: Value =
        serde_json::from_str(&fs::read_to_string(p.join("eval.json")).unwrap()).unwrap();
    let d = &ev["demos"][0];
    // The held-out h is followed to within a few centimetres (the letter is ~20 cm tall).
    let rmse = d["rmse_from_start"].as_f64().unwrap();
    assert!(rmse > 0.1 && rmse < 4.0, "rmse {rmse}");
    assert!(d["log_likelihood"].as_f64().unwrap().is_finite());

    apcd(
        &[
            "cv",
            "--model",
            "student.json",
            "--demos",
            "all.npy",
            "--method",
            "natural",
            "--tune",
            "sigma2",
            "--folds",
            "4",
            "--out",
            "cv.json",
        ],
        p,
    );
    let cv: Value = serde_json::from_str(&fs::read_to_string(p.join("cv.json")).unwrap()).unwrap();
    assert_eq!(cv["demos"].as_array().unwrap().len(), 8);
    assert!(cv["mean_rmse"].as_f64().unwrap() < 4.0);
}
