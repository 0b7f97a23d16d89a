//! `apcd rollout` on the shipped point-mass example: learn, then simulate; shapes,
//! reproducibility, common random numbers across policies, and bad inputs.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Output;

use apcd_formats::linear::{
    read_model as read_linear_gaussian_model, read_policy_for, read_rollout, LoadedPolicy,
};
use serde_json::Value;
use tempfile::TempDir;

use crate::common::{apcd, copy_of, files_in, stderr};

const STEPS: usize = 51;

fn example_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass")
}

/// A temporary directory with the example model and demonstrations and both learned
/// policies (`natural.json`, `vanilla.json`).
fn workdir() -> TempDir {
    let dir = copy_of(&example_dir(), &["model.json", "demos.json"]);
    for method in ["natural", "vanilla"] {
        let out = apcd(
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
            dir.path(),
        );
        assert!(out.status.success(), "learn failed: {}", stderr(&out));
    }
    dir
}

fn rollout(dir: &Path, policy: &str, runs: &str, seed: &str, out: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "rollout",
        "--model",
        "model.json",
        "--policy",
        policy,
        "--runs",
        runs,
        "--seed",
        seed,
        "--out",
        out,
    ];
    args.extend_from_slice(extra);
    apcd(&args, dir)
}

fn rollout_ok(
    dir: &Path,
    policy: &str,
    runs: &str,
    seed: &str,
    out: &str,
    extra: &[&str],
) -> String {
    let o = rollout(dir, policy, runs, seed, out, extra);
    let err = stderr(&o);
    assert!(o.status.success(), "rollout failed: {err}");
    assert!(o.stdout.is_empty());
    assert!(err.ends_with('\n') && err.lines().count() == 1, "{err:?}");
    err
}

/// `x_0` of every run.
pub(crate) fn initial_states(a: &apcd_formats::linear::RolloutArray) -> Vec<f64> {
    (0..a.shape()[0])
        .flat_map(|r| a.step(r, 0).to_vec())
        .collect()
}

#[test]
fn learn_then_rollout_writes_the_three_arrays() {
    let dir = workdir();
    let d = dir.path();
    let msg = rollout_ok(d, "natural.json", "7", "3", "nat.npz", &[]);
    assert_eq!(
        msg,
        "apcd: rollout of natural policy, 7 runs x 51 steps, mean actions, seed 3 -> nat.npz\n"
    );
    let a = read_rollout(&d.join("nat.npz")).unwrap();
    assert_eq!(a.states.shape(), [7, STEPS, 4]);
    assert_eq!(a.actions.shape(), [7, STEPS, 2]);
    assert_eq!(a.features.shape(), [7, STEPS, 2]);
    assert!(a
        .states
        .data()
        .iter()
        .chain(a.actions.data())
        .chain(a.features.data())
        .all(|x| x.is_finite()));

    // Mean actions of the natural policy: u_t = K_t x_t + k_t, and the dynamics hold.
    let model = read_linear_gaussian_model(&d.join("model.json")).unwrap();
    let LoadedPolicy::Natural(policy) = read_policy_for(&d.join("natural.json"), &model).unwrap()
    else {
        panic!("natural")
    };
    for r in [0, 6] {
        for t in [0, 17, 50] {
            // A state vector of the policy's own vector type, filled from the array.
            let mut x = policy.gain(t).row(0).transpose();
            for i in 0..4 {
                x[i] = a.states[[r, t, i]];
            }
            let u = policy.mean_action(t, &x);
            for i in 0..2 {
                assert!((a.actions[[r, t, i]] - u[i]).abs() <= 1e-12 * (1.0 + u[i].abs()));
            }
        }
    }

    let msg = rollout_ok(d, "vanilla.json", "7", "3", "van.npz", &["--sample"]);
    assert_eq!(
        msg,
        "apcd: rollout of vanilla policy (3 components), 7 runs x 51 steps, sampled actions, seed 3 -> van.npz\n"
    );
    let v = read_rollout(&d.join("van.npz")).unwrap();
    assert_eq!(v.states.shape(), [7, STEPS, 4]);
    // Common random numbers: the same initial states for every policy and mode.
    assert_eq!(initial_states(&v.states), initial_states(&a.states));
    assert_ne!(v.states, a.states);
}

