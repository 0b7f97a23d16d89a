//! Issue 23, the command line's part: two outputs of one command that are the same file
//! are refused before any work; reports average over the demonstrations that have
//! observations and refuse to be empty; counts are bounded before anything is allocated;
//! negative counts are numbers the validation can name; the nonlinear iterations say
//! whether they converged, stalled at the floor of rounding or stopped at the limit.

use std::fs;
use std::path::{Path, PathBuf};

use serde_json::Value;
use tempfile::TempDir;

use crate::common::{apcd, files_in, read_json, stderr};

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples")
        .join(name)
}

/// A temporary directory with the point-mass example's model and demonstrations.
fn point_mass() -> TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["model.json", "demos.json"] {
        fs::copy(example("point_mass").join(name), dir.path().join(name)).unwrap();
    }
    dir
}

/// Asserts a failed run: exit code 1 (2 for usage errors), one line `apcd: error: …`
/// holding every fragment, nothing on standard output; returns the line.
fn fails(out: &std::process::Output, code: i32, fragments: &[&str]) -> String {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(code), "stderr: {err}");
    assert!(out.stdout.is_empty(), "stdout: {:?}", out.stdout);
    assert!(
        err.starts_with("apcd: error: ") && err.lines().count() == 1,
        "not one error line: {err:?}"
    );
    for f in fragments {
        assert!(err.contains(f), "{err:?} lacks {f:?}");
    }
    err
}

fn tune_args<'a>(out: &'a str, report: &'a str) -> Vec<&'a str> {
    vec![
        "tune",
        "--model",
        "model.json",
        "--demos",
        "demos.json",
        "--params",
        "sigma2",
        "--out",
        out,
        "--report",
        report,
    ]
}

#[test]
fn tune_refuses_out_and_report_naming_the_same_file() {
    let dir = point_mass();
    let p = dir.path();
    let before = files_in(p);
    fails(
        &apcd(&tune_args("t.json", "t.json"), p),
        1,
        &["--out", "--report", "the same file"],
    );
    fails(
        &apcd(&tune_args("t.json", "./t.json"), p),
        1,
        &["--out", "--report", "the same file"],
    );
    assert_eq!(files_in(p), before, "a refused tune wrote something");
}

#[cfg(unix)]
#[test]
fn tune_refuses_outputs_that_are_one_file_through_links() {
    let dir = point_mass();
    let p = dir.path();
    fs::create_dir(p.join("sub")).unwrap();
    fs::write(p.join("t.json"), "previous\n").unwrap();
    // A symbolic link to the file, a linked directory, a hard link, a dangling link.
    std::os::unix::fs::symlink("t.json", p.join("link.json")).unwrap();
    std::os::unix::fs::symlink(".", p.join("here")).unwrap();
    fs::hard_link(p.join("t.json"), p.join("sub/hard.json")).unwrap();
    std::os::unix::fs::symlink("new.json", p.join("dangling.json")).unwrap();
    let before = files_in(p);
    for (out, report) in [
        ("t.json", "link.json"),
        ("here/t.json", "t.json"),
        ("sub/hard.json", "t.json"),
        ("dangling.json", "new.json"),
        ("here/new.json", "new.json"),
    ] {
        fails(
            &apcd(&tune_args(out, report), p),
            1,
            &["--out", "--report", "the same file"],
        );
        assert_eq!(files_in(p), before, "{out} {report}");
        assert_eq!(fs::read_to_string(p.join("t.json")).unwrap(), "previous\n");
    }
    // Two different files are still fine.
    let out = apcd(&tune_args("a.json", "b.json"), p);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(read_json(&p.join("b.json"))["params"]["sigma2"].is_number());
}

