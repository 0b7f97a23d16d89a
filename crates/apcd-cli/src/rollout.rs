//! `apcd rollout`: simulate a learned policy in its model with common random numbers.

use std::path::PathBuf;

use anyhow::{bail, Context};

use crate::joint_limits::{limited_arm, write_rollout_limits, Tally};
use apcd::discrete::{self, DiscreteModel, Trajectory};
use apcd::linear::{ActionMode, Noise, Rollout, RunShape, Simulator};
use apcd::nonlinear;
use apcd_formats::discrete as dfiles;
use apcd_formats::linear::{read_policy_for, LoadedPolicy, RolloutLayout};
use apcd_formats::nonlinear::{read_nonlinear_policy, Nonlinear};
use apcd_formats::{limits, read_model, write_rollout_blocks, Model, RolloutBlock, RolloutSpec};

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

Nonlinear models (\"kind\": \"planar_arm\", \"pendulum\" or \"serial_arm\"): the policy
file's affine policy (about the final linearisation; vanilla: the mixture with the weights
from each component's state_mean and state_cov) acts on the nonlinear model, with the
same draws:
  z_t = h_t(x_t, u_t) + chol(R_t) v_t,   x_{t+1} = f_t(x_t, u_t) + L_t w_t
A serial_arm whose URDF gives joint limits (<limit lower upper velocity>) is not clipped:
the violations (q outside [lower, upper], |dq| above the velocity limit) of every run are
counted and written as JSON beside the arrays (joint_limits.json in the --out directory,
or FILE.joint_limits.json beside FILE.npz; {\"runs\", \"steps\", \"violating_steps\",
\"position_violations\", \"velocity_violations\", \"worst_position\", \"worst_velocity\",
\"runs_violating\", \"violating\": [the first 1000 runs with a violation]}), with one note
on standard error.

Discrete models ({\"kind\": \"discrete\"}, a discrete policy file): x_0 ~ p(x_0),
u_t ~ pi_t(.|x_t) (vanilla: the mixture of the file's \"steps\"), z_t ~ eps_t(.|x_t,u_t),
x_{t+1} ~ tau_t(.|x_t,u_t); the actions are always drawn (a table has no mean action, so
--sample changes nothing). Run r draws from its own ChaCha8 stream of --seed.

A run whose state, action or feature stops being finite (an unstable model, an enormous
gain) stops the rollout with one line naming the run and the step, and nothing is
written.

Output, run-major: linear and nonlinear models: float64 states (R, T+1, n), actions
(R, T+1, m), features (R, T+1, p); discrete models: int64 indices states, actions,
features, each (R, T+1). With --out ending in .npz: one NumPy .npz archive with those
three arrays (numpy.load(FILE)[\"states\"]); --out ending in .npy is refused (a rollout
is three arrays); any other --out is a directory (created if missing) that receives
states.npy, actions.npy and features.npy. The runs are simulated and written in blocks
(the memory used does not grow with R; the files are the same whatever the blocks), to
temporary files renamed into place only after the last run succeeded; a rollout larger
than the free disk space is refused before it starts. One summary line goes to standard
error. A policy whose horizon or dimensions differ from the model's, a malformed policy
file (an unknown field or array is one), or --runs 0 gives one line `apcd: error: ...`
and writes nothing.";

/// The simulated arrays held in memory at once: runs are simulated and written in blocks
/// of about this many bytes of output (at least one run), so the memory does not grow
/// with `--runs`.
const BLOCK_BYTES: usize = 8 << 20;

/// `apcd rollout` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The model file (JSON).
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// The policy file written by `apcd learn` (natural or vanilla).
    #[arg(long, value_name = "FILE")]
    pub policy: PathBuf,
    /// The number of runs R (parsed as any integer, so that a negative one is named by the
    /// validation).
    #[arg(long, value_name = "R", allow_negative_numbers = true)]
    pub runs: i128,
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
    // At least one run; the most is set by the free disk space ([`check_disk`]).
    let runs = limits::check_count("--runs", args.runs, 1, usize::MAX, "runs")?;
    let model = match read_model(&args.model)? {
        Model::LinearGaussian(m) => m,
        Model::Discrete(m) => return run_discrete(args, runs, &m),
        Model::Nonlinear(m) => return run_nonlinear(args, runs, &m),
        other => bail!(
            "{}: `apcd rollout` cannot simulate a \"{}\" model",
            args.model.display(),
            other.kind()
        ),
    };
    let policy = read_policy_for(&args.policy, &model)?;
    let sim = Simulator::new(&model);
    let mode = mode(args);
    let spec = float_spec(
        runs,
        model.horizon(),
        [model.state_dim(), model.action_dim(), model.feature_dim()],
    );
    check_disk(args, &spec, 8)?;
    let mut rollout = Rollout::new();
    let layout = write_rollout_blocks(&args.out, &spec, block_runs(&spec), |first, count| {
        let noise = Noise::for_model_runs(&model, first, count, args.seed);
        match &policy {
            LoadedPolicy::Natural(p) => sim.run_into(p, &noise, mode, &mut rollout),
            LoadedPolicy::Vanilla(p) => sim.run_into(p, &noise, mode, &mut rollout),
        }
        .with_context(|| what(args))?;
        Ok::<_, anyhow::Error>(by_run(&rollout))
    })?;
    summary(
        args,
        runs,
        &method(&policy, false),
        model.horizon(),
        !args.sample,
        layout,
    );
    Ok(())
}

/// `apcd rollout` for a `planar_arm`, `pendulum` or `serial_arm` model: the policy file's
/// affine policy through the nonlinear dynamics ([`nonlinear::simulate`]); for a
/// `serial_arm` with limits, the joint-limit violations of every run beside the arrays
/// (docs/nonlinear.md §9.11).
fn run_nonlinear(args: &Args, runs: usize, file: &Nonlinear) -> anyhow::Result<()> {
    let model = &file.model;
    let arm = limited_arm(file);
    let mut tally = Tally::default();
    let policy = read_nonlinear_policy(&args.policy, model)?;
    let mode = mode(args);
    let spec = float_spec(
        runs,
        model.horizon(),
        [model.state_dim(), model.action_dim(), model.feature_dim()],
    );
    check_disk(args, &spec, 8)?;
    let layout = write_rollout_blocks(&args.out, &spec, block_runs(&spec), |first, count| {
        let shape = RunShape::new(
            count,
            model.horizon(),
            model.state_dim(),
            model.action_dim(),
            model.feature_dim(),
        );
        let noise = Noise::for_runs(first, shape, args.seed);
        let rollout = match &policy {
            LoadedPolicy::Natural(p) => nonlinear::simulate(model, p, &noise, mode),
            LoadedPolicy::Vanilla(p) => nonlinear::simulate(model, p, &noise, mode),
        }
        // `nonlinear::simulate` names the run within the noise's block.
        .map_err(|e| match e {
            apcd::Error::SimulationNotFinite { what, run, step } => {
                apcd::Error::SimulationNotFinite {
                    what,
                    run: first + run,
                    step,
                }
            }
            other => other,
        })
        .with_context(|| what(args))?;
        let arrays = by_run(&rollout);
        if let Some(arm) = arm {
            let per_step = model.state_dim();
            let per_run = (model.horizon() + 1) * per_step;
            for (r, run) in arrays[0].chunks_exact(per_run).enumerate() {
                tally.add(first + r, arm.limit_violations(run.chunks_exact(per_step)));
            }
        }
        Ok::<_, anyhow::Error>(arrays)
    })?;
    summary(
        args,
        runs,
        &method(&policy, true),
        model.horizon(),
        !args.sample,
        layout,
    );
    if arm.is_some() {
        let report = write_rollout_limits(&args.out, layout, &tally, model.horizon() + 1)?;
        eprintln!(
            "{} -> {}",
            tally.note("rollout", model.horizon() + 1, "run"),
            report.display()
        );
    }
    Ok(())
}

/// `apcd rollout` for a discrete model: the policy file's policy (for V-APCD the
/// mixture) sampled in the closed loop, run `r` from its own ChaCha8 stream
/// ([`discrete::simulate_runs`]); states, actions and features as int64 `(R, T+1)`.
fn run_discrete(args: &Args, runs: usize, model: &DiscreteModel) -> anyhow::Result<()> {
    let policy = dfiles::read_policy_for(&args.policy, model)?;
    // For the summary line (the file is small; read_policy_for checked it).
    let file = dfiles::read_policy(&args.policy)?;
    let steps = model.horizon() + 1;
    let spec = RolloutSpec {
        runs,
        steps,
        tails: [vec![], vec![], vec![]],
    };
    check_disk(args, &spec, 8)?;
    let block = (BLOCK_BYTES / (24 * steps)).max(1);
    let layout = write_rollout_blocks(&args.out, &spec, block, |first, count| {
        let runs = discrete::simulate_runs(model, &policy, args.seed, first, count)
            .with_context(|| what(args))?;
        let column = |pick: fn(&Trajectory) -> &Vec<usize>| -> Vec<i64> {
            runs.iter()
                .flat_map(|r| pick(r).iter().map(|&v| v as i64))
                .collect()
        };
        Ok::<_, anyhow::Error>([
            column(|r| &r.states),
            column(|r| &r.actions),
            column(|r| &r.features),
        ])
    })?;
    let method = match &file {
        dfiles::PolicyFile::Natural(_) => "natural policy (discrete)".to_string(),
        dfiles::PolicyFile::Vanilla(v) => format!(
            "vanilla policy (discrete, mixture of {})",
            plural(v.components.len(), "component")
        ),
    };
    summary(args, runs, &method, model.horizon(), false, layout);
    Ok(())
}

/// The float64 arrays `(R, T+1, n)`, `(R, T+1, m)`, `(R, T+1, p)`.
fn float_spec(runs: usize, horizon: usize, dims: [usize; 3]) -> RolloutSpec {
    RolloutSpec {
        runs,
        steps: horizon + 1,
        tails: dims.map(|d| vec![d]),
    }
}

/// Refuses a rollout whose files would not fit in the free space of the filesystem that
/// receives `--out` (the memory needed is bounded by the blocks, the disk is not).
fn check_disk(args: &Args, spec: &RolloutSpec, element: usize) -> anyhow::Result<()> {
    let entries: u128 = spec
        .tails
        .iter()
        .map(|t| spec.runs as u128 * spec.steps as u128 * t.iter().product::<usize>() as u128)
        .sum();
    let bytes = entries * element as u128;
    let dir = if args.out.is_dir() {
        args.out.as_path()
    } else {
        match args.out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => std::path::Path::new("."),
        }
    };
    if let Some(free) = free_bytes(dir) {
        if bytes > free as u128 {
            bail!(
                "--runs {}: the rollout would need {} of disk space, more than is free where --out is",
                spec.runs,
                human_bytes(bytes)
            );
        }
    }
    Ok(())
}

/// The bytes available to this user on the filesystem of `dir`, if known.
#[cfg(unix)]
fn free_bytes(dir: &std::path::Path) -> Option<u64> {
    let s = rustix::fs::statvfs(dir).ok()?;
    Some(s.f_bavail.saturating_mul(s.f_frsize))
}

#[cfg(not(unix))]
fn free_bytes(_dir: &std::path::Path) -> Option<u64> {
    None
}

/// `326.4 MB`, `1.2 TB`, ...
fn human_bytes(b: u128) -> String {
    let units = ["bytes", "kB", "MB", "GB", "TB", "PB", "EB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1000.0 && u + 1 < units.len() {
        v /= 1000.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} bytes")
    } else {
        format!("{v:.1} {}", units[u])
    }
}

/// The runs per block: about [`BLOCK_BYTES`] of output, at least one run.
fn block_runs(spec: &RolloutSpec) -> usize {
    let per_run: usize = spec
        .tails
        .iter()
        .map(|t| spec.steps.saturating_mul(t.iter().product()))
        .fold(0usize, usize::saturating_add)
        .saturating_mul(8);
    (BLOCK_BYTES / per_run.max(1)).max(1)
}

/// The block's arrays, run-major as the files hold them.
fn by_run(r: &Rollout) -> RolloutBlock<f64> {
    [r.states_by_run(), r.actions_by_run(), r.features_by_run()]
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

fn method(policy: &LoadedPolicy, nonlinear: bool) -> String {
    match policy {
        LoadedPolicy::Natural(_) if nonlinear => "natural policy (nonlinear)".to_string(),
        LoadedPolicy::Natural(_) => "natural policy".to_string(),
        LoadedPolicy::Vanilla(_) => format!(
            "vanilla policy ({}{})",
            plural(policy.components(), "component"),
            if nonlinear { ", nonlinear" } else { "" }
        ),
    }
}

/// The summary line on standard error (`mean`: the actions are the policy's means).
fn summary(
    args: &Args,
    runs: usize,
    method: &str,
    horizon: usize,
    mean: bool,
    layout: RolloutLayout,
) {
    eprintln!(
        "apcd: rollout of {method}, {} x {} steps, {} actions, seed {} -> {}{}",
        plural(runs, "run"),
        horizon + 1,
        if mean { "mean" } else { "sampled" },
        args.seed,
        args.out.display(),
        match layout {
            RolloutLayout::Npz => "",
            RolloutLayout::Directory => " (states.npy, actions.npy, features.npy)",
        }
    );
}
