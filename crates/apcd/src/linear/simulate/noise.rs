//! The common random numbers of the closed-loop simulation: [`Noise`].

use nalgebra::DMatrixView;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::super::kernels::block;
use super::super::model::LinearGaussianModel;
use super::{ActionDraws, RunShape};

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
    /// The global index of the first run held (0 unless made by [`Noise::for_runs`]).
    first_run: usize,
    shape: RunShape,
    /// `n × R`.
    pub(super) initial: Vec<f64>,
    /// `T` blocks `n × R`.
    pub(super) process: Vec<f64>,
    /// `T + 1` blocks `m × R`.
    action: Vec<f64>,
    /// `T + 1` blocks `p × R`.
    pub(super) measurement: Vec<f64>,
    /// `T + 1` blocks `1 × R`.
    selection: Vec<f64>,
}

fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
}

/// Fills `steps` blocks of `dim × runs` from the per-run streams of one kind, for the
/// runs `first..first + runs`.
fn draw_blocks(
    seed: u64,
    kind: u64,
    first: usize,
    runs: usize,
    steps: usize,
    dim: usize,
    mut draw: impl FnMut(&mut ChaCha8Rng) -> f64,
) -> Vec<f64> {
    let mut out = vec![0.0; steps * dim * runs];
    let block = dim * runs;
    for r in 0..runs {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(STREAMS_PER_RUN * (first + r) as u64 + kind);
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
    /// The draws of `shape.runs` runs of `shape.horizon` transitions from `seed`, in the
    /// order documented on [`Noise`].
    ///
    /// ```
    /// use apcd::linear::{Noise, RunShape};
    /// let a = Noise::new(RunShape::new(100, 1000, 4, 2, 2), 42);
    /// let b = Noise::new(RunShape::new(50, 10, 4, 2, 2), 42);
    /// // The same seed gives the same draws, and a smaller experiment is a prefix.
    /// assert_eq!(a.process(3).column(7), b.process(3).column(7));
    /// assert_eq!(a.initial().columns(0, 50), b.initial());
    /// ```
    pub fn new(shape: RunShape, seed: u64) -> Self {
        Self::for_runs(0, shape, seed)
    }

    /// The draws of the runs `first_run..first_run + shape.runs` of [`Noise::new`] with the
    /// same seed and dimensions: run `r` of this noise is run `first_run + r` of the whole
    /// experiment (its own streams, see [`Noise`]), so a long experiment can be simulated
    /// block of runs by block of runs with the same draws, and errors name the global run
    /// ([`Noise::first_run`]).
    ///
    /// ```
    /// use apcd::linear::{Noise, RunShape};
    /// let all = Noise::new(RunShape::new(10, 5, 2, 1, 1), 3);
    /// let block = Noise::for_runs(4, RunShape::new(3, 5, 2, 1, 1), 3);
    /// assert_eq!(block.first_run(), 4);
    /// assert_eq!(block.process(2), all.process(2).columns(4, 3));
    /// assert_eq!(block.selection(5), &all.selection(5)[4..7]);
    /// ```
    pub fn for_runs(first_run: usize, shape: RunShape, seed: u64) -> Self {
        let steps = shape.horizon + 1;
        let (first, runs) = (first_run, shape.runs);
        let normals =
            |kind, steps, dim| draw_blocks(seed, kind, first, runs, steps, dim, standard_normal);
        Self {
            first_run,
            shape,
            initial: normals(STREAM_INITIAL, 1, shape.state_dim),
            process: normals(STREAM_PROCESS, shape.horizon, shape.state_dim),
            action: normals(STREAM_ACTION, steps, shape.action_dim),
            measurement: normals(STREAM_MEASUREMENT, steps, shape.feature_dim),
            selection: draw_blocks(seed, STREAM_SELECTION, first, runs, steps, 1, |rng| {
                rng.random::<f64>()
            }),
        }
    }

    /// [`Noise::new`] with the model's horizon and dimensions.
    pub fn for_model(model: &LinearGaussianModel, runs: usize, seed: u64) -> Self {
        Self::new(RunShape::for_model(model, runs), seed)
    }

    /// [`Noise::for_runs`] with the model's horizon and dimensions: the runs
    /// `first_run..first_run + runs` of [`Noise::for_model`].
    pub fn for_model_runs(
        model: &LinearGaussianModel,
        first_run: usize,
        runs: usize,
        seed: u64,
    ) -> Self {
        Self::for_runs(first_run, RunShape::for_model(model, runs), seed)
    }

    /// All draws zero (selection draws `s_t = 0`: a mixture picks its first component of
    /// non-zero weight): the simulation is then the noise-free recursion
    /// `x_0 = m_0`, `x_{t+1} = F_t ξ_t + f_t`, `z_t = G_t ξ_t + g_t`.
    pub fn zeros(shape: RunShape) -> Self {
        let (steps, runs) = (shape.horizon + 1, shape.runs);
        let zeros = |steps: usize, dim: usize| vec![0.0; steps * dim * runs];
        Self {
            first_run: 0,
            shape,
            initial: zeros(1, shape.state_dim),
            process: zeros(shape.horizon, shape.state_dim),
            action: zeros(steps, shape.action_dim),
            measurement: zeros(steps, shape.feature_dim),
            selection: zeros(steps, 1),
        }
    }

    /// The global index of this noise's first run: `0`, or the `first_run` of
    /// [`Noise::for_runs`]. Simulation errors name runs by `first_run() + r`.
    pub fn first_run(&self) -> usize {
        self.first_run
    }

    /// The number of runs `R`, the number of transitions `T` and the lengths `n`, `m`, `p`
    /// of the initial and process, action and measurement draws.
    pub fn shape(&self) -> RunShape {
        self.shape
    }

    /// The initial draws `e⁰` (`n × R`).
    pub fn initial(&self) -> DMatrixView<'_, f64> {
        self.shape
            .step_block(&self.initial, 0, self.shape.state_dim)
    }

    /// The process draws `eʷ_t` (`n × R`), `t < T`.
    ///
    /// # Panics
    /// If `t ≥ T`.
    pub fn process(&self, t: usize) -> DMatrixView<'_, f64> {
        self.shape
            .step_block(&self.process, t, self.shape.state_dim)
    }

    /// The action draws `eᵘ_t` (`m × R`), `t ≤ T`.
    pub fn action(&self, t: usize) -> DMatrixView<'_, f64> {
        self.shape
            .step_block(&self.action, t, self.shape.action_dim)
    }

    /// The measurement draws `eᵛ_t` (`p × R`), `t ≤ T`.
    pub fn measurement(&self, t: usize) -> DMatrixView<'_, f64> {
        self.shape
            .step_block(&self.measurement, t, self.shape.feature_dim)
    }

    /// The selection draws `s_t ∈ [0, 1)` of the `R` runs, `t ≤ T`.
    pub fn selection(&self, t: usize) -> &[f64] {
        block(&self.selection, t, self.shape.runs)
    }

    /// The draws a policy consumes at step `t` in sampled mode.
    pub fn action_draws(&self, t: usize) -> ActionDraws<'_> {
        ActionDraws {
            normals: self.action_slice(t),
            uniforms: self.selection(t),
        }
    }

    fn action_slice(&self, t: usize) -> &[f64] {
        block(&self.action, t, self.shape.action_dim * self.shape.runs)
    }
}
