//! `apcd learn`: learn a policy from a model and demonstrations.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::ValueEnum;

use apcd::discrete::{self, DiscreteModel};
use apcd::linear::{natural, vanilla, LinearGaussianModel};
use apcd_formats::{discrete as dfiles, linear as lfiles, read_model, Model};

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
}

impl PolicyOut {
    fn write(&self, path: &std::path::Path) -> apcd_formats::Result<()> {
        match self {
            PolicyOut::Linear(p) => lfiles::write_policy(path, p),
            PolicyOut::Discrete(p) => dfiles::write_policy(path, p),
        }
    }

    fn write_json(&self, w: &mut dyn Write) -> std::io::Result<()> {
        match self {
            PolicyOut::Linear(p) => p.write_json(w),
            PolicyOut::Discrete(p) => w.write_all(p.to_json().as_bytes()),
        }
    }
}

/// A learned policy, ready to be written, and what the summary line says about it.
struct Learned {
    file: PolicyOut,
    /// `""` for linear-Gaussian models, `" (discrete)"` for discrete ones.
    kind: &'static str,
    horizon: usize,
    sequences: usize,
    /// Anything else worth reporting (e.g. `", …"`).
    note: String,
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let learned = match read_model(&args.model)? {
        Model::LinearGaussian(m) => learn_linear_gaussian(args, &m)?,
        Model::Discrete(m) => learn_discrete(args, &m)?,
        other => bail!(
            "{}: `apcd learn` cannot learn from a \"{}\" model",
            args.model.display(),
            other.kind()
        ),
    };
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
    let what = what(args);
    let policy = match args.method {
        Method::Natural => {
            lfiles::PolicyArrays::natural(&natural(model, &demos).with_context(&what)?)
        }
        Method::Vanilla => {
            lfiles::PolicyArrays::vanilla(&vanilla(model, &demos).with_context(&what)?)
        }
    }
    .with_context(&what)?;
    Ok(Learned {
        file: PolicyOut::Linear(policy),
        kind: "",
        horizon: model.horizon(),
        sequences: demos.len(),
        note: String::new(),
    })
}

fn learn_discrete(args: &Args, model: &DiscreteModel) -> anyhow::Result<Learned> {
    let demos = dfiles::read_demonstrations_for(&args.demos, model.features(), model.horizon())?;
    let what = what(args);
    let (policy, impossible) = match args.method {
        Method::Natural => {
            let sol = discrete::natural(model, &demos).with_context(&what)?;
            (dfiles::PolicyFile::natural(&sol), sol.impossible.count())
        }
        Method::Vanilla => {
            let sol = discrete::vanilla(model, &demos).with_context(&what)?;
            (dfiles::PolicyFile::vanilla(&sol), sol.impossible.count())
        }
    };
    let policy = policy.with_context(&what)?;
    let note = match impossible {
        0 => String::new(),
        k => format!(
            ", prior policy at {k} (step, state) {} the demonstrations make impossible",
            if k == 1 { "pair" } else { "pairs" }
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
