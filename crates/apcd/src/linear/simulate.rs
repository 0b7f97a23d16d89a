//! Closed-loop simulation of a linear-Gaussian model under a policy, with common random
//! numbers: [`simulate`] (equations and example there), [`Simulator`], [`Noise`],
//! [`BatchPolicy`], [`Rollout`], [`tracking_costs`].

use nalgebra::{Cholesky, DMatrix, DMatrixView, DVector, DVectorView, Dyn};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::model::LinearGaussianModel;
use super::policy::{LinearGaussianPolicy, MixturePolicy};
use crate::demos::Demonstrations;
use crate::error::{Error, Result};
use crate::linalg::symmetrized;
use crate::policy::Policy;
use crate::steps::Steps;

// ---------------------------------------------------------------------------------------
// Noise
// ---------------------------------------------------------------------------------------

/// The kinds of draws of a [`Noise`], in the order of their ChaCha stream numbers.
const STREAM_INITIAL: u64 = 0;
const STREAM_PROCESS: u64 = 1;
const STREAM_ACTION: u64 = 2;
const STREAM_MEASUREMENT: u64 = 3;
const STREAM_SELECTION: u64 = 4;
/// Streams per run (room for more kinds of draws).
const STREAMS_PER_RUN: u64 = 8;

/// The random numbers of `R` closed-loop runs of `T` transitions, drawn once and reused for
/// every policy simulated with them (common random numbers).
///
/// Per run `r`:
///
/// | draws | shape | enters as |
/// |---|---|---|
/// | initial `e⁰` | `n` | `x_0 = m_0 + L_0 e⁰` |
/// | process `eʷ_t`, `t = 0..T−1` | `n` each | `w_t = L_t eʷ_t` |
/// | action `eᵘ_t`, `t = 0..T` | `m` each | `u_t = μ_t(x_t) + chol(Σ_t) eᵘ_t` (sampled mode) |
/// | measurement `eᵛ_t`, `t = 0..T` | `p` each | `v_t = chol(R_t) eᵛ_t` |
/// | selection `s_t`, `t = 0..T` | 1 each, uniform in `[0, 1)` | mixture component (sampled mode) |
///
/// **Draw order** ([`Noise::new`]): every (run, kind) pair has its own generator,
/// `ChaCha8Rng::seed_from_u64(seed)` switched to stream `8·r + k` with `k = 0` initial,
/// `1` process, `2` action, `3` measurement, `4` selection (`ChaCha8Rng::set_stream`).
/// From it the draws are taken step by step (`t = 0, 1, …`) and, within a step, entry by
/// entry (`i = 0..dim`): standard normals with `rand_distr::StandardNormal`, uniforms with
/// `rand::RngExt::random::<f64>()`. Nothing depends on the number of threads or on the
/// platform (ChaCha is specified bit for bit), and because every kind of every run has its
/// own stream, the draws of a smaller experiment are a prefix of a larger one's: the noise
/// of `R` runs and `T` steps is the first `R` runs and, in each kind, the first steps of
/// the noise of `R' ≥ R` runs and `T' ≥ T` steps from the same seed and dimensions.
///
/// Storage is per step in `dim × R` blocks (column `r` is run `r`), as the simulation
/// consumes it.
#[derive(Debug, Clone, PartialEq)]
pub struct Noise {
    runs: usize,
    horizon: usize,
    state_dim: usize,
    action_dim: usize,
    feature_dim: usize,
    /// `n × R`.
    initial: Vec<f64>,
    /// `T` blocks `n × R`.
    process: Vec<f64>,
    /// `T + 1` blocks `m × R`.
    action: Vec<f64>,
    /// `T + 1` blocks `p × R`.
    measurement: Vec<f64>,
    /// `T + 1` blocks `1 × R`.
    selection: Vec<f64>,
}

fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
}

/// Fills `steps` blocks of `dim × runs` from the per-run streams of one kind.
fn draw_blocks(
    seed: u64,
    kind: u64,
    runs: usize,
    steps: usize,
    dim: usize,
    mut draw: impl FnMut(&mut ChaCha8Rng) -> f64,
) -> Vec<f64> {
    let mut out = vec![0.0; steps * dim * runs];
    let block = dim * runs;
    for r in 0..runs {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(STREAMS_PER_RUN * r as u64 + kind);
        for t in 0..steps {
            let col = t * block + r * dim;
            for v in &mut out[col..col + dim] {
                *v = draw(&mut rng);
            }
        }
    }
    out
}

impl Noise {
    /// The draws of `runs` runs of `horizon` transitions from `seed`, in the order
    /// documented on [`Noise`].
    ///
    /// ```
    /// use apcd::linear::Noise;
    /// let a = Noise::new(100, 1000, 4, 2, 2, 42);
    /// let b = Noise::new(50, 10, 4, 2, 2, 42);
    /// // The same seed gives the same draws, and a smaller experiment is a prefix.
    /// assert_eq!(a.process(3).column(7), b.process(3).column(7));
    /// assert_eq!(a.initial().columns(0, 50), b.initial());
    /// ```
    pub fn new(
        runs: usize,
        horizon: usize,
        state_dim: usize,
        action_dim: usize,
        feature_dim: usize,
        seed: u64,
    ) -> Self {
        let steps = horizon + 1;
        Self {
            runs,
            horizon,
            state_dim,
            action_dim,
            feature_dim,
            initial: draw_blocks(seed, STREAM_INITIAL, runs, 1, state_dim, standard_normal),
            process: draw_blocks(
                seed,
                STREAM_PROCESS,
                runs,
                horizon,
                state_dim,
                standard_normal,
            ),
            action: draw_blocks(
                seed,
                STREAM_ACTION,
                runs,
                steps,
                action_dim,
                standard_normal,
            ),
            measurement: draw_blocks(
                seed,
                STREAM_MEASUREMENT,
                runs,
                steps,
                feature_dim,
                standard_normal,
            ),
            selection: draw_blocks(seed, STREAM_SELECTION, runs, steps, 1, |rng| {
                rng.random::<f64>()
            }),
        }
    }

