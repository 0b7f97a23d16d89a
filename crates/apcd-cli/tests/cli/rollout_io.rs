//! `apcd rollout`'s output paths: a diverging closed loop is one error line and no output;
//! the blocks of runs give the bytes of a one-block rollout; discrete models; `--out
//! x.npy`; strict policy files.

use std::fs;
use std::path::{Path, PathBuf};

use apcd::discrete::{self, DiscreteModel};
use apcd::linear::{simulate, ActionMode, Noise};
use apcd_formats::linear::{read_model, read_policy_for, write_rollout, LoadedPolicy};
use serde_json::Value;
use tempfile::TempDir;

use crate::common::{apcd, check_error, copy_of, files_in, stderr};
use crate::npy::Npy;

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples")
        .join(name)
}

/// A copy of an example's model and demonstrations with the learned `natural.json` and
/// `vanilla.json` (and, for a linear model, `vanilla.npz`).
fn workdir(name: &str, npz: bool) -> TempDir {
    let dir = copy_of(&example(name), &["model.json", "demos.json"]);
    let mut outs = vec![("natural", "natural.json"), ("vanilla", "vanilla.json")];
    if npz {
        outs.push(("vanilla", "vanilla.npz"));
    }
    for (method, out) in outs {
        let o = apcd(
            &[
                "learn",
                "--model",
                "model.json",
                "--demos",
                "demos.json",
                "--method",
                method,
                "--out",
                out,
            ],
            dir.path(),
        );
        assert!(o.status.success(), "learn failed: {}", stderr(&o));
    }
    dir
}

fn edit_json(dir: &Path, from: &str, to: &str, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_slice(&fs::read(dir.join(from)).unwrap()).unwrap();
    edit(&mut v);
    fs::write(dir.join(to), serde_json::to_string(&v).unwrap()).unwrap();
}

fn rollout_args<'a>(model: &'a str, policy: &'a str, runs: &'a str) -> Vec<&'a str> {
    vec![
        "rollout", "--model", model, "--policy", policy, "--runs", runs, "--seed", "4",
    ]
}

/// Checks one failing rollout with `--out` a new `.npz`, a new directory and an existing
/// file: one line, nothing written.
fn check_rollout_error(dir: &Path, args: &[&str], fragments: &[&str]) -> String {
    check_error(
        dir,
        args,
        1,
        fragments,
        &[Some("new.npz"), Some("newdir")],
        "old.npz",
    )
}

#[test]
fn a_diverging_rollout_names_the_run_and_step_and_writes_nothing() {
    let dir = workdir("point_mass", false);
    let d = dir.path();
    // F = 1e7·[I 0]: the state grows by 1e7 per step and overflows within 50 steps.
    edit_json(d, "model.json", "unstable.json", |v| {
        let f: Vec<Vec<f64>> = (0..4)
            .map(|i| (0..6).map(|j| if i == j { 1e7 } else { 0.0 }).collect())
            .collect();
        v["transition"]["F"] = serde_json::json!(f);
    });
    // Every gain entry 1e308: the first action overflows.
    edit_json(d, "natural.json", "huge.json", |v| {
        for s in v["steps"].as_array_mut().unwrap() {
            s["gain"] = serde_json::json!(vec![vec![1e308; 4]; 2]);
        }
    });
    for (model, policy) in [
        ("unstable.json", "natural.json"),
        ("model.json", "huge.json"),
    ] {
        for extra in [&[][..], &["--sample"][..]] {
            let mut a = rollout_args(model, policy, "300");
            a.extend_from_slice(extra);
            let line = check_rollout_error(
                d,
                &a,
                &[
                    &format!("rollout of {policy} in {model}: simulation: run "),
                    " at step ",
                    "is not finite (the closed loop diverged)",
                ],
            );
            // The step is where the state leaves the floats: before the horizon.
            let step: usize = line
                .split(" at step ")
                .nth(1)
                .and_then(|s| s.split(':').next())
                .and_then(|s| s.parse().ok())
                .unwrap_or_else(|| panic!("no step in {line}"));
            assert!(step <= 50, "{line}");
            if policy == "huge.json" {
                assert!(step <= 1, "{line}");
            }
        }
    }
}

