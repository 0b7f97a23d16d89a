//! `apcd reproduce` against careless and hostile use: the output directory is
//! checked first and replaced whole, figure 3 is never stale, repeated list values and
//! impossible sizes are one-line errors, numbers print readably, progress is visible off a
//! terminal, and the table explains itself. Every run is a small sweep of the real binary.

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::process::{Command, Output};

use crate::common::{files_in, read_json, stderr};

/// A sweep of two policies (one subset at σ² = 10⁴, N = 3, both methods) that still draws
/// figure 3.
const SMALL: [&str; 8] = [
    "--quick",
    "--no-auto",
    "--sigma2",
    "1e4",
    "--n",
    "3",
    "--max-subsets",
    "1",
];

/// Runs `apcd reproduce ARGS` in `cwd` with the progress lines turned off unless
/// `interval` is given (standard error is a pipe here, not a terminal).
fn reproduce(args: &[&str], cwd: &Path, interval: Option<&str>) -> Output {
    Command::new(env!("CARGO_BIN_EXE_apcd"))
        .arg("reproduce")
        .args(args)
        .env("APCD_PROGRESS_INTERVAL", interval.unwrap_or("0"))
        .current_dir(cwd)
        .output()
        .expect("run apcd")
}

/// Checks a one-line error (exit 1, nothing on standard output) and returns it.
fn one_line_error(out: &Output) -> String {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(out.stdout.is_empty());
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("apcd: error: "), "{err}");
    err.trim_end().to_string()
}

/// Every file of a directory and its bytes.
fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    files_in(dir)
        .into_iter()
        .map(|f| {
            let bytes = fs::read(dir.join(&f)).unwrap();
            (f, bytes)
        })
        .collect()
}

#[test]
fn a_narrower_sweep_removes_the_old_figure_3_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec!["--out", "res"];
    args.extend(SMALL);
    let first = reproduce(&args, dir.path(), None);
    assert!(first.status.success(), "{}", stderr(&first));
    let res = dir.path().join("res");
    assert!(res.join("figure3.png").exists() && res.join("figure3.svg").exists());
    fs::write(res.join("notes.txt"), "mine").unwrap();
    // σ² = 10² only: no figure 3.
    let second = reproduce(
        &[
            "--out",
            "res",
            "--quick",
            "--no-auto",
            "--sigma2",
            "1e2",
            "--n",
            "3",
            "--max-subsets",
            "1",
        ],
        dir.path(),
        None,
    );
    assert!(second.status.success(), "{}", stderr(&second));
    let err = stderr(&second);
    let note = err
        .lines()
        .find(|l| l.contains("figure 3"))
        .unwrap_or_else(|| panic!("no note on figure 3: {err}"));
    assert!(
        note.starts_with("apcd: note: figure 3 not drawn")
            && note.contains("σ² = 1e4")
            && note.contains("N = 3")
            && note.contains("no σ² = 1e4")
            && note.contains("removed"),
        "{note}"
    );
    assert_eq!(
        files_in(&res),
        [
            "figure2.png",
            "figure2.svg",
            "figure4.png",
            "figure4.svg",
            "notes.txt",
            "results.csv",
            "results.json",
            "teacher.json"
        ]
    );
    let rows = read_json(&res.join("results.json"))["rows"].clone();
    assert!(rows
        .as_array()
        .unwrap()
        .iter()
        .all(|r| r["sigma2"].as_f64() == Some(1e2)));
    assert!(err.contains("(7 files)"), "{err}");
}

