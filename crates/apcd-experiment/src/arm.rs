//! The arm experiment (docs/nonlinear.md §9.8): the paper's experiment (docs/derivation.md
//! §5) for a 2-link planar arm. An iLQR teacher in joint space (docs/nonlinear.md §9.7)
//! makes the hand trace a circle under process noise; its noisy hand positions on the
//! first experiments are the demonstrations; both nonlinear APCDs (docs/nonlinear.md
//! §9.3–§9.4) learn the controller back from subsets of `N` of them for every prior
//! variance `σ²`, and each learned policy acts by its mean action on all experiments
//! under the teacher's own noise (common random numbers, [`apcd::nonlinear::simulate`]);
//! the score is its mean cost over the teacher's, on the teacher's own cost.
//!
//! Every random draw comes from the seed up front and the results are collected in a
//! fixed job order, so the output is bit-for-bit the same for any number of threads.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use apcd::linear::{
    self as exact, ActionMode, BatchPolicy, InitialState, LinearGaussianModel, MixturePolicy,
    Noise, PreparedComponent, Prior, Rollout,
};
use apcd::nonlinear::{
    self, ilqr, IlqrSolution, IterationOptions, NonlinearModel, NonlinearParams, PlanarArm,
    TrackingCost,
};
use apcd::{Demonstrations, Error as LibError, Steps};
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::report::fmt_number;
use crate::report::{mean, sample_std};
use crate::subsets::draw_all_subsets;
use crate::sweep::{first_repeated, ExperimentError};
use apcd_formats::limits::MAX_EXPERIMENT_BYTES;

fn lib<T>(context: impl FnOnce() -> String, r: apcd::Result<T>) -> Result<T, ExperimentError> {
    r.map_err(|source| ExperimentError::Library {
        context: context(),
        source,
    })
}

/// Every number of the arm experiment; [`Default`] is the experiment's set-up.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSetup {
    /// Link lengths (m).
    pub links: [f64; 2],
    /// Sample period `Δt` (s).
    pub dt: f64,
    /// `T`, the number of transitions (`T·Δt` = 2 s).
    pub horizon: usize,
    /// The centre of the circle the hand traces (m).
    pub centre: [f64; 2],
    /// Its radius (m); the hand goes round once counter-clockwise in `T·Δt`, from the
    /// rightmost point.
    pub radius: f64,
    /// Process-noise variances per step of `q` and of `q̇` (`Q = diag`).
    pub process_var: [f64; 2],
    /// Initial-state variances of `q` and `q̇` about the path's start (`P_0 = diag`).
    pub initial_var: [f64; 2],
    /// The hand-position measurement variance (`R = r·I`; 1 cm standard deviation).
    pub feature_var: f64,
    /// The teacher's hand weight `W_z = w_z I`.
    pub hand_weight: f64,
    /// The teacher's action weight `W_u = w_u I`.
    pub action_weight: f64,
    /// `M`, the number of experiments.
    pub experiments: usize,
    /// How many of the first experiments provide demonstrations.
    pub demo_pool: usize,
}

impl Default for ArmSetup {
    fn default() -> Self {
        Self {
            links: [1.0, 0.8],
            dt: 0.01,
            horizon: 200,
            centre: [1.0, 1.0],
            radius: 0.25,
            process_var: [1e-8, 1e-4],
            initial_var: [1e-4, 1e-3],
            feature_var: 1e-4,
            hand_weight: 1e4,
            action_weight: 1.0,
            experiments: 40,
            demo_pool: 20,
        }
    }
}

impl ArmSetup {
    /// The arm (base at the origin).
    pub fn arm(&self) -> apcd::Result<PlanarArm> {
        PlanarArm::new(self.links.to_vec(), [0.0, 0.0], self.dt)
    }

    /// The point of the circle at time `s` (s).
    fn circle(&self, s: f64) -> [f64; 2] {
        let phase = 2.0 * std::f64::consts::PI * s / (self.horizon as f64 * self.dt);
        [
            self.centre[0] + self.radius * phase.cos(),
            self.centre[1] + self.radius * phase.sin(),
        ]
    }

    /// The reference `r_t`: the circle at `s = tΔt`, `t = 0..=T`.
    pub fn reference(&self) -> Vec<DVector<f64>> {
        (0..=self.horizon)
            .map(|t| DVector::from_row_slice(&self.circle(t as f64 * self.dt)))
            .collect()
    }

