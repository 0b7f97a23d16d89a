//! The sweep of docs/derivation.md §5: both methods × `σ²` × `N` × `P` subsets, each learned policy scored
//! by its mean action on the `M` experiments under the teacher's noise.
//!
//! Every task is deterministic (all randomness is drawn up front from the seed) and results
//! are collected in a fixed order, so the output is bit-for-bit the same for any number of
//! threads.

use std::sync::atomic::{AtomicU64, Ordering};

use std::sync::Arc;

use apcd::evaluation::{EvidenceCache, TuneParam, TuneSettings};
use apcd::linear::{
    natural, vanilla_component, ActionMode, LinearGaussianModel, MixturePolicy, Noise, PerColumn,
    PreparedComponent, Rollout, Simulator,
};
use apcd::lqr::{lqer, TrackingController};
use apcd::{Demonstrations, Steps};
use nalgebra::DVector;
use rayon::prelude::*;

use crate::figures::StudentFigure;
use crate::report::{certainty_equivalent, fmt_number, mean, Results, Row, TeacherSummary};
use crate::setup::PaperSetup;
use crate::subsets::draw_all_subsets;

/// What to sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepConfig {
    /// The seed of every random draw (experiment noise and subsets).
    pub seed: u64,
    /// The prior variances `σ²`.
    pub sigma2: Vec<f64>,
    /// The numbers of demonstrations `N`.
    pub n: Vec<usize>,
    /// At most this many subsets per `N` (the first ones drawn); `None` for the rule's `P`.
    pub max_subsets: Option<usize>,
    /// `σ²` and `N` of the policies shown in figure 3 (if both are in the sweep).
    pub highlight: (f64, usize),
    /// Whether to add the evidence-tuned rows (`"sigma2": "auto"`): for each subset the
    /// `σ²` maximising the evidence of its demonstrations (docs/derivation.md §8.3, with
    /// [`auto_tune_settings`]). Off in [`SweepConfig::full`] and [`SweepConfig::quick`] (so
    /// their other users get the rows they had); `apcd reproduce` turns it on unless given
    /// `--no-auto`.
    pub auto: bool,
}

impl SweepConfig {
    /// The full sweep of docs/derivation.md §5: `σ² ∈ {10⁰, …, 10⁶}`, `N ∈ {1, 2, 3, 5, 10, 20, 50}`.
    pub fn full(seed: u64) -> Self {
        Self {
            seed,
            sigma2: (0..=6).map(|e| 10f64.powi(e)).collect(),
            n: vec![1, 2, 3, 5, 10, 20, 50],
            max_subsets: None,
            highlight: (1e4, 3),
            auto: false,
        }
    }

    /// The quick sweep: `σ² ∈ {10², 10⁴}`, `N ∈ {1, 3, 10}`, at most 4 subsets each.
    pub fn quick(seed: u64) -> Self {
        Self {
            seed,
            sigma2: vec![1e2, 1e4],
            n: vec![1, 3, 10],
            max_subsets: Some(4),
            highlight: (1e4, 3),
            auto: false,
        }
    }
}

/// Errors of the experiment.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// A library error (a model that does not validate, a recursion that fails).
    #[error("{context}: {source}")]
    Library {
        /// Where it happened.
        context: String,
        /// The library's error.
        source: apcd::Error,
    },
    /// A configuration that cannot be run.
    #[error("invalid configuration: {0}")]
    Config(String),
}

fn lib<T>(context: impl FnOnce() -> String, r: apcd::Result<T>) -> Result<T, ExperimentError> {
    r.map_err(|source| ExperimentError::Library {
        context: context(),
        source,
    })
}

