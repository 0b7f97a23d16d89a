//! `apcd cv` for a nonlinear model (docs/nonlinear.md §9.10): both APCDs learned by
//! iterated linearisation on the other folds (the default iteration options of `apcd
//! learn`), the held-out fold scored as `apcd evaluate` scores it.

use anyhow::{bail, Context};

use apcd::evaluation::{cross_validate_nonlinear, CvSettings, DemoScore, Method, ScoreSummary};
use apcd::nonlinear::IterationOptions;
use apcd_formats::linear::read_demonstrations_for;
use apcd_formats::nonlinear::Nonlinear;

use crate::cv::Args;
use crate::evaluate::{emit, score_json, summary};
use crate::progress::Progress;

/// `apcd cv` in the nonlinear model `model`, with the validated `settings` (no tuning:
/// refused before anything is read, since a nonlinear model's evidence has no closed
/// form).
///
/// # Errors
/// `--tune` or `--calibrate` given; demonstrations that do not fit; a fold whose learning or scoring fails
/// (named).
pub fn run(args: &Args, model: &Nonlinear, settings: CvSettings) -> anyhow::Result<()> {
    if !settings.tune.is_empty() {
        bail!(
            "{}: --tune needs a linear-Gaussian model; a \"{}\" model's evidence has no closed form (compare settings by their held-out scores: one `apcd cv` per setting)",
            args.model.display(),
            model.kind.name()
        );
    }
    if settings.calibrate.is_some() {
        bail!(
            "{}: --calibrate needs a linear-Gaussian model for now (a \"{}\" model is learned by iterated linearisation; its held-out calibration is not built)",
            args.model.display(),
            model.kind.name()
        );
    }
    let nl = &model.model;
    let demos = read_demonstrations_for(&args.demos, nl.feature_dim(), nl.horizon())?;
    crate::cv::check_folds(args, demos.len())?;
    let progress = Progress::new("cv", "folds")?;
    let held = cross_validate_nonlinear(
        nl,
        &demos,
        &settings,
        &IterationOptions::default(),
        &|d, t| progress.set(d, t),
    );
    progress.finish();
    let held = held.with_context(|| {
        format!(
            "cross-validating on {} with the {} model {}",
            args.demos.display(),
            model.kind.name(),
            args.model.display()
        )
    })?;
    let folds = args.folds.unwrap_or(demos.len());
    let refs: Vec<&DemoScore> = held.iter().map(|h| &h.score).collect();
    let ScoreSummary {
        mean_log_likelihood_per_step: ll,
        mean_rmse: rmse,
        mean_rmse_mean_path: rmse_mean,
        ..
    } = summary(&refs, &args.demos)?;
    let method_name = match settings.method {
        Method::Natural => "natural",
        Method::Vanilla => "vanilla",
    };
    let not_converged = held.iter().filter(|h| !h.converged).count();
    let report = serde_json::json!({
        "method": method_name,
        "folds": folds,
        "tune": Vec::<&str>::new(),
        "demos": held.iter().map(|h| {
            let mut extra = serde_json::Map::new();
            extra.insert("demo".into(), serde_json::json!(h.demo));
            extra.insert("fold".into(), serde_json::json!(h.fold));
            extra.insert("tuned".into(), serde_json::json!({}));
            extra.insert("iterations".into(), serde_json::json!(h.iterations));
            extra.insert("converged".into(), serde_json::json!(h.converged));
            score_json(&h.score, extra)
        }).collect::<Vec<_>>(),
        "mean_log_likelihood_per_step": ll,
        "mean_rmse": rmse,
        "mean_rmse_mean_path": rmse_mean,
    });
    let target = emit(Some(&args.out), &report)?;
    if not_converged > 0 {
        eprintln!(
            "apcd: warning: the learning of {not_converged} held-out {} did not converge within {} iterations (\"converged\": false in the report)",
            if not_converged == 1 { "demonstration's fold" } else { "demonstrations' folds" },
            IterationOptions::default().max_iterations
        );
    }
    eprintln!(
        "apcd: {folds}-fold cross-validation of the {method_name} APCD on {} demonstrations in the {} model: held-out log-likelihood {ll:.4} per step (particle estimate), RMSE from start {rmse:.4}, mean path {rmse_mean:.4} -> {target}",
        demos.len(),
        model.kind.name()
    );
    Ok(())
}