    /// Inverse kinematics (elbow down, `q_2 ≤ 0`) of a reachable hand position.
    pub fn inverse_kinematics(&self, p: [f64; 2]) -> [f64; 2] {
        let [l1, l2] = self.links;
        let c2 = (p[0] * p[0] + p[1] * p[1] - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        let q2 = -c2.clamp(-1.0, 1.0).acos();
        let q1 = p[1].atan2(p[0]) - (l2 * q2.sin()).atan2(l1 + l2 * q2.cos());
        [q1, q2]
    }

    /// `(q, q̇, q̈)` of the joint path under the circle at time `s` (derivatives by central
    /// differences of the inverse kinematics).
    fn joint_path(&self, s: f64) -> ([f64; 2], [f64; 2], [f64; 2]) {
        let h = 1e-4;
        let q = |s: f64| self.inverse_kinematics(self.circle(s));
        let (a, b, c) = (q(s - h), q(s), q(s + h));
        let d = |i: usize| (c[i] - a[i]) / (2.0 * h);
        let dd = |i: usize| (c[i] - 2.0 * b[i] + a[i]) / (h * h);
        (b, [d(0), d(1)], [dd(0), dd(1)])
    }

    /// `m_0`: the joint state under the start of the circle, moving along it.
    pub fn initial_mean(&self) -> DVector<f64> {
        let (q, dq, _) = self.joint_path(0.0);
        DVector::from_vec(vec![q[0], q[1], dq[0], dq[1]])
    }

    /// The joint accelerations of the inverse-kinematics path: the teacher's first guess.
    pub fn path_accelerations(&self) -> Vec<DVector<f64>> {
        (0..=self.horizon)
            .map(|t| DVector::from_row_slice(&self.joint_path(t as f64 * self.dt).2))
            .collect()
    }

    fn diag(v: [f64; 2]) -> DMatrix<f64> {
        DMatrix::from_diagonal(&DVector::from_vec(vec![v[0], v[0], v[1], v[1]]))
    }

    /// The model for prior variance `σ²`: the true arm, `Q`, `R` and `x_0`, features the
    /// hand position, prior `ρ = N(0, σ² I)` (`K = 0`, `k = 0`), as in docs/derivation.md §5.
    pub fn student_model(&self, sigma2: f64) -> apcd::Result<NonlinearModel> {
        NonlinearModel::new(NonlinearParams {
            horizon: self.horizon,
            functions: Arc::new(self.arm()?),
            initial: InitialState {
                mean: self.initial_mean(),
                cov: Self::diag(self.initial_var),
            },
            process_cov: Steps::Constant(Self::diag(self.process_var)),
            prior: Prior {
                gain: Steps::Constant(DMatrix::zeros(2, 4)),
                offset: Steps::Constant(DVector::zeros(2)),
                cov: Steps::Constant(DMatrix::identity(2, 2) * sigma2),
            },
            feature_cov: Steps::Constant(DMatrix::identity(2, 2) * self.feature_var),
        })
    }

    /// The teacher's cost: the hand along the circle, `W_z = w_z I`, `W_u = w_u I`.
    pub fn cost(&self) -> apcd::Result<TrackingCost> {
        TrackingCost::new(
            self.reference(),
            DMatrix::identity(2, 2) * self.hand_weight,
            DMatrix::identity(2, 2) * self.action_weight,
        )
    }
}

/// What to sweep.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmConfig {
    /// The seed of every random draw (experiment noise and subsets).
    pub seed: u64,
    /// The prior variances `σ²`.
    pub sigma2: Vec<f64>,
    /// The numbers of demonstrations `N`.
    pub n: Vec<usize>,
    /// At most this many subsets per `N` (the first ones drawn); `None` for the rule's
    /// `P` (docs/derivation.md §5).
    pub max_subsets: Option<usize>,
    /// `σ²` and `N` of the students whose hand paths are kept for the figure.
    pub highlight: (f64, usize),
    /// The iteration options of both APCDs.
    pub options: IterationOptions,
}

impl ArmConfig {
    /// The default run: `σ² ∈ {10⁻¹, …, 10⁵}`, `N ∈ {1, 3, 10, 20}`, at most 5 subsets
    /// per `N`, iteration limit 400.
    pub fn default_run(seed: u64) -> Self {
        Self {
            seed,
            sigma2: (-1..=5).map(|e| 10f64.powi(e)).collect(),
            n: vec![1, 3, 10, 20],
            max_subsets: Some(5),
            highlight: (1e2, 3),
            options: IterationOptions {
                max_iterations: 400,
                ..IterationOptions::default()
            },
        }
    }