/// Everything the sweep produced.
#[derive(Debug, Clone)]
pub struct SweepOutput {
    /// The LQER teacher.
    pub teacher: TrackingController,
    /// The teacher's rollouts on the `M` experiments.
    pub teacher_rollout: Rollout,
    /// The teacher's cost per experiment.
    pub teacher_costs: Vec<f64>,
    /// The subsets used for each `N` (experiment indices).
    pub subsets: Vec<(usize, Vec<Vec<usize>>)>,
    /// The summary rows.
    pub results: Results,
    /// Figure 3's data: for each method, the first subset at the highlighted `(σ², N)`.
    pub highlight: Vec<StudentFigure>,
}

/// Per-experiment costs and positions of one policy.
type Detail = (Vec<f64>, Vec<Vec<[f64; 2]>>);

/// One learned policy's score.
struct Score {
    ratio: f64,
    ce_ratio: f64,
    /// Kept for the highlighted policies only.
    detail: Option<Detail>,
}

/// The positions `(p_x, p_y)` of every run of a rollout.
pub fn positions(rollout: &Rollout) -> Vec<Vec<[f64; 2]>> {
    (0..rollout.shape().runs)
        .map(|r| {
            let s = rollout.run_states(r);
            (0..s.ncols()).map(|t| [s[(0, t)], s[(1, t)]]).collect()
        })
        .collect()
}

/// The recorded features of every run of a rollout.
pub fn features(rollout: &Rollout) -> Vec<Vec<[f64; 2]>> {
    (0..rollout.shape().runs)
        .map(|r| {
            let z = rollout.run_features(r);
            (0..z.ncols()).map(|t| [z[(0, t)], z[(1, t)]]).collect()
        })
        .collect()
}

/// Scores policies on the shared experiments.
struct Evaluator<'a> {
    setup: &'a PaperSetup,
    sim: Simulator,
    noise: Noise,
    reference: Steps<DVector<f64>>,
    teacher_mean: f64,
    teacher_ce: f64,
}

impl Evaluator<'_> {
    /// The policy's mean-action costs on the experiments; with `keep` also the positions
    /// of its runs (from a full rollout into `rollout`), else from the costs-only
    /// simulation ([`Simulator::tracking_costs`]: the same costs, without the features).
    fn score<P: apcd::linear::BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        rollout: &mut Rollout,
        keep: bool,
    ) -> apcd::Result<Score> {
        let (wx, wu) = (&self.setup.state_weight, &self.setup.action_weight);
        let (costs, detail) = if keep {
            self.sim
                .run_into(policy, &self.noise, ActionMode::Mean, rollout)?;
            let costs = apcd::linear::tracking_costs(rollout, wx, wu, &self.reference)?;
            (costs.clone(), Some((costs, positions(rollout))))
        } else {
            let costs = self.sim.tracking_costs(
                policy,
                &self.noise,
                ActionMode::Mean,
                wx,
                wu,
                &self.reference,
            )?;
            (costs, None)
        };
        let ratio = mean(&costs) / self.teacher_mean;
        let ce_ratio = certainty_equivalent(&costs, self.setup.risk) / self.teacher_ce;
        Ok(Score {
            ratio,
            ce_ratio,
            detail,
        })
    }
}

/// The most memory [`SweepConfig::check`] lets the sweep's experiments take (8 GiB): their
/// noise, the teacher's rollout and figure data, and one working rollout per thread. It
/// lives with the other count limits in [`apcd_formats::limits`].
pub use apcd_formats::limits::MAX_EXPERIMENT_BYTES;

impl SweepConfig {
    /// Checks that the sweep can run on `setup` (the one place these checks live; the
    /// `apcd reproduce` command relies on them): at least 2 experiments with at least one
    /// providing demonstrations, and few enough that their noise and rollouts fit in
    /// [`MAX_EXPERIMENT_BYTES`] with the current rayon pool's threads
    /// ([`PaperSetup::bytes_per_experiment`]); some `σ²` and `N`, each listed once; every
    /// `N` in `1..=demo_pool`; every `σ²` a positive number whose inverse (the prior
    /// precision) is finite; at least one subset per `N`.
    ///
    /// # Errors
    /// [`ExperimentError::Config`] naming the first offending value.
    pub fn check(&self, setup: &PaperSetup) -> Result<(), ExperimentError> {
        self.check_for_threads(setup, rayon::current_num_threads())
    }

