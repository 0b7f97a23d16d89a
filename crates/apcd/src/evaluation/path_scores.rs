//! The path metrics of an executed path against a demonstration with missing entries, and
//! the executed paths of `apcd evaluate` (docs/path_metrics.md §4).

use nalgebra::DVector;

use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linear::LinearGaussianModel;
use crate::policy::Policy;

use super::closed_loop::{feature_path, noise_free_closed_loop, posterior_initial_mean};
use super::path_metrics::{dtw, frechet, swept_area};

/// DTW, discrete Fréchet and swept area of one demonstration against an executed path,
/// over the steps at which every feature of the demonstration is observed.
#[derive(Debug, Clone, PartialEq)]
pub struct PathScores {
    /// [`dtw`] of the executed path and the demonstration on the compared steps; `None`
    /// with fewer than 2 compared steps.
    pub dtw: Option<f64>,
    /// [`frechet`] on the compared steps; `None` with fewer than 2 compared steps.
    pub frechet: Option<f64>,
    /// [`swept_area`] on the compared steps; `None` with fewer than 2 compared steps or
    /// features that are not 2-D.
    pub swept_area: Option<f64>,
    /// The number of compared steps (every feature observed).
    pub compared_steps: usize,
}

/// The path metrics of demonstration `seq` against `path` (`ẑ_0..ẑ_T`, one point per
/// step; docs/path_metrics.md §4): both restricted to the steps `t_1 < … < t_K` at which
/// every feature of the demonstration is observed, then [`dtw`], [`frechet`] and (2-D
/// features) [`swept_area`] of `(ẑ_{t_k})_k` against `(z_{t_k})_k`. Fewer than two such
/// steps give `None` for all three (one point is no path to compare).
///
/// # Errors
/// [`Error::Invalid`] for a path point that is not finite (a diverged closed loop),
/// naming the step.
///
/// # Panics
/// If `path` does not have one point per step of the demonstrations, or `seq` is out of
/// range.
pub fn path_scores(
    path: &[DVector<f64>],
    demos: &Demonstrations,
    seq: usize,
) -> Result<PathScores> {
    assert_eq!(path.len(), demos.steps(), "one path point per step");
    assert!(seq < demos.len(), "sequence {seq} out of range");
    if let Some(t) = path.iter().position(|z| z.iter().any(|v| !v.is_finite())) {
        return Err(Error::Invalid {
            what: "executed path".into(),
            step: Some(t),
            message: "a feature is not finite (the closed loop diverged)".into(),
        });
    }
    let p = demos.feature_dim();
    let steps: Vec<usize> = (0..demos.steps())
        .filter(|&t| demos.observed(seq, t).len() == p)
        .collect();
    let none = PathScores {
        dtw: None,
        frechet: None,
        swept_area: None,
        compared_steps: steps.len(),
    };
    if steps.len() < 2 {
        return Ok(none);
    }
    let a: Vec<&[f64]> = steps.iter().map(|&t| path[t].as_slice()).collect();
    let b: Vec<&[f64]> = steps.iter().map(|&t| demos.row(seq, t)).collect();
    Ok(PathScores {
        dtw: Some(dtw(&a, &b)?),
        frechet: Some(frechet(&a, &b)?),
        swept_area: if p == 2 {
            Some(swept_area(&a, &b)?)
        } else {
            None
        },
        compared_steps: steps.len(),
    })
}

/// The executed path of `apcd evaluate` for demonstration `seq`: the features
/// `G_t ξ_t + g_t` of the noise-free closed loop of `policy` (mean actions) from
/// `E[x_0 | z_0]` (docs/derivation.md §8.2), `t = 0..T`.
///
/// # Errors
/// As [`posterior_initial_mean`].
pub fn executed_path<P>(
    model: &LinearGaussianModel,
    policy: &P,
    demos: &Demonstrations,
    seq: usize,
) -> Result<Vec<DVector<f64>>>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    let start = posterior_initial_mean(model, demos, seq)?;
    let (xs, us) = noise_free_closed_loop(model, policy, &start);
    Ok(feature_path(model, &xs, &us))
}

/// The means of [`PathScores`] over the demonstrations where each is defined.
#[derive(Debug, Clone, PartialEq)]
pub struct PathSummary {
    /// The mean DTW (`None` if no demonstration has one).
    pub mean_dtw: Option<f64>,
    /// The mean Fréchet distance.
    pub mean_frechet: Option<f64>,
    /// The mean swept area.
    pub mean_swept_area: Option<f64>,
    /// The positions (0-based) of the demonstrations without path metrics (fewer than two
    /// fully observed steps).
    pub skipped: Vec<usize>,
}

/// The mean of each metric over the demonstrations where it is defined; the positions of
/// those without metrics in [`PathSummary::skipped`].
pub fn summarize_path_scores(scores: &[PathScores]) -> PathSummary {
    let mean = |f: &dyn Fn(&PathScores) -> Option<f64>| {
        let v: Vec<f64> = scores.iter().filter_map(f).collect();
        (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
    };
    PathSummary {
        mean_dtw: mean(&|s| s.dtw),
        mean_frechet: mean(&|s| s.frechet),
        mean_swept_area: mean(&|s| s.swept_area),
        skipped: scores
            .iter()
            .enumerate()
            .filter(|(_, s)| s.dtw.is_none())
            .map(|(i, _)| i)
            .collect(),
    }
}
