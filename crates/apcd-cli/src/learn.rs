//! `apcd learn`: learn a policy from a model and demonstrations.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::ValueEnum;

use apcd::discrete::{self, DiscreteModel};
use std::sync::atomic::{AtomicU64, Ordering};

use apcd::linear::{natural, vanilla, vanilla_component, LinearGaussianModel};
use apcd::nonlinear::{self, IterationOptions, NonlinearModel, Outcome};
use apcd::Demonstrations;
use apcd_formats::nonlinear::{
    encode_nonlinear_natural_with_outcome, encode_nonlinear_vanilla_with_outcome,
};
use apcd_formats::{discrete as dfiles, linear as lfiles, read_model, Model};
use rayon::prelude::*;

use crate::progress::Progress;

pub const LONG_ABOUT: &str = "\
Learn a time-varying policy pi_t(u|x), t = 0..T, from a model and feature-only
demonstrations, and write it as JSON (to standard output, or atomically to --out), or
as a binary NumPy archive with one array per field if --out ends in .npz.
The model's \"kind\" (linear_gaussian, the default, or discrete) selects the formats.

Linear-Gaussian models:
  --method natural   N-APCD (I-projection): one linear-Gaussian policy
                     {\"method\": \"natural\", \"horizon\", \"state_dim\", \"action_dim\",
                      \"steps\": [{gain, offset, cov, value_hessian, value_gradient}, ... T+1]}
  --method vanilla   V-APCD (M-projection): a mixture with one component per sequence
                     {\"method\": \"vanilla\", ..., \"components\": [{log_likelihood,
                      \"steps\": [{gain, offset, cov, state_mean, state_cov,
                                 value_hessian, value_gradient}, ... T+1]}, ... N]}
  demonstrations: .json, .npy or .csv (by extension) with T+1 steps of feature_dim
  features per sequence, missing entries allowed.

Discrete models ({\"kind\": \"discrete\", \"states\": X, \"actions\": U, \"features\": Z, ...}):
  --method natural   {\"method\": \"natural\", \"kind\": \"discrete\",
                      \"steps\": [{probabilities [X][U], value [X]}, ... T+1]}
  --method vanilla   {\"method\": \"vanilla\", \"kind\": \"discrete\", \"steps\": (the mixture),
                      \"components\": [{log_likelihood, \"steps\": [{probabilities,
                                      state_posterior [X], value}, ... T+1]}, ... N]}
  value is V_t(x), null where infinite (the demonstrations are impossible from x; the
  policy there is the prior). Demonstrations: .json {\"sequences\": [[z_0, ..., z_T], ...]}
  with integer symbols and null for missing, or .csv with header sequence,step,z.

Nonlinear models ({\"kind\": \"planar_arm\"} or {\"kind\": \"pendulum\"}, see
docs/nonlinear.md): the same policy files, about the final linearisation, plus per step
\"nominal_state\" and \"nominal_action\" (natural: the nominal trajectory; vanilla: the
smoothed means of x_t and u_t) and \"iterations\", \"converged\" (top level for natural,
per component for vanilla). --tolerance (default 1e-12, relative change of the
objective) and --max-iterations (default 100, every linearised solve counted, the final
one included) control the iterations. Each ends in one of three ways (docs/nonlinear.md
section 9.5): converged (the change fell within --tolerance); stalled at the floor of
rounding (no step changes the objective by more than its rounding, about 6e-14
relative, so a finer tolerance cannot be met: a note, the result is as good as float64
allows); or stopped at the iteration limit (a warning, an error with
--require-convergence). A run that did not converge also has \"outcome\": \"stalled\" or
\"iteration_limit\" in the file next to \"converged\".

On success one summary line goes to standard error. On bad input (unreadable file, wrong
shapes or step counts, a covariance that is not positive (semi)definite, a distribution
that does not sum to 1, no sequences, ...) nothing is written and one line
`apcd: error: ...` names the file, the field and the step.";

/// Which a posteriori control distribution to learn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Method {
    /// The natural APCD (N-APCD): one linear-Gaussian policy.
    Natural,
    /// The vanilla APCD (V-APCD): a mixture with one component per demonstration.
    Vanilla,
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Method::Natural => "natural",
            Method::Vanilla => "vanilla",
        }
    }
}