/// σ² = 1e300 used to be the sweep's failure part way (the V-APCD's standard form
/// overflowed); since the square-root form (docs/derivation.md §3.7) it is learned like
/// any other σ², and its figures are drawn on a finite axis (the σ² axis padded past
/// 1e308 had endless decades: the run took all memory). The output of a run that stops
/// part way is checked by `an_interrupt_part_way_leaves_the_output_as_it_was`.
#[test]
fn an_extreme_sigma2_is_learned_and_drawn() {
    let dir = tempfile::tempdir().unwrap();
    let args = [
        "--out",
        "res",
        "--quick",
        "--no-auto",
        "--sigma2",
        "1e4,1e300",
        "--n",
        "1",
        "--max-subsets",
        "1",
    ];
    let out = reproduce(&args, dir.path(), None);
    assert!(out.status.success(), "{}", stderr(&out));
    let csv = fs::read_to_string(dir.path().join("res/results.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 4, "{csv}");
    for row in rows {
        let ratio: f64 = row.split(',').nth(4).unwrap().parse().unwrap();
        assert!(ratio.is_finite() && ratio > 0.0, "{row}");
    }
    for f in ["figure2.png", "figure4.png", "figure4.svg"] {
        assert!(dir.path().join("res").join(f).exists(), "{f}");
    }
}

#[test]
fn the_output_directory_is_checked_before_the_computation() {
    let dir = tempfile::tempdir().unwrap();
    fs::write(dir.path().join("file"), "x").unwrap();
    // The progress lines (every millisecond) would show any computation before the error.
    let mut cases = vec![
        ("file", "--out file: exists and is not a directory"),
        ("file/", "--out file/: exists and is not a directory"),
        ("file/sub", "file is a file, not a directory"),
    ];
    // Not writable even for root.
    if cfg!(target_os = "linux") {
        cases.push((
            "/proc/apcd-cannot-be-here",
            "cannot create a directory in /proc",
        ));
    }
    for (out, needle) in cases {
        let mut a = vec!["--out", out];
        a.extend(SMALL);
        let err = one_line_error(&reproduce(&a, dir.path(), Some("0.001")));
        assert!(err.contains(needle), "{out}: {err}");
        assert!(
            !err.contains("os error 17") && !err.contains("os error 20"),
            "{err}"
        );
    }
    assert_eq!(files_in(dir.path()), ["file"]);
}

#[cfg(unix)]
#[test]
fn an_unwritable_output_directory_is_refused_before_the_computation() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let ro = dir.path().join("ro");
    fs::create_dir(&ro).unwrap();
    fs::set_permissions(&ro, fs::Permissions::from_mode(0o555)).unwrap();
    if fs::write(ro.join("probe"), "").is_ok() {
        eprintln!("skipped: this user (root?) can write into a read-only directory");
        return;
    }
    for (out, needle) in [
        ("ro", "--out ro: cannot write into this directory"),
        ("ro/new", "--out ro/new: cannot create a directory in ro"),
    ] {
        let mut a = vec!["--out", out];
        a.extend(SMALL);
        let err = one_line_error(&reproduce(&a, dir.path(), Some("0.001")));
        assert!(err.contains(needle), "{err}");
    }
    assert!(files_in(&ro).is_empty());
}

#[test]
fn repeated_sigma2_or_n_is_one_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    for (list, needle) in [
        (["--sigma2", "1e2,1e2"], "σ² = 100 is listed twice"),
        (["--sigma2", "1e2,100"], "σ² = 100 is listed twice"),
        (["--n", "3,1,3"], "N = 3 is listed twice"),
    ] {
        let mut a = vec!["--quick", "--out", "out"];
        a.extend(list);
        let err = one_line_error(&reproduce(&a, dir.path(), None));
        assert!(err.contains(needle), "{err}");
    }
    assert!(files_in(dir.path()).is_empty());
    // The help says so.
    let help = Command::new(env!("CARGO_BIN_EXE_apcd"))
        .args(["reproduce", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8(help.stdout).unwrap();
    let words = help.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(words.contains("a repeated value is an error"), "{help}");
}

#[test]
fn sizes_and_numbers_in_messages_are_readable() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&[&str], &[&str]); 5] = [
        // Item 2: no allocation abort.
        (
            &["--experiments", "1000000000"],
            &["1000000000 experiments would need about", "GiB", "at most"],
        ),
        (&["--sigma2", "1e-320"], &["σ² = 1e-320 is too small"]),
        (&["--sigma2=-1e-12"], &["σ² = -1e-12 is not a positive number"]),
        // The N of --quick, not --n, is what --experiments 10 cannot serve.
        (
            &["--quick", "--experiments", "10"],
            &["--experiments 10 leaves 5 demonstration experiments", "N = 10 of the --quick sweep", "give --n with values up to 5"],
        ),
        (
            &["--quick", "--experiments", "10", "--n", "6"],
            &["N = 6 is not in 1..=5: only the first 5 of the 10 experiments provide demonstrations"],
        ),
    ];
    for (args, needles) in cases {
        let mut a = vec!["--out", "out"];
        a.extend(args);
        let err = one_line_error(&reproduce(&a, dir.path(), None));
        for n in needles {
            assert!(err.contains(n), "{args:?}: {err}");
        }
        assert!(err.len() < 220, "{err}");
    }
    assert!(files_in(dir.path()).is_empty());
}

