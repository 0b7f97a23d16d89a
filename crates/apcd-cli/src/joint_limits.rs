//! Joint-limit violations of a `serial_arm`'s paths in `apcd rollout` and `apcd evaluate`
//! (docs/nonlinear.md §9.11): as JSON in the output and one note on standard error.
//! Counted, never clipped.

use std::path::{Path, PathBuf};

use apcd::nonlinear::{LimitViolations, SerialArm, WorstViolation};
use apcd_formats::linear::RolloutLayout;
use apcd_formats::nonlinear::{Nonlinear, NonlinearKind};

/// The arm of a `serial_arm` model whose movable joints have a position or velocity
/// limit; `None` for any other model (nothing to count).
pub fn limited_arm(model: &Nonlinear) -> Option<&SerialArm> {
    match &model.kind {
        NonlinearKind::SerialArm(a) if a.arm.has_limits() => Some(&a.arm),
        _ => None,
    }
}

fn worst_json(w: &Option<WorstViolation>) -> serde_json::Value {
    match w {
        None => serde_json::Value::Null,
        Some(w) => serde_json::json!({
            "joint": w.name, "joint_index": w.joint, "step": w.step, "excess": w.excess,
        }),
    }
}

/// `{"violating_steps", "position_violations", "velocity_violations", "worst_position",
/// "worst_velocity"}`, each worst `{"joint", "joint_index", "step", "excess"}` or `null`.
pub fn violations_json(v: &LimitViolations) -> serde_json::Value {
    serde_json::json!({
        "violating_steps": v.steps,
        "position_violations": v.position,
        "velocity_violations": v.velocity,
        "worst_position": worst_json(&v.worst_position),
        "worst_velocity": worst_json(&v.worst_velocity),
    })
}

/// `panda_joint4 0.0310 beyond its position limit at step 57 of run 3`.
fn worst_text(w: &WorstViolation, kind: &str, path: Option<String>) -> String {
    format!(
        "{} {:.4} beyond its {kind} limit at step {}{}",
        w.name,
        w.excess,
        w.step,
        path.map(|p| format!(" of {p}")).unwrap_or_default()
    )
}

/// The paths with a violation that a [`Tally`] lists one by one, at most (the first ones):
/// a rollout of millions of runs keeps its memory and its report small; the counts are
/// over every path.
pub const MAX_LISTED: usize = 1000;

/// The violations of many paths (runs, demonstrations): the total, which path holds each
/// worst violation, and the paths with a violation.
#[derive(Debug, Default)]
pub struct Tally {
    /// The counts summed over the paths, the worst of all.
    pub total: LimitViolations,
    /// The path of the worst position and of the worst velocity violation.
    worst_paths: [Option<usize>; 2],
    /// `(path, its violations)` for the first [`MAX_LISTED`] paths with one, in order.
    pub violating: Vec<(usize, LimitViolations)>,
    /// How many paths had a violation.
    pub violating_paths: usize,
    /// How many paths were added.
    pub paths: usize,
}

impl Tally {
    /// Adds path `path`'s violations.
    pub fn add(&mut self, path: usize, v: LimitViolations) {
        let beats = |new: &Option<WorstViolation>, old: &Option<WorstViolation>| match (new, old) {
            (Some(n), Some(o)) => n.excess > o.excess,
            (Some(_), None) => true,
            _ => false,
        };
        if beats(&v.worst_position, &self.total.worst_position) {
            self.worst_paths[0] = Some(path);
        }
        if beats(&v.worst_velocity, &self.total.worst_velocity) {
            self.worst_paths[1] = Some(path);
        }
        self.total.add(&v);
        self.paths += 1;
        if !v.is_empty() {
            self.violating_paths += 1;
            if self.violating.len() < MAX_LISTED {
                self.violating.push((path, v));
            }
        }
    }

