//! `apcd learn`'s output path: the V-APCD components computed in parallel and the `.npz`
//! streamed into the file give the bytes of the serial library solution written in one
//! piece, for any number of threads.

use std::fs;
use std::path::PathBuf;
use std::process::Command;

use apcd_formats::linear::{read_demonstrations_for, read_model, PolicyArrays};

use crate::common::copy_of;

#[test]
fn parallel_vanilla_and_streamed_npz_are_the_serial_bytes() {
    let ex = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass");
    let dir = copy_of(&ex, &["model.json", "demos.json"]);
    let d = dir.path();
    let model = read_model(&d.join("model.json")).unwrap();
    let demos = read_demonstrations_for(&d.join("demos.json"), 2, model.horizon()).unwrap();
    assert!(
        demos.len() >= 2,
        "the parallel path needs several sequences"
    );
    let serial = PolicyArrays::vanilla(&apcd::linear::vanilla(&model, &demos).unwrap()).unwrap();
    let want_npz = serial.to_npz(&d.join("x.npz")).unwrap();
    let want_json = serial.to_json();
    for threads in ["1", "2", "3"] {
        for out in ["v.npz", "v.json"] {
            let o = Command::new(env!("CARGO_BIN_EXE_apcd"))
                .args([
                    "learn",
                    "--model",
                    "model.json",
                    "--demos",
                    "demos.json",
                    "--method",
                    "vanilla",
                    "--out",
                    out,
                ])
                .env("RAYON_NUM_THREADS", threads)
                .current_dir(d)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let got = fs::read(d.join(out)).unwrap();
            if out.ends_with(".npz") {
                assert!(got == want_npz, "{threads} threads: {out} differs");
            } else {
                assert!(
                    got == want_json.as_bytes(),
                    "{threads} threads: {out} differs"
                );
            }
        }
    }
}

/// Off a terminal, a long vanilla `learn` reports its components as they finish (a line
/// every `APCD_PROGRESS_INTERVAL` seconds), and the policy is the same as without them.
#[test]
fn vanilla_learn_off_a_terminal_prints_progress_lines() {
    let ex = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass");
    let dir = copy_of(&ex, &["model.json", "demos.json"]);
    let d = dir.path();
    let run = |interval: &str, out: &str| {
        let o = Command::new(env!("CARGO_BIN_EXE_apcd"))
            .args(["learn", "--model", "model.json", "--demos", "demos.json"])
            .args(["--method", "vanilla", "--out", out])
            .env("APCD_PROGRESS_INTERVAL", interval)
            .env("RAYON_NUM_THREADS", "1")
            .current_dir(d)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8(o.stderr).unwrap()
    };
    let quiet = run("0", "quiet.json");
    assert!(!quiet.contains("components ("), "{quiet}");
    // Every component is slower than a nanosecond: one line per component but the last.
    let loud = run("0.000000001", "loud.json");
    let lines: Vec<&str> = loud
        .lines()
        .filter(|l| l.starts_with("apcd: learn: ") && l.contains(" components ("))
        .collect();
    let demos = read_demonstrations_for(&d.join("demos.json"), 2, 50).unwrap();
    assert_eq!(lines.len(), demos.len() - 1, "{loud}");
    assert!(lines[0].starts_with(&format!("apcd: learn: 1/{} components", demos.len())));
    assert_eq!(
        fs::read(d.join("quiet.json")).unwrap(),
        fs::read(d.join("loud.json")).unwrap()
    );
}

/// An `--out` that cannot be written says what is in the way, in one line, for `learn`
/// (a file) and `rollout` (a directory), and leaves the directory as it was.
#[test]
fn an_out_path_that_cannot_be_written_says_what_is_in_the_way() {
    let ex = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass");
    let dir = copy_of(&ex, &["model.json", "demos.json"]);
    let d = dir.path();
    fs::create_dir(d.join("sub")).unwrap();
    fs::write(d.join("file"), "x").unwrap();
    let learn = ["learn", "--model", "model.json", "--demos", "demos.json"];
    let ok = crate::common::apcd(
        &[&learn[..], &["--method", "natural", "--out", "p.json"]].concat(),
        d,
    );
    assert!(ok.status.success());
    let before = crate::common::files_in(d);
    let rollout = [
        "rollout",
        "--model",
        "model.json",
        "--policy",
        "p.json",
        "--runs",
        "2",
    ];
    let rollout = [&rollout[..], &["--seed", "1"]].concat();
    for (args, out, want) in [
        (&learn[..], "sub/", "sub/: cannot write: names a directory (it ends in /), not a file"),
        (&learn[..], "nope/p.json", "nope/p.json: cannot write: the directory nope does not exist"),
        (&learn[..], "file/p.json", "file/p.json: cannot write: file is not a directory"),
        (&rollout[..], "file/", "file/: exists and is not a directory"),
        (&rollout[..], "nope/r", "nope/r: cannot create the directory: its parent directory does not exist"),
        (&rollout[..], "file/r", "file/r: cannot create the directory: a file stands where its parent directory should be"),
    ] {
        let mut a = args.to_vec();
        if args[0] == "learn" {
            a.extend(["--method", "natural"]);
        }
        a.extend(["--out", out]);
        let o = crate::common::apcd(&a, d);
        let err = crate::common::stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{a:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.starts_with(&format!("apcd: error: {want}")), "{a:?}: {err}");
        assert_eq!(crate::common::files_in(d), before, "{a:?}");
    }
}