/// Writes `demos.json`'s sequences `keep`, then `blank` all-missing sequences at the
/// positions `blank_at`, as `name`.
fn demos_with_blanks(dir: &Path, name: &str, keep: &[usize], blank_at: &[usize]) {
    let all = read_json(&dir.join("demos.json"));
    let seqs = all["sequences"].as_array().unwrap();
    let steps = seqs[0].as_array().unwrap().len();
    let blank = Value::Array(vec![serde_json::json!([null, null]); steps]);
    let mut out: Vec<Value> = keep.iter().map(|&i| seqs[i].clone()).collect();
    for &at in blank_at {
        out.insert(at, blank.clone());
    }
    fs::write(
        dir.join(name),
        serde_json::json!({ "sequences": out }).to_string(),
    )
    .unwrap();
}

fn learn_natural(dir: &Path) {
    let out = apcd(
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
        dir,
    );
    assert!(out.status.success(), "{}", stderr(&out));
}

fn evaluate_to(dir: &Path, demos: &str, out: &str) -> std::process::Output {
    apcd(
        &[
            "evaluate",
            "--model",
            "model.json",
            "--policy",
            "natural.json",
            "--demos",
            demos,
            "--out",
            out,
        ],
        dir,
    )
}

const MEANS: [&str; 3] = [
    "mean_log_likelihood_per_step",
    "mean_rmse",
    "mean_rmse_mean_path",
];

#[test]
fn evaluate_averages_over_the_observed_sequences_and_names_the_skipped_one() {
    let dir = point_mass();
    let p = dir.path();
    learn_natural(p);
    demos_with_blanks(p, "observed.json", &[0, 2], &[]);
    demos_with_blanks(p, "with_blank.json", &[0, 2], &[1]);
    let plain = evaluate_to(p, "observed.json", "plain.json");
    assert!(plain.status.success(), "{}", stderr(&plain));
    let out = evaluate_to(p, "with_blank.json", "blank.json");
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    let notes: Vec<&str> = err.lines().filter(|l| l.contains("note")).collect();
    assert_eq!(notes.len(), 1, "{err}");
    assert!(
        notes[0].contains("sequence 1 ") && notes[0].contains("with_blank.json"),
        "{err}"
    );
    let (a, b) = (
        read_json(&p.join("plain.json")),
        read_json(&p.join("blank.json")),
    );
    for key in MEANS {
        assert!(b[key].is_number(), "{key} is {}", b[key]);
        assert_eq!(a[key], b[key], "{key}: the blank sequence changed the mean");
    }
    assert_eq!(b["demos"][1]["steps"], 0);
    assert!(b["demos"][1]["rmse_from_start"].is_null());
}

#[test]
fn evaluate_refuses_a_report_with_no_observed_sequence() {
    let dir = point_mass();
    let p = dir.path();
    learn_natural(p);
    demos_with_blanks(p, "blank.json", &[], &[0]);
    demos_with_blanks(p, "blanks.json", &[], &[0, 1]);
    let before = files_in(p);
    fails(
        &evaluate_to(p, "blank.json", "r.json"),
        1,
        &["blank.json", "no observed entry"],
    );
    fails(
        &evaluate_to(p, "blanks.json", "r.json"),
        1,
        &[
            "blanks.json",
            "none of the 2 sequences has an observed entry",
        ],
    );
    assert_eq!(files_in(p), before);
}

