//! `apcd reproduce --quick` end to end in a temporary directory: every output file, its
//! shape and sanity, determinism across thread counts, and bad arguments.

use crate::common::{apcd, apcd_with_env, copy_of, learn_ok, read_json};

#[test]
fn quick_reproduce_writes_every_output_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let one = apcd(
        &["reproduce", "--quick", "--out", "one", "--threads", "1"],
        dir.path(),
    );
    assert!(
        one.status.success(),
        "{}",
        String::from_utf8_lossy(&one.stderr)
    );
    let two = apcd(
        &["reproduce", "--quick", "--out", "two", "--threads", "2"],
        dir.path(),
    );
    assert!(two.status.success());
    let (a, b) = (dir.path().join("one"), dir.path().join("two"));
    for f in ["teacher.json", "results.json", "results.csv"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} differs across thread counts"
        );
    }
    for f in ["figure2", "figure3", "figure4"] {
        let png = std::fs::read(a.join(format!("{f}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let svg = std::fs::read_to_string(a.join(format!("{f}.svg"))).unwrap();
        assert!(svg.contains("<svg"));
    }
    // teacher.json: T + 1 steps of a 2×4 gain and a 2-vector offset; u_T = 0.
    let t = read_json(&a.join("teacher.json"));
    let steps = t["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 1001);
    assert_eq!(steps[0]["gain"].as_array().unwrap().len(), 2);
    assert_eq!(steps[0]["gain"][0].as_array().unwrap().len(), 4);
    assert_eq!(steps[0]["offset"].as_array().unwrap().len(), 2);
    assert!(steps[1000]["gain"][0]
        .as_array()
        .unwrap()
        .iter()
        .all(|v| v.as_f64() == Some(0.0)));
    // results.json: the teacher and 2 methods × (2 σ² + auto) × 3 N rows with the subset
    // rule's P (≤ 4).
    let r = read_json(&a.join("results.json"));
    let mean = r["teacher"]["mean_cost"].as_f64().unwrap();
    let ce = r["teacher"]["certainty_equivalent"].as_f64().unwrap();
    assert!(mean > 0.0 && ce >= mean);
    let rows = r["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 18);
    let mut autos = 0;
    for row in rows {
        assert!(["natural", "vanilla"].contains(&row["method"].as_str().unwrap()));
        if row["sigma2"] == "auto" {
            // The per-subset evidence-tuned σ² (near 10⁴ here) and their geometric mean.
            autos += 1;
            let t: Vec<f64> = row["sigma2_tuned"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert_eq!(t.len(), 4);
            assert!(t.iter().all(|v| (3e3..=3e4).contains(v)), "{t:?}");
            let gm = row["sigma2_tuned_geomean"].as_f64().unwrap();
            assert!(gm >= t.iter().copied().fold(f64::INFINITY, f64::min));
            assert!(gm <= t.iter().copied().fold(0.0, f64::max));
        } else {
            assert!([1e2, 1e4].contains(&row["sigma2"].as_f64().unwrap()));
            assert!(row.get("sigma2_tuned").is_none());
        }
        assert!([1, 3, 10].contains(&row["n"].as_u64().unwrap()));
        assert_eq!(row["subsets"].as_u64(), Some(4));
        for k in [
            "ratio_mean",
            "ratio_std",
            "ratio_min",
            "ratio_max",
            "ce_ratio_mean",
        ] {
            let v = row[k].as_f64().unwrap();
            assert!(v.is_finite() && v >= 0.0, "{k} = {v}");
        }
        assert!(row["ratio_min"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(autos, 6);
    let csv = std::fs::read_to_string(a.join("results.csv")).unwrap();
    assert_eq!(
        csv.lines().next().unwrap(),
        "method,sigma2,n,subsets,ratio_mean,ratio_std,ratio_min,ratio_max,ce_ratio_mean,sigma2_tuned_geomean"
    );
    assert_eq!(csv.lines().count(), 19);
    let auto_lines: Vec<&str> = csv.lines().filter(|l| l.contains(",auto,")).collect();
    assert_eq!(auto_lines.len(), 6);
    assert!(auto_lines
        .iter()
        .all(|l| l.rsplit(',').next().unwrap().parse::<f64>().unwrap() > 0.0));
    // A summary table on standard output, one summary line on standard error.
    let table = String::from_utf8(one.stdout).unwrap();
    assert!(
        table.contains("teacher: mean cost")
            && table.contains("natural")
            && table.contains("vanilla")
    );
    let err = String::from_utf8(one.stderr).unwrap();
    // Besides the progress lines (standard error is not a terminal here).
    let err: Vec<&str> = err
        .lines()
        .filter(|l| !l.starts_with("apcd: reproduce: "))
        .collect();
    assert_eq!(err.len(), 1, "{err:?}");
    assert!(
        err[0].starts_with("apcd: reproduced 72 policies on 100 experiments"),
        "{err:?}"
    );
}

#[test]
fn no_auto_leaves_out_the_tuned_rows() {
    let dir = tempfile::tempdir().unwrap();
    let small = ["--sigma2", "1e4", "--n", "3", "--max-subsets", "1"];
    let mut args = vec!["reproduce", "--quick", "--out", "with"];
    args.extend(small);
    assert!(apcd(&args, dir.path()).status.success());
    let mut args = vec!["reproduce", "--quick", "--no-auto", "--out", "without"];
    args.extend(small);
    let out = apcd(&args, dir.path());
    assert!(out.status.success());
    let with = read_json(&dir.path().join("with/results.json"));
    let without = read_json(&dir.path().join("without/results.json"));
    let (w, wo) = (
        with["rows"].as_array().unwrap(),
        without["rows"].as_array().unwrap(),
    );
    assert_eq!(w.len(), 4);
    assert_eq!(wo.len(), 2);
    assert!(wo.iter().all(|r| r["sigma2"].as_f64() == Some(1e4)));
    // The fixed rows are the same with and without the tuned ones.
    let fixed: Vec<_> = w.iter().filter(|r| r["sigma2"] != "auto").collect();
    assert_eq!(fixed, wo.iter().collect::<Vec<_>>());
    let csv = std::fs::read_to_string(dir.path().join("without/results.csv")).unwrap();
    assert!(!csv.contains("auto"));
}

#[test]
fn bad_arguments_are_one_line_errors_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    for (args, needle) in [
        (vec!["--n", "0"], "N = 0"),
        (vec!["--n", "60"], "N = 60"),
        (vec!["--sigma2=-1"], "-1"),
        (vec!["--max-subsets", "0"], "max-subsets"),
        (vec!["--experiments", "1"], "experiments"),
        (vec!["--threads", "0"], "threads"),
    ] {
        let mut a = vec!["reproduce", "--quick", "--out", "out"];
        a.extend(args.iter());
        let out = apcd(&a, dir.path());
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let err = String::from_utf8(out.stderr).unwrap();
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.starts_with("apcd: error: ") && err.contains(needle),
            "{args:?}: {err}"
        );
        assert!(
            !dir.path().join("out").exists(),
            "{args:?} created the output directory"
        );
    }
}

/// The AVX2 build of the hot loops (simulation step, tracking costs, mixture mean) and
/// the portable one (`APCD_SIMD=portable`) give the same bytes: the sweep's outputs and a
/// rollout of the mixture's mean actions with its features. (On a processor without AVX2
/// both runs take the portable path.)
#[test]
fn the_avx2_and_the_portable_kernels_give_the_same_bytes() {
    let ex = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass");
    let dir = copy_of(&ex, &["model.json", "demos.json"]);
    let run = |simd: &str, args: &[&str]| {
        let o = apcd_with_env(args, dir.path(), &[("APCD_SIMD", simd)]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let policy = learn_ok(dir.path(), "model.json", "demos.json", "vanilla");
    std::fs::write(dir.path().join("v.json"), policy).unwrap();
    for simd in ["portable", "avx2"] {
        run(simd, &["reproduce", "--quick", "--no-auto", "--out", simd]);
        run(
            simd,
            &[
                "rollout",
                "--model",
                "model.json",
                "--policy",
                "v.json",
                "--runs",
                "9",
                "--seed",
                "3",
                "--out",
                &format!("{simd}.npz"),
            ],
        );
    }
    let d = dir.path();
    for f in ["teacher.json", "results.json", "results.csv", "figure3.svg"] {
        assert!(
            std::fs::read(d.join("portable").join(f)).unwrap()
                == std::fs::read(d.join("avx2").join(f)).unwrap(),
            "{f} differs between the builds"
        );
    }
    assert!(
        std::fs::read(d.join("portable.npz")).unwrap()
            == std::fs::read(d.join("avx2.npz")).unwrap(),
        "the rollouts differ between the builds"
    );
}
