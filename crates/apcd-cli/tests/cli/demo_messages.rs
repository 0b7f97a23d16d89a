//! What `apcd learn` says about the demonstrations: the V-APCD summary
//! tells the (step, state) pairs the prior cannot reach from the initial distribution apart
//! from those the demonstrations rule out, and demonstrations that observe nothing at all
//! give a warning on standard error (learning still succeeds: the policy is the prior).

use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::common::{copy_of, learn, read_json, stderr, write_json};

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples")
}

/// The (step, state) pairs with `p(x_t = x) = 0` under the prior closed loop of a discrete
/// model file, by a breadth-first search on the JSON itself (constant tensors, as in the
/// grid world): `x'` is reachable at `t + 1` iff some reachable `x` and action `u` have
/// `ρ(u|x) > 0` and `τ(x'|x,u) > 0`.
fn unreachable_pairs(model: &Value) -> usize {
    let horizon = model["horizon"].as_u64().unwrap() as usize;
    let f = |v: &Value| v.as_f64().unwrap();
    let initial: Vec<f64> = model["initial"].as_array().unwrap().iter().map(f).collect();
    let nx = initial.len();
    let tau = model["transition"].as_array().unwrap();
    let rho = model["prior"].as_array().unwrap();
    let mut reach: Vec<bool> = initial.iter().map(|p| *p > 0.0).collect();
    let mut count = 0;
    for _ in 0..=horizon {
        count += reach.iter().filter(|r| !**r).count();
        let mut next = vec![false; nx];
        for x in (0..nx).filter(|&x| reach[x]) {
            for (u, p) in rho[x].as_array().unwrap().iter().enumerate() {
                if f(p) > 0.0 {
                    for (y, q) in tau[x][u].as_array().unwrap().iter().enumerate() {
                        next[y] |= f(q) > 0.0;
                    }
                }
            }
        }
        reach = next;
    }
    count
}

/// The grid-world example in a temporary directory, with `all_missing.json`: its three
/// demonstrations with every step missing.
fn grid_world() -> tempfile::TempDir {
    let dir = copy_of(
        &examples().join("grid_world"),
        &["model.json", "demos.json"],
    );
    let demos = read_json(&dir.path().join("demos.json"));
    let steps = demos["sequences"][0].as_array().unwrap().len();
    let n = demos["sequences"].as_array().unwrap().len();
    write_json(
        dir.path(),
        "all_missing.json",
        &json!({ "sequences": vec![vec![Value::Null; steps]; n] }),
    );
    dir
}

#[test]
fn vanilla_reports_states_unreachable_from_the_initial_distribution_as_such() {
    let dir = grid_world();
    let model = read_json(&dir.path().join("model.json"));
    let unreachable = unreachable_pairs(&model);
    // The README's account: runs start on the bottom row and climb at most one row a
    // step, so rows above t are unreachable at step t: 4·(4 + 3 + 2 + 1) pairs.
    assert_eq!(unreachable, 4 * (4 + 3 + 2 + 1));
    let summary = format!(
        "apcd: vanilla APCD (discrete), horizon 12, 3 sequences, prior policy at {unreachable} \
         (step, state) pairs unreachable from the initial distribution -> stdout\n"
    );
    // Every reading has a positive probability from every state, so the recorded
    // demonstrations rule nothing out either: the same line.
    for demos in ["demos.json", "all_missing.json"] {
        let out = learn(dir.path(), "model.json", demos, "vanilla");
        assert!(out.status.success(), "{}", stderr(&out));
        let err = stderr(&out);
        assert!(err.ends_with(&summary), "{demos}: {err}");
        assert!(!err.contains("make impossible"), "{demos}: {err}");
    }
}