    /// [`Noise::new`] with the model's horizon and dimensions.
    pub fn for_model(model: &LinearGaussianModel, runs: usize, seed: u64) -> Self {
        Self::new(
            runs,
            model.horizon(),
            model.state_dim(),
            model.action_dim(),
            model.feature_dim(),
            seed,
        )
    }

    /// All draws zero (selection draws `s_t = 0`: a mixture picks its first component of
    /// non-zero weight): the simulation is then the noise-free recursion
    /// `x_0 = m_0`, `x_{t+1} = F_t ξ_t + f_t`, `z_t = G_t ξ_t + g_t`.
    pub fn zeros(
        runs: usize,
        horizon: usize,
        state_dim: usize,
        action_dim: usize,
        feature_dim: usize,
    ) -> Self {
        let steps = horizon + 1;
        Self {
            runs,
            horizon,
            state_dim,
            action_dim,
            feature_dim,
            initial: vec![0.0; state_dim * runs],
            process: vec![0.0; horizon * state_dim * runs],
            action: vec![0.0; steps * action_dim * runs],
            measurement: vec![0.0; steps * feature_dim * runs],
            selection: vec![0.0; steps * runs],
        }
    }

    /// `R`, the number of runs.
    pub fn runs(&self) -> usize {
        self.runs
    }

    /// `T`, the number of transitions.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// `n`, the length of the initial and process draws.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// `m`, the length of the action draws.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// `p`, the length of the measurement draws.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// The initial draws `e⁰` (`n × R`).
    pub fn initial(&self) -> DMatrixView<'_, f64> {
        DMatrixView::from_slice(&self.initial, self.state_dim, self.runs)
    }

    /// The process draws `eʷ_t` (`n × R`), `t < T`.
    ///
    /// # Panics
    /// If `t ≥ T`.
    pub fn process(&self, t: usize) -> DMatrixView<'_, f64> {
        DMatrixView::from_slice(
            block(&self.process, t, self.state_dim * self.runs),
            self.state_dim,
            self.runs,
        )
    }

    /// The action draws `eᵘ_t` (`m × R`), `t ≤ T`.
    pub fn action(&self, t: usize) -> DMatrixView<'_, f64> {
        DMatrixView::from_slice(self.action_slice(t), self.action_dim, self.runs)
    }

    /// The measurement draws `eᵛ_t` (`p × R`), `t ≤ T`.
    pub fn measurement(&self, t: usize) -> DMatrixView<'_, f64> {
        DMatrixView::from_slice(
            block(&self.measurement, t, self.feature_dim * self.runs),
            self.feature_dim,
            self.runs,
        )
    }

    /// The selection draws `s_t ∈ [0, 1)` of the `R` runs, `t ≤ T`.
    pub fn selection(&self, t: usize) -> &[f64] {
        block(&self.selection, t, self.runs)
    }

    /// The draws a policy consumes at step `t` in sampled mode.
    pub fn action_draws(&self, t: usize) -> ActionDraws<'_> {
        ActionDraws {
            normals: self.action_slice(t),
            uniforms: self.selection(t),
        }
    }

    fn action_slice(&self, t: usize) -> &[f64] {
        block(&self.action, t, self.action_dim * self.runs)
    }
}

fn block(data: &[f64], t: usize, len: usize) -> &[f64] {
    &data[t * len..(t + 1) * len]
}

// ---------------------------------------------------------------------------------------
// Batched policies
// ---------------------------------------------------------------------------------------

/// How the simulated policy acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionMode {
    /// The mean action `u_t = μ_t(x_t)` (SPEC §5's evaluation: `K*x + k*` for N-APCD, the
    /// mixture mean `Σ_n w_n(x)(K*_n x + k*_n)` for V-APCD). The action draws are unused.
    Mean,
    /// A draw `u_t ~ π_t(·|x_t)` made from the action (and selection) draws of the noise.
    Sampled,
}

/// The draws for one step of sampled actions of `R` runs.
#[derive(Debug, Clone, Copy)]
pub struct ActionDraws<'a> {
    /// Standard normal draws `eᵘ`, `m × R` column-major: entry `i` of run `r` is
    /// `normals[r·m + i]`.
    pub normals: &'a [f64],
    /// Uniform draws `s ∈ [0, 1)`, one per run, for choosing a mixture component.
    pub uniforms: &'a [f64],
}

/// A policy evaluated on a block of states at once: column `r` of the `n × R` matrix `X`
/// is the state of run `r`, column `r` of the `m × R` output its action.
///
/// Implemented for [`LinearGaussianPolicy`] (`U = K_t X + k_t 1ᵀ`) and [`MixturePolicy`]
/// (log-weights of the whole block with log-sum-exp, then `U = Σ_n w_n ⊙ (K_n X + k_n 1ᵀ)`).
/// Any other [`Policy`] on `DVector` states and actions gets the defaults, which call
/// [`Policy::action`] column by column: implement it with an empty body
/// (`impl BatchPolicy for MyPolicy {}`) or wrap it in [`PerColumn`].
pub trait BatchPolicy: Policy<State = DVector<f64>, Action = DVector<f64>> {
    /// `(n, m)` if the policy knows its state and action dimensions (checked against the
    /// model before simulating); `None` by default.
    fn dims(&self) -> Option<(usize, usize)> {
        None
    }

