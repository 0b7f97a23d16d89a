//! `apcd reproduce`: the paper's experiment end to end (docs/derivation.md §4–5).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use apcd_experiment::figures::{figure2, figure3, figure4, SweepFigure, TeacherFigure};
use apcd_experiment::setup::PaperSetup;
use apcd_experiment::sweep::{self, features, positions, SweepConfig, SweepOutput};
use apcd_formats::write_atomic;
use serde::Serialize;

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
3 and 4 as PNG and SVG; prints a summary table. The default is the full sweep
(sigma2 = 1e0..1e6, N = 1,2,3,5,10,20,50); --quick runs sigma2 = 1e2,1e4, N = 1,3,10 with at
most 4 subsets each. Results are identical for any --threads and for the same --seed.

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
    /// Prior variances, comma-separated (e.g. 1e2,1e4).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub sigma2: Option<Vec<f64>>,
    /// Numbers of demonstrations, comma-separated (e.g. 1,3,10).
    #[arg(long, value_delimiter = ',', value_name = "LIST")]
    pub n: Option<Vec<usize>>,
    /// At most K subsets per N.
    #[arg(long, value_name = "K")]
    pub max_subsets: Option<usize>,
    /// Number of experiments M (the first M/2 provide demonstrations).
    #[arg(long, value_name = "M")]
    pub experiments: Option<usize>,
    /// Leave out the evidence-tuned rows (sigma2 = auto).
    #[arg(long)]
    pub no_auto: bool,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "K")]
    pub threads: Option<usize>,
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
    cfg.auto = !args.no_auto;
    let mut setup = PaperSetup::default();
    if let Some(m) = args.experiments {
        setup.experiments = m;
        setup.demo_pool = m / 2;
    }
    cfg.check(&setup)?;
    if args.threads == Some(0) {
        bail!("--threads must be at least 1");
    }
    Ok((setup, cfg))
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    if args.experiment == Experiment::Arm {
        return crate::arm::run(args);
    }
    let (setup, cfg) = config(args)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create the output directory", args.out.display()))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads.unwrap_or(0))
        .build()
        .context("cannot start the worker threads")?;
    let bar = std::io::stderr().is_terminal().then(|| {
        let b = indicatif::ProgressBar::new(0);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} policies ({eta} left)",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        b
    });
    let start = Instant::now();
    let progress = |done: u64, total: u64| {
        if let Some(b) = &bar {
            b.set_length(total);
            b.set_position(done);
        }
    };
    let out: SweepOutput = pool.install(|| sweep::run(&setup, &cfg, &progress))?;
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    let secs = start.elapsed().as_secs_f64();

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
    written.push(write(&args.out, "teacher.json", &json_of(&teacher)?)?);
    written.push(write(&args.out, "results.json", &json_of(&out.results)?)?);
    written.push(write(
        &args.out,
        "results.csv",
        out.results.to_csv().as_bytes(),
    )?);
    let fig2 = TeacherFigure {
        dt: setup.dt,
        gains: out.teacher.gains.clone(),
        offsets: out.teacher.offsets.clone(),
        reference: setup.reference(),
        paths: positions(&out.teacher_rollout),
        features: features(&out.teacher_rollout),
    };
    written.extend(figure2(&fig2, &args.out)?);
    if !out.highlight.is_empty() {
        written.extend(figure3(&out.highlight, &args.out)?);
    }
    written.extend(figure4(
        &SweepFigure {
            rows: out.results.rows.clone(),
        },
        1.0,
        &args.out,
    )?);

    print!("{}", out.results.table());
    let policies: usize = out.results.rows.iter().map(|r| r.subsets).sum();
    eprintln!(
        "apcd: reproduced {} policies on {} experiments in {secs:.1} s ({} threads) -> {} ({} files)",
        policies,
        setup.experiments,
        pool.current_num_threads(),
        args.out.display(),
        written.len()
    );
    Ok(())
}