/// A rollout of more runs than one block holds (3000 runs of the point mass: two blocks)
/// is byte for byte the one-block rollout that the library simulates and the formats crate
/// writes in one piece.
#[test]
fn a_rollout_in_blocks_is_the_one_block_rollout() {
    let dir = workdir("point_mass", true);
    let d = dir.path();
    let model = read_model(&d.join("model.json")).unwrap();
    for (policy, sample) in [
        ("natural.json", false),
        ("vanilla.npz", true),
        ("vanilla.json", false),
    ] {
        let mut a = rollout_args("model.json", policy, "3000");
        if sample {
            a.push("--sample");
        }
        a.extend(["--out", "cli.npz"]);
        let o = apcd(&a, d);
        assert!(o.status.success(), "{}", stderr(&o));
        let a_dir: Vec<&str> = a[..a.len() - 1].iter().copied().chain(["clidir"]).collect();
        assert!(apcd(&a_dir, d).status.success());
        let loaded = read_policy_for(&d.join(policy), &model).unwrap();
        let noise = Noise::for_model(&model, 3000, 4);
        let mode = if sample {
            ActionMode::Sampled
        } else {
            ActionMode::Mean
        };
        let whole = match &loaded {
            LoadedPolicy::Natural(p) => simulate(&model, p, &noise, mode),
            LoadedPolicy::Vanilla(p) => simulate(&model, p, &noise, mode),
        }
        .unwrap();
        write_rollout(&d.join("lib.npz"), &whole).unwrap();
        write_rollout(&d.join("libdir"), &whole).unwrap();
        assert!(
            fs::read(d.join("cli.npz")).unwrap() == fs::read(d.join("lib.npz")).unwrap(),
            "{policy}: the .npz differs"
        );
        for name in ["states.npy", "actions.npy", "features.npy"] {
            assert!(
                fs::read(d.join("clidir").join(name)).unwrap()
                    == fs::read(d.join("libdir").join(name)).unwrap(),
                "{policy}: {name} differs"
            );
        }
    }
}

#[test]
fn an_out_ending_in_npy_is_refused() {
    let dir = workdir("point_mass", false);
    let d = dir.path();
    let before = files_in(d);
    let mut a = rollout_args("model.json", "natural.json", "3");
    a.extend(["--out", "r.npy"]);
    let o = apcd(&a, d);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(
        err,
        "apcd: error: r.npy: a rollout is three arrays, not one .npy file: give a name ending \
         in .npz (one archive) or a directory (states.npy, actions.npy, features.npy)\n"
    );
    assert_eq!(files_in(d), before);
}

fn read_i64(path: &Path) -> Npy<i64> {
    crate::npy::read_i64(path)
}

