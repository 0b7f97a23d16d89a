//! `apcd tune --objective heldout` / `--calibrate`, `apcd cv --calibrate`, `apcd learn
//! --cov-scale` and the coverage in `apcd evaluate` on the shipped point-mass example: the
//! policy file carries the tuned `cov_scale` and `evaluate` acts with it; bad requests are
//! one line, exit 1, nothing written.

use std::fs;
use std::path::{Path, PathBuf};

use apcd::evaluation::{
    closed_loop_log_likelihood, coverage, feature_predictive, heldout_log_likelihood,
    HeldOutSettings, Method, ParticleSettings, TuneParam,
};
use apcd::linear::{natural, scale_policy_cov};
use apcd_formats::linear::{read_demonstrations_for, read_model as read_linear_gaussian_model};

use crate::common::{apcd, files_in, read_json, stderr};
use tempfile::TempDir;

fn workdir() -> TempDir {
    let example = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass");
    let dir = tempfile::tempdir().unwrap();
    for name in ["model.json", "demos.json"] {
        fs::copy(example.join(name), dir.path().join(name)).unwrap();
    }
    dir
}

fn ok(args: &[&str], dir: &Path) -> String {
    let out = apcd(args, dir);
    assert!(out.status.success(), "{args:?} failed: {}", stderr(&out));
    stderr(&out)
}

#[test]
fn calibrate_writes_a_policy_with_cov_scale_that_evaluate_uses() {
    let dir = workdir();
    let p = dir.path();
    let line = ok(
        &[
            "tune",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--calibrate",
            "--method",
            "natural",
            "--out",
            "cal.json",
            "--policy-out",
            "pol.json",
            "--report",
            "rep.json",
        ],
        p,
    );
    assert!(line.contains("cov_scale = "), "{line}");
    let rep = read_json(&p.join("rep.json"));
    assert_eq!(rep["objective"], "calibrate");
    assert_eq!(rep["folds"], 3);
    let c = rep["cov_scale"].as_f64().unwrap();
    assert_eq!(rep["params"]["cov_scale"].as_f64().unwrap(), c);
    assert!(rep["params"]["sigma2"].as_f64().is_some());
    let pol = read_json(&p.join("pol.json"));
    assert_eq!(pol["cov_scale"].as_f64().unwrap(), c);
    // The held-out objective reported is the library's at the tuned values.
    let model = read_linear_gaussian_model(&p.join("cal.json")).unwrap();
    let demos = read_demonstrations_for(&p.join("demos.json"), 2, 50).unwrap();
    let settings = HeldOutSettings {
        method: Method::Natural,
        folds: None,
        particles: ParticleSettings::default(),
    };
    let want =
        heldout_log_likelihood(&model, &demos, &[(TuneParam::CovScale, c)], &settings).unwrap();
    let got = rep["heldout_log_likelihood"].as_f64().unwrap();
    assert!((got - want).abs() < 1e-9 * want.abs(), "{got} vs {want}");
    // evaluate acts with c Σ*: its log-likelihood and coverage are those of the scaled policy.
    ok(
        &[
            "evaluate",
            "--model",
            "cal.json",
            "--policy",
            "pol.json",
            "--demos",
            "demos.json",
            "--out",
            "ev.json",
        ],
        p,
    );
    let ev = read_json(&p.join("ev.json"));
    let scaled = scale_policy_cov(&natural(&model, &demos).unwrap().policy, c).unwrap();
    let predictive = feature_predictive(&model, &scaled);
    for n in 0..demos.len() {
        let d = &ev["demos"][n];
        let ll = closed_loop_log_likelihood(&model, &scaled, &demos, n).unwrap();
        assert_eq!(d["log_likelihood"].as_f64().unwrap(), ll);
        let cv = coverage(&predictive, &demos, n).unwrap();
        assert_eq!(d["coverage_1sigma"].as_f64().unwrap(), cv.within_1sigma);
        assert_eq!(d["coverage_2sigma"].as_f64().unwrap(), cv.within_2sigma);
    }
    let ideal = ev["coverage_ideal_2sigma"].as_f64().unwrap();
    assert!((ideal - (1.0 - (-2.0f64).exp())).abs() < 0.05, "{ideal}");
    // learn --cov-scale writes the same policy file.
    ok(
        &[
            "learn",
            "--model",
            "cal.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--cov-scale",
            &c.to_string(),
            "--out",
            "again.json",
        ],
        p,
    );
    assert_eq!(read_json(&p.join("again.json")), pol);
}

#[test]
fn cv_calibrate_tunes_sigma2_and_cov_scale_in_each_fold_and_reports_coverage() {
    let dir = workdir();
    let p = dir.path();
    let line = ok(
        &[
            "cv",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--calibrate",
            "--out",
            "cv.json",
        ],
        p,
    );
    assert!(line.contains("coverage 1σ"), "{line}");
    let rep = read_json(&p.join("cv.json"));
    assert_eq!(rep["calibrate"], true);
    for d in rep["demos"].as_array().unwrap() {
        assert!(d["tuned"]["sigma2"].as_f64().is_some());
        assert!(d["tuned"]["cov_scale"].as_f64().unwrap() > 0.0);
        assert!(d["coverage_1sigma"].as_f64().is_some());
    }
    for k in [
        "coverage_1sigma",
        "coverage_2sigma",
        "coverage_ideal_1sigma",
    ] {
        assert!(rep[k].as_f64().is_some(), "{k}");
    }
}

#[test]
fn bad_calibration_requests_are_one_line_and_write_nothing() {
    let dir = workdir();
    let p = dir.path();
    let cases: [(&[&str], &str); 6] = [
        (
            &["--calibrate", "--policy-out", "pol.json"],
            "needs --method",
        ),
        (
            &[
                "--objective",
                "heldout",
                "--method",
                "natural",
                "--params",
                "cov_scale",
            ],
            "--policy-out",
        ),
        (&["--params", "cov_scale"], "held"),
        (
            &["--params", "sigma2", "--method", "natural"],
            "--method is for",
        ),
        (
            &[
                "--calibrate",
                "--method",
                "natural",
                "--policy-out",
                "pol.json",
                "--folds",
                "7",
            ],
            "--folds 7",
        ),
        (
            &[
                "--objective",
                "heldout",
                "--method",
                "vanilla",
                "--params",
                "sigma2",
                "--replicas",
                "1",
            ],
            "--replicas",
        ),
    ];
    for (extra, want) in cases {
        let mut args = vec![
            "tune",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--out",
            "t.json",
        ];
        args.extend_from_slice(extra);
        let out = apcd(&args, p);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert_eq!(files_in(p), vec!["demos.json", "model.json"], "{args:?}");
    }
    let out = apcd(
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--cov-scale",
            "-1",
            "--out",
            "p.json",
        ],
        p,
    );
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr(&out).contains("--cov-scale -1"), "{}", stderr(&out));
    assert_eq!(files_in(p), vec!["demos.json", "model.json"]);
}