    /// The mean actions `U[:, r] = μ_t(X[:, r])` into `out`, which the caller sizes
    /// `m × R` (an implementation may resize it).
    ///
    /// The default calls [`Policy::action`] on every column.
    ///
    /// # Panics
    /// The default panics if an action's length differs from `out.nrows()`.
    fn mean_actions(&self, t: usize, xs: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        per_column_actions(self, t, xs, out);
    }

    /// Sampled actions `U[:, r] ~ π_t(·|X[:, r])` made from `draws` (common random
    /// numbers: the same draws give the same actions).
    ///
    /// The default treats the policy as deterministic (as an LQR controller is) and
    /// returns [`BatchPolicy::mean_actions`]; a stochastic policy overrides it.
    fn sample_actions(
        &self,
        t: usize,
        xs: &DMatrix<f64>,
        draws: ActionDraws<'_>,
        out: &mut DMatrix<f64>,
    ) {
        let _ = draws;
        self.mean_actions(t, xs, out);
    }
}

fn per_column_actions<P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized>(
    policy: &P,
    t: usize,
    xs: &DMatrix<f64>,
    out: &mut DMatrix<f64>,
) {
    let m = out.nrows();
    if out.ncols() != xs.ncols() {
        *out = DMatrix::zeros(m, xs.ncols());
    }
    for r in 0..xs.ncols() {
        let u = policy.action(t, &xs.column(r).into_owned());
        assert_eq!(
            u.len(),
            m,
            "the policy's action at step {t} has length {}, expected {m}",
            u.len()
        );
        out.column_mut(r).copy_from(&u);
    }
}

/// A borrowed [`Policy`] on `DVector` states and actions as a [`BatchPolicy`], evaluated
/// column by column with [`Policy::action`] (deterministic: sampled mode gives the mean
/// action), e.g. `simulate(&model, &PerColumn(&teacher), &noise, ActionMode::Mean)` for an
/// LQR controller.
///
/// ```
/// # use apcd::linear::{PerColumn, BatchPolicy};
/// # use apcd::Policy;
/// # use nalgebra::{DMatrix, DVector};
/// struct Stop; // u = −x
/// impl Policy for Stop {
///     type State = DVector<f64>;
///     type Action = DVector<f64>;
///     fn horizon(&self) -> usize { 10 }
///     fn action(&self, _t: usize, x: &DVector<f64>) -> DVector<f64> { -x }
///     fn log_density(&self, _t: usize, _x: &DVector<f64>, _u: &DVector<f64>) -> f64 { 0.0 }
///     fn sample(&self, t: usize, x: &DVector<f64>, _rng: &mut dyn rand::Rng) -> DVector<f64> {
///         self.action(t, x)
///     }
/// }
/// let xs = DMatrix::from_row_slice(1, 3, &[1.0, 2.0, 3.0]);
/// let mut us = DMatrix::zeros(1, 3);
/// PerColumn(&Stop).mean_actions(0, &xs, &mut us);
/// assert_eq!(us, -xs);
/// ```
#[derive(Debug)]
pub struct PerColumn<'a, P: ?Sized>(pub &'a P);

impl<P: ?Sized> Clone for PerColumn<'_, P> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<P: ?Sized> Copy for PerColumn<'_, P> {}

impl<P> Policy for PerColumn<'_, P>
where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized,
{
    type State = DVector<f64>;
    type Action = DVector<f64>;

    fn horizon(&self) -> usize {
        self.0.horizon()
    }

    fn action(&self, t: usize, x: &DVector<f64>) -> DVector<f64> {
        self.0.action(t, x)
    }

    fn log_density(&self, t: usize, x: &DVector<f64>, u: &DVector<f64>) -> f64 {
        self.0.log_density(t, x, u)
    }

    fn sample(&self, t: usize, x: &DVector<f64>, rng: &mut dyn rand::Rng) -> DVector<f64> {
        self.0.sample(t, x, rng)
    }
}

impl<P> BatchPolicy for PerColumn<'_, P> where
    P: Policy<State = DVector<f64>, Action = DVector<f64>> + ?Sized
{
}

impl BatchPolicy for LinearGaussianPolicy {
    fn dims(&self) -> Option<(usize, usize)> {
        Some((self.state_dim(), self.action_dim()))
    }

    /// `U = K*_t X + k*_t 1ᵀ` (see [`LinearGaussianPolicy::mean_actions`]).
    fn mean_actions(&self, t: usize, xs: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        LinearGaussianPolicy::mean_actions(self, t, xs, out);
    }

    /// `U = K*_t X + k*_t 1ᵀ + chol(Σ*_t) E` (see [`LinearGaussianPolicy::sample_actions`]).
    fn sample_actions(
        &self,
        t: usize,
        xs: &DMatrix<f64>,
        draws: ActionDraws<'_>,
        out: &mut DMatrix<f64>,
    ) {
        LinearGaussianPolicy::sample_actions(self, t, xs, draws.normals, out);
    }
}

impl BatchPolicy for MixturePolicy {
    fn dims(&self) -> Option<(usize, usize)> {
        let p = &self.components()[0].policy;
        Some((p.state_dim(), p.action_dim()))
    }

    /// The mixture means of the block (see [`MixturePolicy::mean_actions`]).
    fn mean_actions(&self, t: usize, xs: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        MixturePolicy::mean_actions(self, t, xs, out);
    }

    /// Component by the uniform draw, then that component's Gaussian (see
    /// [`MixturePolicy::sample_actions`]).
    fn sample_actions(
        &self,
        t: usize,
        xs: &DMatrix<f64>,
        draws: ActionDraws<'_>,
        out: &mut DMatrix<f64>,
    ) {
        MixturePolicy::sample_actions(self, t, xs, draws.normals, draws.uniforms, out);
    }
}