    /// The quick run (for tests): `σ² ∈ {10, 10³}`, `N ∈ {1, 3}`, at most 2 subsets, on
    /// [`ArmSetup::quick`].
    pub fn quick(seed: u64) -> Self {
        Self {
            sigma2: vec![1e1, 1e3],
            n: vec![1, 3],
            max_subsets: Some(2),
            highlight: (1e3, 3),
            ..Self::default_run(seed)
        }
    }

    /// Checks that the sweep can run on `setup`: at least one demonstration experiment,
    /// some `σ²` (positive numbers) and `N` (in `1..=demo_pool`), at least one subset.
    ///
    /// # Errors
    /// [`ExperimentError::Config`] naming the first offending value.
    pub fn check(&self, setup: &ArmSetup) -> Result<(), ExperimentError> {
        let bad = |msg: String| Err(ExperimentError::Config(msg));
        if setup.demo_pool == 0 || setup.experiments < setup.demo_pool {
            return bad(format!(
                "{} experiments cannot provide {} demonstrations (at least 2 experiments, half of them demonstrations)",
                setup.experiments, setup.demo_pool
            ));
        }
        let m = setup.experiments;
        let threads = rayon::current_num_threads();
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
                "N = {n} is not in 1..={} (the demonstration experiments)",
                setup.demo_pool
            ));
        }
        if let Some(&s) = self.sigma2.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return bad(format!("σ² = {} is not a positive number", fmt_number(s)));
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

impl ArmSetup {
    /// What one experiment takes in memory, in bytes, with `threads` worker threads: its
    /// noise (initial state, `T` process, `T + 1` action and measurement draws), the
    /// teacher's rollout (states, actions, features at `T + 1` steps, kept for scoring and
    /// the figure) and one working rollout per thread.
    pub fn bytes_per_experiment(&self, threads: usize) -> u64 {
        let (n, m, p) = (4u64, 2u64, 2u64);
        let steps = self.horizon as u64 + 1;
        let noise = n + (steps - 1) * n + steps * (m + p);
        let rollout = steps * (n + m + p);
        8 * (noise + rollout * (1 + threads.max(1) as u64))
    }

    /// The quick set-up: 10 experiments, the first 5 providing demonstrations.
    pub fn quick() -> Self {
        Self {
            experiments: 10,
            demo_pool: 5,
            ..Self::default()
        }
    }
}

/// One `(method, σ², N)` cell over its subsets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmRow {
    /// `"natural"` or `"vanilla"` (the nonlinear APCDs), `"natural_linearised"` or
    /// `"vanilla_linearised"` (the exact linear APCDs of the arm linearised about the
    /// teacher's nominal, [`linearised_models`]).
    pub method: String,
    /// The prior variance.
    pub sigma2: f64,
    /// The number of demonstrations.
    pub n: usize,
    /// The number of subsets learned.
    pub subsets: usize,
    /// Mean over subsets of `mean_J(student) / mean_J(teacher)` (over the subsets whose
    /// closed loop stayed finite; `null` if none did).
    pub ratio_mean: Option<f64>,
    /// Its sample standard deviation (0 for one subset).
    pub ratio_std: Option<f64>,
    /// The smallest ratio.
    pub ratio_min: Option<f64>,
    /// The largest ratio.
    pub ratio_max: Option<f64>,
    /// Subsets whose iteration converged (for V-APCD: every component).
    pub converged: usize,
    /// Subsets whose closed loop left the finite numbers on some experiment.
    pub diverged: usize,
}

/// The teacher's performance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmTeacher {
    /// `mean_i J_i` over the experiments.
    pub mean_cost: f64,
    /// `J` of the deterministic nominal (no noise).
    pub nominal_cost: f64,
    /// iLQR backward passes.
    pub iterations: usize,
    /// Whether iLQR converged.
    pub converged: bool,
}

/// The summary of the run (`arm_results.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArmResults {
    /// The teacher.
    pub teacher: ArmTeacher,
    /// One row per method, `σ²` and `N` (natural first).
    pub rows: Vec<ArmRow>,
}

