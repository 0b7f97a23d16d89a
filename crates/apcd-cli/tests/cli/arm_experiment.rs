//! `apcd reproduce --experiment arm --quick` end to end in a temporary directory: every
//! output file and its shape, finite ratios with sanity bounds, the same results for any
//! thread count and for the same seed, another seed giving other results, bad arguments.

use std::path::Path;

use serde_json::Value;

use crate::common::{apcd, check_error, files_in, read_json, stderr};

fn quick(dir: &Path, out: &str, extra: &[&str]) {
    let mut args = vec!["reproduce", "--experiment", "arm", "--quick", "--out", out];
    args.extend(extra);
    let run = apcd(&args, dir);
    assert!(run.status.success(), "{}", stderr(&run));
    assert!(
        stderr(&run).contains("apcd: arm experiment: 32 policies on 10 experiments"),
        "{}",
        stderr(&run)
    );
}

fn ratio(row: &Value, field: &str) -> f64 {
    row[field]
        .as_f64()
        .unwrap_or_else(|| panic!("{field} of {row}"))
}

#[test]
fn quick_arm_experiment_writes_every_output_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    quick(dir.path(), "one", &["--threads", "1"]);
    quick(dir.path(), "two", &["--threads", "2"]);
    let (a, b) = (dir.path().join("one"), dir.path().join("two"));
    assert_eq!(
        files_in(&a),
        [
            "arm.png",
            "arm.svg",
            "arm_results.csv",
            "arm_results.json",
            "arm_teacher.json"
        ]
    );
    for f in ["arm_teacher.json", "arm_results.json", "arm_results.csv"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs across thread counts"
        );
    }
    let png = std::fs::read(a.join("arm.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(std::fs::read_to_string(a.join("arm.svg"))
        .unwrap()
        .contains("<svg"));

    // The teacher: converged iLQR, T + 1 = 201 steps of a 2×4 gain, 2-vector offset,
    // 4-vector nominal state and 2-vector nominal action; its mean action at the nominal
    // state is the nominal action.
    let t = read_json(&a.join("arm_teacher.json"));
    assert_eq!(t["converged"], true);
    let steps = t["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 201);
    for s in steps {
        let gain: Vec<Vec<f64>> = serde_json::from_value(s["gain"].clone()).unwrap();
        let offset: Vec<f64> = serde_json::from_value(s["offset"].clone()).unwrap();
        let x: Vec<f64> = serde_json::from_value(s["nominal_state"].clone()).unwrap();
        let u: Vec<f64> = serde_json::from_value(s["nominal_action"].clone()).unwrap();
        assert_eq!((gain.len(), gain[0].len(), offset.len()), (2, 4, 2));
        assert_eq!((x.len(), u.len()), (4, 2));
        for i in 0..2 {
            let mean: f64 = offset[i] + (0..4).map(|j| gain[i][j] * x[j]).sum::<f64>();
            assert!((mean - u[i]).abs() <= 1e-9 * u[i].abs().max(1.0));
        }
    }

    // The rows: 4 methods (the nonlinear APCDs and the exact linear ones of the arm
    // linearised about the teacher) × 2 σ² × 2 N, each with 2 subsets, finite ratios; no
    // learned policy costs less than 0.9 of the teacher's or diverges; at σ² = 10 every
    // method comes within 30 % of the teacher.
    let r = read_json(&a.join("arm_results.json"));
    assert!(r["teacher"]["mean_cost"].as_f64().unwrap() > 0.0);
    assert_eq!(r["teacher"]["converged"], true);
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 16);
    let methods = [
        "natural",
        "vanilla",
        "natural_linearised",
        "vanilla_linearised",
    ];
    for row in rows {
        assert!(methods.contains(&row["method"].as_str().unwrap()));
        assert_eq!(row["subsets"], 2);
        assert_eq!(row["diverged"], 0);
        let (lo, mean, hi) = (
            ratio(row, "ratio_min"),
            ratio(row, "ratio_mean"),
            ratio(row, "ratio_max"),
        );
        assert!(lo.is_finite() && hi.is_finite() && ratio(row, "ratio_std") >= 0.0);
        assert!(0.9 <= lo && lo <= mean && mean <= hi, "{row}");
        if row["sigma2"].as_f64() == Some(10.0) {
            assert!(mean < 1.3, "{row}");
        }
    }
    // The linearised check (docs/nonlinear.md §9.8): each nonlinear APCD's mean ratio is
    // within 1 % of the exact linear APCD of the arm linearised about the teacher's
    // nominal, in the same cell (rows in the same order per method).
    for (nonlinear, linearised) in rows[..8].iter().zip(&rows[8..]) {
        assert_eq!(
            format!("{}_linearised", nonlinear["method"].as_str().unwrap()),
            linearised["method"].as_str().unwrap()
        );
        assert_eq!(
            (&nonlinear["sigma2"], &nonlinear["n"]),
            (&linearised["sigma2"], &linearised["n"])
        );
        let (a, b) = (
            ratio(nonlinear, "ratio_mean"),
            ratio(linearised, "ratio_mean"),
        );
        assert!(
            (a - b).abs() <= 0.01 * b,
            "{nonlinear} against {linearised}"
        );
    }
    let csv = std::fs::read_to_string(a.join("arm_results.csv")).unwrap();
    assert!(csv.starts_with("method,sigma2,n,subsets,ratio_mean,"));
    assert_eq!(csv.lines().count(), 17);
}

