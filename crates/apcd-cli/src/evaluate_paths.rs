//! The path metrics of `apcd evaluate` (DTW, discrete Fréchet, swept area per
//! demonstration and their means; docs/path_metrics.md §4) and `--paths PATHS.npz`, the
//! executed noise-free closed-loop paths.

use std::path::Path;

use anyhow::Context;
use apcd::evaluation::{
    executed_path, observed_steps, path_scores, summarize_path_scores, PathScores, PathSummary,
};
use apcd::linear::LinearGaussianModel;
use apcd::Demonstrations;
use apcd_formats::linear::LoadedPolicy;
use serde_json::{json, Map, Value};

/// The executed paths and their metrics, one per demonstration.
pub struct PathReport {
    /// The paths `ẑ^n_t`, row-major `(N, T+1, p)`.
    pub paths: Vec<f64>,
    /// `(N, T+1, p)`.
    pub shape: [usize; 3],
    /// Their metrics against the demonstrations.
    pub scores: Vec<PathScores>,
    /// Whether each demonstration has an observed entry (one with none is named once, by
    /// the note of [`crate::evaluate::summary`]).
    pub observed: Vec<bool>,
}

/// The executed path of every demonstration ([`executed_path`]) and its metrics
/// ([`path_scores`]).
///
/// # Errors
/// A failing start posterior; a diverged closed loop (naming the sequence).
pub fn score(
    model: &LinearGaussianModel,
    policy: &LoadedPolicy,
    demos: &Demonstrations,
) -> anyhow::Result<PathReport> {
    let shape = [demos.len(), demos.steps(), demos.feature_dim()];
    let mut report = PathReport {
        paths: Vec::with_capacity(shape.iter().product()),
        shape,
        scores: Vec::with_capacity(demos.len()),
        observed: Vec::with_capacity(demos.len()),
    };
    for n in 0..demos.len() {
        let path = match policy {
            LoadedPolicy::Natural(p) => executed_path(model, p, demos, n),
            LoadedPolicy::Vanilla(p) => executed_path(model, p, demos, n),
        };
        let (path, scores) = path
            .and_then(|p| path_scores(&p, demos, n).map(|s| (p, s)))
            .with_context(|| format!("sequence {n}"))?;
        report
            .paths
            .extend(path.iter().flat_map(|z| z.iter().copied()));
        report.scores.push(scores);
        report.observed.push(observed_steps(demos, n) > 0);
    }
    Ok(report)
}

impl PathReport {
    /// The fields of demonstration `n` in the report: `dtw`, `frechet`, `swept_area`
    /// (`null` where undefined).
    pub fn demo_fields(&self, n: usize) -> Map<String, Value> {
        let s = &self.scores[n];
        let mut o = Map::new();
        o.insert("dtw".into(), json!(s.dtw));
        o.insert("frechet".into(), json!(s.frechet));
        o.insert("swept_area".into(), json!(s.swept_area));
        o
    }

    /// The summary fields `mean_dtw`, `mean_frechet`, `mean_swept_area` (`null` where no
    /// demonstration has the metric); a note on standard error names the sequences without
    /// path metrics (fewer than two fully observed steps) that have an observed entry (those
    /// with none have their own note).
    pub fn summary_fields(&self, demos_file: &Path) -> Map<String, Value> {
        let PathSummary {
            mean_dtw,
            mean_frechet,
            mean_swept_area,
            skipped,
        } = summarize_path_scores(&self.scores);
        let skipped: Vec<usize> = skipped.into_iter().filter(|&n| self.observed[n]).collect();
        if !skipped.is_empty() {
            eprintln!(
                "apcd: note: {} {} of {} {} fewer than 2 fully observed steps: no dtw, frechet, swept_area (left out of their means)",
                if skipped.len() == 1 { "sequence" } else { "sequences" },
                skipped.iter().map(usize::to_string).collect::<Vec<_>>().join(", "),
                demos_file.display(),
                if skipped.len() == 1 { "has" } else { "have" },
            );
        }
        let mut o = Map::new();
        o.insert("mean_dtw".into(), json!(mean_dtw));
        o.insert("mean_frechet".into(), json!(mean_frechet));
        o.insert("mean_swept_area".into(), json!(mean_swept_area));
        o
    }

    /// Writes the paths to `out` as one array `paths` of shape `(N, T+1, p)` in the
    /// demonstrations' order, atomically.
    ///
    /// # Errors
    /// The file cannot be written.
    pub fn write(&self, out: &Path) -> anyhow::Result<()> {
        apcd_formats::write_paths_npz(out, self.shape, &self.paths)?;
        Ok(())
    }
}

/// Refuses a `--paths` file whose name does not end in `.npz` (before any computation).
///
/// # Errors
/// Any other name.
pub fn check_paths_name(out: &Path) -> anyhow::Result<()> {
    if apcd_formats::linear::is_npz(out) {
        Ok(())
    } else {
        anyhow::bail!(
            "--paths {}: the executed paths are written as a NumPy .npz archive; give a name ending in .npz",
            out.display()
        )
    }
}
