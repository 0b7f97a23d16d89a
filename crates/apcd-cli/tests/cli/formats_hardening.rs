//! Issue 23, the formats' items seen from the command line: `.npz` policies checked as
//! JSON ones (item 4), what a writer killed outright leaves (item 15), policy files of
//! another kind (item 17).

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use apcd_formats::linear::PolicyArrays;

use crate::common::{apcd, files_in, stderr};

fn example(kind: &str, name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples")
        .join(kind)
        .join(name)
        .display()
        .to_string()
}

/// `apcd learn` on the point-mass example, the policy to `dir/out`.
fn learn_point_mass(dir: &Path, method: &str, out: &str) {
    let o = apcd(
        &[
            "learn",
            "--model",
            &example("point_mass", "model.json"),
            "--demos",
            &example("point_mass", "demos.json"),
            "--method",
            method,
            "--out",
            out,
        ],
        dir,
    );
    assert!(o.status.success(), "{}", stderr(&o));
}

/// `policy.npz` in `dir` with one array edited.
fn edit_npz(dir: &Path, name: &str, edit: impl Fn(&mut PolicyArrays)) {
    let p = dir.join(name);
    let mut a = PolicyArrays::from_npz(&fs::read(&p).unwrap(), &p).unwrap();
    edit(&mut a);
    a.write_npz(&p).unwrap();
}

/// Exit status 1, one line `apcd: error: {want}` on standard error.
fn assert_error(out: &Output, want: &str) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err, format!("apcd: error: {want}\n"));
}

#[test]
fn npz_policies_with_nan_are_refused_by_rollout_and_evaluate_naming_the_array() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    learn_point_mass(d, "natural", "n.npz");
    learn_point_mass(d, "vanilla", "v.npz");
    // Point mass: n = 4, m = 2; a gain is 2 x 4, step 3 starts at 3 * 8.
    edit_npz(d, "n.npz", |a| a.gain[3 * 8 + 5] = f64::NAN);
    // Vanilla, 3 components of 51 steps: component 2, step 7 of state_mean.
    edit_npz(d, "v.npz", |a| {
        a.state_mean[(2 * 51 + 7) * 4 + 1] = f64::NAN
    });
    let model = example("point_mass", "model.json");
    let demos = example("point_mass", "demos.json");
    for (policy, want) in [
        (
            "n.npz",
            "n.npz: gain at step 3: not a finite number (NaN at row 1, column 1)",
        ),
        (
            "v.npz",
            "v.npz: state_mean at step 7, component 2: not a finite number (NaN at entry 1)",
        ),
    ] {
        let rollout = apcd(
            &[
                "rollout", "--model", &model, "--policy", policy, "--runs", "2", "--seed", "1",
                "--out", "r.npz",
            ],
            d,
        );
        assert_error(&rollout, want);
        let evaluate = apcd(
            &[
                "evaluate", "--model", &model, "--policy", policy, "--demos", &demos, "--out",
                "e.json",
            ],
            d,
        );
        assert_error(&evaluate, want);
        assert!(!d.join("r.npz").exists() && !d.join("e.json").exists());
    }
}

#[test]
fn a_policy_file_of_another_kind_is_named_as_such() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let o = apcd(
        &[
            "learn",
            "--model",
            &example("grid_world", "model.json"),
            "--demos",
            &example("grid_world", "demos.json"),
            "--method",
            "natural",
            "--out",
            "discrete.json",
        ],
        d,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    learn_point_mass(d, "vanilla", "linear.json");
    let rollout = |model: &str, policy: &str| {
        apcd(
            &[
                "rollout", "--model", model, "--policy", policy, "--runs", "2", "--seed", "1",
                "--out", "r.json",
            ],
            d,
        )
    };
    assert_error(
        &rollout(&example("point_mass", "model.json"), "discrete.json"),
        "discrete.json: a discrete policy file (\"kind\": \"discrete\"); the model is linear-Gaussian",
    );
    assert_error(
        &rollout(&example("grid_world", "model.json"), "linear.json"),
        "linear.json: a linear-Gaussian policy file (it has \"horizon\"); the model is discrete",
    );
}

/// A writer killed with SIGKILL in the middle of a write leaves its temporary file; the
/// next write to the same target removes it.
#[test]
fn a_writer_killed_outright_leaves_a_temporary_file_that_the_next_write_removes() {
    let dir = tempfile::tempdir().unwrap();
    let (model, demos) = crate::hardening::write_large_problem(dir.path());
    let outdir = dir.path().join("out");
    fs::create_dir(&outdir).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_apcd"))
        .arg("learn")
        .arg("--model")
        .arg(&model)
        .arg("--demos")
        .arg(&demos)
        .args(["--method", "vanilla", "--out"])
        .arg(outdir.join("policy.json"))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let mut seen = false;
    while start.elapsed() < Duration::from_secs(120) {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if files_in(&outdir).iter().any(|e| e.ends_with(".tmp")) {
            seen = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(seen, "the write finished before it could be killed");
    child.kill().unwrap();
    child.wait().unwrap();
    let left = files_in(&outdir);
    let pid = child.id();
    assert_eq!(left.len(), 1, "{left:?}");
    assert!(
        left[0].starts_with(&format!(".policy.json.{pid}.")) && left[0].ends_with(".tmp"),
        "{left:?}"
    );
    // Another target in the directory leaves it alone; the same target removes it.
    learn_point_mass(&outdir, "natural", "other.json");
    assert_eq!(
        files_in(&outdir),
        vec![left[0].clone(), "other.json".into()]
    );
    learn_point_mass(&outdir, "natural", "policy.json");
    assert_eq!(files_in(&outdir), vec!["other.json", "policy.json"]);
}