/// `apcd learn` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model file (JSON).
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// The demonstrations (.json, .npy or .csv).
    #[arg(long, value_name = "FILE")]
    pub demos: PathBuf,
    /// The method: natural (N-APCD) or vanilla (V-APCD).
    #[arg(long, value_enum)]
    pub method: Method,
    /// Write the policy to FILE (atomically) instead of standard output: a binary NumPy
    /// archive if FILE ends in .npz, JSON otherwise.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Nonlinear models: stop when an iteration changes the objective by less than this,
    /// relative.
    #[arg(long, default_value_t = 1e-12)]
    pub tolerance: f64,
    /// Nonlinear models: at most this many linearised solves (per demonstration for
    /// vanilla).
    #[arg(long, default_value_t = 100, allow_negative_numbers = true)]
    pub max_iterations: usize,
    /// Nonlinear models: fail (write nothing, exit 1) if an iteration stopped at the
    /// iteration limit (one that stalled at the floor of rounding is accepted).
    #[arg(long)]
    pub require_convergence: bool,
    /// Linear-Gaussian models: record a calibration factor C on the policy's covariance
    /// ("cov_scale" in the file; readers act with C times the learned covariance,
    /// docs/derivation.md 8.6), e.g. the value `apcd tune --calibrate` reports.
    #[arg(long, value_name = "C", allow_negative_numbers = true)]
    pub cov_scale: Option<f64>,
}

fn plural(n: usize, word: &str) -> String {
    if n == 1 {
        format!("1 {word}")
    } else {
        format!("{n} {word}s")
    }
}

/// A learned policy file, by kind.
enum PolicyOut {
    Linear(lfiles::PolicyArrays),
    Discrete(dfiles::PolicyFile),
    /// The JSON text of a nonlinear policy (`.npz` is not available for these yet).
    Nonlinear(String),
}

impl PolicyOut {
    fn write(&self, path: &std::path::Path) -> anyhow::Result<()> {
        match self {
            PolicyOut::Linear(p) => lfiles::write_policy(path, p)?,
            PolicyOut::Discrete(p) => dfiles::write_policy(path, p)?,
            PolicyOut::Nonlinear(json) => {
                if lfiles::is_npz(path) {
                    bail!(
                        "{}: nonlinear policies are written as JSON (.npz is not supported for them yet)",
                        path.display()
                    );
                }
                apcd_formats::write_atomic(path, json.as_bytes())?
            }
        }
        Ok(())
    }

    fn write_json(&self, w: &mut dyn Write) -> std::io::Result<()> {
        match self {
            PolicyOut::Linear(p) => p.write_json(w),
            PolicyOut::Discrete(p) => w.write_all(p.to_json().as_bytes()),
            PolicyOut::Nonlinear(json) => w.write_all(json.as_bytes()),
        }
    }
}

/// A learned policy, ready to be written, and what the summary line says about it.
struct Learned {
    file: PolicyOut,
    /// `""` for linear-Gaussian models, `" (discrete)"` / `" (nonlinear)"` otherwise.
    kind: &'static str,
    horizon: usize,
    sequences: usize,
    /// Anything else worth reporting (e.g. `", …"`).
    note: String,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    if let Some(c) = args.cov_scale {
        if !(c.is_finite() && c > 0.0) {
            bail!("--cov-scale {c}: must be a finite positive number");
        }
    }
    let model = read_model(&args.model)?;
    if args.cov_scale.is_some() && !matches!(model, Model::LinearGaussian(_)) {
        bail!(
            "--cov-scale: only for linear-Gaussian models, {} is \"{}\"",
            args.model.display(),
            model.kind()
        );
    }
    let learned = match model {
        Model::LinearGaussian(m) => learn_linear_gaussian(args, &m)?,
        Model::Discrete(m) => learn_discrete(args, &m)?,
        Model::Nonlinear(m) => learn_nonlinear(args, &m.model)?,
        other => bail!(
            "{}: `apcd learn` cannot learn from a \"{}\" model",
            args.model.display(),
            other.kind()
        ),
    };
    write_learned(args, learned)
}

fn write_learned(args: &Args, learned: Learned) -> anyhow::Result<()> {
    let target = match &args.out {
        Some(path) => {
            learned.file.write(path)?;
            path.display().to_string()
        }
        None => {
            let mut out = std::io::BufWriter::new(std::io::stdout().lock());
            learned
                .file
                .write_json(&mut out)
                .and_then(|()| out.flush())
                .context("cannot write the policy to standard output")?;
            "stdout".to_string()
        }
    };
    eprintln!(
        "apcd: {} APCD{}, horizon {}, {}{} -> {}",
        args.method.name(),
        learned.kind,
        learned.horizon,
        plural(learned.sequences, "sequence"),
        learned.note,
        target
    );
    Ok(())
}