// ---------------------------------------------------------------------------------------
// Rollouts
// ---------------------------------------------------------------------------------------

/// The trajectories of `R` simulated runs: states `x_t`, actions `u_t` and features `z_t`
/// for `t = 0..T`.
///
/// Stored step-major, as the simulation produces them: [`Rollout::states`] is the
/// row-major array of shape `(T+1, R, n)`, so entry `i` of `x_t` in run `r` is
/// `states()[(t·R + r)·n + i]` and the states of step `t` are the `n × R` block
/// [`Rollout::states_at`]. [`Rollout::run_states`] views one run as the `n × (T+1)`
/// matrix `[x_0 … x_T]`, and [`Rollout::states_by_run`] copies the array into the
/// run-major shape `(R, T+1, n)` of the files `apcd rollout` writes. Likewise for actions
/// (`m`) and features (`p`).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Rollout {
    runs: usize,
    horizon: usize,
    state_dim: usize,
    action_dim: usize,
    feature_dim: usize,
    states: Vec<f64>,
    actions: Vec<f64>,
    features: Vec<f64>,
}

impl Rollout {
    /// An empty rollout, to be filled by [`Simulator::run_into`].
    pub fn new() -> Self {
        Self::default()
    }

    fn reshape(&mut self, runs: usize, horizon: usize, n: usize, m: usize, p: usize) {
        let steps = horizon + 1;
        self.runs = runs;
        self.horizon = horizon;
        self.state_dim = n;
        self.action_dim = m;
        self.feature_dim = p;
        self.states.resize(runs * steps * n, 0.0);
        self.actions.resize(runs * steps * m, 0.0);
        self.features.resize(runs * steps * p, 0.0);
    }

    /// `R`.
    pub fn runs(&self) -> usize {
        self.runs
    }

    /// `T` (each run has `T + 1` steps).
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// `n`.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// `m`.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// `p`.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// All states, shape `(T+1, R, n)`, row-major.
    pub fn states(&self) -> &[f64] {
        &self.states
    }

    /// All actions, shape `(T+1, R, m)`, row-major.
    pub fn actions(&self) -> &[f64] {
        &self.actions
    }

    /// All features, shape `(T+1, R, p)`, row-major.
    pub fn features(&self) -> &[f64] {
        &self.features
    }

    fn step_block<'a>(&self, data: &'a [f64], t: usize, dim: usize) -> DMatrixView<'a, f64> {
        let len = dim * self.runs;
        DMatrixView::from_slice(&data[t * len..(t + 1) * len], dim, self.runs)
    }

    /// The states of step `t`: the `n × R` block `[x_t of run 0 … run R−1]`.
    pub fn states_at(&self, t: usize) -> DMatrixView<'_, f64> {
        self.step_block(&self.states, t, self.state_dim)
    }

    /// The actions of step `t` (`m × R`).
    pub fn actions_at(&self, t: usize) -> DMatrixView<'_, f64> {
        self.step_block(&self.actions, t, self.action_dim)
    }

    /// The features of step `t` (`p × R`).
    pub fn features_at(&self, t: usize) -> DMatrixView<'_, f64> {
        self.step_block(&self.features, t, self.feature_dim)
    }

    fn run_block<'a>(
        &self,
        data: &'a [f64],
        r: usize,
        dim: usize,
    ) -> DMatrixView<'a, f64, Dyn, Dyn> {
        assert!(r < self.runs, "run {r} out of range ({} runs)", self.runs);
        DMatrixView::from_slice_with_strides_generic(
            &data[r * dim..],
            Dyn(dim),
            Dyn(self.horizon + 1),
            Dyn(1),
            Dyn(dim * self.runs),
        )
    }

    /// Run `r`'s states: the `n × (T+1)` matrix `[x_0 … x_T]` (a strided view).
    pub fn run_states(&self, r: usize) -> DMatrixView<'_, f64, Dyn, Dyn> {
        self.run_block(&self.states, r, self.state_dim)
    }

    /// Run `r`'s actions: the `m × (T+1)` matrix `[u_0 … u_T]`.
    pub fn run_actions(&self, r: usize) -> DMatrixView<'_, f64, Dyn, Dyn> {
        self.run_block(&self.actions, r, self.action_dim)
    }

    /// Run `r`'s features: the `p × (T+1)` matrix `[z_0 … z_T]`.
    pub fn run_features(&self, r: usize) -> DMatrixView<'_, f64, Dyn, Dyn> {
        self.run_block(&self.features, r, self.feature_dim)
    }

    fn entry<'a>(&self, data: &'a [f64], r: usize, t: usize, dim: usize) -> DVectorView<'a, f64> {
        assert!(r < self.runs, "run {r} out of range ({} runs)", self.runs);
        let o = (t * self.runs + r) * dim;
        DVectorView::from_slice(&data[o..o + dim], dim)
    }

    /// `x_t` of run `r`.
    pub fn state(&self, r: usize, t: usize) -> DVectorView<'_, f64> {
        self.entry(&self.states, r, t, self.state_dim)
    }

    /// `u_t` of run `r`.
    pub fn action(&self, r: usize, t: usize) -> DVectorView<'_, f64> {
        self.entry(&self.actions, r, t, self.action_dim)
    }

    /// `z_t` of run `r`.
    pub fn feature(&self, r: usize, t: usize) -> DVectorView<'_, f64> {
        self.entry(&self.features, r, t, self.feature_dim)
    }

    /// `(T+1, R, dim)` → `(R, T+1, dim)`, row-major.
    fn by_run(&self, data: &[f64], dim: usize) -> Vec<f64> {
        let (runs, steps) = (self.runs, self.horizon + 1);
        let mut out = vec![0.0; data.len()];
        for (t, block) in data.chunks_exact(dim * runs.max(1)).enumerate().take(steps) {
            for (r, v) in block.chunks_exact(dim).enumerate() {
                let o = (r * steps + t) * dim;
                out[o..o + dim].copy_from_slice(v);
            }
        }
        out
    }

    /// The states as a row-major array of shape `(R, T+1, n)`: entry `i` of `x_t` in run
    /// `r` at `(r·(T+1) + t)·n + i`.
    pub fn states_by_run(&self) -> Vec<f64> {
        self.by_run(&self.states, self.state_dim)
    }

    /// The actions as a row-major array of shape `(R, T+1, m)`.
    pub fn actions_by_run(&self) -> Vec<f64> {
        self.by_run(&self.actions, self.action_dim)
    }

    /// The features as a row-major array of shape `(R, T+1, p)`.
    pub fn features_by_run(&self) -> Vec<f64> {
        self.by_run(&self.features, self.feature_dim)
    }

    /// The feature sequences `(z_0 … z_T)` of the given runs as demonstrations (in that
    /// order), e.g. a teacher's rollout as the student's data (SPEC §5).
    ///
    /// # Errors
    /// [`Error::NoSequences`] for no runs.
    ///
    /// # Panics
    /// If a run is out of range.
    pub fn feature_demonstrations(&self, runs: &[usize]) -> Result<Demonstrations> {
        let p = self.feature_dim;
        let mut data = Vec::with_capacity(runs.len() * (self.horizon + 1) * p);
        for &r in runs {
            for t in 0..=self.horizon {
                data.extend_from_slice(self.feature(r, t).as_slice());
            }
        }
        Demonstrations::from_nan_array(runs.len(), self.horizon + 1, p, &data)
    }
}

