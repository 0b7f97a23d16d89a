//! `apcd evaluate`: score a learned policy on (held-out) demonstrations.

use std::path::{Path, PathBuf};

use anyhow::Context;

use apcd::evaluation::{
    evaluate_with_progress, summarize_scores, DemoScore, EvalPolicy, ParticleSettings, ScoreSummary,
};
use apcd::linear::LinearGaussianModel;
use apcd_formats::linear::{read_demonstrations_for, read_policy_for, LoadedPolicy};
use apcd_formats::nonlinear::Nonlinear;
use apcd_formats::{limits, model_kinds, read_model, Model, KIND_DISCRETE, KIND_LINEAR_GAUSSIAN};

use crate::progress::Progress;

pub const LONG_ABOUT: &str = "\
Score a policy written by `apcd learn` on demonstrations (typically ones it was not
learned from). For each demonstration:

  log_likelihood     log p(Z; pi) under the policy's closed loop in the model: exact (a
                     Kalman filter on xi = (x, u), missing entries marginalised) for a
                     natural policy; a bootstrap particle-filter estimate for a vanilla
                     mixture (--particles per replica, --replicas, --seed)
  log_likelihood_se  its standard error (0 when exact)
  rmse_mean_path     RMSE between the demonstration and the features of the noise-free
                     closed loop from the model's initial mean m_0 (mean actions; for a
                     natural policy the mean rollout)
  rmse_from_start    the same from E[x_0 | z_0], the posterior mean of the initial state
                     given the demonstration's first features
  steps              the number of steps with an observed feature
  dtw, frechet       DTW distance (sum of Euclidean distances along the best monotone
                     alignment) and discrete Frechet distance between the noise-free
                     closed loop from E[x_0 | z_0] and the demonstration, over the steps
                     where every feature is observed (null with fewer than 2 such steps)
  swept_area         the swept error area over the same steps (2-D features; else null)
                     (definitions: docs/path_metrics.md)

Report (JSON, atomically to --out, else standard output):
{\"demos\": [{log_likelihood, log_likelihood_se, rmse_mean_path, rmse_from_start, steps}, ...],
 \"mean_log_likelihood_per_step\": sum log p / sum steps,
 \"mean_rmse\": mean rmse_from_start, \"mean_rmse_mean_path\": mean rmse_mean_path,
 \"mean_dtw\", \"mean_frechet\", \"mean_swept_area\" (over the sequences that have them),
 \"method\", \"exact\"}
Coverage: per demonstration \"coverage_1sigma\", \"coverage_2sigma\", the share of its feature
points (steps with an observed entry) inside the 1-sigma and 2-sigma ellipses of the closed
loop's marginal predictive of the features at that step (exact for natural, moment matched
from --particles x --replicas simulations for vanilla); the summary pools them and adds
\"coverage_ideal_1sigma\", \"coverage_ideal_2sigma\", what a calibrated closed loop gives
(P(chi2_k <= 1), P(chi2_k <= 4): 39.3 % and 86.5 % for k = 2 features).
A sequence with no observed entry has null RMSEs and is left out of the means (one note
on standard error names it); if no sequence has an observed entry the report is refused
(exit 1, nothing written).
--paths PATHS.npz writes the executed noise-free closed-loop paths from each
demonstration's start, in the demonstrations' order, as one float64 array `paths` of
shape (N, T+1, p) (numpy.load(PATHS)[\"paths\"]), atomically (linear-Gaussian models; refused for nonlinear ones).

Nonlinear models (\"kind\": \"planar_arm\", \"pendulum\", \"serial_arm\";
docs/nonlinear.md 9.10): the same fields for the policy acting in the nonlinear model:
log_likelihood the particle-filter estimate for both methods (\"exact\": false), the
paths noise-free through f_t and h_t, rmse_from_start from the Gauss-Newton MAP of x_0
given z_0. A serial_arm whose URDF gives joint limits adds, per demonstration,
\"joint_limits\": {\"mean_path\", \"from_start\"} (steps and joints outside a position or
velocity limit, the worst excess and its joint; counted, not clipped; docs/nonlinear.md
9.11), their totals as a top-level \"joint_limits\", and one note on standard error.";

/// `apcd evaluate` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model file (JSON; linear-Gaussian or a nonlinear kind).
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// The policy file written by `apcd learn`.
    #[arg(long, value_name = "FILE")]
    pub policy: PathBuf,
    /// The demonstrations to score (.json, .npy or .csv).
    #[arg(long, value_name = "FILE")]
    pub demos: PathBuf,
    /// Write the report to FILE (atomically) instead of standard output.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Write the executed noise-free closed-loop paths from each demonstration's start to
    /// PATHS.npz (one array `paths`, shape (N, T+1, p)), atomically.
    #[arg(long, value_name = "PATHS.npz")]
    pub paths: Option<PathBuf>,
    #[command(flatten)]
    pub particles: ParticleArgs,
}

/// The particle filter's settings (vanilla policies). The counts are parsed as any
/// integer (negative ones too) so that [`ParticleArgs::settings`] can name what is wrong.
#[derive(Debug, Clone, clap::Args)]
pub struct ParticleArgs {
    /// Particles per replica of the particle filter (vanilla policies; at most 1000000).
    #[arg(
        long,
        value_name = "P",
        default_value_t = 500,
        allow_negative_numbers = true
    )]
    pub particles: i128,
    /// Independent replicas of the particle filter (at least 2, the standard error; at most
    /// 10000).
    #[arg(
        long,
        value_name = "R",
        default_value_t = 4,
        allow_negative_numbers = true
    )]
    pub replicas: i128,
    /// The seed of the particle filter.
    #[arg(long, value_name = "S", default_value_t = 0)]
    pub seed: u64,
}

