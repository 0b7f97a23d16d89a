//! `apcd reproduce`: the paper's experiment end to end (docs/derivation.md §4–5).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use apcd_experiment::figures::{figure2, figure3_with_rows, figure4, SweepFigure, TeacherFigure};
use apcd_experiment::report::{fmt_scientific, legend, population_ce_is_infinite};
use apcd_experiment::setup::PaperSetup;
use apcd_experiment::sweep::{self, features, positions, SweepConfig, SweepOutput};
use apcd_formats::{limits, write_atomic};
use serde::Serialize;

use crate::output_dir::OutputDir;
use crate::progress::Progress;

pub const LONG_ABOUT: &str = "\
Reproduce the paper's experiment: a force-controlled planar mass with Brownian force noise
tracks a figure-eight under a risk-sensitive LQER teacher (lambda = 1e-4); the teacher's
noisy position measurements on the first 50 of 100 experiments are the demonstrations; the
V-APCD and N-APCD learn the controller back for every prior variance sigma2 and number of
demonstrations N (P random subsets per N, so that every demonstration is used with 99 %
probability), and each learned policy acts by its mean action on all 100 experiments under
the teacher's own noise. Reported: mean cost over the teacher's (ratio, per subset: mean,
std, min, max) and the certainty-equivalent ratio.

Each method and N also gets a row with sigma2 = auto: for every subset sigma2 is tuned by
maximising the exact evidence sum_n log p(Z^n) of that subset's demonstrations (as apcd tune
does), the APCD is learned there and scored like the other rows; the row carries the
per-subset tuned values (sigma2_tuned) and their geometric mean, and figure 4 marks it by
a triangle at that mean. --no-auto leaves these rows out.

Writes to --out (default results/): teacher.json, results.json, results.csv and figures 2,
3 and 4 as PNG and SVG; prints a summary table and a legend of its columns. The default is
the full sweep (sigma2 = 1e0..1e6, N = 1,2,3,5,10,20,50); --quick runs sigma2 = 1e2,1e4,
N = 1,3,10 with at most 4 subsets each. Each value of --sigma2 and --n may be given once (a
repeated value is an error). Figure 3 shows the policies at sigma2 = 1e4, N = 3; a sweep
without both draws no figure 3, says so, and removes the figure 3 of an earlier run from
--out. Results are identical for any --threads and for the same --seed; --threads is at
most 4 per available core and at most 256 (a count above the cores is a warning: the
extra threads only slow the run down).

--out is checked before the computation (it must be a directory, or a new name, that can be
written); the files are assembled in a temporary directory and moved into place at the end,
so a failed or interrupted run leaves --out as it was. --experiments is refused when the
experiments' noise and rollouts would need more than 8 GiB. Progress (tasks done of all:
each policy learned and scored, each subset's sigma2 tuned) goes to standard error: a bar on
a terminal, otherwise (a log, CI) a line every APCD_PROGRESS_INTERVAL seconds (default 5;
0: never).

--experiment arm runs the 2-link arm experiment instead (docs/nonlinear.md section 9.8):
an iLQR teacher in joint space makes the hand trace a circle under process noise, both
nonlinear APCDs learn from noisy hand positions; writes arm_teacher.json,
arm_results.json, arm_results.csv, arm.png and arm.svg (--quick: a few seconds).";

/// Which experiment `apcd reproduce` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Experiment {
    /// The paper's planar mass under an LQER teacher.
    Paper,
    /// The 2-link arm under an iLQR teacher (`crate::arm`).
    Arm,
}

