//! The sizes of a closed-loop simulation, shared by its draws and its trajectories:
//! [`RunShape`].

use nalgebra::DMatrixView;

use super::super::kernels::block;
use super::super::model::LinearGaussianModel;

/// The sizes of `R` closed-loop runs of `T` transitions of a model with state, action and
/// feature dimensions `n`, `m`, `p`: what a [`super::Noise`] holds draws for and a
/// [`super::Rollout`] holds trajectories of.
///
/// Both store their values step-major, one `dim × R` block per step (column `r` is run
/// `r`), as the simulation consumes and produces them.
///
/// ```
/// use apcd::linear::{Noise, RunShape};
/// let shape = RunShape::new(100, 20, 4, 2, 2);
/// let noise = Noise::new(shape, 42);
/// assert_eq!(noise.shape(), shape);
/// assert_eq!((shape.runs, shape.horizon), (100, 20));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RunShape {
    /// `R`, the number of runs.
    pub runs: usize,
    /// `T`, the number of transitions (each run has `T + 1` steps).
    pub horizon: usize,
    /// `n`, the length of a state (and of an initial or process draw).
    pub state_dim: usize,
    /// `m`, the length of an action (and of an action draw).
    pub action_dim: usize,
    /// `p`, the length of a feature vector (and of a measurement draw).
    pub feature_dim: usize,
}

impl RunShape {
    /// `runs` runs of `horizon` transitions with state, action and feature dimensions
    /// `state_dim`, `action_dim`, `feature_dim`.
    pub fn new(
        runs: usize,
        horizon: usize,
        state_dim: usize,
        action_dim: usize,
        feature_dim: usize,
    ) -> Self {
        Self {
            runs,
            horizon,
            state_dim,
            action_dim,
            feature_dim,
        }
    }

    /// `runs` runs of the model's horizon and dimensions.
    pub fn for_model(model: &LinearGaussianModel, runs: usize) -> Self {
        Self::new(
            runs,
            model.horizon(),
            model.state_dim(),
            model.action_dim(),
            model.feature_dim(),
        )
    }

    /// Step `t`'s `dim × R` block of step-major `data` (a view of
    /// `data[t·dim·R .. (t+1)·dim·R]`).
    ///
    /// # Panics
    /// If `data` holds fewer than `t + 1` blocks.
    pub(super) fn step_block<'a>(
        &self,
        data: &'a [f64],
        t: usize,
        dim: usize,
    ) -> DMatrixView<'a, f64> {
        DMatrixView::from_slice(block(data, t, dim * self.runs), dim, self.runs)
    }
}
