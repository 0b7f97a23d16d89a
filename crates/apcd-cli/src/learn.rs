//! `apcd learn`: learn a policy from a model and demonstrations.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::ValueEnum;

use apcd::linear::{natural, vanilla};
use apcd_formats::{read_demonstrations_for, read_model, write_atomic, Model, PolicyFile};

pub const LONG_ABOUT: &str = "\
Learn a time-varying policy pi_t(u|x), t = 0..T, from a model and feature-only
demonstrations, and write it as JSON (to standard output, or atomically to --out).

  --method natural   N-APCD (I-projection): one linear-Gaussian policy
                     {\"method\": \"natural\", \"horizon\", \"state_dim\", \"action_dim\",
                      \"steps\": [{gain, offset, cov, value_hessian, value_gradient}, ... T+1]}
  --method vanilla   V-APCD (M-projection): a mixture with one component per sequence
                     {\"method\": \"vanilla\", ..., \"components\": [{log_likelihood,
                      \"steps\": [{gain, offset, cov, state_mean, state_cov,
                                 value_hessian, value_gradient}, ... T+1]}, ... N]}

The model is JSON (see the README); the demonstrations are .json, .npy or .csv (by extension)
with T+1 steps of feature_dim features per sequence, missing entries allowed. On success
one summary line goes to standard error. On bad input (unreadable file, wrong shapes or
step counts, a covariance that is not positive (semi)definite, no sequences, ...) nothing
is written and one line `apcd: error: ...` names the file, the field and the step.";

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
    /// Write the policy to FILE (atomically) instead of standard output.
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

pub fn run(args: &Args) -> anyhow::Result<()> {
    let model = match read_model(&args.model)? {
        Model::LinearGaussian(m) => m,
        other => bail!(
            "{}: `apcd learn` cannot learn from a \"{}\" model",
            args.model.display(),
            other.kind()
        ),
    };
    let demos = read_demonstrations_for(&args.demos, model.feature_dim(), model.horizon())?;
    let what = || {
        format!(
            "{} APCD of {} from {}",
            args.method.name(),
            args.model.display(),
            args.demos.display()
        )
    };
    let policy = match args.method {
        Method::Natural => PolicyFile::natural(&natural(&model, &demos).with_context(what)?),
        Method::Vanilla => PolicyFile::vanilla(&vanilla(&model, &demos).with_context(what)?),
    }
    .with_context(what)?;
    let json = policy.to_json();
    let target = match &args.out {
        Some(path) => {
            write_atomic(path, json.as_bytes())?;
            path.display().to_string()
        }
        None => {
            let mut out = std::io::stdout().lock();
            out.write_all(json.as_bytes())
                .and_then(|()| out.flush())
                .context("cannot write the policy to standard output")?;
            "stdout".to_string()
        }
    };
    eprintln!(
        "apcd: {} APCD, horizon {}, {} -> {}",
        args.method.name(),
        model.horizon(),
        plural(demos.len(), "sequence"),
        target
    );
    Ok(())
}