    /// `{"<name>s", total fields…, "worst_position": {…, "<name>": path}, …,
    /// "<name>s_violating": count, "violating": [{"<name>": path, fields…}, … the first
    /// MAX_LISTED]}`, `name` being what a path is (`run`, `demo`).
    pub fn json(&self, name: &str) -> serde_json::Value {
        let mut total = violations_json(&self.total);
        for (key, path) in ["worst_position", "worst_velocity"]
            .iter()
            .zip(self.worst_paths)
        {
            if let (Some(obj), Some(p)) = (total[*key].as_object_mut(), path) {
                obj.insert(name.into(), serde_json::json!(p));
            }
        }
        let mut out = serde_json::Map::new();
        out.insert(format!("{name}s"), serde_json::json!(self.paths));
        if let serde_json::Value::Object(t) = total {
            out.extend(t);
        }
        out.insert(
            format!("{name}s_violating"),
            serde_json::json!(self.violating_paths),
        );
        out.insert(
            "violating".into(),
            self.violating
                .iter()
                .map(|(p, v)| {
                    let mut o = serde_json::Map::new();
                    o.insert(name.into(), serde_json::json!(p));
                    if let serde_json::Value::Object(t) = violations_json(v) {
                        o.extend(t);
                    }
                    serde_json::Value::Object(o)
                })
                .collect(),
        );
        serde_json::Value::Object(out)
    }

    /// The one line on standard error, `apcd: note: joint limits (what): …`, for paths of
    /// `steps` steps each, a path being a `name` (`run`, `demonstration`).
    pub fn note(&self, what: &str, steps: usize, name: &str) -> String {
        let v = &self.total;
        let checked = format!(
            "{} {name}{} × {steps} steps",
            self.paths,
            if self.paths == 1 { "" } else { "s" }
        );
        if v.is_empty() {
            return format!(
                "apcd: note: joint limits ({what}): none exceeded in {checked} (counted, not clipped)"
            );
        }
        let at = |i: usize| self.worst_paths[i].map(|p| format!("{name} {p}"));
        let mut worst = Vec::new();
        if let Some(w) = &v.worst_position {
            worst.push(worst_text(w, "position", at(0)));
        }
        if let Some(w) = &v.worst_velocity {
            worst.push(worst_text(w, "velocity", at(1)));
        }
        format!(
            "apcd: note: joint limits ({what}): {} of {checked} outside a limit in {} {name}{} ({} position and {} velocity violations of a joint at a step; worst: {}; counted, not clipped)",
            v.steps,
            self.violating_paths,
            if self.violating_paths == 1 { "" } else { "s" },
            v.position,
            v.velocity,
            worst.join("; ")
        )
    }
}

/// Writes the joint-limit report of a rollout (atomically) beside its arrays:
/// `joint_limits.json` inside a directory `out`, `FILE.joint_limits.json` beside
/// `FILE.npz`; returns its path. `steps` is `T + 1`.
///
/// # Errors
/// The file cannot be written.
pub fn write_rollout_limits(
    out: &Path,
    layout: RolloutLayout,
    tally: &Tally,
    steps: usize,
) -> anyhow::Result<PathBuf> {
    let path = match layout {
        RolloutLayout::Directory => out.join("joint_limits.json"),
        RolloutLayout::Npz => out.with_extension("joint_limits.json"),
    };
    let mut json = tally.json("run");
    json["steps"] = serde_json::json!(steps);
    apcd_formats::write_atomic(&path, format!("{json:#}\n").as_bytes())?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(step: usize, excess: f64) -> LimitViolations {
        LimitViolations {
            steps: 1,
            position: 1,
            velocity: 0,
            worst_position: Some(WorstViolation {
                joint: 0,
                name: "a".into(),
                step,
                excess,
            }),
            worst_velocity: None,
        }
    }

    #[test]
    fn a_tally_counts_every_path_lists_the_first_and_names_the_worst_path() {
        let mut t = Tally::default();
        for p in 0..MAX_LISTED + 500 {
            // Path 1234 has the worst excess; every third path has none.
            let v = if p % 3 == 0 {
                LimitViolations::default()
            } else {
                one(p % 7, if p == 1234 { 9.0 } else { 1.0 })
            };
            t.add(p, v);
        }
        let violating = (0..MAX_LISTED + 500).filter(|p| p % 3 != 0).count();
        let json = t.json("run");
        assert_eq!(json["runs"], MAX_LISTED + 500);
        assert_eq!(json["runs_violating"], violating);
        assert_eq!(json["violating_steps"], violating);
        assert_eq!(json["violating"].as_array().unwrap().len(), MAX_LISTED);
        assert_eq!(json["violating"][0]["run"], 1);
        assert_eq!(json["worst_position"]["run"], 1234);
        assert_eq!(json["worst_position"]["excess"], 9.0);
        assert!(json["worst_velocity"].is_null());
        let note = t.note("rollout", 7, "run");
        assert!(
            note.contains(&format!("outside a limit in {violating} runs"))
                && note.contains("at step 2 of run 1234"),
            "{note}"
        );
    }
}
