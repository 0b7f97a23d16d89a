//! `apcd reproduce --experiment arm`: the arm experiment end to end (docs/nonlinear.md §9.8).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use apcd_experiment::arm::{self, ArmConfig, ArmSetup};
use apcd_experiment::arm_figure::arm_figure;
use apcd_formats::write_atomic;
use serde::Serialize;

use crate::output_dir::OutputDir;
use crate::progress::Progress;
use crate::reproduce::{count, Args};

/// Every file the arm experiment writes into `--out`.
const OUTPUTS: [&str; 5] = [
    "arm_teacher.json",
    "arm_results.json",
    "arm_results.csv",
    "arm.png",
    "arm.svg",
];

#[derive(Serialize)]
struct TeacherStep {
    gain: Vec<Vec<f64>>,
    offset: Vec<f64>,
    nominal_state: Vec<f64>,
    nominal_action: Vec<f64>,
}

/// `arm_teacher.json`: the iLQR teacher `u_t = ū_t + K_t (x_t − x̄_t)` as an affine
/// policy (`gain` `K_t`, `offset` `ū_t − K_t x̄_t`) with its nominal trajectory.
#[derive(Serialize)]
struct TeacherFile {
    iterations: usize,
    converged: bool,
    objective: f64,
    steps: Vec<TeacherStep>,
}

fn json_of<T: Serialize>(v: &T) -> anyhow::Result<Vec<u8>> {
    let mut s = serde_json::to_vec(v)?;
    s.push(b'\n');
    Ok(s)
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> anyhow::Result<PathBuf> {
    let path = dir.join(name);
    write_atomic(&path, bytes)?;
    Ok(path)
}

fn config(args: &Args) -> anyhow::Result<(ArmSetup, ArmConfig)> {
    if args.no_auto {
        bail!("--no-auto applies only to --experiment paper (the arm experiment has no evidence-tuned rows)");
    }
    let (mut setup, mut cfg) = if args.quick {
        (ArmSetup::quick(), ArmConfig::quick(args.seed))
    } else {
        (ArmSetup::default(), ArmConfig::default_run(args.seed))
    };
    if let Some(s) = &args.sigma2 {
        cfg.sigma2 = s.clone();
    }
    if let Some(n) = &args.n {
        cfg.n = n.clone();
    }
    if let Some(k) = args.max_subsets {
        cfg.max_subsets = Some(k);
    }
    if let Some(m) = args.experiments {
        setup.experiments = m;
        setup.demo_pool = m / 2;
    }
    cfg.check(&setup)?;
    Ok((setup, cfg))
}

/// Runs the arm experiment with the options of `apcd reproduce` and writes
/// `arm_teacher.json`, `arm_results.json`, `arm_results.csv`, `arm.png` and `arm.svg`
/// into `--out`, on `threads` worker threads (0: one per core; checked by
/// [`crate::reproduce::worker_threads`]).
pub fn run(args: &Args, threads: usize) -> anyhow::Result<()> {
    let (setup, cfg) = config(args)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start the worker threads")?;
    let progress = Progress::new("reproduce --experiment arm", "solves")?;
    // Before the computation: --out must be a directory (or a new one) that can be written;
    // the files are assembled in a temporary directory and moved into place at the end.
    let staging = OutputDir::prepare(&args.out, &OUTPUTS)?;
    let start = Instant::now();
    let out = pool.install(|| arm::run(&setup, &cfg, &|done, total| progress.set(done, total)))?;
    progress.finish();
    let secs = start.elapsed().as_secs_f64();

    let t = &out.teacher;
    let teacher = TeacherFile {
        iterations: t.iteration.iterations,
        converged: t.iteration.converged,
        objective: t.iteration.objective,
        steps: (0..t.iteration.nominal_state.len())
            .map(|k| TeacherStep {
                gain: t
                    .policy
                    .gain(k)
                    .row_iter()
                    .map(|r| r.iter().copied().collect())
                    .collect(),
                offset: t.policy.offset(k).iter().copied().collect(),
                nominal_state: t.iteration.nominal_state[k].iter().copied().collect(),
                nominal_action: t.iteration.nominal_action[k].iter().copied().collect(),
            })
            .collect(),
    };
    let dir = staging.path();
    let mut written = vec![
        write(dir, "arm_teacher.json", &json_of(&teacher)?)?,
        write(dir, "arm_results.json", &json_of(&out.results)?)?,
        write(dir, "arm_results.csv", out.results.to_csv().as_bytes())?,
    ];
    written.extend(arm_figure(&out, dir)?);
    let names: Vec<String> = written
        .iter()
        .filter_map(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .collect();
    staging.commit(&names, &OUTPUTS)?;

    print!("{}", out.results.table());
    let policies: usize = out.results.rows.iter().map(|r| r.subsets).sum();
    let unconverged: usize = out
        .results
        .rows
        .iter()
        .map(|r| r.subsets - r.converged)
        .sum();
    if unconverged > 0 {
        eprintln!(
            "apcd: warning: {unconverged} of {policies} learned policies did not converge within {} iterations (column conv)",
            cfg.options.max_iterations
        );
    }
    eprintln!(
        "apcd: arm experiment: {} on {} in {secs:.1} s ({}) -> {} ({})",
        count(policies, "policy", "policies"),
        count(setup.experiments, "experiment", "experiments"),
        count(pool.current_num_threads(), "thread", "threads"),
        args.out.display(),
        count(names.len(), "file", "files")
    );
    Ok(())
}
