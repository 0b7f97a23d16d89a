//! The interface every learned (or prior) policy offers.

use rand::Rng;

/// A time-varying stochastic policy `π_t(u|x)`, `t = 0..T`.
pub trait Policy {
    /// The state type (`DVector<f64>` for linear-Gaussian models).
    type State: ?Sized;
    /// The action type.
    type Action;

    /// `T`: the policy acts at steps `t = 0..=T`.
    fn horizon(&self) -> usize;

    /// The action a deterministic controller takes: the mean action for Gaussian and
    /// mixture policies, the most likely one for finite action spaces.
    fn action(&self, t: usize, x: &Self::State) -> Self::Action;

    /// `log π_t(u|x)` (a density for continuous actions, a probability for finite ones).
    fn log_density(&self, t: usize, x: &Self::State, u: &Self::Action) -> f64;

    /// Draws `u ~ π_t(·|x)` from the given generator.
    fn sample(&self, t: usize, x: &Self::State, rng: &mut dyn Rng) -> Self::Action;
}

/// `log Σ_i exp(a_i)`, `−∞` for an empty or all-`−∞` input.
pub fn log_sum_exp(a: &[f64]) -> f64 {
    log_sum_exp_iter(a.iter().copied())
}

/// [`log_sum_exp`] of an iterator, without allocating: `m + log Σ_i exp(a_i − m)`,
/// `m = max_i a_i`. The one log-sum-exp of the library.
pub(crate) fn log_sum_exp_iter(a: impl Iterator<Item = f64> + Clone) -> f64 {
    let max = a.clone().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    max + a.map(|x| (x - max).exp()).sum::<f64>().ln()
}

/// Normalises log-weights in place, `lw_i ← lw_i − log Σ_k exp(lw_k)`: the one weight
/// normaliser in log space. Returns `false` (leaving `lw` unchanged) if every weight is
/// `−∞`.
pub(crate) fn normalize_log_weights(lw: &mut [f64]) -> bool {
    let lse = log_sum_exp(lw);
    if lse == f64::NEG_INFINITY {
        return false;
    }
    lw.iter_mut().for_each(|w| *w -= lse);
    true
}
