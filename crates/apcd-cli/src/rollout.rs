//! `apcd rollout`: simulate a learned policy in its model with common random numbers.

use std::path::PathBuf;

use anyhow::{bail, Context};

use apcd::linear::{simulate, ActionMode, Noise, Rollout};
use apcd::nonlinear::{self, NonlinearModel};
use apcd_formats::linear::{read_policy_for, write_rollout, LoadedPolicy, RolloutLayout};
use apcd_formats::nonlinear::{read_nonlinear_model, read_nonlinear_policy};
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

Nonlinear models ({\"kind\": \"planar_arm\"} or {\"kind\": \"pendulum\"}): the policy
file's affine policy (about the final linearisation; vanilla: the mixture with the weights
from each component's state_mean and state_cov) acts on the nonlinear model, with the
same draws:
  z_t = h_t(x_t, u_t) + chol(R_t) v_t,   x_{t+1} = f_t(x_t, u_t) + L_t w_t
A run whose state (or action, or feature) stops being finite stops the rollout with one
line naming the run and the step, and nothing is written.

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
    if let Some(model) = read_nonlinear_model(&args.model)? {
        return run_nonlinear(args, &model);
    }
    let model = match read_model(&args.model)? {
        Model::LinearGaussian(m) => m,
        other => bail!(
            "{}: `apcd rollout` cannot simulate a \"{}\" model",
            args.model.display(),
            other.kind()
        ),
    };
    check_memory(
        args,
        model.horizon(),
        model.state_dim() + model.action_dim() + model.feature_dim(),
    )?;
    let policy = read_policy_for(&args.policy, &model)?;
    let noise = Noise::for_model(&model, args.runs, args.seed);
    let mode = mode(args);
    let rollout = match &policy {
        LoadedPolicy::Natural(p) => simulate(&model, p, &noise, mode),
        LoadedPolicy::Vanilla(p) => simulate(&model, p, &noise, mode),
    }
    .with_context(|| what(args))?;
    finish(args, &policy, model.horizon(), false, &rollout)
}

/// `apcd rollout` for a `planar_arm` or `pendulum` model: the policy file's affine policy
/// through the nonlinear dynamics ([`nonlinear::simulate`]).
fn run_nonlinear(args: &Args, model: &NonlinearModel) -> anyhow::Result<()> {
    check_memory(
        args,
        model.horizon(),
        model.state_dim() + model.action_dim() + model.feature_dim(),
    )?;
    let policy = read_nonlinear_policy(&args.policy, model)?;
    let noise = Noise::new(
        args.runs,
        model.horizon(),
        model.state_dim(),
        model.action_dim(),
        model.feature_dim(),
        args.seed,
    );
    let mode = mode(args);
    let rollout = match &policy {
        LoadedPolicy::Natural(p) => nonlinear::simulate(model, p, &noise, mode),
        LoadedPolicy::Vanilla(p) => nonlinear::simulate(model, p, &noise, mode),
    }
    .with_context(|| what(args))?;
    finish(args, &policy, model.horizon(), true, &rollout)
}

fn mode(args: &Args) -> ActionMode {
    if args.sample {
        ActionMode::Sampled
    } else {
        ActionMode::Mean
    }
}

fn what(args: &Args) -> String {
    format!(
        "rollout of {} in {}",
        args.policy.display(),
        args.model.display()
    )
}

/// Refuses a rollout whose arrays would exceed [`MAX_BYTES`]; `dims` is `n + m + p`.
fn check_memory(args: &Args, horizon: usize, dims: usize) -> anyhow::Result<()> {
    let per_run = (horizon as u128 + 1) * dims as u128 * 8;
    if args.runs as u128 * per_run > MAX_BYTES {
        bail!(
            "--runs {}: the rollout would need {:.1} GiB of memory (at most {} GiB)",
            args.runs,
            (args.runs as u128 * per_run) as f64 / (1u64 << 30) as f64,
            MAX_BYTES >> 30
        );
    }
    Ok(())
}

/// Writes the rollout and the summary line (`nonlinear`: the model is a nonlinear one).
fn finish(
    args: &Args,
    policy: &LoadedPolicy,
    horizon: usize,
    nonlinear: bool,
    rollout: &Rollout,
) -> anyhow::Result<()> {
    let layout = write_rollout(&args.out, rollout)?;
    let method = match policy {
        LoadedPolicy::Natural(_) if nonlinear => "natural policy (nonlinear)".to_string(),
        LoadedPolicy::Natural(_) => "natural policy".to_string(),
        LoadedPolicy::Vanilla(_) => format!(
            "vanilla policy ({}{})",
            plural(policy.components(), "component"),
            if nonlinear { ", nonlinear" } else { "" }
        ),
    };
    eprintln!(
        "apcd: rollout of {method}, {} x {} steps, {} actions, seed {} -> {}{}",
        plural(args.runs, "run"),
        horizon + 1,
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
