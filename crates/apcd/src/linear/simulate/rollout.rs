//! The trajectories of simulated runs ([`Rollout`]) and their tracking costs
//! ([`tracking_costs`]).

use nalgebra::{DMatrix, DMatrixView, DVector, DVectorView, Dyn};

use super::super::kernels::{avx2_or_portable, quad_form};
use super::RunShape;
use crate::demos::Demonstrations;
use crate::error::Result;
use crate::linalg::check_shape as shape;
use crate::steps::Steps;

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
    shape: RunShape,
    pub(crate) states: Vec<f64>,
    pub(crate) actions: Vec<f64>,
    pub(crate) features: Vec<f64>,
}

impl Rollout {
    /// An empty rollout, to be filled by [`super::Simulator::run_into`].
    pub fn new() -> Self {
        Self::default()
    }

    pub(crate) fn reshape(&mut self, shape: RunShape) {
        let len = shape.runs * (shape.horizon + 1);
        self.shape = shape;
        self.states.resize(len * shape.state_dim, 0.0);
        self.actions.resize(len * shape.action_dim, 0.0);
        self.features.resize(len * shape.feature_dim, 0.0);
    }

    /// The number of runs `R`, the number of transitions `T` (each run has `T + 1` steps)
    /// and the dimensions `n`, `m`, `p` of the states, actions and features.
    pub fn shape(&self) -> RunShape {
        self.shape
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

    /// The states of step `t`: the `n × R` block `[x_t of run 0 … run R−1]`.
    pub fn states_at(&self, t: usize) -> DMatrixView<'_, f64> {
        self.shape.step_block(&self.states, t, self.shape.state_dim)
    }

    /// The actions of step `t` (`m × R`).
    pub fn actions_at(&self, t: usize) -> DMatrixView<'_, f64> {
        self.shape
            .step_block(&self.actions, t, self.shape.action_dim)
    }

    /// The features of step `t` (`p × R`).
    pub fn features_at(&self, t: usize) -> DMatrixView<'_, f64> {
        self.shape
            .step_block(&self.features, t, self.shape.feature_dim)
    }

    fn run_block<'a>(
        &self,
        data: &'a [f64],
        r: usize,
        dim: usize,
    ) -> DMatrixView<'a, f64, Dyn, Dyn> {
        assert!(
            r < self.shape.runs,
            "run {r} out of range ({} runs)",
            self.shape.runs
        );
        DMatrixView::from_slice_with_strides_generic(
            &data[r * dim..],
            Dyn(dim),
            Dyn(self.shape.horizon + 1),
            Dyn(1),
            Dyn(dim * self.shape.runs),
        )
    }

    /// Run `r`'s states: the `n × (T+1)` matrix `[x_0 … x_T]` (a strided view).
    pub fn run_states(&self, r: usize) -> DMatrixView<'_, f64, Dyn, Dyn> {
        self.run_block(&self.states, r, self.shape.state_dim)
    }

    /// Run `r`'s actions: the `m × (T+1)` matrix `[u_0 … u_T]`.
    pub fn run_actions(&self, r: usize) -> DMatrixView<'_, f64, Dyn, Dyn> {
        self.run_block(&self.actions, r, self.shape.action_dim)
    }

    /// Run `r`'s features: the `p × (T+1)` matrix `[z_0 … z_T]`.
    pub fn run_features(&self, r: usize) -> DMatrixView<'_, f64, Dyn, Dyn> {
        self.run_block(&self.features, r, self.shape.feature_dim)
    }

    fn entry<'a>(&self, data: &'a [f64], r: usize, t: usize, dim: usize) -> DVectorView<'a, f64> {
        assert!(
            r < self.shape.runs,
            "run {r} out of range ({} runs)",
            self.shape.runs
        );
        let o = (t * self.shape.runs + r) * dim;
        DVectorView::from_slice(&data[o..o + dim], dim)
    }

    /// `x_t` of run `r`.
    pub fn state(&self, r: usize, t: usize) -> DVectorView<'_, f64> {
        self.entry(&self.states, r, t, self.shape.state_dim)
    }

    /// `u_t` of run `r`.
    pub fn action(&self, r: usize, t: usize) -> DVectorView<'_, f64> {
        self.entry(&self.actions, r, t, self.shape.action_dim)
    }

    /// `z_t` of run `r`.
    pub fn feature(&self, r: usize, t: usize) -> DVectorView<'_, f64> {
        self.entry(&self.features, r, t, self.shape.feature_dim)
    }

    /// `(T+1, R, dim)` → `(R, T+1, dim)`, row-major.
    fn by_run(&self, data: &[f64], dim: usize) -> Vec<f64> {
        let (runs, steps) = (self.shape.runs, self.shape.horizon + 1);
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
        self.by_run(&self.states, self.shape.state_dim)
    }

    /// The actions as a row-major array of shape `(R, T+1, m)`.
    pub fn actions_by_run(&self) -> Vec<f64> {
        self.by_run(&self.actions, self.shape.action_dim)
    }

    /// The features as a row-major array of shape `(R, T+1, p)`.
    pub fn features_by_run(&self) -> Vec<f64> {
        self.by_run(&self.features, self.shape.feature_dim)
    }

    /// The feature sequences `(z_0 … z_T)` of the given runs as demonstrations (in that
    /// order), e.g. a teacher's rollout as the student's data (docs/derivation.md §5).
    ///
    /// # Errors
    /// [`crate::Error::NoSequences`] for no runs.
    ///
    /// # Panics
    /// If a run is out of range.
    pub fn feature_demonstrations(&self, runs: &[usize]) -> Result<Demonstrations> {
        let p = self.shape.feature_dim;
        let mut data = Vec::with_capacity(runs.len() * (self.shape.horizon + 1) * p);
        for &r in runs {
            for t in 0..=self.shape.horizon {
                data.extend_from_slice(self.feature(r, t).as_slice());
            }
        }
        Demonstrations::from_nan_vec(runs.len(), self.shape.horizon + 1, p, data)
    }
}