#[test]
fn the_same_seed_gives_identical_output() {
    let dir = workdir();
    let d = dir.path();
    for (policy, extra) in [
        ("natural.json", &[][..]),
        ("vanilla.json", &["--sample"][..]),
    ] {
        rollout_ok(d, policy, "5", "11", "a.npz", extra);
        rollout_ok(d, policy, "5", "11", "b.npz", extra);
        let (a, b) = (
            fs::read(d.join("a.npz")).unwrap(),
            fs::read(d.join("b.npz")).unwrap(),
        );
        assert_eq!(a, b, "{policy}");
        rollout_ok(d, policy, "5", "12", "c.npz", extra);
        assert_ne!(a, fs::read(d.join("c.npz")).unwrap());
        // Fewer runs from the same seed: the first runs of the larger rollout.
        rollout_ok(d, policy, "2", "11", "small.npz", extra);
        let (big, small) = (
            read_rollout(&d.join("a.npz")).unwrap(),
            read_rollout(&d.join("small.npz")).unwrap(),
        );
        for (small, big) in [
            (&small.states, &big.states),
            (&small.features, &big.features),
        ] {
            assert_eq!(small.shape()[0], 2);
            assert_eq!(small.data(), &big.data()[..small.data().len()]);
        }
    }
    // Sampling changes the actions, not the initial states.
    rollout_ok(d, "natural.json", "5", "11", "sampled.npz", &["--sample"]);
    rollout_ok(d, "natural.json", "5", "11", "mean.npz", &[]);
    let (s, m) = (
        read_rollout(&d.join("sampled.npz")).unwrap(),
        read_rollout(&d.join("mean.npz")).unwrap(),
    );
    assert_ne!(s.actions, m.actions);
    assert_eq!(initial_states(&s.states), initial_states(&m.states));
}

#[test]
fn a_directory_target_gets_three_npy_files() {
    let dir = workdir();
    let d = dir.path();
    let msg = rollout_ok(d, "vanilla.json", "4", "1", "out", &[]);
    assert!(
        msg.ends_with("-> out (states.npy, actions.npy, features.npy)\n"),
        "{msg}"
    );
    assert_eq!(
        files_in(&d.join("out")),
        ["actions.npy", "features.npy", "states.npy"]
    );
    rollout_ok(d, "vanilla.json", "4", "1", "same.npz", &[]);
    assert_eq!(
        read_rollout(&d.join("out")).unwrap(),
        read_rollout(&d.join("same.npz")).unwrap()
    );
    // The .npy files are plain float64 arrays of the documented shapes.
    let states = crate::npy::read_f64(&d.join("out/states.npy"));
    assert_eq!(states.shape, [4, STEPS, 4]);
}

/// A failing run ([`crate::common::check_error`] with `--out` a new `.npz`, a new
/// directory, and over an existing file).
fn check_error(dir: &Path, args: &[&str], code: i32, fragments: &[&str]) {
    crate::common::check_error(
        dir,
        args,
        code,
        fragments,
        &[Some("new.npz"), Some("newdir")],
        "old.npz",
    );
}

fn args<'a>(policy: &'a str, runs: &'a str) -> Vec<&'a str> {
    vec![
        "rollout",
        "--model",
        "model.json",
        "--policy",
        policy,
        "--runs",
        runs,
        "--seed",
        "1",
    ]
}

fn edit_json(dir: &Path, from: &str, to: &str, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_slice(&fs::read(dir.join(from)).unwrap()).unwrap();
    edit(&mut v);
    fs::write(dir.join(to), serde_json::to_string(&v).unwrap()).unwrap();
}