#[test]
fn cv_averages_over_the_observed_sequences() {
    let dir = point_mass();
    let p = dir.path();
    demos_with_blanks(p, "with_blank.json", &[0, 1, 2], &[1]);
    let out = apcd(
        &[
            "cv",
            "--model",
            "model.json",
            "--demos",
            "with_blank.json",
            "--method",
            "natural",
            "--out",
            "cv.json",
        ],
        p,
    );
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    assert_eq!(
        err.lines().filter(|l| l.contains("note")).count(),
        1,
        "{err}"
    );
    let r = read_json(&p.join("cv.json"));
    let demos = r["demos"].as_array().unwrap();
    let observed: Vec<&Value> = demos.iter().filter(|d| d["steps"] != 0).collect();
    assert_eq!(observed.len(), 3);
    let mean = |key: &str| {
        observed
            .iter()
            .map(|d| d[key].as_f64().unwrap())
            .sum::<f64>()
            / 3.0
    };
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + b.abs());
    assert!(close(
        r["mean_rmse"].as_f64().unwrap(),
        mean("rmse_from_start")
    ));
    assert!(close(
        r["mean_rmse_mean_path"].as_f64().unwrap(),
        mean("rmse_mean_path")
    ));
    let ll: f64 = observed
        .iter()
        .map(|d| d["log_likelihood"].as_f64().unwrap())
        .sum();
    let steps: u64 = observed.iter().map(|d| d["steps"].as_u64().unwrap()).sum();
    assert!(close(
        r["mean_log_likelihood_per_step"].as_f64().unwrap(),
        ll / steps as f64
    ));
}

/// `evaluate` of a vanilla policy of the point mass with `extra` flags, to `r.json`.
fn evaluate_vanilla(dir: &Path, extra: &[&str]) -> std::process::Output {
    if !dir.join("vanilla.json").exists() {
        let out = apcd(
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
            dir,
        );
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let mut a = vec![
        "evaluate",
        "--model",
        "model.json",
        "--policy",
        "vanilla.json",
        "--demos",
        "demos.json",
        "--out",
        "r.json",
    ];
    a.extend(extra);
    apcd(&a, dir)
}

const HUGE: [&str; 2] = ["100000000000", "18446744073709551615"];

#[test]
fn particle_counts_are_bounded_before_anything_is_allocated() {
    let dir = point_mass();
    let p = dir.path();
    for value in HUGE {
        let out = evaluate_vanilla(p, &["--particles", value]);
        fails(
            &out,
            1,
            &[&format!("--particles {value}"), "at most 1000000 particles"],
        );
        let out = evaluate_vanilla(p, &["--replicas", value]);
        fails(
            &out,
            1,
            &[&format!("--replicas {value}"), "at most 10000 replicas"],
        );
        let out = apcd(
            &[
                "cv",
                "--model",
                "model.json",
                "--demos",
                "demos.json",
                "--method",
                "vanilla",
                "--out",
                "cv.json",
                "--particles",
                value,
            ],
            p,
        );
        fails(&out, 1, &["--particles", "at most 1000000 particles"]);
    }
    assert!(!p.join("r.json").exists() && !p.join("cv.json").exists());
}

#[test]
fn negative_counts_are_numbers_the_validation_names() {
    let dir = point_mass();
    let p = dir.path();
    fails(
        &evaluate_vanilla(p, &["--particles", "-1"]),
        1,
        &["--particles -1", "at least 1"],
    );
    fails(
        &evaluate_vanilla(p, &["--replicas", "-3"]),
        1,
        &["--replicas -3", "at least 2"],
    );
    learn_natural(p);
    let out = apcd(
        &[
            "rollout",
            "--model",
            "model.json",
            "--policy",
            "natural.json",
            "--runs",
            "-1",
            "--seed",
            "1",
            "--out",
            "r.npz",
        ],
        p,
    );
    fails(&out, 1, &["--runs -1", "must be at least 1"]);
    let out = apcd(&["reproduce", "--out", "res", "--threads", "-2"], p);
    fails(&out, 1, &["--threads -2", "must be at least 1"]);
    // The other counts are unsigned: clap's one line names the flag and the value.
    for (flag, value) in [
        ("--max-subsets", "-1"),
        ("--experiments", "-4"),
        ("--n", "-3"),
    ] {
        let out = apcd(&["reproduce", "--out", "res", flag, value], p);
        fails(&out, 2, &[&format!("invalid value '{value}' for '{flag}")]);
    }
    let out = apcd(
        &[
            "cv",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--out",
            "cv.json",
            "--folds",
            "-1",
        ],
        p,
    );
    fails(&out, 2, &["invalid value '-1' for '--folds"]);
    assert!(!p.join("r.npz").exists() && !p.join("res").exists());
}

#[test]
fn reproduce_refuses_thread_counts_far_beyond_the_cores() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    for threads in ["5000", "1000", "257"] {
        let out = apcd(
            &["reproduce", "--quick", "--out", "res", "--threads", threads],
            p,
        );
        fails(
            &out,
            1,
            &[
                &format!("--threads {threads}"),
                "worker threads are allowed",
            ],
        );
        let out = apcd(
            &[
                "reproduce",
                "--experiment",
                "arm",
                "--quick",
                "--out",
                "res",
                "--threads",
                threads,
            ],
            p,
        );
        fails(
            &out,
            1,
            &[
                &format!("--threads {threads}"),
                "worker threads are allowed",
            ],
        );
    }
    assert!(files_in(p).is_empty());
}