impl ParticleArgs {
    /// The settings, each count within its limit ([`limits::check_particles`],
    /// [`limits::check_replicas`]) before anything is allocated.
    ///
    /// # Errors
    /// A count out of its range, naming the flag, the value and the limit.
    pub fn settings(&self) -> anyhow::Result<ParticleSettings> {
        Ok(ParticleSettings {
            particles: limits::check_particles("--particles", self.particles)?,
            replicas: limits::check_replicas("--replicas", self.replicas)?,
            seed: self.seed,
        })
    }
}

/// The unit of the progress of scoring with `policy` ([`evaluation_units`]):
/// demonstrations for a linear-Gaussian policy, particle-filter replicas for a mixture.
///
/// [`evaluation_units`]: apcd::evaluation::evaluation_units
pub fn progress_unit(policy: EvalPolicy<'_>) -> &'static str {
    match policy {
        EvalPolicy::Linear(_) => "demonstrations",
        EvalPolicy::Mixture(_) => "particle-filter replicas",
    }
}

/// One demonstration's scores as JSON (extra fields appended).
pub fn score_json(
    s: &DemoScore,
    extra: serde_json::Map<String, serde_json::Value>,
) -> serde_json::Value {
    let mut o = serde_json::Map::new();
    o.insert("log_likelihood".into(), serde_json::json!(s.log_likelihood));
    o.insert(
        "log_likelihood_se".into(),
        serde_json::json!(s.log_likelihood_se),
    );
    // `null` for a sequence with nothing observed (it has no RMSE).
    o.insert("rmse_mean_path".into(), serde_json::json!(s.rmse_mean_path));
    o.insert(
        "rmse_from_start".into(),
        serde_json::json!(s.rmse_from_start),
    );
    o.insert("steps".into(), serde_json::json!(s.steps));
    o.extend(extra);
    serde_json::Value::Object(o)
}

/// The summary fields over the demonstrations with an observed entry
/// ([`summarize_scores`]); the ones left out are named in one line on standard error.
/// `demos` names the demonstrations file.
///
/// # Errors
/// No demonstration has an observed entry (the report would be empty).
pub fn summary(scores: &[&DemoScore], demos: &Path) -> anyhow::Result<ScoreSummary> {
    let s =
        summarize_scores(scores.iter().copied()).with_context(|| demos.display().to_string())?;
    if !s.skipped.is_empty() {
        let k = s.skipped.len();
        eprintln!(
            "apcd: note: {} {} of {} {} no observed entry, left out of the means ({} of {} sequences scored)",
            if k == 1 { "sequence" } else { "sequences" },
            s.skipped
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            demos.display(),
            if k == 1 { "has" } else { "have" },
            s.scored,
            s.scored + k,
        );
    }
    Ok(s)
}

/// Writes `json` atomically to `out`, or to standard output.
pub fn emit(out: Option<&PathBuf>, json: &serde_json::Value) -> anyhow::Result<String> {
    let text = format!("{json:#}\n");
    match out {
        Some(path) => {
            apcd_formats::write_atomic(path, text.as_bytes())?;
            Ok(path.display().to_string())
        }
        None => {
            use std::io::Write;
            let mut o = std::io::stdout().lock();
            o.write_all(text.as_bytes())
                .and_then(|()| o.flush())
                .context("cannot write the report to standard output")?;
            Ok("stdout".into())
        }
    }
}

/// Reads `path` as the linear-Gaussian model that `apcd {command}` needs (`apcd tune`).
/// Any other kind, known (`discrete`, `planar_arm`, `pendulum`, `serial_arm`) or not, is
/// one line naming the only kind accepted and the one found (for a nonlinear kind also
/// why, and what to use instead), instead of the model reader's list of every kind it
/// reads.
///
/// # Errors
/// Another kind of model; an unreadable or invalid model file.
pub fn read_linear_gaussian(path: &Path, command: &str) -> anyhow::Result<LinearGaussianModel> {
    let refuse = |kind: &str| {
        // A nonlinear kind: why not, and what to do instead (docs/nonlinear.md §9.10).
        let nonlinear = kind != KIND_DISCRETE && model_kinds().contains(&kind);
        anyhow::anyhow!(
            "{}: `apcd {command}` needs a linear-Gaussian model (\"kind\": \"{KIND_LINEAR_GAUSSIAN}\", or no \"kind\"), found \"{kind}\"{}",
            path.display(),
            if nonlinear {
                ": the evidence it maximises has no closed form for a nonlinear model (compare settings by their held-out scores with `apcd cv`, which reads it)"
            } else {
                ""
            }
        )
    };
    // The kind first, from the file's top-level object (a file that is not one is left
    // to the reader's own messages).
    let kind = std::fs::read(path)
        .ok()
        .and_then(|bytes| serde_json::from_slice::<serde_json::Value>(&bytes).ok())
        .and_then(|v| v.get("kind").and_then(|k| k.as_str().map(str::to_owned)));
    if let Some(kind) = kind.filter(|k| k != KIND_LINEAR_GAUSSIAN) {
        return Err(refuse(&kind));
    }
    match read_model(path)? {
        Model::LinearGaussian(m) => Ok(m),
        other => Err(refuse(other.kind())),
    }
}

/// A model that `apcd evaluate` and `apcd cv` score in: linear-Gaussian or nonlinear.
// Read once per command (as `apcd_formats::Model`, which allows the same).
#[allow(clippy::large_enum_variant)]
pub enum Evaluable {
    /// A linear-Gaussian model (exact filters where they exist).
    Linear(LinearGaussianModel),
    /// A nonlinear kind (docs/nonlinear.md §9.10).
    Nonlinear(Nonlinear),
}

/// Reads `path` as a model that `apcd {command}` scores in; a discrete model (or any
/// other kind) is one line naming the kinds accepted and the one found.
///
/// # Errors
/// Another kind of model; an unreadable or invalid model file.
pub fn read_evaluable(path: &Path, command: &str) -> anyhow::Result<Evaluable> {
    match read_model(path)? {
        Model::LinearGaussian(m) => Ok(Evaluable::Linear(m)),
        Model::Nonlinear(m) => Ok(Evaluable::Nonlinear(m)),
        other => Err(anyhow::anyhow!(
            "{}: `apcd {command}` needs a linear-Gaussian or a nonlinear model (\"kind\": {}), found \"{}\"",
            path.display(),
            model_kinds()
                .into_iter()
                .filter(|k| *k != KIND_DISCRETE)
                .map(|k| format!("\"{k}\""))
                .collect::<Vec<_>>()
                .join(", "),
            other.kind()
        )),
    }
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let particles = args.particles.settings()?;
    if let Some(out) = &args.paths {
        crate::evaluate_paths::check_paths_name(out)?;
    }
    let model = match read_evaluable(&args.model, "evaluate")? {
        Evaluable::Linear(m) => m,
        Evaluable::Nonlinear(m) => {
            if args.paths.is_some() {
                anyhow::bail!(
                    "{}: --paths is built for linear-Gaussian models only (a \"{}\" model's report has no path metrics yet)",
                    args.model.display(),
                    m.kind.name()
                );
            }
            return crate::evaluate_nonlinear::run(args, &m, particles);
        }
    };
    let policy = read_policy_for(&args.policy, &model)?;
    let demos = read_demonstrations_for(&args.demos, model.feature_dim(), model.horizon())?;
    let what = || {
        format!(
            "evaluating {} on {}",
            args.policy.display(),
            args.demos.display()
        )
    };
    let (eval_policy, exact) = match &policy {
        LoadedPolicy::Natural(p) => (EvalPolicy::Linear(p), true),
        LoadedPolicy::Vanilla(p) => (EvalPolicy::Mixture(p), false),
    };
    let progress = Progress::new("evaluate", progress_unit(eval_policy))?;
    let scores = evaluate_with_progress(&model, eval_policy, &demos, particles, &|d, t| {
        progress.set(d, t)
    });
    progress.finish();
    let scores = scores.with_context(what)?;
    let paths = crate::evaluate_paths::score(&model, &policy, &demos).with_context(what)?;
    let predictive =
        apcd::evaluation::policy_predictive(&model, eval_policy, particles).with_context(what)?;
    let covered = (0..demos.len())
        .map(|n| apcd::evaluation::coverage(&predictive, &demos, n))
        .collect::<Result<Vec<_>, _>>()
        .with_context(what)?;
    let refs: Vec<&DemoScore> = scores.iter().collect();
    let ScoreSummary {
        mean_log_likelihood_per_step: ll,
        mean_rmse: rmse,
        mean_rmse_mean_path: rmse_mean,
        ..
    } = summary(&refs, &args.demos)?;
    let mut report = serde_json::json!({
        "method": policy.method(),
        "exact": exact,
        "demos": scores.iter().zip(&covered).enumerate().map(|(n, (s, c))| {
            let mut extra = paths.demo_fields(n);
            crate::coverage::insert_demo(&mut extra, c);
            score_json(s, extra)
        }).collect::<Vec<_>>(),
        "mean_log_likelihood_per_step": ll,
        "mean_rmse": rmse,
        "mean_rmse_mean_path": rmse_mean,
    });
    crate::coverage::insert_summary(&mut report, &covered);
    if let Some(o) = report.as_object_mut() {
        o.extend(paths.summary_fields(&args.demos));
    }
    if let Some(out) = &args.paths {
        paths.write(out)?;
    }
    let target = emit(args.out.as_ref(), &report)?;
    eprintln!(
        "apcd: evaluated {} policy on {} demonstrations: log-likelihood {ll:.4} per step{}, RMSE from start {rmse:.4}, mean path {rmse_mean:.4}{} -> {target}",
        policy.method(),
        scores.len(),
        if exact { " (exact)" } else { " (particle estimate)" },
        crate::coverage::text(&covered),
    );
    Ok(())
}