fn opt(v: Option<f64>) -> String {
    v.map_or(String::new(), |v| format!("{v:e}"))
}

impl ArmResults {
    /// The rows as CSV: `method,sigma2,n,subsets,ratio_mean,ratio_std,ratio_min,ratio_max,
    /// converged,diverged` (an empty field where no subset stayed finite).
    pub fn to_csv(&self) -> String {
        let mut s = String::from(
            "method,sigma2,n,subsets,ratio_mean,ratio_std,ratio_min,ratio_max,converged,diverged\n",
        );
        for r in &self.rows {
            s.push_str(&format!(
                "{},{:e},{},{},{},{},{},{},{},{}\n",
                r.method,
                r.sigma2,
                r.n,
                r.subsets,
                opt(r.ratio_mean),
                opt(r.ratio_std),
                opt(r.ratio_min),
                opt(r.ratio_max),
                r.converged,
                r.diverged
            ));
        }
        s
    }

    /// A plain-text table of the rows.
    pub fn table(&self) -> String {
        let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
        let mut s = format!(
            "teacher: mean cost {:.4} (nominal {:.4}; iLQR {} iterations, {})\n",
            self.teacher.mean_cost,
            self.teacher.nominal_cost,
            self.teacher.iterations,
            if self.teacher.converged {
                "converged"
            } else {
                "not converged"
            }
        );
        s.push_str(&format!(
            "{:<18} {:>8} {:>3} {:>3} {:>9} {:>9} {:>9} {:>9} {:>5} {:>5}\n",
            "method", "sigma2", "N", "P", "ratio", "std", "min", "max", "conv", "div"
        ));
        for r in &self.rows {
            s.push_str(&format!(
                "{:<18} {:>8.0e} {:>3} {:>3} {:>9} {:>9} {:>9} {:>9} {:>5} {:>5}\n",
                r.method,
                r.sigma2,
                r.n,
                r.subsets,
                f(r.ratio_mean),
                f(r.ratio_std),
                f(r.ratio_min),
                f(r.ratio_max),
                r.converged,
                r.diverged
            ));
        }
        s
    }
}

/// Hand paths `(x, y)` per experiment over `t = 0..=T`.
pub type HandPaths = Vec<Vec<[f64; 2]>>;

/// The hand paths of one learned policy (for the figure).
#[derive(Debug, Clone, PartialEq)]
pub struct StudentHands {
    /// `"natural"` or `"vanilla"`.
    pub method: String,
    /// Its `σ²`.
    pub sigma2: f64,
    /// The demonstrations it learned from.
    pub demos: Vec<usize>,
    /// The true hand paths `h(x_t)` on every experiment.
    pub hands: HandPaths,
}

/// Everything the arm experiment produced.
#[derive(Debug, Clone)]
pub struct ArmOutput {
    /// The iLQR teacher.
    pub teacher: IlqrSolution,
    /// The teacher's true hand paths on the experiments.
    pub teacher_hands: HandPaths,
    /// The demonstrations: the teacher's recorded (noisy) hand positions on the first
    /// `demo_pool` experiments.
    pub demo_features: HandPaths,
    /// The reference circle.
    pub reference: Vec<[f64; 2]>,
    /// The teacher's cost per experiment.
    pub teacher_costs: Vec<f64>,
    /// The subsets used for each `N`.
    pub subsets: Vec<(usize, Vec<Vec<usize>>)>,
    /// The summary.
    pub results: ArmResults,
    /// The first subset's students at [`ArmConfig::highlight`], one per method (if that
    /// cell is in the sweep).
    pub highlight: Vec<StudentHands>,
}

/// Scores policies on the shared experiments.
struct Evaluator {
    /// The model the policies run in (its prior is not used by the simulation).
    model: NonlinearModel,
    arm: PlanarArm,
    cost: TrackingCost,
    noise: Noise,
    teacher_mean: f64,
}

/// One learned policy's score.
struct Score {
    /// `None` if the closed loop diverged.
    ratio: Option<f64>,
    converged: bool,
    hands: Option<HandPaths>,
}

/// The true hand paths `h(q_t)` of every run of a rollout.
fn hand_paths(arm: &PlanarArm, rollout: &Rollout) -> HandPaths {
    (0..rollout.shape().runs)
        .map(|r| {
            let s = rollout.run_states(r);
            (0..s.ncols())
                .map(|t| arm.hand(&[s[(0, t)], s[(1, t)]]))
                .collect()
        })
        .collect()
}