/// The per-run tracking cost of SPEC §4–5,
///
/// `J_r = Σ_{t=0}^{T} (x_t − r_t)ᵀ Wx (x_t − r_t) + u_tᵀ Wu u_t`,
///
/// for every run of the rollout (`reference` gives `r_t`; `Steps::Constant` for a fixed
/// set point).
///
/// # Errors
/// [`Error::Shape`] if `Wx` is not `n × n`, `Wu` not `m × m` or a reference not of length
/// `n`; [`Error::StepCount`] if a per-step reference does not have `T + 1` entries.
pub fn tracking_costs(
    rollout: &Rollout,
    wx: &DMatrix<f64>,
    wu: &DMatrix<f64>,
    reference: &Steps<DVector<f64>>,
) -> Result<Vec<f64>> {
    let (n, m, steps) = (rollout.state_dim, rollout.action_dim, rollout.horizon + 1);
    shape("Wx", None, wx.nrows(), wx.ncols(), n, n)?;
    shape("Wu", None, wu.nrows(), wu.ncols(), m, m)?;
    reference.check_len("reference", steps)?;
    for (step, r) in reference.entries() {
        shape("reference", step, r.len(), 1, n, 1)?;
    }
    let (wx, wu) = (wx.as_slice(), wu.as_slice());
    let mut e = vec![0.0; n];
    let costs = (0..rollout.runs)
        .map(|run| {
            let mut j = 0.0;
            for t in 0..steps {
                let x = rollout.state(run, t);
                let r = reference.at(t);
                for i in 0..n {
                    e[i] = x[i] - r[i];
                }
                j += quad_form(wx, &e) + quad_form(wu, rollout.action(run, t).as_slice());
            }
            j
        })
        .collect();
    Ok(costs)
}

/// `vᵀ A v` for a column-major square `A`.
#[inline]
fn quad_form(a: &[f64], v: &[f64]) -> f64 {
    let n = v.len();
    let mut s = 0.0;
    for (c, &vc) in v.iter().enumerate() {
        let col = &a[c * n..(c + 1) * n];
        let mut d = 0.0;
        for i in 0..n {
            d += col[i] * v[i];
        }
        s += d * vc;
    }
    s
}

fn shape(
    what: &str,
    step: Option<usize>,
    rows: usize,
    cols: usize,
    expected_rows: usize,
    expected_cols: usize,
) -> Result<()> {
    crate::linalg::check_shape(what, step, rows, cols, expected_rows, expected_cols)
}

// ---------------------------------------------------------------------------------------
// Simulator
// ---------------------------------------------------------------------------------------

/// A lower factor `L` (`n × n`, column-major) with `A = L Lᵀ`: the Cholesky factor if `A`
/// is numerically positive definite, else the thin eigenvector factor padded with zero
/// columns; `None` if `A = 0`.
fn square_factor(a: &DMatrix<f64>, thin: &DMatrix<f64>) -> Option<Vec<f64>> {
    if thin.ncols() == 0 {
        return None;
    }
    if let Some(c) = Cholesky::new(symmetrized(a)) {
        return Some(c.unpack().as_slice().to_vec());
    }
    let n = a.nrows();
    let mut l = vec![0.0; n * n];
    l[..thin.len()].copy_from_slice(thin.as_slice());
    Some(l)
}

/// The model's parameters, flattened for the block step.
#[derive(Debug, Clone)]
struct Transition {
    /// `F_t` (`n × d`, column-major).
    f: Vec<f64>,
    f_off: Vec<f64>,
    /// The square factor of `Q_t`; `None` for `Q_t = 0`.
    noise: Option<Vec<f64>>,
}

#[derive(Debug, Clone)]
struct Emission {
    /// `G_t` (`p × d`).
    g: Vec<f64>,
    g_off: Vec<f64>,
    /// `chol(R_t)` (`p × p`).
    noise: Vec<f64>,
}