/// `apcd reproduce` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The experiment: the paper's (planar mass) or the 2-link arm.
    #[arg(long, value_enum, default_value_t = Experiment::Paper)]
    pub experiment: Experiment,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "results")]
    pub out: PathBuf,
    /// The quick sweep: sigma2 = 1e2,1e4; N = 1,3,10; at most 4 subsets.
    #[arg(long)]
    pub quick: bool,
    /// Seed of all random draws (experiment noise, subsets).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Prior variances, comma-separated (e.g. 1e2,1e4), each at most once.
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub sigma2: Option<Vec<f64>>,
    /// Numbers of demonstrations, comma-separated (e.g. 1,3,10), each at most once.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "LIST",
        allow_negative_numbers = true
    )]
    pub n: Option<Vec<usize>>,
    /// At most K subsets per N.
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub max_subsets: Option<usize>,
    /// Number of experiments M (the first M/2 provide demonstrations; default 100).
    #[arg(long, value_name = "M", allow_negative_numbers = true)]
    pub experiments: Option<usize>,
    /// Leave out the evidence-tuned rows (sigma2 = auto).
    #[arg(long)]
    pub no_auto: bool,
    /// Worker threads (default: one per core; at most 4 per core and 256).
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub threads: Option<i128>,
}

#[derive(Serialize)]
struct TeacherStep {
    gain: Vec<Vec<f64>>,
    offset: Vec<f64>,
}

