//! `apcd cv`: leave-one-out or K-fold cross-validation of learning (with tuning).

use std::path::PathBuf;

use anyhow::{bail, Context};

use apcd::evaluation::{
    cross_validate_with_progress, CvSettings, DemoScore, Method, ScoreSummary, TuneSettings,
};
use apcd_formats::linear::read_demonstrations_for;

use crate::evaluate::{emit, score_json, summary, Evaluable, ParticleArgs};
use crate::learn::Method as LearnMethod;
use crate::progress::Progress;

pub const LONG_ABOUT: &str = "\
Cross-validate learning: for each fold (leave-one-out by default; --folds K puts
demonstration n in fold n mod K), tune the --tune scalars (as `apcd tune`) on the other
folds' demonstrations, learn the --method APCD from them, and score the fold's
demonstrations as `apcd evaluate` does.

Report (JSON, atomically to --out):
{\"method\", \"folds\", \"tune\": [names],
 \"demos\": [{log_likelihood, log_likelihood_se, rmse_mean_path, rmse_from_start, steps,
             \"demo\", \"fold\", \"tuned\": {name: value}}, ... one per demonstration],
 \"mean_log_likelihood_per_step\", \"mean_rmse\" (mean rmse_from_start),
 \"mean_rmse_mean_path\"}
The means are over the sequences with an observed entry, as in `apcd evaluate`.
Each demonstration also has \"coverage_1sigma\", \"coverage_2sigma\" (the share of its
feature points inside the closed loop's 1-sigma and 2-sigma predictive ellipses) and the
summary the pooled shares and \"coverage_ideal_1sigma\", \"coverage_ideal_2sigma\" (what a
calibrated closed loop gives: 39.3 % and 86.5 % for 2 features).

--calibrate (instead of --tune) runs `apcd tune --calibrate` inside each fold, on that
fold's training demonstrations only: sigma2 by the evidence, then cov_scale by their
inner held-out likelihood; \"tuned\" then holds sigma2 and cov_scale.

Nonlinear models (planar_arm, pendulum, serial_arm; docs/nonlinear.md 9.10): each fold
learns by iterated linearisation with the defaults of `apcd learn` and is scored as
`apcd evaluate` scores these models; --tune is refused (their evidence has no closed
form), as is --calibrate; each demonstration's entry adds the fold's \"iterations\" and \"converged\".";

/// `apcd cv` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model file (JSON; linear-Gaussian, or a nonlinear kind without --tune).
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// The demonstrations (.json, .npy or .csv), at least 2.
    #[arg(long, value_name = "FILE")]
    pub demos: PathBuf,
    /// The method: natural (N-APCD) or vanilla (V-APCD).
    #[arg(long, value_enum)]
    pub method: LearnMethod,
    /// Comma-separated scalars tuned in each fold: sigma2, feature_scale, process_scale.
    #[arg(long, value_name = "LIST")]
    pub tune: Option<String>,
    /// Calibrate inside each fold (sigma2 by the evidence, cov_scale by inner held-out
    /// likelihood), on the fold's training demonstrations only.
    #[arg(long, conflicts_with = "tune")]
    pub calibrate: bool,
    /// K folds (default: leave-one-out).
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub folds: Option<usize>,
    /// Where to write the report (atomically).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    #[command(flatten)]
    pub particles: ParticleArgs,
}

/// Checks `--folds` against the number of demonstrations: `2 ≤ K ≤ N`, and `N ≥ 2`.
///
/// # Errors
/// A `--folds` out of that range, or a single demonstration, naming the flag or the file.
pub fn check_folds(args: &Args, demos: usize) -> anyhow::Result<()> {
    if let Some(k) = args.folds {
        if k < 2 || k > demos {
            bail!("--folds {k}: must be between 2 and the number of demonstrations ({demos})");
        }
    }
    if demos < 2 {
        bail!(
            "{}: cross-validation needs at least 2 demonstrations, found 1",
            args.demos.display()
        );
    }
    Ok(())
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let particles = args.particles.settings()?;
    let tune = match &args.tune {
        Some(list) => crate::tune::parse_params(list, "--tune")?,
        None => Vec::new(),
    };
    let method = match args.method {
        LearnMethod::Natural => Method::Natural,
        LearnMethod::Vanilla => Method::Vanilla,
    };
    let settings = CvSettings {
        method,
        tune: tune.clone(),
        tune_settings: TuneSettings::default(),
        folds: args.folds,
        particles,
        calibrate: args
            .calibrate
            .then(|| apcd::evaluation::CalibrationSettings::recommended(method, None, particles)),
    };
    let model = match crate::evaluate::read_evaluable(&args.model, "cv")? {
        Evaluable::Linear(m) => m,
        Evaluable::Nonlinear(m) => return crate::cv_nonlinear::run(args, &m, settings),
    };
    let demos = read_demonstrations_for(&args.demos, model.feature_dim(), model.horizon())?;
    check_folds(args, demos.len())?;
    let progress = Progress::new("cv", "folds")?;
    let held = cross_validate_with_progress(&model, &demos, &settings, &|d, t| progress.set(d, t));
    progress.finish();
    let held = held.with_context(|| {
        format!(
            "cross-validating on {} with {}",
            args.demos.display(),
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
    let method_name = match method {
        Method::Natural => "natural",
        Method::Vanilla => "vanilla",
    };
    let mut report = serde_json::json!({
        "method": method_name,
        "folds": folds,
        "tune": tune.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "demos": held.iter().map(|h| {
            let mut extra = serde_json::Map::new();
            extra.insert("demo".into(), serde_json::json!(h.demo));
            extra.insert("fold".into(), serde_json::json!(h.fold));
            let mut tuned = serde_json::Map::new();
            for (p, v) in &h.tuned {
                tuned.insert(p.name().into(), serde_json::json!(v));
            }
            extra.insert("tuned".into(), serde_json::Value::Object(tuned));
            crate::coverage::insert_demo(&mut extra, &h.coverage);
            score_json(&h.score, extra)
        }).collect::<Vec<_>>(),
        "mean_log_likelihood_per_step": ll,
        "mean_rmse": rmse,
        "mean_rmse_mean_path": rmse_mean,
    });
    let covered: Vec<_> = held.iter().map(|h| h.coverage).collect();
    crate::coverage::insert_summary(&mut report, &covered);
    if args.calibrate {
        report["calibrate"] = serde_json::json!(true);
    }
    let target = emit(Some(&args.out), &report)?;
    eprintln!(
        "apcd: {folds}-fold cross-validation of the {method_name} APCD on {} demonstrations: held-out log-likelihood {ll:.4} per step, RMSE from start {rmse:.4}, mean path {rmse_mean:.4}{} -> {target}",
        demos.len(),
        crate::coverage::text(&covered)
    );
    Ok(())
}