/// A linear-Gaussian model prepared for simulation: the factors of SPEC §3's noise
/// covariances computed once, to simulate many policies on the same [`Noise`].
///
/// A `Simulator` is `Send + Sync`: evaluate policies in parallel by sharing one simulator
/// and one noise and giving every thread its own [`Rollout`] for [`Simulator::run_into`].
#[derive(Debug, Clone)]
pub struct Simulator {
    horizon: usize,
    n: usize,
    m: usize,
    p: usize,
    m0: Vec<f64>,
    l0: Option<Vec<f64>>,
    transition: Steps<Transition>,
    emission: Steps<Emission>,
}

/// Steps of a compound parameter: constant only if every part is constant.
fn combine<T>(count: usize, constant: bool, mut make: impl FnMut(usize) -> T) -> Steps<T> {
    if constant {
        Steps::Constant(make(0))
    } else {
        Steps::PerStep((0..count).map(make).collect())
    }
}

impl Simulator {
    /// Prepares the model: `L_0`, the factors `L_t` of `Q_t` and `chol(R_t)` (see the
    /// [`simulate`]).
    pub fn new(model: &LinearGaussianModel) -> Self {
        let pr = model.params();
        let (tr, em) = (&pr.transition, &pr.emission);
        let horizon = model.horizon();
        let transition = combine(
            horizon,
            tr.matrix.is_constant() && tr.offset.is_constant() && tr.cov.is_constant(),
            |t| Transition {
                f: tr.matrix.at(t).as_slice().to_vec(),
                f_off: tr.offset.at(t).as_slice().to_vec(),
                noise: square_factor(tr.cov.at(t), model.noise_factor(t)),
            },
        );
        let emission = combine(
            horizon + 1,
            em.matrix.is_constant() && em.offset.is_constant() && em.cov.is_constant(),
            |t| Emission {
                g: em.matrix.at(t).as_slice().to_vec(),
                g_off: em.offset.at(t).as_slice().to_vec(),
                noise: Cholesky::new(symmetrized(em.cov.at(t)))
                    .expect("a validated model has positive definite R_t")
                    .unpack()
                    .as_slice()
                    .to_vec(),
            },
        );
        Self {
            horizon,
            n: model.state_dim(),
            m: model.action_dim(),
            p: model.feature_dim(),
            m0: pr.initial.mean.as_slice().to_vec(),
            l0: square_factor(&pr.initial.cov, model.initial_factor()),
            transition,
            emission,
        }
    }

    /// `T`.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Simulates `noise.runs()` runs of the policy (see [`Simulator::run_into`]).
    ///
    /// # Errors
    /// As [`Simulator::run_into`].
    pub fn run<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        noise: &Noise,
        mode: ActionMode,
    ) -> Result<Rollout> {
        let mut out = Rollout::new();
        self.run_into(policy, noise, mode, &mut out)?;
        Ok(out)
    }

    /// Simulates `R = noise.runs()` runs of the closed loop of the module docs into `out`
    /// (reusing its storage): states, actions and features of every run at every step
    /// `t = 0..T`.
    ///
    /// # Errors
    /// [`Error::StepCount`] if the policy's or the noise's horizon is not the model's;
    /// [`Error::Shape`] if the policy's dimensions ([`BatchPolicy::dims`]) or the noise's
    /// do not match the model's, or the policy returns actions of the wrong shape.
    pub fn run_into<P: BatchPolicy + ?Sized>(
        &self,
        policy: &P,
        noise: &Noise,
        mode: ActionMode,
        out: &mut Rollout,
    ) -> Result<()> {
        let (n, m, p, horizon) = (self.n, self.m, self.p, self.horizon);
        let runs = noise.runs();
        if policy.horizon() != horizon {
            return Err(Error::StepCount {
                what: "policy".into(),
                expected: horizon + 1,
                found: policy.horizon() + 1,
            });
        }
        if let Some((pn, pm)) = policy.dims() {
            shape("policy gain", None, pm, pn, m, n)?;
        }
        if noise.horizon() != horizon {
            return Err(Error::StepCount {
                what: "noise".into(),
                expected: horizon + 1,
                found: noise.horizon() + 1,
            });
        }
        shape("noise.initial", None, noise.state_dim(), runs, n, runs)?;
        shape("noise.action", None, noise.action_dim(), runs, m, runs)?;
        shape(
            "noise.measurement",
            None,
            noise.feature_dim(),
            runs,
            p,
            runs,
        )?;

        out.reshape(runs, horizon, n, m, p);
        let steps = horizon + 1;
        let (bn, bm, bp) = (n * runs, m * runs, p * runs);
        let mut x = DMatrix::zeros(n, runs);
        let mut u = DMatrix::zeros(m, runs);
        initial_block(
            n,
            &self.m0,
            self.l0.as_deref(),
            &noise.initial,
            x.as_mut_slice(),
        );
        out.states[..bn].copy_from_slice(x.as_slice());
        for t in 0..steps {
            match mode {
                ActionMode::Mean => policy.mean_actions(t, &x, &mut u),
                ActionMode::Sampled => policy.sample_actions(t, &x, noise.action_draws(t), &mut u),
            }
            shape("policy action", Some(t), u.nrows(), u.ncols(), m, runs)?;
            out.actions[t * bm..(t + 1) * bm].copy_from_slice(u.as_slice());
            let em = self.emission.at(t);
            let step_emission = StepEmission {
                g: &em.g,
                g_off: &em.g_off,
                noise: &em.noise,
                draws: block(&noise.measurement, t, bp),
                out: &mut out.features[t * bp..(t + 1) * bp],
            };
            let tr = if t < horizon {
                let tr = self.transition.at(t);
                Some(StepTransition {
                    f: &tr.f,
                    f_off: &tr.f_off,
                    noise: tr.noise.as_deref(),
                    draws: block(&noise.process, t, bn),
                    next: &mut out.states[(t + 1) * bn..(t + 2) * bn],
                })
            } else {
                None
            };
            dispatch_step(n, m, p, x.as_slice(), u.as_slice(), step_emission, tr);
            if t < horizon {
                x.as_mut_slice()
                    .copy_from_slice(&out.states[(t + 1) * bn..(t + 2) * bn]);
            }
        }
        Ok(())
    }
}