/// Warns on standard error when the demonstrations observe nothing at all: learning then
/// succeeds, and the policy is the prior.
fn warn_if_unobserved(args: &Args, observed: usize) {
    if observed == 0 {
        eprintln!(
            "apcd: warning: {}: every entry is missing (nothing observed): the learned policy is the prior",
            args.demos.display()
        );
    }
}

/// `"natural APCD of model.json from demos.csv"`, the context of a learning error.
fn what(args: &Args) -> impl Fn() -> String + '_ {
    move || {
        format!(
            "{} APCD of {} from {}",
            args.method.name(),
            args.model.display(),
            args.demos.display()
        )
    }
}

fn learn_linear_gaussian(args: &Args, model: &LinearGaussianModel) -> anyhow::Result<Learned> {
    let demos = lfiles::read_demonstrations_for(&args.demos, model.feature_dim(), model.horizon())?;
    warn_if_unobserved(args, demos.observed_entries());
    let what = what(args);
    let mut policy = match args.method {
        Method::Natural => {
            lfiles::PolicyArrays::natural(&natural(model, &demos).with_context(&what)?)
                .with_context(&what)?
        }
        Method::Vanilla => {
            let progress = Progress::new("learn", "components")?;
            vanilla_in_parallel(model, &demos, &progress).with_context(&what)?
        }
    };
    policy.cov_scale = args.cov_scale;
    Ok(Learned {
        file: PolicyOut::Linear(policy),
        kind: "",
        horizon: model.horizon(),
        sequences: demos.len(),
        note: String::new(),
    })
}