/// The weights and the reference of the tracking cost of docs/derivation.md §4–5
/// ([`tracking_costs`], [`super::Simulator::tracking_costs`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct TrackingWeights<'a> {
    /// `Wx` (`n × n`).
    pub(crate) state: &'a DMatrix<f64>,
    /// `Wu` (`m × m`).
    pub(crate) action: &'a DMatrix<f64>,
    /// `r_t`, `t = 0..T` (`Steps::Constant` for a fixed set point).
    pub(crate) reference: &'a Steps<DVector<f64>>,
}

impl TrackingWeights<'_> {
    /// Checks the shapes against `n`, `m` and the `T + 1` steps.
    ///
    /// # Errors
    /// As [`tracking_costs`].
    pub(super) fn check(&self, n: usize, m: usize, horizon: usize) -> Result<()> {
        let (wx, wu) = (self.state, self.action);
        shape("Wx", None, wx.nrows(), wx.ncols(), n, n)?;
        shape("Wu", None, wu.nrows(), wu.ncols(), m, m)?;
        self.reference.check_len("reference", horizon + 1)?;
        for (step, r) in self.reference.entries() {
            shape("reference", step, r.len(), 1, n, 1)?;
        }
        Ok(())
    }
}

/// The per-run tracking cost of docs/derivation.md §4–5,
///
/// `J_r = Σ_{t=0}^{T} (x_t − r_t)ᵀ Wx (x_t − r_t) + u_tᵀ Wu u_t`,
///
/// for every run of the rollout (`reference` gives `r_t`; `Steps::Constant` for a fixed
/// set point). [`super::Simulator::tracking_costs`] gives the same costs without storing
/// the rollout.
///
/// # Errors
/// [`crate::Error::Shape`] if `Wx` is not `n × n`, `Wu` not `m × m` or a reference not of length
/// `n`; [`crate::Error::StepCount`] if a per-step reference does not have `T + 1` entries.
pub fn tracking_costs(
    rollout: &Rollout,
    wx: &DMatrix<f64>,
    wu: &DMatrix<f64>,
    reference: &Steps<DVector<f64>>,
) -> Result<Vec<f64>> {
    let RunShape {
        runs,
        horizon,
        state_dim: n,
        action_dim: m,
        ..
    } = rollout.shape;
    let weights = TrackingWeights {
        state: wx,
        action: wu,
        reference,
    };
    weights.check(n, m, horizon)?;
    let mut costs = vec![0.0; runs];
    for t in 0..=horizon {
        let xs = &rollout.states[t * runs * n..(t + 1) * runs * n];
        let us = &rollout.actions[t * runs * m..(t + 1) * runs * m];
        add_step_costs(n, m, &weights, t, xs, us, &mut costs);
    }
    Ok(costs)
}