#[test]
fn states_the_demonstrations_rule_out_are_counted_apart() {
    let dir = grid_world();
    // Read the row without error, and one demonstration seen on row 0, then on row 1.
    let mut model = read_json(&dir.path().join("model.json"));
    let states = model["states"].as_u64().unwrap() as usize;
    let actions = model["actions"].as_u64().unwrap() as usize;
    let exact: Vec<Value> = (0..states)
        .map(|x| {
            let row: Vec<f64> = (0..5).map(|z| if z == x / 4 { 1.0 } else { 0.0 }).collect();
            json!(vec![row; actions])
        })
        .collect();
    model["emission"] = json!(exact);
    write_json(dir.path(), "exact.json", &model);
    let mut seq = vec![Value::Null; 13];
    seq[0] = json!(0);
    seq[1] = json!(1);
    write_json(dir.path(), "d.json", &json!({ "sequences": [seq] }));
    // At t = 1 rows 0 and 1 are reachable and the reading says row 1: the 4 states of
    // row 0 are ruled out. Every other reachable pair stays possible (each bottom state
    // can climb at t = 0; from row 1 every row 0–2 state is reachable at t = 2, ...).
    let out = learn(dir.path(), "exact.json", "d.json", "vanilla");
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(
        stderr(&out),
        format!(
            "apcd: vanilla APCD (discrete), horizon 12, 1 sequence, prior policy at {} (step, state) \
             pairs unreachable from the initial distribution and 4 the demonstrations make \
             impossible -> stdout\n",
            unreachable_pairs(&model)
        )
    );
    // The policy file agrees: at t = 1 the rest of the demonstration is impossible from
    // row 0 (value null) and certain from row 1 (value 0).
    let policy: Value = serde_json::from_slice(&out.stdout).unwrap();
    let value = &policy["steps"][1]["value"];
    for x in 0..4 {
        assert!(value[x].is_null(), "{}", value[x]);
        assert_eq!(value[x + 4].as_f64(), Some(0.0), "{}", value[x + 4]);
    }
}

const WARNING: &str = "every entry is missing (nothing observed): the learned policy is the prior";

#[test]
fn demonstrations_that_observe_nothing_warn_and_give_the_prior() {
    let dir = grid_world();
    for method in ["natural", "vanilla"] {
        let out = learn(dir.path(), "model.json", "all_missing.json", method);
        assert!(out.status.success(), "{}", stderr(&out));
        let err = stderr(&out);
        let lines: Vec<&str> = err.lines().collect();
        assert_eq!(lines.len(), 2, "{err}");
        assert_eq!(
            lines[0],
            format!("apcd: warning: all_missing.json: {WARNING}")
        );
        assert!(lines[1].starts_with(&format!("apcd: {method} APCD (discrete)")));
        // The prior picks every action with probability 1/5, at every step and state.
        let policy: Value = serde_json::from_slice(&out.stdout).unwrap();
        for step in policy["steps"].as_array().unwrap() {
            for row in step["probabilities"].as_array().unwrap() {
                for p in row.as_array().unwrap() {
                    assert!((p.as_f64().unwrap() - 0.2).abs() < 1e-12, "{p}");
                }
            }
        }
    }
    // One observed step is enough to silence it.
    let mut one = read_json(&dir.path().join("all_missing.json"));
    one["sequences"][2][5] = json!(1);
    write_json(dir.path(), "one.json", &one);
    let out = learn(dir.path(), "model.json", "one.json", "natural");
    assert!(out.status.success());
    assert!(!stderr(&out).contains("warning"), "{}", stderr(&out));
}

#[test]
fn linear_gaussian_demonstrations_that_observe_nothing_warn() {
    let dir = copy_of(
        &examples().join("point_mass"),
        &["model.json", "demos.json"],
    );
    let mut demos = read_json(&dir.path().join("demos.json"));
    for seq in demos["sequences"].as_array_mut().unwrap() {
        for row in seq.as_array_mut().unwrap() {
            // A row is `[x, y]` (entries possibly null) or null as a whole.
            for v in row.as_array_mut().into_iter().flatten() {
                *v = Value::Null;
            }
        }
    }
    write_json(dir.path(), "none.json", &demos);
    for method in ["natural", "vanilla"] {
        let out = learn(dir.path(), "model.json", "none.json", method);
        assert!(out.status.success(), "{}", stderr(&out));
        let err = stderr(&out);
        assert!(
            err.starts_with(&format!("apcd: warning: none.json: {WARNING}\n")),
            "{err}"
        );
        assert_eq!(err.lines().count(), 2, "{err}");
    }
    // One observed entry: no warning.
    demos["sequences"][0][3][1] = json!(0.25);
    write_json(dir.path(), "one.json", &demos);
    let out = learn(dir.path(), "model.json", "one.json", "natural");
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(!stderr(&out).contains("warning"), "{}", stderr(&out));
}