/// The V-APCD of [`apcd::linear::vanilla`] as the arrays of its policy file: the
/// components (one per demonstration, independent of each other) computed on rayon's
/// threads, each written into its share of the arrays as soon as it is computed and then
/// dropped (the mixture's density factors, which only a simulation needs, are never
/// built). The same arrays, bit for bit, whatever the number of threads; an error is the
/// one of the first failing sequence, as in the serial loop. Each finished component is
/// reported to `progress` (a bar on a terminal, otherwise a line every few seconds).
fn vanilla_in_parallel(
    model: &LinearGaussianModel,
    demos: &Demonstrations,
    progress: &Progress,
) -> anyhow::Result<lfiles::PolicyArrays> {
    if demos.len() < 2 {
        return Ok(lfiles::PolicyArrays::vanilla(&vanilla(model, demos)?)?);
    }
    demos.check_fits(model.feature_dim(), model.horizon())?;
    let total = demos.len() as u64;
    let done = AtomicU64::new(0);
    let mut arrays = lfiles::PolicyArrays::zeroed(
        lfiles::PolicyMethod::Vanilla,
        model.horizon(),
        model.state_dim(),
        model.action_dim(),
        demos.len(),
    );
    let results: Vec<anyhow::Result<()>> = arrays
        .component_slots()
        .into_par_iter()
        .enumerate()
        .map(|(n, mut slots)| {
            let c = vanilla_component(model, demos, n)?;
            slots.fill(&c)?;
            progress.set(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            Ok(())
        })
        .collect();
    progress.finish();
    results.into_iter().collect::<anyhow::Result<Vec<()>>>()?;
    Ok(arrays)
}

fn learn_nonlinear(args: &Args, model: &NonlinearModel) -> anyhow::Result<Learned> {
    let demos = lfiles::read_demonstrations_for(&args.demos, model.feature_dim(), model.horizon())?;
    warn_if_unobserved(args, demos.observed_entries());
    let what = what(args);
    let options = IterationOptions {
        tolerance: args.tolerance,
        max_iterations: args.max_iterations,
        ..Default::default()
    };
    let max = args.max_iterations;
    // The outcome and the iterations of the natural iteration, or of each component.
    let (json, runs): (String, Vec<(Outcome, usize)>) = match args.method {
        Method::Natural => {
            let sol = nonlinear::natural(model, &demos, &options).with_context(&what)?;
            let it = &sol.iteration;
            (
                encode_nonlinear_natural_with_outcome(&sol, max),
                vec![(it.outcome(max), it.iterations)],
            )
        }
        Method::Vanilla => {
            let sol = nonlinear::vanilla(model, &demos, &options).with_context(&what)?;
            let runs = sol
                .components()
                .iter()
                .map(|c| (c.iteration.outcome(max), c.iteration.iterations))
                .collect();
            (
                encode_nonlinear_vanilla_with_outcome(sol.components(), max),
                runs,
            )
        }
    };
    report_outcomes(args, &what(), &runs)?;
    let worst = [
        Outcome::IterationLimit,
        Outcome::Stalled,
        Outcome::Converged,
    ]
    .into_iter()
    .find(|o| runs.iter().any(|r| r.0 == *o))
    .unwrap_or(Outcome::Converged);
    Ok(Learned {
        file: PolicyOut::Nonlinear(json),
        kind: " (nonlinear)",
        horizon: model.horizon(),
        sequences: demos.len(),
        note: format!(
            ", {} iterations, {}",
            runs.iter().map(|r| r.1).max().unwrap_or(0),
            match worst {
                Outcome::Converged => "converged",
                Outcome::Stalled => "stalled at the floor of rounding",
                Outcome::IterationLimit => "NOT converged (iteration limit)",
            }
        ),
    })
}

/// The lines on standard error for runs that did not converge (`runs`: the outcome and
/// the iterations of the natural iteration, or of each vanilla component): one per
/// outcome, naming the sequences for vanilla. Stopped at the iteration limit is a warning,
/// and an error with `--require-convergence`; stalled at the floor of rounding (no step
/// lowers the objective beyond its rounding, so a tolerance finer than that cannot be met)
/// is a note, since no further iteration could improve the result.
///
/// # Errors
/// An iteration stopped at the limit under `--require-convergence`.
fn report_outcomes(args: &Args, what: &str, runs: &[(Outcome, usize)]) -> anyhow::Result<()> {
    let which = |outcome: Outcome| -> Option<(String, usize)> {
        let seqs: Vec<usize> = (0..runs.len()).filter(|&n| runs[n].0 == outcome).collect();
        let most = seqs.iter().map(|&n| runs[n].1).max()?;
        Some((
            match args.method {
                Method::Natural => "the iteration".to_string(),
                Method::Vanilla => format!("sequence(s) {seqs:?}"),
            },
            most,
        ))
    };
    if let Some((who, n)) = which(Outcome::Stalled) {
        eprintln!(
            "apcd: note: {what}: {who} stalled at the floor of rounding after {n} iterations: no step lowers the objective by more than its rounding (about {:.0e} relative), so the tolerance {:e} cannot be met; the result is as good as float64 allows",
            nonlinear::ROUNDING_FLOOR,
            args.tolerance
        );
    }
    if let Some((who, _)) = which(Outcome::IterationLimit) {
        let msg = format!(
            "{what}: {who} did not converge: stopped at the iteration limit of {} iterations (tolerance {:e})",
            args.max_iterations, args.tolerance
        );
        if args.require_convergence {
            bail!("{msg}");
        }
        eprintln!("apcd: warning: {msg}");
    }
    Ok(())
}

fn learn_discrete(args: &Args, model: &DiscreteModel) -> anyhow::Result<Learned> {
    let demos = dfiles::read_demonstrations_for(&args.demos, model.feature_dim(), model.horizon())?;
    warn_if_unobserved(args, demos.observed_entries());
    let what = what(args);
    // (unreachable under the prior, ruled out by the demonstrations) (step, state) pairs.
    let (policy, (unreachable, impossible)) = match args.method {
        Method::Natural => {
            let sol = discrete::natural(model, &demos).with_context(&what)?;
            (
                dfiles::PolicyFile::natural(&sol),
                (0, sol.impossible.count()),
            )
        }
        Method::Vanilla => {
            let sol = discrete::vanilla(model, &demos).with_context(&what)?;
            let counts = (sol.unreachable.count(), sol.ruled_out().count());
            (dfiles::PolicyFile::vanilla(&sol), counts)
        }
    };
    let policy = policy.with_context(&what)?;
    let pairs = |k: usize| plural(k, "(step, state) pair");
    let note = match (unreachable, impossible) {
        (0, 0) => String::new(),
        (0, k) => format!(", prior policy at {} the demonstrations make impossible", pairs(k)),
        (u, 0) => format!(", prior policy at {} unreachable from the initial distribution", pairs(u)),
        (u, k) => format!(
            ", prior policy at {} unreachable from the initial distribution and {k} the demonstrations make impossible",
            pairs(u)
        ),
    };
    Ok(Learned {
        file: PolicyOut::Discrete(policy),
        kind: " (discrete)",
        horizon: model.horizon(),
        sequences: demos.len(),
        note,
    })
}