    /// [`SweepConfig::check`] for a sweep that will run on `threads` worker threads (the
    /// memory estimate counts one working rollout per thread), for callers that check
    /// before their thread pool exists (the Python bindings' task lists: pass the threads
    /// that will run the tasks, 1 for one task at a time). The one place the sweep's
    /// configuration is validated.
    ///
    /// # Errors
    /// [`ExperimentError::Config`] naming the first offending value.
    pub fn check_for_threads(
        &self,
        setup: &PaperSetup,
        threads: usize,
    ) -> Result<(), ExperimentError> {
        let bad = |msg: String| Err(ExperimentError::Config(msg));
        let m = setup.experiments;
        if m < setup.demo_pool || setup.demo_pool == 0 {
            return bad(format!(
                "{m} experiments cannot provide {} demonstrations (at least 2 experiments, half of them demonstrations)",
                setup.demo_pool
            ));
        }
        let threads = threads.max(1);
        let per = setup.bytes_per_experiment(threads);
        if (m as u64)
            .checked_mul(per)
            .is_none_or(|b| b > MAX_EXPERIMENT_BYTES)
        {
            let gib = m as f64 * per as f64 / (1u64 << 30) as f64;
            return bad(format!(
                "{m} experiments would need about {} GiB of memory for their noise and rollouts; at most {} experiments fit in {} GiB with {threads} worker thread{}",
                fmt_number(if gib >= 10.0 { gib.round() } else { (gib * 10.0).round() / 10.0 }),
                MAX_EXPERIMENT_BYTES / per,
                MAX_EXPERIMENT_BYTES >> 30,
                if threads == 1 { "" } else { "s" }
            ));
        }
        if self.sigma2.is_empty() || self.n.is_empty() {
            return bad("no σ² or no N to sweep".into());
        }
        if let Some(&n) = self.n.iter().find(|&&n| n == 0 || n > setup.demo_pool) {
            return bad(format!(
                "N = {n} is not in 1..={pool}: only the first {pool} of the {m} experiments provide demonstrations",
                pool = setup.demo_pool
            ));
        }
        if let Some(&s) = self.sigma2.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return bad(format!("σ² = {} is not a positive number", fmt_number(s)));
        }
        if let Some(&s) = self.sigma2.iter().find(|s| !(1.0 / **s).is_finite()) {
            return bad(format!(
                "σ² = {} is too small: the prior precision 1/σ² overflows",
                fmt_number(s)
            ));
        }
        if let Some(n) = first_repeated(&self.n) {
            return bad(format!(
                "N = {n} is listed twice (each N is one row per method and σ²; give each once)"
            ));
        }
        if let Some(s) = first_repeated(&self.sigma2) {
            return bad(format!(
                "σ² = {} is listed twice (each σ² is one row per method and N; give each once)",
                fmt_number(s)
            ));
        }
        if self.max_subsets == Some(0) {
            return bad("at most 0 subsets per N (max-subsets must be at least 1)".into());
        }
        Ok(())
    }
}

/// The first value that occurs again later in `xs` (by `==`).
pub(crate) fn first_repeated<T: PartialEq + Copy>(xs: &[T]) -> Option<T> {
    xs.iter()
        .enumerate()
        .find(|(i, x)| xs[i + 1..].contains(x))
        .map(|(_, &x)| x)
}

/// The teacher, its rollouts on the shared experiments and the demonstration pool.
struct Experiments<'a> {
    teacher: TrackingController,
    teacher_rollout: Rollout,
    teacher_costs: Vec<f64>,
    teacher_summary: TeacherSummary,
    demos: Demonstrations,
    eval: Evaluator<'a>,
}