#[test]
fn bad_inputs_give_one_error_line_and_no_output() {
    let dir = workdir();
    let d = dir.path();
    // A policy for another model: a shorter horizon, another state dimension.
    edit_json(d, "model.json", "short.json", |v| {
        v["horizon"] = 40.into();
    });
    let mut a = args("natural.json", "3");
    a[2] = "short.json";
    check_error(
        d,
        &a,
        1,
        &["natural.json: horizon: 50 does not match the model's horizon 40 (a policy for another model?)"],
    );
    edit_json(d, "vanilla.json", "wide.json", |v| {
        v["state_dim"] = 6.into();
    });
    check_error(
        d,
        &args("wide.json", "3"),
        1,
        &["wide.json: state_dim: 6 does not match the model's state_dim 4"],
    );
    // A malformed step: the gain of component 2 at step 7.
    edit_json(d, "vanilla.json", "gain.json", |v| {
        v["components"][2]["steps"][7]["gain"][1] = serde_json::json!([1.0, 2.0]);
    });
    check_error(
        d,
        &args("gain.json", "3"),
        1,
        &["gain.json: components[2].gain at step 7: ragged matrix: row 1 has 2 entries, row 0 has 4"],
    );
    edit_json(d, "natural.json", "steps.json", |v| {
        v["steps"].as_array_mut().unwrap().pop();
    });
    check_error(
        d,
        &args("steps.json", "3"),
        1,
        &["steps.json: steps: expected 51 steps (horizon 50 + 1), found 50"],
    );
    edit_json(d, "natural.json", "cov.json", |v| {
        v["steps"][3]["cov"] = serde_json::json!([[1.0, 0.0], [0.0, -1.0]]);
    });
    check_error(
        d,
        &args("cov.json", "3"),
        1,
        &["cov.json: cov at step 3: not positive definite"],
    );
    // Bad runs.
    check_error(
        d,
        &args("natural.json", "0"),
        1,
        &["--runs 0: must be at least 1"],
    );
    check_error(
        d,
        &args("natural.json", "many"),
        2,
        &["invalid value 'many'", "--runs"],
    );
    check_error(
        d,
        &args("natural.json", "100000000000"),
        1,
        &["--runs 100000000000: the rollout would need"],
    );
    // Unreadable and invalid files.
    check_error(
        d,
        &args("missing.json", "3"),
        1,
        &["missing.json: cannot read"],
    );
    fs::write(d.join("broken.json"), "{\"method\": \"natural\", ").unwrap();
    check_error(
        d,
        &args("broken.json", "3"),
        1,
        &["broken.json: invalid JSON"],
    );
    // A missing required option is a usage error.
    let o = apcd(&args("natural.json", "3"), d);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--out"), "{}", stderr(&o));
}

#[test]
fn help_describes_the_command() {
    let dir = tempfile::tempdir().unwrap();
    let o = apcd(&["rollout", "--help"], dir.path());
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    for word in [
        "--model",
        "--policy",
        "--runs",
        "--seed",
        "--out",
        "--sample",
        ".npz",
        "(R, T+1, n)",
        "common",
        "ChaCha8",
    ] {
        assert!(
            text.contains(word),
            "apcd rollout --help lacks {word:?}:\n{text}"
        );
    }
    let o = apcd(&[], dir.path());
    assert!(stderr(&o).contains("rollout"), "{}", stderr(&o));
}

#[test]
fn npz_policies_act_exactly_like_json_ones() {
    let dir = workdir();
    let d = dir.path();
    for method in ["natural", "vanilla"] {
        let npz = format!("{method}.npz");
        let out = apcd(
            &[
                "learn",
                "--model",
                "model.json",
                "--demos",
                "demos.json",
                "--method",
                method,
                "--out",
                &npz,
            ],
            d,
        );
        assert!(out.status.success(), "learn failed: {}", stderr(&out));
        assert!(
            stderr(&out).ends_with(&format!("-> {npz}\n")),
            "{}",
            stderr(&out)
        );
        assert_eq!(&fs::read(d.join(&npz)).unwrap()[..4], b"PK\x03\x04");
        let model = read_linear_gaussian_model(&d.join("model.json")).unwrap();
        let from_json = read_policy_for(&d.join(format!("{method}.json")), &model).unwrap();
        let from_npz = read_policy_for(&d.join(&npz), &model).unwrap();
        assert_eq!(from_json.components(), from_npz.components());
        for (policy, out) in [(format!("{method}.json"), "a.npz"), (npz.clone(), "b.npz")] {
            rollout_ok(d, &policy, "5", "7", out, &["--sample"]);
        }
        assert_eq!(
            read_rollout(&d.join("a.npz")).unwrap(),
            read_rollout(&d.join("b.npz")).unwrap()
        );
    }
    // A broken archive is one error line naming the file.
    fs::write(d.join("broken.npz"), b"PK not really").unwrap();
    check_error(
        d,
        &args("broken.npz", "2"),
        1,
        &["broken.npz: not a valid .npz (zip) file"],
    );
}
