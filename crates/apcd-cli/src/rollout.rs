//! `apcd rollout`: simulate a learned policy in its model with common random numbers.

use std::path::PathBuf;

use anyhow::{bail, Context};

use apcd::linear::{simulate, ActionMode, Noise};
use apcd_formats::linear::{read_policy_for, write_rollout, LoadedPolicy, RolloutLayout};
use apcd_formats::{read_model, Model};

pub const LONG_ABOUT: &str = "\
Simulate R closed-loop runs of a policy written by `apcd learn` in the model it was
learned for, and write the states, actions and features of every run and step:

  x_0     = m_0 + L_0 e0,                  P_0 = L_0 L_0'
  u_t     = mean action of the policy      (natural: K x + k; vanilla: the mixture mean)
            (--sample: a draw, u_t = K x + k + chol(S) e_t; vanilla picks a component
             by a uniform draw first)
  z_t     = G (x_t, u_t) + g + chol(R_t) v_t,   t = 0..T
  x_{t+1} = F (x_t, u_t) + f + L_t w_t,         t = 0..T-1

All standard normal draws come from --seed (ChaCha8, one stream per run and kind of
draw), so the same seed gives the same noise for every policy of the same model: common
random numbers for comparing policies.

Output (float64, run-major): states (R, T+1, n), actions (R, T+1, m), features
(R, T+1, p). With --out ending in .npz: one NumPy .npz archive with those three arrays
(numpy.load(FILE)[\"states\"]); otherwise --out is a directory (created if missing) that
receives states.npy, actions.npy and features.npy. Files are written atomically and only
after the whole simulation succeeded; one summary line goes to standard error. A policy
whose horizon or dimensions differ from the model's, a malformed policy file, or
--runs 0 gives one line `apcd: error: ...` and writes nothing.";

/// Upper bound on the memory of the simulated arrays.
const MAX_BYTES: u128 = 8 << 30;

/// `apcd rollout` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model file (JSON).
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// The policy file written by `apcd learn` (natural or vanilla).
    #[arg(long, value_name = "FILE")]
    pub policy: PathBuf,
    /// The number of runs R.
    #[arg(long, value_name = "R")]
    pub runs: usize,
    /// The seed of the noise.
    #[arg(long, value_name = "S")]
    pub seed: u64,
    /// Where to write: FILE.npz for one archive, otherwise a directory of .npy files.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Sample the actions from the policy instead of taking its mean.
    #[arg(long)]
    pub sample: bool,
}

fn plural(n: usize, word: &str) -> String {
    if n == 1 {
        format!("1 {word}")
    } else {
        format!("{n} {word}s")
    }
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    if args.runs == 0 {
        bail!("--runs: must be at least 1");
    }
    let model = match read_model(&args.model)? {
        Model::LinearGaussian(m) => m,
        other => bail!(
            "{}: `apcd rollout` cannot simulate a \"{}\" model",
            args.model.display(),
            other.kind()
        ),
    };
    let per_run = (model.horizon() as u128 + 1)
        * (model.state_dim() + model.action_dim() + model.feature_dim()) as u128
        * 8;
    if args.runs as u128 * per_run > MAX_BYTES {
        bail!(
            "--runs {}: the rollout would need {:.1} GiB of memory (at most {} GiB)",
            args.runs,
            (args.runs as u128 * per_run) as f64 / (1u64 << 30) as f64,
            MAX_BYTES >> 30
        );
    }
    let policy = read_policy_for(&args.policy, &model)?;
    let noise = Noise::for_model(&model, args.runs, args.seed);
    let mode = if args.sample {
        ActionMode::Sampled
    } else {
        ActionMode::Mean
    };
    let what = || {
        format!(
            "rollout of {} in {}",
            args.policy.display(),
            args.model.display()
        )
    };
    let rollout = match &policy {
        LoadedPolicy::Natural(p) => simulate(&model, p, &noise, mode),
        LoadedPolicy::Vanilla(p) => simulate(&model, p, &noise, mode),
    }
    .with_context(what)?;
    let layout = write_rollout(&args.out, &rollout)?;
    let method = match &policy {
        LoadedPolicy::Natural(_) => "natural policy".to_string(),
        LoadedPolicy::Vanilla(_) => format!(
            "vanilla policy ({})",
            plural(policy.components(), "component")
        ),
    };
    eprintln!(
        "apcd: rollout of {method}, {} x {} steps, {} actions, seed {} -> {}{}",
        plural(args.runs, "run"),
        model.horizon() + 1,
        if args.sample { "sampled" } else { "mean" },
        args.seed,
        args.out.display(),
        match layout {
            RolloutLayout::Npz => "",
            RolloutLayout::Directory => " (states.npy, actions.npy, features.npy)",
        }
    );
    Ok(())
}
