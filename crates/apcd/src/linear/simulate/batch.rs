//! Policies evaluated on a block of states at once: [`BatchPolicy`], [`PerColumn`],
//! [`ActionMode`], [`ActionDraws`].

use nalgebra::{DMatrix, DVector};

use super::super::policy::{LinearGaussianPolicy, MixturePolicy};
use crate::policy::Policy;

/// How the simulated policy acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionMode {
    /// The mean action `u_t = μ_t(x_t)` (docs/derivation.md §5's evaluation: `K*x + k*` for N-APCD, the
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
