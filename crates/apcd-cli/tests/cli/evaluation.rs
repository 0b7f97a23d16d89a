//! `apcd tune`, `apcd evaluate` and `apcd cv` on the shipped point-mass example: the
//! report layouts, agreement with the library, atomic output and one-line errors.

use std::fs;
use std::path::{Path, PathBuf};

use apcd::evaluation::{
    closed_loop_log_likelihood, cross_validate, log_evidence, tune, CvSettings, Method,
    ParticleSettings, TuneParam, TuneSettings,
};
use apcd_formats::linear::{read_demonstrations_for, read_model as read_linear_gaussian_model};
use serde_json::Value;

use crate::common::{apcd, files_in, read_json, stderr};
use tempfile::TempDir;

fn example_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass")
}

fn ok(args: &[&str], dir: &Path) -> String {
    let out = apcd(args, dir);
    assert!(out.status.success(), "{args:?} failed: {}", stderr(&out));
    let err = stderr(&out);
    assert_eq!(err.lines().count(), 1, "summary is not one line: {err:?}");
    err
}

fn workdir() -> TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["model.json", "demos.json", "demos.npy"] {
        fs::copy(example_dir().join(name), dir.path().join(name)).unwrap();
    }
    dir
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

const SCORE_KEYS: [&str; 4] = [
    "log_likelihood",
    "log_likelihood_se",
    "rmse_mean_path",
    "rmse_from_start",
];

#[test]
fn tune_writes_the_tuned_model_and_reports_the_evidence() {
    let dir = workdir();
    let p = dir.path();
    let line = ok(
        &[
            "tune",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--params",
            "sigma2,feature_scale",
            "--out",
            "tuned.json",
            "--report",
            "tune.json",
        ],
        p,
    );
    assert!(line.starts_with("apcd: tuned sigma2 = "), "{line}");
    assert!(
        line.contains("feature_scale = ") && line.contains("log evidence"),
        "{line}"
    );
    let report = read_json(&p.join("tune.json"));
    let s2 = report["params"]["sigma2"].as_f64().unwrap();
    let fs_ = report["params"]["feature_scale"].as_f64().unwrap();
    let ev = report["log_evidence"].as_f64().unwrap();

    // The same as the library, and the written model is that model.
    let model = read_linear_gaussian_model(&p.join("model.json")).unwrap();
    let demos = read_demonstrations_for(&p.join("demos.json"), 2, 50).unwrap();
    let res = tune(
        &model,
        &demos,
        &[TuneParam::Sigma2, TuneParam::FeatureScale],
        &TuneSettings::default(),
    )
    .unwrap();
    assert!(close(s2, res.values[0].1, 1e-12) && close(fs_, res.values[1].1, 1e-12));
    assert!(close(ev, res.log_evidence, 1e-12));
    let tuned = read_linear_gaussian_model(&p.join("tuned.json")).unwrap();
    let s = tuned.params().prior.cov.at(0);
    assert!(close(s[(0, 0)], s2, 1e-12) && s[(0, 1)] == 0.0 && close(s[(1, 1)], s2, 1e-12));
    let r0 = model.params().emission.cov.at(0)[(0, 0)];
    assert!(close(
        tuned.params().emission.cov.at(0)[(0, 0)],
        fs_ * r0,
        1e-12
    ));
    let ev_file: f64 = log_evidence(&tuned, &demos).unwrap().iter().sum();
    assert!(close(ev_file, ev, 1e-9));
    // Tuning never lowers the evidence of the starting model.
    let ev0: f64 = log_evidence(&model, &demos).unwrap().iter().sum();
    assert!(ev >= ev0);
}