#[test]
fn reproduce_warns_when_the_threads_outnumber_the_cores() {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let threads = (cores + 1).to_string();
    let dir = tempfile::tempdir().unwrap();
    let out = apcd(
        &[
            "reproduce",
            "--quick",
            "--no-auto",
            "--sigma2",
            "1e4",
            "--n",
            "1",
            "--max-subsets",
            "1",
            "--experiments",
            "4",
            "--out",
            "res",
            "--threads",
            &threads,
        ],
        dir.path(),
    );
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    let warnings: Vec<&str> = err.lines().filter(|l| l.contains("warning")).collect();
    assert_eq!(warnings.len(), 1, "{err}");
    assert!(
        warnings[0].contains(&format!("--threads {threads}"))
            && warnings[0].contains(&format!("{cores} available core")),
        "{err}"
    );
}

#[test]
fn commands_name_the_kinds_they_accept() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path();
    fs::copy(example("arm").join("model.json"), p.join("arm.json")).unwrap();
    fs::copy(example("arm").join("demos.json"), p.join("demos.json")).unwrap();
    fs::copy(
        example("grid_world").join("model.json"),
        p.join("grid.json"),
    )
    .unwrap();
    // tune: linear-Gaussian only (docs/nonlinear.md §9.10).
    let err = fails(
        &apcd(
            &[
                "tune",
                "--params",
                "sigma2",
                "--out",
                "r.json",
                "--model",
                "arm.json",
                "--demos",
                "demos.json",
            ],
            p,
        ),
        1,
        &[
            "needs a linear-Gaussian model",
            "found \"planar_arm\"",
            "no closed form",
        ],
    );
    assert!(!err.contains("discrete"), "{err}");
    // evaluate and cv: linear-Gaussian or nonlinear, not discrete.
    let cases: [&[&str]; 2] = [
        &["evaluate", "--policy", "policy.json", "--out", "r.json"],
        &["cv", "--method", "natural", "--out", "r.json"],
    ];
    for case in cases {
        let mut a = case.to_vec();
        a.extend(["--model", "grid.json", "--demos", "demos.json"]);
        fails(
            &apcd(&a, p),
            1,
            &[
                "needs a linear-Gaussian or a nonlinear model",
                "\"serial_arm\"",
                "found \"discrete\"",
            ],
        );
    }
    assert!(!p.join("r.json").exists());
}

/// A temporary directory with the arm example's model and demonstrations.
fn arm() -> TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in ["model.json", "demos.json"] {
        fs::copy(example("arm").join(name), dir.path().join(name)).unwrap();
    }
    dir
}

fn learn_arm(dir: &Path, method: &str, extra: &[&str]) -> std::process::Output {
    let mut a = vec![
        "learn",
        "--model",
        "model.json",
        "--demos",
        "demos.json",
        "--method",
        method,
    ];
    a.extend(extra);
    apcd(&a, dir)
}