avx2_or_portable! {
    /// Adds step `t`'s `(x_t − r_t)ᵀ Wx (x_t − r_t) + u_tᵀ Wu u_t` to the runs' costs, for
    /// the `n × R` states and `m × R` actions of the step (column-major), with literal
    /// dimensions for the table of fixed sizes. Called for `t = 0, 1, …`, it adds every
    /// run's terms in that order. Runs the AVX2 build where
    /// [`avx2`](super::super::kernels::avx2) says so (the same numbers).
    pub(super) fn add_step_costs[](
        n: usize,
        m: usize,
        weights: &TrackingWeights<'_>,
        t: usize,
        xs: &[f64],
        us: &[f64],
        costs: &mut [f64],
    ) {
        let (wx, wu) = (weights.state.as_slice(), weights.action.as_slice());
        let r = weights.reference.at(t).as_slice();
        macro_rules! fixed {
            ($nn:literal, $mm:literal) => {
                add_costs::<$nn, $mm>(wx, wu, r, xs, us, costs)
            };
        }
        macro_rules! dynamic {
            ($nv:expr, $mv:expr) => {
                add_costs_dyn(n, m, wx, wu, r, xs, us, costs)
            };
        }
        super::super::dims::size_table!((n, m) fixed dynamic);
    }
}

/// One step of [`add_step_costs`] with run-time dimensions: per run `e = x − r`, then
/// `J += eᵀ Wx e + uᵀ Wu u`.
#[allow(clippy::too_many_arguments)]
fn add_costs_dyn(
    n: usize,
    m: usize,
    wx: &[f64],
    wu: &[f64],
    r: &[f64],
    xs: &[f64],
    us: &[f64],
    costs: &mut [f64],
) {
    let mut e = vec![0.0; n];
    for ((j, x), u) in costs
        .iter_mut()
        .zip(xs.chunks_exact(n))
        .zip(us.chunks_exact(m))
    {
        for i in 0..n {
            e[i] = x[i] - r[i];
        }
        *j += quad_form(wx, &e) + quad_form(wu, u);
    }
}

/// Runs per group of [`add_costs`].
const LANES: usize = 4;

/// [`add_costs_dyn`] for fixed `n = N`, `m = M`: the runs taken [`LANES`] at a time, each
/// run's terms through the same operations in the same order as [`quad_form`] (lane by
/// lane, so the loops vectorise across the runs), the remainder run by run.
// Lane loops are indexed: the same `k` runs over several arrays of a group.
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn add_costs<const N: usize, const M: usize>(
    wx: &[f64],
    wu: &[f64],
    r: &[f64],
    xs: &[f64],
    us: &[f64],
    costs: &mut [f64],
) {
    let (wx, wu) = (&wx[..N * N], &wu[..M * M]);
    let r: &[f64; N] = r.try_into().expect("r_t of length n");
    let groups = costs.len() / LANES;
    for g in 0..groups {
        let (xg, ug) = (
            &xs[g * LANES * N..(g + 1) * LANES * N],
            &us[g * LANES * M..(g + 1) * LANES * M],
        );
        let mut e = [[0.0f64; LANES]; N];
        let mut v = [[0.0f64; LANES]; M];
        for k in 0..LANES {
            for i in 0..N {
                e[i][k] = xg[k * N + i] - r[i];
            }
            for i in 0..M {
                v[i][k] = ug[k * M + i];
            }
        }
        let qx = lane_quad_form::<N>(wx, &e);
        let qu = lane_quad_form::<M>(wu, &v);
        for k in 0..LANES {
            costs[g * LANES + k] += qx[k] + qu[k];
        }
    }
    let done = groups * LANES;
    for ((j, x), u) in costs[done..]
        .iter_mut()
        .zip(xs[done * N..].chunks_exact(N))
        .zip(us[done * M..].chunks_exact(M))
    {
        let mut e = [0.0; N];
        for i in 0..N {
            e[i] = x[i] - r[i];
        }
        let u: &[f64; M] = u.try_into().expect("u_t of length m");
        *j += quad_form(wx, &e) + quad_form(wu, u);
    }
}

/// [`quad_form`] `vᵀ A v` of [`LANES`] vectors at once (`v[i][k]` is entry `i` of vector
/// `k`), each lane through the same operations in the same order.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn lane_quad_form<const D: usize>(a: &[f64], v: &[[f64; LANES]; D]) -> [f64; LANES] {
    let mut s = [0.0f64; LANES];
    for c in 0..D {
        let col = &a[c * D..(c + 1) * D];
        let mut d = [0.0f64; LANES];
        for i in 0..D {
            for k in 0..LANES {
                d[k] += col[i] * v[i][k];
            }
        }
        for k in 0..LANES {
            s[k] += d[k] * v[c][k];
        }
    }
    s
}