/// Discrete rollouts: int64 `(R, T+1)` arrays of valid indices, every transition, action
/// and emission possible under the model and the policy file's table, the same runs as the
/// library's `simulate_runs`, the same files for the same seed, and the initial states
/// distributed as the model says.
#[test]
fn discrete_rollouts_write_int64_trajectories_of_the_model() {
    let dir = workdir("grid_world", false);
    let d = dir.path();
    let model: DiscreteModel = apcd_formats::discrete::read_model(&d.join("model.json")).unwrap();
    let steps = model.horizon() + 1;
    let runs = 4000;
    for policy in ["natural.json", "vanilla.json"] {
        let mut a = rollout_args("model.json", policy, "4000");
        a.extend(["--out", "out"]);
        let o = apcd(&a, d);
        let err = stderr(&o);
        assert!(o.status.success(), "{err}");
        assert!(
            err.contains("4000 runs x 13 steps, sampled actions"),
            "{err}"
        );
        assert!(err.contains(if policy == "natural.json" {
            "natural policy (discrete)"
        } else {
            "vanilla policy (discrete, mixture of"
        }));
        let x = read_i64(&d.join("out/states.npy"));
        let u = read_i64(&d.join("out/actions.npy"));
        let z = read_i64(&d.join("out/features.npy"));
        for a in [&x, &u, &z] {
            assert_eq!(a.shape, [runs, steps]);
        }
        let table = apcd_formats::discrete::read_policy_for(&d.join(policy), &model).unwrap();
        let mut first = vec![0usize; model.state_dim()];
        for r in 0..runs {
            first[x.at(&[r, 0]) as usize] += 1;
            assert!(model.initial()[x.at(&[r, 0]) as usize] > 0.0);
            for t in 0..steps {
                let (xt, ut, zt) = (
                    x.at(&[r, t]) as usize,
                    u.at(&[r, t]) as usize,
                    z.at(&[r, t]) as usize,
                );
                assert!(
                    xt < model.state_dim() && ut < model.action_dim() && zt < model.feature_dim()
                );
                assert!(table.probability(t, xt, ut) > 0.0, "run {r} step {t}");
                assert!(model.emission_row(t, xt, ut)[zt] > 0.0);
                if t + 1 < steps {
                    assert!(model.transition_row(t, xt, ut)[x.at(&[r, t + 1]) as usize] > 0.0);
                }
            }
        }
        // x_0 ~ p(x_0): each frequency within 5 standard deviations.
        for (s, &c) in first.iter().enumerate() {
            let p = model.initial()[s];
            let sd = (p * (1.0 - p) / runs as f64).sqrt();
            assert!(
                (c as f64 / runs as f64 - p).abs() <= 5.0 * sd + 1e-12,
                "state {s}: {c} of {runs}, p = {p}"
            );
        }
        // The library's runs, in order.
        let lib = discrete::simulate_runs(&model, &table, 4, 0, runs).unwrap();
        for (r, run) in lib.iter().enumerate() {
            let row = |a: &Npy<i64>| {
                a.data[r * steps..(r + 1) * steps]
                    .iter()
                    .map(|&v| v as usize)
                    .collect::<Vec<_>>()
            };
            assert_eq!(row(&x), run.states);
            assert_eq!(row(&u), run.actions);
            assert_eq!(row(&z), run.features);
        }
        // The same seed gives the same archive; another seed other runs.
        let mut a = rollout_args("model.json", policy, "50");
        a.extend(["--out", "a.npz"]);
        assert!(apcd(&a, d).status.success());
        let mut b = a.clone();
        *b.last_mut().unwrap() = "b.npz";
        assert!(apcd(&b, d).status.success());
        assert_eq!(
            fs::read(d.join("a.npz")).unwrap(),
            fs::read(d.join("b.npz")).unwrap()
        );
        b[8] = "5";
        assert!(apcd(&b, d).status.success());
        assert_ne!(
            fs::read(d.join("a.npz")).unwrap(),
            fs::read(d.join("b.npz")).unwrap()
        );
    }
    // A policy for another model, a linear policy, an .npz: one line, nothing written.
    edit_json(d, "natural.json", "short.json", |v| {
        v["steps"].as_array_mut().unwrap().pop();
    });
    check_rollout_error(
        d,
        &rollout_args("model.json", "short.json", "3"),
        &["short.json: steps: expected 13 steps (the model's horizon 12 + 1), found 12"],
    );
    edit_json(d, "natural.json", "extra.json", |v| {
        v["steps"][4]["weights"] = 1.into();
    });
    check_rollout_error(
        d,
        &rollout_args("model.json", "extra.json", "3"),
        &["extra.json: ", "unknown field `weights`"],
    );
    check_rollout_error(
        d,
        &rollout_args("model.json", "natural.npz", "3"),
        &["natural.npz: discrete policies are JSON files"],
    );
}

/// Policy files are as strict as model files: an unknown field is an error naming it.
#[test]
fn linear_policy_files_with_unknown_fields_are_refused() {
    let dir = workdir("point_mass", false);
    let d = dir.path();
    edit_json(d, "natural.json", "top.json", |v| {
        v["model"] = "model.json".into();
    });
    check_rollout_error(
        d,
        &rollout_args("model.json", "top.json", "3"),
        &["top.json: ", "unknown field `model`"],
    );
    edit_json(d, "vanilla.json", "step.json", |v| {
        v["components"][1]["steps"][7]["gian"] = serde_json::json!([[0.0]]);
    });
    check_rollout_error(
        d,
        &rollout_args("model.json", "step.json", "3"),
        &["step.json: ", "unknown field `gian`"],
    );
}