/// The LQER teacher (docs/derivation.md §4), its mean-action rollouts on the `M`
/// experiments drawn from `seed`, their costs, and the first `demo_pool` experiments'
/// features as the demonstrations (§5).
fn prepare_experiments(setup: &PaperSetup, seed: u64) -> Result<Experiments<'_>, ExperimentError> {
    let teacher = lib(|| "LQER teacher".into(), lqer(&setup.teacher_problem()))?;
    let base = lib(|| "student model".into(), setup.student_model(1.0))?;
    let sim = Simulator::new(&base);
    let noise = Noise::for_model(&base, setup.experiments, seed);
    let reference = Steps::PerStep(setup.reference());
    let mut teacher_rollout = Rollout::new();
    lib(
        || "teacher rollout".into(),
        sim.run_into(
            &PerColumn(&teacher),
            &noise,
            ActionMode::Mean,
            &mut teacher_rollout,
        ),
    )?;
    let teacher_costs = lib(
        || "teacher cost".into(),
        apcd::linear::tracking_costs(
            &teacher_rollout,
            &setup.state_weight,
            &setup.action_weight,
            &reference,
        ),
    )?;
    let teacher_summary = TeacherSummary {
        mean_cost: mean(&teacher_costs),
        certainty_equivalent: certainty_equivalent(&teacher_costs, setup.risk),
    };
    let pool: Vec<usize> = (0..setup.demo_pool).collect();
    let demos = lib(
        || "demonstrations".into(),
        teacher_rollout.feature_demonstrations(&pool),
    )?;
    let eval = Evaluator {
        setup,
        sim,
        noise,
        reference,
        teacher_mean: teacher_summary.mean_cost,
        teacher_ce: teacher_summary.certainty_equivalent,
    };
    Ok(Experiments {
        teacher,
        teacher_rollout,
        teacher_costs,
        teacher_summary,
        demos,
        eval,
    })
}

/// One learning task: `(N, subset index, subset)`.
type Job<'a> = (usize, usize, &'a Vec<usize>);