#[test]
fn a_tolerance_below_rounding_stalls_instead_of_running_to_the_limit() {
    let dir = arm();
    let p = dir.path();
    for tolerance in ["0", "1e-300"] {
        for strict in [false, true] {
            let mut extra = vec![
                "--tolerance",
                tolerance,
                "--max-iterations",
                "300",
                "--out",
                "n.json",
            ];
            if strict {
                extra.push("--require-convergence");
            }
            let out = learn_arm(p, "natural", &extra);
            let err = stderr(&out);
            assert!(out.status.success(), "{err}");
            assert!(!err.contains("did not converge"), "{err}");
            assert!(!err.contains("300 iterations"), "{err}");
            assert!(err.contains("stalled at the floor of rounding"), "{err}");
            let file = read_json(&p.join("n.json"));
            assert_eq!(file["outcome"], "stalled", "{err}");
            assert_eq!(file["converged"], false);
            let iterations = file["iterations"].as_u64().unwrap();
            assert!(iterations < 300, "{iterations}");
            assert!(
                err.contains(&format!("{iterations} iterations")),
                "the message and the file count differently: {err}"
            );
        }
    }
    // The stalled policy file still reads (rollout), and a converged run has no outcome
    // field (its file is as before).
    let out = apcd(
        &[
            "rollout",
            "--model",
            "model.json",
            "--policy",
            "n.json",
            "--runs",
            "2",
            "--seed",
            "1",
            "--out",
            "r.npz",
        ],
        p,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let out = learn_arm(p, "natural", &["--out", "c.json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let file = read_json(&p.join("c.json"));
    assert_eq!(file["converged"], true);
    assert!(file.get("outcome").is_none(), "{}", file["outcome"]);
}

#[test]
fn the_iteration_limit_is_counted_as_the_message_says() {
    // A limit below the 3–4 iterations each component needs from its start
    // (docs/nonlinear.md §9.3), so that every component stops at it.
    let dir = arm();
    let p = dir.path();
    let out = learn_arm(p, "vanilla", &["--max-iterations", "2", "--out", "v.json"]);
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    let file = read_json(&p.join("v.json"));
    for c in file["components"].as_array().unwrap() {
        assert_eq!(c["iterations"], 2, "{err}");
        assert_eq!(c["outcome"], "iteration_limit");
        assert_eq!(c["converged"], false);
    }
    assert!(
        err.contains("stopped at the iteration limit of 2 iterations"),
        "{err}"
    );
    assert!(err.contains(", 2 iterations, "), "{err}");
    assert!(!err.contains(" 1 iterations"), "{err}");
    let out = learn_arm(
        p,
        "vanilla",
        &[
            "--max-iterations",
            "2",
            "--require-convergence",
            "--out",
            "strict.json",
        ],
    );
    fails(&out, 1, &["stopped at the iteration limit of 2 iterations"]);
    assert!(!p.join("strict.json").exists());
}

#[test]
fn learn_and_rollout_list_every_kind_they_read() {
    let dir = point_mass();
    let p = dir.path();
    learn_natural(p);
    let mut m = read_json(&p.join("model.json"));
    m["kind"] = "pendulm".into();
    fs::write(p.join("bad.json"), m.to_string()).unwrap();
    let kinds = "\"linear_gaussian\", \"discrete\", \"planar_arm\", \"pendulum\", \"serial_arm\"";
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
        p,
    );
    fails(
        &out,
        1,
        &["bad.json", "unknown model kind \"pendulm\"", kinds],
    );
    let out = apcd(
        &[
            "rollout",
            "--model",
            "bad.json",
            "--policy",
            "natural.json",
            "--runs",
            "1",
            "--seed",
            "1",
            "--out",
            "r.npz",
        ],
        p,
    );
    fails(
        &out,
        1,
        &["bad.json", "unknown model kind \"pendulm\"", kinds],
    );
    assert!(!p.join("r.npz").exists());
}