/// Closed-loop simulation of a linear-Gaussian model under a policy, with **common random
/// numbers** (SPEC §5: "initial states, force noise and measurement noise are drawn once
/// and reused for every policy evaluated").
///
/// For runs `r = 0..R−1` the model of SPEC §3 is driven by standard normal draws `e` that
/// are fixed once in a [`Noise`] and enter through fixed factors of the covariances:
///
/// ```text
/// x_0     = m_0 + L_0 e⁰                                  P_0 = L_0 L_0ᵀ
/// u_t     = μ_t(x_t)                      (ActionMode::Mean: the policy's mean action)
///         = μ_t(x_t) + chol(Σ_t) eᵘ_t     (ActionMode::Sampled, linear-Gaussian policy)
/// z_t     = G_t ξ_t + g_t + chol(R_t) eᵛ_t,   t = 0..T     ξ_t = (x_t, u_t)
/// x_{t+1} = F_t ξ_t + f_t + L_t eʷ_t,         t = 0..T−1   Q_t = L_t L_tᵀ
/// ```
///
/// `chol(·)` is the lower Cholesky factor. `L_0` and `L_t` are the lower Cholesky factors of
/// `P_0` and `Q_t` when those are numerically positive definite, otherwise the model's
/// eigenvector factors ([`LinearGaussianModel::initial_factor`],
/// [`LinearGaussianModel::noise_factor`]) padded with zero columns to `n × n`, so every
/// draw is `n`-dimensional whatever the rank. A V-APCD mixture samples a component with a
/// uniform draw `s_t ∈ [0, 1)` (the first `i` with `Σ_{k≤i} w_k(x_t) > s_t`) and then
/// acts as that component does.
///
/// All `R` runs advance together: the states at step `t` are one `n × R` block `X_t`
/// (column `r` is run `r`), the policy is evaluated on the whole block at once
/// ([`BatchPolicy`]: `U_t = K_t X_t + k_t 1ᵀ` for a linear-Gaussian policy), and the
/// dynamics and emission are one pass over the block.
///
/// ```
/// use apcd::linear::{
///     simulate, tracking_costs, ActionMode, Emission, InitialState, LinearGaussianModel,
///     LinearGaussianParams, LinearGaussianPolicy, LinearGaussianStep, Noise, Prior, Transition,
/// };
/// use apcd::Steps;
/// use nalgebra::{dmatrix, dvector, DVector};
///
/// // x' = x + u + w, z = x + v, T = 20.
/// let model = LinearGaussianModel::new(LinearGaussianParams {
///     horizon: 20, state_dim: 1, action_dim: 1, feature_dim: 1,
///     initial: InitialState { mean: dvector![1.0], cov: dmatrix![0.1] },
///     transition: Transition {
///         matrix: Steps::Constant(dmatrix![1.0, 1.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![0.01]),
///     },
///     prior: Prior {
///         gain: Steps::Constant(dmatrix![0.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![1.0]),
///     },
///     emission: Emission {
///         matrix: Steps::Constant(dmatrix![1.0, 0.0]),
///         offset: Steps::Constant(dvector![0.0]),
///         cov: Steps::Constant(dmatrix![0.01]),
///     },
/// })?;
/// // Two feedback policies u = −k x, compared on the same 50 noise realisations.
/// let policy = |k: f64| {
///     let step = LinearGaussianStep::new(dmatrix![-k], dvector![0.0], dmatrix![0.01]).unwrap();
///     LinearGaussianPolicy::new(vec![step; 21])
/// };
/// let noise = Noise::for_model(&model, 50, 7);
/// let slow = simulate(&model, &policy(0.2), &noise, ActionMode::Mean)?;
/// let fast = simulate(&model, &policy(0.8), &noise, ActionMode::Mean)?;
/// assert_eq!(slow.state(3, 0), fast.state(3, 0)); // the same initial states
/// // J = Σ_t x_tᵀ Wx x_t + u_tᵀ Wu u_t per run (reference r_t = 0).
/// let zero = Steps::Constant(DVector::zeros(1));
/// let j_slow = tracking_costs(&slow, &dmatrix![1.0], &dmatrix![0.1], &zero)?;
/// let j_fast = tracking_costs(&fast, &dmatrix![1.0], &dmatrix![0.1], &zero)?;
/// let mean = |j: &[f64]| j.iter().sum::<f64>() / j.len() as f64;
/// assert!(mean(&j_fast) < mean(&j_slow));
/// # Ok::<(), apcd::Error>(())
/// ```
///
/// To simulate many policies on one model, build a [`Simulator`] once; [`Noise`] documents
/// the draws and their order.
///
/// # Errors
/// As [`Simulator::run_into`].
pub fn simulate<P: BatchPolicy + ?Sized>(
    model: &LinearGaussianModel,
    policy: &P,
    noise: &Noise,
    mode: ActionMode,
) -> Result<Rollout> {
    Simulator::new(model).run(policy, noise, mode)
}

// ---------------------------------------------------------------------------------------
// Block kernels
// ---------------------------------------------------------------------------------------

/// Rows up to which the kernels accumulate in a local array (registers after unrolling)
/// rather than through memory.
const LOCAL: usize = 8;

/// `acc[..rows] += A v` for a column-major `rows × cols` matrix `A`.
#[inline(always)]
fn accumulate(a: &[f64], rows: usize, cols: usize, v: &[f64], acc: &mut [f64]) {
    let acc = &mut acc[..rows];
    for (k, &vk) in v[..cols].iter().enumerate() {
        let col = &a[k * rows..(k + 1) * rows];
        for (o, &c) in acc.iter_mut().zip(col) {
            *o += c * vk;
        }
    }
}