#[test]
fn evaluate_reports_exact_natural_scores_and_particle_vanilla_scores() {
    let dir = workdir();
    let p = dir.path();
    for method in ["natural", "vanilla"] {
        ok(
            &[
                "learn",
                "--model",
                "model.json",
                "--demos",
                "demos.json",
                "--method",
                method,
                "--out",
                &format!("{method}.json"),
            ],
            p,
        );
    }
    ok(
        &[
            "evaluate",
            "--model",
            "model.json",
            "--policy",
            "natural.json",
            "--demos",
            "demos.npy",
            "--out",
            "nat.json",
        ],
        p,
    );
    let rep = read_json(&p.join("nat.json"));
    let demos_v = rep["demos"].as_array().unwrap();
    assert_eq!(demos_v.len(), 3);
    let model = read_linear_gaussian_model(&p.join("model.json")).unwrap();
    let demos = read_demonstrations_for(&p.join("demos.json"), 2, 50).unwrap();
    let sol = apcd::linear::natural(&model, &demos).unwrap();
    let mut sum = 0.0;
    let mut steps = 0.0;
    for (n, d) in demos_v.iter().enumerate() {
        for k in SCORE_KEYS {
            assert!(d[k].as_f64().unwrap().is_finite(), "{k}");
        }
        let want = closed_loop_log_likelihood(&model, &sol.policy, &demos, n).unwrap();
        assert!(close(d["log_likelihood"].as_f64().unwrap(), want, 1e-12));
        assert_eq!(d["log_likelihood_se"].as_f64().unwrap(), 0.0);
        sum += want;
        steps += d["steps"].as_f64().unwrap();
    }
    // Sequence 1 misses step 25 entirely.
    assert_eq!(steps, 3.0 * 51.0 - 1.0);
    assert!(close(
        rep["mean_log_likelihood_per_step"].as_f64().unwrap(),
        sum / steps,
        1e-12
    ));
    let mean_rmse: f64 = demos_v
        .iter()
        .map(|d| d["rmse_from_start"].as_f64().unwrap())
        .sum::<f64>()
        / 3.0;
    assert!(close(rep["mean_rmse"].as_f64().unwrap(), mean_rmse, 1e-12));

    // Vanilla to standard output: a particle estimate with a positive standard error,
    // the same for the same seed.
    let args = [
        "evaluate",
        "--model",
        "model.json",
        "--policy",
        "vanilla.json",
        "--demos",
        "demos.json",
        "--particles",
        "300",
        "--replicas",
        "4",
        "--seed",
        "3",
    ];
    let out = apcd(&args, p);
    assert!(out.status.success(), "{}", stderr(&out));
    let rep: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rep["method"], "vanilla");
    for d in rep["demos"].as_array().unwrap() {
        assert!(d["log_likelihood"].as_f64().unwrap().is_finite());
        assert!(d["log_likelihood_se"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(apcd(&args, p).stdout, out.stdout);
}

#[test]
fn cv_leaves_each_demonstration_out_and_tunes_inside_the_fold() {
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
            "--tune",
            "sigma2",
            "--out",
            "cv.json",
        ],
        p,
    );
    assert!(
        line.contains("3-fold cross-validation of the natural APCD"),
        "{line}"
    );
    let rep = read_json(&p.join("cv.json"));
    assert_eq!(rep["folds"], 3);
    let held = rep["demos"].as_array().unwrap();
    assert_eq!(held.len(), 3);
    let model = read_linear_gaussian_model(&p.join("model.json")).unwrap();
    let demos = read_demonstrations_for(&p.join("demos.json"), 2, 50).unwrap();
    let lib = cross_validate(
        &model,
        &demos,
        &CvSettings {
            method: Method::Natural,
            tune: vec![TuneParam::Sigma2],
            tune_settings: TuneSettings::default(),
            folds: None,
            particles: ParticleSettings::default(),
            calibrate: None,
        },
    )
    .unwrap();
    for (n, d) in held.iter().enumerate() {
        assert_eq!(d["demo"], n);
        assert_eq!(d["fold"], n);
        for k in SCORE_KEYS {
            assert!(d[k].as_f64().unwrap().is_finite(), "{k}");
        }
        // Tuned on the two other demonstrations only.
        let train: Vec<usize> = (0..3).filter(|&i| i != n).collect();
        let sub = demos.select(&train).unwrap();
        let t = tune(&model, &sub, &[TuneParam::Sigma2], &TuneSettings::default()).unwrap();
        assert!(close(
            d["tuned"]["sigma2"].as_f64().unwrap(),
            t.values[0].1,
            1e-12
        ));
        assert!(close(
            d["log_likelihood"].as_f64().unwrap(),
            lib[n].score.log_likelihood,
            1e-12
        ));
    }

    // Two folds, vanilla: demonstrations 0 and 2 share fold 0.
    ok(
        &[
            "cv",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "vanilla",
            "--folds",
            "2",
            "--particles",
            "200",
            "--replicas",
            "3",
            "--out",
            "cv2.json",
        ],
        p,
    );
    let rep = read_json(&p.join("cv2.json"));
    let folds: Vec<u64> = rep["demos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["fold"].as_u64().unwrap())
        .collect();
    assert_eq!(folds, vec![0, 1, 0]);
    assert!(rep["mean_log_likelihood_per_step"]
        .as_f64()
        .unwrap()
        .is_finite());
}

/// A failing command: exit code 1, one line `apcd: error: …` with the fragments, no
/// output file, an existing one untouched, nothing left behind.
fn check_error(dir: &Path, args: &[&str], out_flag: &str, fragments: &[&str]) {
    fs::write(dir.join("old.json"), "previous\n").unwrap();
    let before = files_in(dir);
    for target in ["new.json", "old.json"] {
        let mut a = args.to_vec();
        a.extend([out_flag, target]);
        let out = apcd(&a, dir);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(1), "{a:?}: {err}");
        assert!(
            err.starts_with("apcd: error: ") && err.lines().count() == 1,
            "{err:?}"
        );
        for f in fragments {
            assert!(err.contains(f), "{err:?} lacks {f:?}");
        }
        assert_eq!(files_in(dir), before, "{a:?} left files");
    }
    assert_eq!(
        fs::read_to_string(dir.join("old.json")).unwrap(),
        "previous\n"
    );
    fs::remove_file(dir.join("old.json")).unwrap();
}