#[derive(Serialize)]
struct TeacherFile {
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

/// The `σ²` and `N` of figure 3 (the policies it shows).
const FIGURE3: (f64, usize) = (1e4, 3);

/// Every file `reproduce` can write into `--out`.
const OUTPUTS: [&str; 9] = [
    "teacher.json",
    "results.json",
    "results.csv",
    "figure2.png",
    "figure2.svg",
    "figure3.png",
    "figure3.svg",
    "figure4.png",
    "figure4.svg",
];

/// `"1,3,10"`.
fn list<T: ToString>(xs: &[T]) -> String {
    xs.iter().map(T::to_string).collect::<Vec<_>>().join(",")
}

/// `"1 thread"`, `"2 threads"`: `k` and the singular or the plural.
pub(crate) fn count(k: usize, one: &str, many: &str) -> String {
    format!("{k} {}", if k == 1 { one } else { many })
}

/// The set-up and the sweep of the command line, and the number of threads (0: one per
/// core). The sweep's own checks ([`SweepConfig::check`]) run later, on the worker pool
/// (its memory estimate counts the threads); here only what concerns the flags together.
fn config(args: &Args) -> anyhow::Result<(PaperSetup, SweepConfig)> {
    let mut cfg = if args.quick {
        SweepConfig::quick(args.seed)
    } else {
        SweepConfig::full(args.seed)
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
    cfg.highlight = FIGURE3;
    cfg.auto = !args.no_auto;
    let setup = args
        .experiments
        .map_or_else(PaperSetup::default, PaperSetup::with_experiments);
    if let Some(m) = args.experiments {
        // A default N list that the smaller pool cannot serve: the fix is --n, not N.
        if args.n.is_none() && m >= 2 {
            if let Some(&n) = cfg.n.iter().find(|&&n| n > setup.demo_pool) {
                let sweep = if args.quick { "--quick" } else { "full" };
                bail!(
                    "--experiments {m} leaves {} demonstration experiments (the first half), fewer than N = {n} of the {sweep} sweep (N = {}); give --n with values up to {}",
                    setup.demo_pool,
                    list(&cfg.n),
                    setup.demo_pool
                );
            }
        }
    }
    Ok((setup, cfg))
}

/// The note on standard error when the sweep has no figure 3, or `None`.
fn figure3_note(cfg: &SweepConfig, removed_old: bool) -> Option<String> {
    let (sigma2, n) = FIGURE3;
    let has_sigma2 = cfg.sigma2.contains(&sigma2);
    let has_n = cfg.n.contains(&n);
    if has_sigma2 && has_n {
        return None;
    }
    let missing = match (has_sigma2, has_n) {
        (false, false) => format!("neither σ² = {} nor N = {n}", fmt_scientific(sigma2, 4)),
        (false, true) => format!("no σ² = {}", fmt_scientific(sigma2, 4)),
        _ => format!("no N = {n}"),
    };
    let mut s = format!(
        "apcd: note: figure 3 not drawn: it shows the policies learned at σ² = {} from N = {n} demonstrations, and this sweep (σ² = {}; N = {}) has {missing}",
        fmt_scientific(sigma2, 4),
        cfg.sigma2
            .iter()
            .map(|&v| fmt_scientific(v, 4))
            .collect::<Vec<_>>()
            .join(","),
        list(&cfg.n)
    );
    if removed_old {
        s.push_str("; the figure 3 of an earlier run was removed from the output directory");
    }
    Some(s)
}

/// Writes every output of the sweep into `dir` (the temporary directory) and returns the
/// paths written.
fn write_outputs(
    setup: &PaperSetup,
    out: &SweepOutput,
    dir: &Path,
) -> anyhow::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let teacher = TeacherFile {
        steps: out
            .teacher
            .gains
            .iter()
            .zip(&out.teacher.offsets)
            .map(|(g, o)| TeacherStep {
                gain: g.row_iter().map(|r| r.iter().copied().collect()).collect(),
                offset: o.iter().copied().collect(),
            })
            .collect(),
    };
    written.push(write(dir, "teacher.json", &json_of(&teacher)?)?);
    written.push(write(dir, "results.json", &json_of(&out.results)?)?);
    written.push(write(dir, "results.csv", out.results.to_csv().as_bytes())?);
    let fig2 = TeacherFigure {
        dt: setup.dt,
        gains: out.teacher.gains.clone(),
        offsets: out.teacher.offsets.clone(),
        reference: setup.reference(),
        paths: positions(&out.teacher_rollout),
        features: features(&out.teacher_rollout),
    };
    written.extend(figure2(&fig2, dir)?);
    if !out.highlight.is_empty() {
        written.extend(figure3_with_rows(&out.highlight, &out.results.rows, dir)?);
    }
    written.extend(figure4(
        &SweepFigure {
            rows: out.results.rows.clone(),
        },
        1.0,
        dir,
    )?);
    Ok(written)
}

/// The number of worker threads of `--threads` (0: one per core), checked before any work
/// ([`limits::check_threads`]: at least 1, at most [`limits::thread_limit`]); a count above
/// the available cores is one warning line on standard error.
///
/// # Errors
/// A count out of its range, naming `--threads`, the limit and the cores.
pub(crate) fn worker_threads(threads: Option<i128>) -> anyhow::Result<usize> {
    let Some(k) = threads else {
        return Ok(0);
    };
    if let Some(warning) = limits::check_threads("--threads", k)? {
        eprintln!("apcd: warning: {warning}");
    }
    Ok(k as usize)
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let threads = worker_threads(args.threads)?;
    if args.experiment == Experiment::Arm {
        return crate::arm::run(args, threads);
    }
    let (setup, cfg) = config(args)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .context("cannot start the worker threads")?;
    pool.install(|| cfg.check(&setup))?;
    // Counts every policy learned and scored, and every subset whose σ² is tuned.
    let progress = Progress::new("reproduce", "tasks")?;
    // Before the computation: --out must be a directory (or a new one) that can be written.
    let staging = OutputDir::prepare(&args.out, &OUTPUTS)?;

    let start = Instant::now();
    let out: SweepOutput =
        pool.install(|| sweep::run(&setup, &cfg, &|done, total| progress.set(done, total)))?;
    progress.finish();
    let secs = start.elapsed().as_secs_f64();

    let written = write_outputs(&setup, &out, staging.path())?;
    let names: Vec<String> = written
        .iter()
        .filter_map(|p| p.file_name())
        .map(|n| n.to_string_lossy().into_owned())
        .collect();
    let removed = staging.commit(&names, &OUTPUTS)?;
    if let Some(note) = figure3_note(&cfg, removed.iter().any(|r| r.starts_with("figure3"))) {
        eprintln!("{note}");
    }

    print!("{}", out.results.table());
    println!();
    print!(
        "{}",
        legend(&setup, population_ce_is_infinite(&setup, &out.teacher))
    );
    let policies: usize = out.results.rows.iter().map(|r| r.subsets).sum();
    eprintln!(
        "apcd: reproduced {} on {} in {secs:.1} s ({}) -> {} ({})",
        count(policies, "policy", "policies"),
        count(setup.experiments, "experiment", "experiments"),
        count(pool.current_num_threads(), "thread", "threads"),
        args.out.display(),
        count(names.len(), "file", "files")
    );
    Ok(())
}