/// The recorded features of every run of a rollout.
fn feature_paths(rollout: &Rollout) -> HandPaths {
    (0..rollout.shape().runs)
        .map(|r| {
            let z = rollout.run_features(r);
            (0..z.ncols()).map(|t| [z[(0, t)], z[(1, t)]]).collect()
        })
        .collect()
}

impl Evaluator {
    /// The teacher's cost `J = Σ_t c_t` of every run, on the true hand `h(q_t)` and the
    /// actions taken (docs/nonlinear.md §9.7).
    fn costs(&self, rollout: &Rollout) -> Vec<f64> {
        (0..rollout.shape().runs)
            .map(|r| {
                let (s, a) = (rollout.run_states(r), rollout.run_actions(r));
                (0..s.ncols())
                    .map(|t| {
                        let hand = self.arm.hand(&[s[(0, t)], s[(1, t)]]);
                        self.cost.step_cost(t, &hand, &[a[(0, t)], a[(1, t)]])
                    })
                    .sum()
            })
            .collect()
    }

    /// The policy's mean-action rollouts on the experiments; `None` if it diverged.
    fn rollout<P: BatchPolicy + ?Sized>(&self, policy: &P) -> apcd::Result<Option<Rollout>> {
        match nonlinear::simulate(&self.model, policy, &self.noise, ActionMode::Mean) {
            Ok(r) => Ok(Some(r)),
            Err(LibError::SimulationNotFinite { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    }

    fn score<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        converged: bool,
        keep: bool,
    ) -> apcd::Result<Score> {
        let Some(rollout) = self.rollout(policy)? else {
            return Ok(Score {
                ratio: None,
                converged,
                hands: None,
            });
        };
        let costs = self.costs(&rollout);
        let ratio = mean(&costs) / self.teacher_mean;
        Ok(Score {
            ratio: ratio.is_finite().then_some(ratio),
            converged,
            hands: keep.then(|| hand_paths(&self.arm, &rollout)),
        })
    }
}

/// The teacher and its experiments.
struct Experiments {
    teacher: IlqrSolution,
    teacher_rollout: Rollout,
    teacher_costs: Vec<f64>,
    demos: Demonstrations,
    eval: Evaluator,
}

/// The iLQR teacher (from the inverse-kinematics accelerations), its mean-action rollouts
/// on the `M` experiments drawn from `seed` (stream 0), their costs, and the first
/// `demo_pool` experiments' features as the demonstrations.
fn prepare(setup: &ArmSetup, seed: u64) -> Result<Experiments, ExperimentError> {
    let model = lib(|| "arm model".into(), setup.student_model(1.0))?;
    let cost = lib(|| "teacher cost".into(), setup.cost())?;
    let teacher = lib(
        || "iLQR teacher".into(),
        ilqr(
            &model,
            &cost,
            &setup.path_accelerations(),
            &IterationOptions::default(),
        ),
    )?;
    let noise = Noise::for_model(model.gaussian_parts(), setup.experiments, seed);
    let arm = lib(|| "arm".into(), setup.arm())?;
    let mut eval = Evaluator {
        model,
        arm,
        cost,
        noise,
        teacher_mean: f64::NAN,
    };
    let teacher_rollout = lib(
        || "teacher rollout".into(),
        nonlinear::simulate(&eval.model, &teacher.policy, &eval.noise, ActionMode::Mean),
    )?;
    let teacher_costs = eval.costs(&teacher_rollout);
    eval.teacher_mean = mean(&teacher_costs);
    let pool: Vec<usize> = (0..setup.demo_pool).collect();
    let demos = lib(
        || "demonstrations".into(),
        teacher_rollout.feature_demonstrations(&pool),
    )?;
    Ok(Experiments {
        teacher,
        teacher_rollout,
        teacher_costs,
        demos,
        eval,
    })
}

/// The student models linearised about the teacher's nominal trajectory
/// `ξ̄_t = (x̄_t, ū_t)`, one per `σ²` (docs/nonlinear.md §9.8, "The linearised check"):
/// `x_{t+1} = A_t x_t + B_t u_t + (f(ξ̄_t) − A_t x̄_t − B_t ū_t) + w_t`,
/// `z_t = H_t x_t + (h(x̄_t) − H_t x̄_t) + v_t`, with `(A_t, B_t)`, `H_t` the Jacobians at
/// `ξ̄_t` and every Gaussian part (`P_0`, `Q`, `R`, the prior `N(0, σ² I)`) the student's.
/// The exact linear-Gaussian APCDs of these models (docs/derivation.md §3) are what the
/// nonlinear ones would learn if the arm were linear about the teacher's motion.
///
/// # Errors
/// A non-finite model evaluation or Jacobian on the nominal.
fn linearised_models(
    models: &[NonlinearModel],
    teacher: &IlqrSolution,
) -> apcd::Result<Vec<LinearGaussianModel>> {
    let nominal = teacher.iteration.nominal();
    models
        .iter()
        .map(|m| m.linear_model(m.linearise(&nominal)?))
        .collect()
}

/// One learning task: `(σ² index, N, subset index, subset)`.
type Job<'a> = (usize, usize, usize, &'a Vec<usize>);

/// The rows of one method: per `σ²` and `N`, the scores of that cell's subsets.
fn collect_rows(
    method: &str,
    cfg: &ArmConfig,
    subsets: &[(usize, Vec<Vec<usize>>)],
    scores: &[Score],
    rows: &mut Vec<ArmRow>,
) {
    let mut k = 0;
    for &sigma2 in &cfg.sigma2 {
        for (n, ss) in subsets {
            let cell = &scores[k..k + ss.len()];
            k += ss.len();
            let ratios: Vec<f64> = cell.iter().filter_map(|s| s.ratio).collect();
            let some = |v: f64| (!ratios.is_empty()).then_some(v);
            rows.push(ArmRow {
                method: method.into(),
                sigma2,
                n: *n,
                subsets: ss.len(),
                ratio_mean: some(mean(&ratios)),
                ratio_std: some(sample_std(&ratios)),
                ratio_min: some(ratios.iter().copied().fold(f64::INFINITY, f64::min)),
                ratio_max: some(ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
                converged: cell.iter().filter(|s| s.converged).count(),
                diverged: cell.iter().filter(|s| s.ratio.is_none()).count(),
            });
        }
    }
}

/// Runs the arm experiment on the current rayon thread pool; `progress(done, total)` is
/// called as policies are scored (from worker threads).
///
/// Steps: [`ArmConfig::check`]; the iLQR teacher, its rollouts and the demonstrations;
/// the subsets per `N`; the student models per `σ²`; the N-APCD of every `(σ², subset)`,
/// scored; the V-APCD component of every `(σ², used demonstration)` (a component depends
/// only on both), then the mixture of every `(σ², subset)`, scored; the same two with the
/// exact linear APCDs of the students linearised about the teacher's nominal
/// ([`linearised_models`]), scored in the nonlinear arm; the rows (natural, vanilla,
/// natural_linearised, vanilla_linearised).
///
/// # Errors
/// A model or recursion failure (naming `σ²` and the subset), or an unusable configuration.
pub fn run(
    setup: &ArmSetup,
    cfg: &ArmConfig,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<ArmOutput, ExperimentError> {
    cfg.check(setup)?;
    let exp = prepare(setup, cfg.seed)?;
    let subsets = draw_all_subsets(setup.demo_pool, &cfg.n, cfg.seed, cfg.max_subsets);
    let models = cfg
        .sigma2
        .iter()
        .map(|&s| {
            lib(
                || format!("student model, σ² = {s}"),
                setup.student_model(s),
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let used: Vec<usize> = {
        let mut u: Vec<usize> = subsets
            .iter()
            .flat_map(|(_, s)| s.iter().flatten().copied())
            .collect();
        u.sort_unstable();
        u.dedup();
        u
    };
    let jobs: Vec<Job<'_>> = (0..cfg.sigma2.len())
        .flat_map(|k| {
            subsets
                .iter()
                .flat_map(move |(n, ss)| ss.iter().enumerate().map(move |(i, s)| (k, *n, i, s)))
        })
        .collect();
    let total = 2 * (2 * jobs.len() + used.len() * cfg.sigma2.len()) as u64;
    let done = AtomicU64::new(0);
    let tick = || progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
    let keep = |k: usize, n: usize, i: usize| i == 0 && (cfg.sigma2[k], n) == cfg.highlight;

    let natural: Vec<Score> = jobs
        .par_iter()
        .map(|&(k, n, i, s)| {
            let ctx = || format!("N-APCD, σ² = {}, N = {n}, subset {i}", cfg.sigma2[k]);
            let d = lib(ctx, exp.demos.select(s))?;
            let sol = lib(ctx, nonlinear::natural(&models[k], &d, &cfg.options))?;
            let score = lib(
                ctx,
                exp.eval
                    .score(&sol.policy, sol.iteration.converged, keep(k, n, i)),
            );
            tick();
            score
        })
        .collect::<Result<_, _>>()?;

    let component_jobs: Vec<(usize, usize)> = (0..cfg.sigma2.len())
        .flat_map(|k| used.iter().map(move |&seq| (k, seq)))
        .collect();
    let components: Vec<(Arc<PreparedComponent>, bool)> = component_jobs
        .par_iter()
        .map(|&(k, seq)| {
            let c = lib(
                || format!("V-APCD component {seq}, σ² = {}", cfg.sigma2[k]),
                nonlinear::vanilla_component(&models[k], &exp.demos, seq, &cfg.options),
            )?;
            tick();
            Ok((
                Arc::new(PreparedComponent::new(c.component)),
                c.iteration.converged,
            ))
        })
        .collect::<Result<_, ExperimentError>>()?;
    let component = |k: usize, seq: usize| {
        let j = used.binary_search(&seq).expect("sequence is used");
        &components[k * used.len() + j]
    };
    let vanilla: Vec<Score> = jobs
        .par_iter()
        .map(|&(k, n, i, s)| {
            let parts: Vec<_> = s.iter().map(|&seq| component(k, seq)).collect();
            let converged = parts.iter().all(|c| c.1);
            let mixture = MixturePolicy::from_prepared(parts.iter().map(|c| c.0.clone()).collect());
            let score = lib(
                || format!("V-APCD, σ² = {}, N = {n}, subset {i}", cfg.sigma2[k]),
                exp.eval.score(&mixture, converged, keep(k, n, i)),
            );
            tick();
            score
        })
        .collect::<Result<_, _>>()?;

    let linear = lib(
        || "the students linearised about the teacher's nominal".into(),
        linearised_models(&models, &exp.teacher),
    )?;
    let natural_linearised: Vec<Score> = jobs
        .par_iter()
        .map(|&(k, n, i, s)| {
            let ctx = || {
                format!(
                    "linearised N-APCD, σ² = {}, N = {n}, subset {i}",
                    cfg.sigma2[k]
                )
            };
            let d = lib(ctx, exp.demos.select(s))?;
            let sol = lib(ctx, exact::natural(&linear[k], &d))?;
            let score = lib(ctx, exp.eval.score(&sol.policy, true, false));
            tick();
            score
        })
        .collect::<Result<_, _>>()?;
    let linear_components: Vec<Arc<PreparedComponent>> = component_jobs
        .par_iter()
        .map(|&(k, seq)| {
            let c = lib(
                || format!("linearised V-APCD component {seq}, σ² = {}", cfg.sigma2[k]),
                exact::vanilla_component(&linear[k], &exp.demos, seq),
            )?;
            tick();
            Ok(Arc::new(PreparedComponent::new(c)))
        })
        .collect::<Result<_, ExperimentError>>()?;
    let vanilla_linearised: Vec<Score> = jobs
        .par_iter()
        .map(|&(k, n, i, s)| {
            let parts = s
                .iter()
                .map(|seq| {
                    let j = used.binary_search(seq).expect("sequence is used");
                    linear_components[k * used.len() + j].clone()
                })
                .collect();
            let score = lib(
                || {
                    format!(
                        "linearised V-APCD, σ² = {}, N = {n}, subset {i}",
                        cfg.sigma2[k]
                    )
                },
                exp.eval
                    .score(&MixturePolicy::from_prepared(parts), true, false),
            );
            tick();
            score
        })
        .collect::<Result<_, _>>()?;

    let mut rows = Vec::new();
    collect_rows("natural", cfg, &subsets, &natural, &mut rows);
    collect_rows("vanilla", cfg, &subsets, &vanilla, &mut rows);
    collect_rows(
        "natural_linearised",
        cfg,
        &subsets,
        &natural_linearised,
        &mut rows,
    );
    collect_rows(
        "vanilla_linearised",
        cfg,
        &subsets,
        &vanilla_linearised,
        &mut rows,
    );
    let mut highlight = Vec::new();
    for (method, scores) in [("natural", &natural), ("vanilla", &vanilla)] {
        for (job, score) in jobs.iter().zip(scores.iter()) {
            if let Some(h) = &score.hands {
                highlight.push(StudentHands {
                    method: method.into(),
                    sigma2: cfg.sigma2[job.0],
                    demos: job.3.clone(),
                    hands: h.clone(),
                });
            }
        }
    }
    let teacher = ArmTeacher {
        mean_cost: exp.eval.teacher_mean,
        nominal_cost: exp.teacher.iteration.objective,
        iterations: exp.teacher.iteration.iterations,
        converged: exp.teacher.iteration.converged,
    };
    Ok(ArmOutput {
        teacher_hands: hand_paths(&exp.eval.arm, &exp.teacher_rollout),
        demo_features: feature_paths(&exp.teacher_rollout)
            .into_iter()
            .take(setup.demo_pool)
            .collect(),
        reference: setup.reference().iter().map(|r| [r[0], r[1]]).collect(),
        teacher: exp.teacher,
        teacher_costs: exp.teacher_costs,
        subsets,
        results: ArmResults { teacher, rows },
        highlight,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use apcd::linear::RunShape;

    #[test]
    fn initial_state_and_reference_agree() {
        // The initial hand is the reference's first point, and the inverse kinematics
        // inverts the forward kinematics along the whole circle.
        let s = ArmSetup::default();
        let arm = s.arm().unwrap();
        for (t, r) in s.reference().iter().enumerate() {
            let q = s.inverse_kinematics([r[0], r[1]]);
            let h = arm.hand(&q);
            assert!(
                (h[0] - r[0]).abs() < 1e-12 && (h[1] - r[1]).abs() < 1e-12,
                "t = {t}"
            );
            assert!(q[1] < 0.0, "elbow down");
        }
        let m0 = s.initial_mean();
        let h0 = arm.hand(&[m0[0], m0[1]]);
        let r0 = &s.reference()[0];
        assert!((h0[0] - r0[0]).abs() < 1e-12 && (h0[1] - r0[1]).abs() < 1e-12);
        // The hand's initial velocity J(q) q̇ is the circle's: 2π r / (T Δt) upwards.
        let eps = 1e-6;
        let h1 = arm.hand(&[m0[0] + eps * m0[2], m0[1] + eps * m0[3]]);
        let v = [(h1[0] - h0[0]) / eps, (h1[1] - h0[1]) / eps];
        let speed = 2.0 * std::f64::consts::PI * s.radius / (s.horizon as f64 * s.dt);
        assert!(v[0].abs() < 1e-4 && (v[1] - speed).abs() < 1e-4, "{v:?}");
    }

    #[test]
    fn noise_free_teacher_cost_is_the_ilqr_objective() {
        // Without noise the teacher's closed loop is its nominal trajectory, so the
        // evaluation's cost (the true hand of the simulated states, the actions taken)
        // is the iLQR objective; with noise it differs.
        let s = ArmSetup::quick();
        let exp = prepare(&s, 5).unwrap();
        let model = &exp.eval.model;
        let zeros = Noise::zeros(RunShape::new(3, s.horizon, 4, 2, 2));
        let r = nonlinear::simulate(model, &exp.teacher.policy, &zeros, ActionMode::Mean).unwrap();
        for c in exp.eval.costs(&r) {
            assert!(
                (c - exp.teacher.iteration.objective).abs() <= 1e-9 * c,
                "{c}"
            );
        }
        assert!(exp.teacher.iteration.converged);
        assert!(exp
            .teacher_costs
            .iter()
            .all(|&c| c != exp.teacher.iteration.objective));
        // The demonstrations are the first experiments' recorded features.
        assert_eq!(exp.demos.len(), s.demo_pool);
        let z = exp.teacher_rollout.run_features(1);
        assert_eq!(exp.demos.get(1, 7, 0), Some(z[(0, 7)]));
    }

    #[test]
    fn config_checks_name_the_bad_value() {
        let s = ArmSetup::quick();
        let mut c = ArmConfig::quick(1);
        c.n = vec![6];
        assert!(c.check(&s).unwrap_err().to_string().contains("N = 6"));
        let mut c = ArmConfig::quick(1);
        c.sigma2 = vec![-1.0];
        assert!(c.check(&s).unwrap_err().to_string().contains("σ² = -1"));
    }
}