#[test]
fn bad_requests_are_one_line_errors_and_write_nothing() {
    let dir = workdir();
    let p = dir.path();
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
        p,
    );
    let tune = [
        "tune",
        "--model",
        "model.json",
        "--demos",
        "demos.json",
        "--params",
    ];
    let mut a = tune.to_vec();
    a.push("sigma2,noise");
    check_error(p, &a, "--out", &["--params", "unknown parameter \"noise\""]);
    let mut a = tune.to_vec();
    a.push("sigma2,sigma2");
    check_error(p, &a, "--out", &["sigma2 named twice"]);
    let mut a = tune.to_vec();
    a.push("sigma2");
    a[2] = "missing.json";
    check_error(p, &a, "--out", &["missing.json"]);

    check_error(
        p,
        &[
            "cv",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--folds",
            "4",
        ],
        "--out",
        &[
            "--folds 4",
            "between 2 and the number of demonstrations (3)",
        ],
    );
    check_error(
        p,
        &[
            "evaluate",
            "--model",
            "model.json",
            "--policy",
            "natural.json",
            "--demos",
            "demos.json",
            "--replicas",
            "1",
        ],
        "--out",
        &["--replicas"],
    );
    // A policy of another horizon.
    let mut m = read_json(&p.join("model.json"));
    m["horizon"] = 49.into();
    fs::write(p.join("short.json"), m.to_string()).unwrap();
    check_error(
        p,
        &[
            "evaluate",
            "--model",
            "short.json",
            "--policy",
            "natural.json",
            "--demos",
            "demos.json",
        ],
        "--out",
        &["natural.json"],
    );
}

/// Off a terminal, `evaluate` reports its particle-filter replicas (vanilla) or
/// demonstrations (natural) and `cv` its folds, a line every `APCD_PROGRESS_INTERVAL`
/// seconds, and the reports are the same as without them.
#[test]
fn evaluate_and_cv_off_a_terminal_print_progress_lines() {
    let dir = workdir();
    let p = dir.path();
    for method in ["natural", "vanilla"] {
        let learn = apcd(
            &[
                "learn",
                "--model",
                "model.json",
                "--demos",
                "demos.json",
                "--method",
                method,
                "--out",
            ]
            .iter()
            .copied()
            .chain([format!("{method}.json").as_str()])
            .collect::<Vec<_>>(),
            p,
        );
        assert!(learn.status.success(), "{}", stderr(&learn));
    }
    let demos = read_demonstrations_for(&p.join("demos.json"), 2, 50).unwrap();
    let n = demos.len();
    // (arguments, unit, total units): every unit takes more than a nanosecond, so a line
    // follows each one but the last.
    let cases: [(Vec<&str>, &str, usize); 3] = [
        (
            vec!["evaluate", "--policy", "natural.json", "--particles", "10"],
            "demonstrations",
            n,
        ),
        (
            vec![
                "evaluate",
                "--policy",
                "vanilla.json",
                "--particles",
                "10",
                "--replicas",
                "3",
            ],
            "particle-filter replicas",
            3 * n,
        ),
        (
            vec!["cv", "--method", "natural", "--particles", "10"],
            "folds",
            n,
        ),
    ];
    for (args, unit, total) in cases {
        let command = args[0];
        let run = |interval: &str, out: &str| {
            let mut a = args.clone();
            a.extend([
                "--model",
                "model.json",
                "--demos",
                "demos.json",
                "--out",
                out,
            ]);
            let o = crate::common::apcd_with_env(&a, p, &[("APCD_PROGRESS_INTERVAL", interval)]);
            assert!(o.status.success(), "{a:?}: {}", stderr(&o));
            (stderr(&o), fs::read(p.join(out)).unwrap())
        };
        let (quiet, quiet_report) = run("0", "quiet.json");
        assert!(!quiet.contains(&format!(" {unit} (")), "{quiet}");
        let (loud, loud_report) = run("0.000000001", "loud.json");
        let prefix = format!("apcd: {command}: ");
        let lines: Vec<&str> = loud
            .lines()
            .filter(|l| l.starts_with(&prefix) && l.contains(&format!(" {unit} (")))
            .collect();
        assert_eq!(lines.len(), total - 1, "{command} {unit}: {loud}");
        assert!(
            lines[0].starts_with(&format!("{prefix}1/{total} {unit} (")),
            "{loud}"
        );
        assert_eq!(
            quiet_report, loud_report,
            "{command} {unit}: the reports differ"
        );
    }
}