/// The N-APCD of every subset at one `σ²`, scored.
fn score_natural(
    exp: &Experiments<'_>,
    model: &LinearGaussianModel,
    sigma2: f64,
    jobs: &[Job<'_>],
    keep: &(dyn Fn(usize, usize) -> bool + Sync),
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<Score>, ExperimentError> {
    jobs.par_iter()
        .map_init(Rollout::new, |rollout, &(n, i, s)| {
            let ctx = || format!("N-APCD, σ² = {}, N = {n}, subset {i}", fmt_number(sigma2));
            let d = lib(ctx, exp.demos.select(s))?;
            let sol = lib(ctx, natural(model, &d))?;
            let score = lib(ctx, exp.eval.score(&sol.policy, rollout, keep(n, i)));
            tick();
            score
        })
        .collect()
}

/// The V-APCD component of every used sequence at one `σ²` (a component depends only on
/// its sequence and `σ²`), prepared for mixing once and shared by every subset.
fn prepare_components(
    exp: &Experiments<'_>,
    model: &LinearGaussianModel,
    sigma2: f64,
    used: &[usize],
) -> Result<Vec<Arc<PreparedComponent>>, ExperimentError> {
    used.par_iter()
        .map(|&seq| {
            lib(
                || format!("V-APCD component {seq}, σ² = {}", fmt_number(sigma2)),
                vanilla_component(model, &exp.demos, seq),
            )
            .map(|c| Arc::new(PreparedComponent::new(c)))
        })
        .collect()
}

/// The V-APCD mixture of every subset at one `σ²`, scored.
#[allow(clippy::too_many_arguments)]
fn score_vanilla(
    exp: &Experiments<'_>,
    comps: &[Arc<PreparedComponent>],
    used: &[usize],
    sigma2: f64,
    jobs: &[Job<'_>],
    keep: &(dyn Fn(usize, usize) -> bool + Sync),
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<Score>, ExperimentError> {
    let index_of = |seq: usize| used.binary_search(&seq).expect("sequence is used");
    jobs.par_iter()
        .map_init(Rollout::new, |rollout, &(n, i, s)| {
            let mixture = MixturePolicy::from_prepared(
                s.iter().map(|&seq| comps[index_of(seq)].clone()).collect(),
            );
            let score = lib(
                || format!("V-APCD, σ² = {}, N = {n}, subset {i}", fmt_number(sigma2)),
                exp.eval.score(&mixture, rollout, keep(n, i)),
            );
            tick();
            score
        })
        .collect()
}

/// Appends one summary row per `N` (and figure 3's data for the highlighted cell) for one
/// method at one `σ²`.
#[allow(clippy::too_many_arguments)]
fn collect_rows(
    setup: &PaperSetup,
    exp: &Experiments<'_>,
    subsets: &[(usize, Vec<Vec<usize>>)],
    method: &str,
    sigma2: f64,
    scores: &[Score],
    rows: &mut Vec<Row>,
    highlight: &mut Vec<StudentFigure>,
) {
    let mut k = 0;
    for (n, ss) in subsets {
        let cell = &scores[k..k + ss.len()];
        k += ss.len();
        let ratios: Vec<f64> = cell.iter().map(|s| s.ratio).collect();
        let ce: Vec<f64> = cell.iter().map(|s| s.ce_ratio).collect();
        rows.push(Row::new(method, sigma2, *n, &ratios, &ce));
        if let Some((costs, paths)) = &cell[0].detail {
            highlight.push(StudentFigure {
                method: method.to_string(),
                sigma2,
                demos: ss[0].clone(),
                reference: setup.reference(),
                paths: paths.clone(),
                student_costs: costs.clone(),
                teacher_costs: exp.teacher_costs.clone(),
            });
        }
    }
}

/// The search of the evidence-tuned rows: a grid of step 0.5 in `log10 σ²` over
/// `[10⁰, 10⁸]` (the sweep's `σ²` range and two decades beyond; the evidence of the
/// paper's demonstrations peaks near `10⁴`), then golden-section refinement to `10⁻³` in
/// `log10 σ²` (0.23 % in `σ²`). Narrower and coarser than `apcd tune`'s default, since it
/// runs for every subset: about 30 evidence evaluations instead of 50.
pub fn auto_tune_settings() -> TuneSettings {
    TuneSettings {
        grid_step: 0.5,
        tolerance: 1e-3,
        sweeps: 1,
        ranges: vec![(TuneParam::Sigma2, 0.0, 8.0)],
    }
}

/// The `σ²` maximising the exact evidence `Σ_n log p(Z^n)` of each subset's
/// demonstrations in the student model (docs/derivation.md §8.3; the search of
/// [`apcd::evaluation::tune`] with [`auto_tune_settings`]), one value per job in job order.
/// Each subset is tuned once and the value shared by both methods.
///
/// The demonstrations are independent under the prior, so a subset's evidence is the sum
/// of its members' `log p(Z^n)`: an [`EvidenceCache`] computes each demonstration's at
/// each candidate `σ²` once and every subset sums them (the same values in the same order
/// as tuning the selected demonstrations, so the same `σ²`). The search's start and grid
/// are the same for every subset and are computed first for all `used` demonstrations.
fn tune_subsets(
    setup: &PaperSetup,
    exp: &Experiments<'_>,
    jobs: &[Job<'_>],
    used: &[usize],
    tick: &(dyn Fn() + Sync),
) -> Result<Vec<f64>, ExperimentError> {
    let base = lib(|| "student model".into(), setup.student_model(1.0))?;
    let settings = auto_tune_settings();
    let cache = lib(
        || "tuning σ²".into(),
        EvidenceCache::new(&base, &exp.demos, &[TuneParam::Sigma2]),
    )?;
    cache
        .grid_points(&settings)
        .par_iter()
        .for_each(|x| cache.prefetch(x, used));
    jobs.par_iter()
        .map(|&(n, i, s)| {
            let ctx = || format!("tuning σ², N = {n}, subset {i}");
            let t = lib(ctx, cache.tune(s, &settings))?;
            tick();
            // σ² is flat only if the demonstrations say nothing about the actions.
            t.values.first().map(|v| v.1).ok_or_else(|| {
                ExperimentError::Config(format!("{}: the evidence does not depend on σ²", ctx()))
            })
        })
        .collect()
}

/// The N-APCD and the V-APCD of every subset, each learned at that subset's tuned `σ²`
/// (`tuned[k]` for job `k`) and scored: `(natural, vanilla)` scores in job order. The
/// V-APCD components cannot be shared across subsets here (they depend on `σ²`).
fn score_auto(
    setup: &PaperSetup,
    exp: &Experiments<'_>,
    jobs: &[Job<'_>],
    tuned: &[f64],
    tick: &(dyn Fn() + Sync),
) -> Result<(Vec<Score>, Vec<Score>), ExperimentError> {
    let pairs: Vec<(Score, Score)> = jobs
        .par_iter()
        .zip(tuned)
        .map_init(Rollout::new, |rollout, (&(n, i, s), &sigma2)| {
            let ctx = |m: &str| format!("{m}, σ² = auto ({sigma2}), N = {n}, subset {i}");
            let model = lib(|| ctx("student model"), setup.student_model(sigma2))?;
            let d = lib(|| ctx("N-APCD"), exp.demos.select(s))?;
            let sol = lib(|| ctx("N-APCD"), natural(&model, &d))?;
            let nat = lib(
                || ctx("N-APCD"),
                exp.eval.score(&sol.policy, rollout, false),
            )?;
            tick();
            let comps = s
                .iter()
                .map(|&seq| {
                    lib(
                        || ctx(&format!("V-APCD component {seq}")),
                        vanilla_component(&model, &exp.demos, seq),
                    )
                    .map(|c| Arc::new(PreparedComponent::new(c)))
                })
                .collect::<Result<Vec<_>, _>>()?;
            let mixture = MixturePolicy::from_prepared(comps);
            let van = lib(|| ctx("V-APCD"), exp.eval.score(&mixture, rollout, false))?;
            tick();
            Ok((nat, van))
        })
        .collect::<Result<_, ExperimentError>>()?;
    Ok(pairs.into_iter().unzip())
}

/// Appends one evidence-tuned row (`"sigma2": "auto"`) per `N` for one method.
fn collect_auto_rows(
    subsets: &[(usize, Vec<Vec<usize>>)],
    method: &str,
    tuned: &[f64],
    scores: &[Score],
    rows: &mut Vec<Row>,
) {
    let mut k = 0;
    for (n, ss) in subsets {
        let range = k..k + ss.len();
        k += ss.len();
        let ratios: Vec<f64> = scores[range.clone()].iter().map(|s| s.ratio).collect();
        let ce: Vec<f64> = scores[range.clone()].iter().map(|s| s.ce_ratio).collect();
        rows.push(Row::auto(method, &tuned[range], *n, &ratios, &ce));
    }
}

/// Runs the sweep on the current rayon thread pool. `progress(done, total)` is called as
/// policies are scored (from worker threads).
///
/// Steps: [`SweepConfig::check`], the teacher and experiments, the subsets per `N`, then
/// per `σ²` the N-APCD of every subset, the V-APCD components once, the mixtures of every
/// subset, and the summary rows; then (if [`SweepConfig::auto`]) `σ²` tuned on every
/// subset, both methods learned there, and one `"sigma2": "auto"` row per method and `N`
/// after that method's other rows.
///
/// # Errors
/// A model or recursion failure (naming `σ²` and the subset), or an unusable configuration.
pub fn run(
    setup: &PaperSetup,
    cfg: &SweepConfig,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<SweepOutput, ExperimentError> {
    cfg.check(setup)?;
    let exp = prepare_experiments(setup, cfg.seed)?;
    let subsets = draw_all_subsets(setup.demo_pool, &cfg.n, cfg.seed, cfg.max_subsets);
    let per_sigma: u64 = subsets.iter().map(|(_, s)| s.len() as u64).sum();
    let total = 2 * per_sigma * cfg.sigma2.len() as u64 + if cfg.auto { 3 * per_sigma } else { 0 };
    let done = AtomicU64::new(0);
    let tick = || progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
    let used: Vec<usize> = {
        let mut u: Vec<usize> = subsets
            .iter()
            .flat_map(|(_, s)| s.iter().flatten().copied())
            .collect();
        u.sort_unstable();
        u.dedup();
        u
    };
    let jobs: Vec<Job<'_>> = subsets
        .iter()
        .flat_map(|(n, ss)| ss.iter().enumerate().map(move |(i, s)| (*n, i, s)))
        .collect();

    let mut natural_rows = Vec::new();
    let mut vanilla_rows = Vec::new();
    let mut highlight = Vec::new();
    for &sigma2 in &cfg.sigma2 {
        let model = lib(
            || format!("student model, σ² = {}", fmt_number(sigma2)),
            setup.student_model(sigma2),
        )?;
        let keep = |n: usize, i: usize| i == 0 && (sigma2, n) == cfg.highlight;
        let nat = score_natural(&exp, &model, sigma2, &jobs, &keep, &tick)?;
        let comps = prepare_components(&exp, &model, sigma2, &used)?;
        let van = score_vanilla(&exp, &comps, &used, sigma2, &jobs, &keep, &tick)?;
        for (method, scores, rows) in [
            ("vanilla", &van, &mut vanilla_rows),
            ("natural", &nat, &mut natural_rows),
        ] {
            collect_rows(
                setup,
                &exp,
                &subsets,
                method,
                sigma2,
                scores,
                rows,
                &mut highlight,
            );
        }
    }
    if cfg.auto {
        let tuned = tune_subsets(setup, &exp, &jobs, &used, &tick)?;
        let (nat, van) = score_auto(setup, &exp, &jobs, &tuned, &tick)?;
        collect_auto_rows(&subsets, "natural", &tuned, &nat, &mut natural_rows);
        collect_auto_rows(&subsets, "vanilla", &tuned, &van, &mut vanilla_rows);
    }
    let mut rows = natural_rows;
    rows.extend(vanilla_rows);
    Ok(SweepOutput {
        teacher: exp.teacher,
        teacher_rollout: exp.teacher_rollout,
        teacher_costs: exp.teacher_costs,
        subsets,
        results: Results {
            teacher: exp.teacher_summary,
            rows,
        },
        highlight,
    })
}

#[cfg(test)]
mod tests {
    use super::SweepConfig;
    use crate::setup::PaperSetup;

    /// The checks callers without a thread pool use (the Python task lists) refuse what
    /// `apcd reproduce` refuses, before anything is allocated.
    #[test]
    fn the_shared_check_refuses_huge_counts_and_repeated_values() {
        let cfg = SweepConfig::quick(1);
        let huge = PaperSetup::with_experiments(1_000_000_000);
        let e = cfg.check_for_threads(&huge, 1).unwrap_err().to_string();
        assert!(
            e.contains("1000000000 experiments would need about") && e.contains("at most"),
            "{e}"
        );
        let e = cfg
            .check_for_threads(&PaperSetup::with_experiments(1), 1)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("1 experiments cannot provide 0 demonstrations"),
            "{e}"
        );
        let mut twice = cfg.clone();
        twice.sigma2 = vec![1e2, 1e4, 1e2];
        let e = twice
            .check_for_threads(&PaperSetup::default(), 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("listed twice"), "{e}");
        assert!(cfg
            .check_for_threads(&PaperSetup::with_experiments(20), 4)
            .is_ok());
    }
}