/// `out += A v` for a column-major `rows × cols` matrix `A`: `out_i += Σ_k A_ik v_k`, the
/// terms added in the order `k = 0, 1, …`.
#[inline(always)]
pub(crate) fn matvec_acc(a: &[f64], rows: usize, cols: usize, v: &[f64], out: &mut [f64]) {
    if rows <= LOCAL {
        let mut acc = [0.0f64; LOCAL];
        acc[..rows].copy_from_slice(&out[..rows]);
        accumulate(a, rows, cols, v, &mut acc);
        out[..rows].copy_from_slice(&acc[..rows]);
    } else {
        accumulate(a, rows, cols, v, out);
    }
}

/// `out = A v + b` for a column-major `rows × cols` matrix `A`: starting from `b_i`, the
/// terms `A_ik v_k` added in the order `k = 0, 1, …`.
#[inline(always)]
pub(crate) fn affine(a: &[f64], rows: usize, cols: usize, v: &[f64], b: &[f64], out: &mut [f64]) {
    affine_noise(a, rows, cols, v, b, None, out);
}

/// `out = A v + b (+ L e)`: [`affine`] followed by the terms of `L e` (`L` square).
#[inline(always)]
fn affine_noise(
    a: &[f64],
    rows: usize,
    cols: usize,
    v: &[f64],
    b: &[f64],
    noise: Option<(&[f64], &[f64])>,
    out: &mut [f64],
) {
    if rows <= LOCAL {
        let mut acc = [0.0f64; LOCAL];
        acc[..rows].copy_from_slice(&b[..rows]);
        accumulate(a, rows, cols, v, &mut acc);
        if let Some((l, e)) = noise {
            accumulate(l, rows, rows, e, &mut acc);
        }
        out[..rows].copy_from_slice(&acc[..rows]);
    } else {
        out[..rows].copy_from_slice(&b[..rows]);
        accumulate(a, rows, cols, v, out);
        if let Some((l, e)) = noise {
            accumulate(l, rows, rows, e, out);
        }
    }
}

/// `X_0 = m_0 1ᵀ + L_0 E⁰`.
fn initial_block(n: usize, m0: &[f64], l0: Option<&[f64]>, draws: &[f64], x: &mut [f64]) {
    for (col, e) in x.chunks_exact_mut(n).zip(draws.chunks_exact(n)) {
        col.copy_from_slice(m0);
        if let Some(l) = l0 {
            matvec_acc(l, n, n, e, col);
        }
    }
}

struct StepTransition<'a> {
    f: &'a [f64],
    f_off: &'a [f64],
    noise: Option<&'a [f64]>,
    draws: &'a [f64],
    /// `X_{t+1}` (`n × R`).
    next: &'a mut [f64],
}

struct StepEmission<'a> {
    g: &'a [f64],
    g_off: &'a [f64],
    noise: &'a [f64],
    draws: &'a [f64],
    /// `Z_t` (`p × R`).
    out: &'a mut [f64],
}

/// Calls [`step_block`] with literal dimensions for common `(n, m, p)`, so that the
/// inlined kernels unroll; other sizes run the same code with run-time dimensions.
fn dispatch_step(
    n: usize,
    m: usize,
    p: usize,
    x: &[f64],
    u: &[f64],
    em: StepEmission<'_>,
    tr: Option<StepTransition<'_>>,
) {
    match (n, m, p) {
        (1, 1, 1) => step_block(1, 1, 1, x, u, em, tr),
        (2, 1, 1) => step_block(2, 1, 1, x, u, em, tr),
        (2, 1, 2) => step_block(2, 1, 2, x, u, em, tr),
        (2, 2, 2) => step_block(2, 2, 2, x, u, em, tr),
        (4, 2, 2) => step_block(4, 2, 2, x, u, em, tr),
        (4, 2, 4) => step_block(4, 2, 4, x, u, em, tr),
        _ => step_block(n, m, p, x, u, em, tr),
    }
}

/// One step of every run: `Z_t = G Ξ_t + g 1ᵀ + chol(R) Eᵛ_t` and, before the horizon,
/// `X_{t+1} = F Ξ_t + f 1ᵀ + L Eʷ_t`, with `Ξ_t = [X_t; U_t]`.
#[inline(always)]
fn step_block(
    n: usize,
    m: usize,
    p: usize,
    x: &[f64],
    u: &[f64],
    em: StepEmission<'_>,
    mut tr: Option<StepTransition<'_>>,
) {
    let d = n + m;
    let runs = x.len() / n;
    let mut xi = [0.0f64; 16];
    let mut xi_heap = Vec::new();
    let xi: &mut [f64] = if d <= xi.len() {
        &mut xi[..d]
    } else {
        xi_heap.resize(d, 0.0);
        &mut xi_heap
    };
    for r in 0..runs {
        xi[..n].copy_from_slice(&x[r * n..(r + 1) * n]);
        xi[n..d].copy_from_slice(&u[r * m..(r + 1) * m]);
        affine_noise(
            em.g,
            p,
            d,
            xi,
            em.g_off,
            Some((em.noise, &em.draws[r * p..(r + 1) * p])),
            &mut em.out[r * p..(r + 1) * p],
        );
        if let Some(tr) = tr.as_mut() {
            affine_noise(
                tr.f,
                n,
                d,
                xi,
                tr.f_off,
                tr.noise.map(|l| (l, &tr.draws[r * n..(r + 1) * n])),
                &mut tr.next[r * n..(r + 1) * n],
            );
        }
    }
}