#[test]
fn progress_lines_off_a_terminal_and_one_thread_in_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = reproduce(
        &[
            "--out",
            "res",
            "--quick",
            "--no-auto",
            "--sigma2",
            "1e4",
            "--n",
            "1,3",
            "--max-subsets",
            "4",
            "--threads",
            "1",
        ],
        dir.path(),
        Some("0.02"),
    );
    let err = stderr(&out);
    assert!(out.status.success(), "{err}");
    // 2 methods × 8 subsets; every line: done/total, percentage, elapsed, remaining.
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("apcd: reproduce: "))
        .collect();
    assert!(!lines.is_empty(), "no progress line: {err}");
    for l in &lines {
        let rest = l.strip_prefix("apcd: reproduce: ").unwrap();
        let (done, rest) = rest.split_once('/').unwrap();
        let (total, rest) = rest.split_once(" tasks (").unwrap();
        let done: u64 = done.parse().unwrap();
        assert_eq!(total, "16", "{l}");
        assert!((1..16).contains(&done), "{l}");
        assert!(
            rest.contains(" %), ")
                && rest.contains(" s elapsed, about ")
                && rest.ends_with(" left"),
            "{l}"
        );
    }
    let summary = err.lines().last().unwrap();
    assert!(
        summary.starts_with("apcd: reproduced 16 policies on 100 experiments in ")
            && summary.contains(" s (1 thread) -> res (9 files)"),
        "{summary}"
    );
    // A bad interval is one error line, before anything is computed.
    let mut a = vec!["--out", "bad"];
    a.extend(SMALL);
    let e = one_line_error(&reproduce(&a, dir.path(), Some("soon")));
    assert!(
        e.contains("APCD_PROGRESS_INTERVAL=\"soon\" is not a number of seconds"),
        "{e}"
    );
    assert!(!dir.path().join("bad").exists());
}

#[test]
fn the_table_has_a_legend() {
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec!["--out", "res"];
    args.extend(SMALL);
    let out = reproduce(&args, dir.path(), None);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let (table, legend) = text.split_once("\n\nP ").expect("a legend after the table");
    assert_eq!(
        table
            .lines()
            .filter(|l| l.starts_with("natural") || l.starts_with("vanilla"))
            .count(),
        2
    );
    for needle in [
        "N-subsets of the 50 demonstration experiments",
        "ratio     a policy's mean cost over the teacher's on the same 100 experiments",
        "CE ratio  the same for the certainty equivalent CE = (2/λ) log mean_i exp(λ J_i / 2)",
        "A ratio below 1 is possible: the teacher is risk-sensitive",
        "dominated by the worst of the 100 experiments",
        "Its population value is infinite for every policy when\nx_0 ~ N(0, 0.1 I)",
    ] {
        assert!(
            legend.contains(needle),
            "{needle:?} missing from:\n{legend}"
        );
    }
}

#[test]
fn an_interrupt_part_way_leaves_the_output_as_it_was() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    let dir = tempfile::tempdir().unwrap();
    let mut args = vec!["--out", "res"];
    args.extend(SMALL);
    assert!(reproduce(&args, dir.path(), None).status.success());
    let res = dir.path().join("res");
    let before = snapshot(&res);
    for (out, signal) in [("res", "-INT"), ("new/res", "-TERM")] {
        // A sweep of 2 × 158 policies, interrupted once its first progress line is out.
        let mut child = Command::new(env!("CARGO_BIN_EXE_apcd"))
            .args([
                "reproduce",
                "--no-auto",
                "--sigma2",
                "1e4",
                "--n",
                "1,2",
                "--out",
                out,
            ])
            .env("APCD_PROGRESS_INTERVAL", "0.05")
            .current_dir(dir.path())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let first = lines.next().unwrap().unwrap();
        assert!(first.starts_with("apcd: reproduce: "), "{first}");
        let killed = Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status()
            .unwrap();
        assert!(killed.success());
        let rest: Vec<String> = lines.map(Result::unwrap).collect();
        let status = child.wait().unwrap();
        assert_eq!(status.code(), Some(130), "{rest:?}");
        // (Worker threads may still print a progress line while the handler cleans up.)
        assert!(
            rest.iter()
                .any(|l| l == "apcd: interrupted; unfinished output removed"),
            "{rest:?}"
        );
        assert_eq!(snapshot(&res), before, "{out}");
        assert_eq!(files_in(dir.path()), ["res"], "{out}");
    }
}