#[test]
fn the_seed_decides_the_arm_results() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["--sigma2", "10", "--n", "1", "--max-subsets", "1"];
    quick_with(dir.path(), "a", &args, "3");
    quick_with(dir.path(), "b", &args, "3");
    quick_with(dir.path(), "c", &args, "4");
    let read = |d: &str| std::fs::read(dir.path().join(d).join("arm_results.json")).unwrap();
    assert_eq!(read("a"), read("b"), "the same seed gave different results");
    assert_ne!(read("a"), read("c"), "another seed gave the same results");
}

fn quick_with(dir: &Path, out: &str, extra: &[&str], seed: &str) {
    let mut args = vec![
        "reproduce",
        "--experiment",
        "arm",
        "--quick",
        "--seed",
        seed,
        "--out",
        out,
    ];
    args.extend(extra);
    let run = apcd(&args, dir);
    assert!(run.status.success(), "{}", stderr(&run));
}

#[test]
fn bad_arm_arguments_are_one_error_line() {
    let dir = tempfile::tempdir().unwrap();
    let base = ["reproduce", "--experiment", "arm", "--quick"];
    let with = |extra: &[&'static str]| {
        let mut a = base.to_vec();
        a.extend(extra);
        a
    };
    check_error(
        dir.path(),
        &with(&["--n", "6"]),
        1,
        &["N = 6", "1..=5"],
        &[Some("out")],
        "existing",
    );
    check_error(
        dir.path(),
        &with(&["--sigma2", "0"]),
        1,
        &["σ² = 0"],
        &[Some("out")],
        "existing",
    );
    check_error(
        dir.path(),
        &with(&["--no-auto"]),
        1,
        &["--no-auto", "paper"],
        &[Some("out")],
        "existing",
    );
    // Sizes are checked before anything is allocated; repeated grid values are refused.
    check_error(
        dir.path(),
        &with(&["--experiments", "1000000000"]),
        1,
        &["1000000000 experiments", "GiB"],
        &[Some("out")],
        "existing",
    );
    check_error(
        dir.path(),
        &with(&["--sigma2", "10,1e1"]),
        1,
        &["σ² = 10 is listed twice"],
        &[Some("out")],
        "existing",
    );
    check_error(
        dir.path(),
        &with(&["--n", "1,3,1"]),
        1,
        &["N = 1 is listed twice"],
        &[Some("out")],
        "existing",
    );
    check_error(
        dir.path(),
        &["reproduce", "--experiment", "robot"],
        2,
        &["robot"],
        &[Some("out")],
        "existing",
    );
}
