//! Closed-loop simulation of a nonlinear model under a policy, with the common random
//! numbers of the linear simulation ([`crate::linear::Noise`]): [`simulate`].

use nalgebra::DMatrix;

use super::model::NonlinearModel;
use crate::error::{Error, Result};
use crate::linalg::check_shape as shape;
use crate::linear::{ActionMode, BatchPolicy, Noise, Rollout, Simulator};

/// `out += L e` for a column-major `rows × rows` factor `L`.
fn add_factor_times(l: &[f64], e: &[f64], out: &mut [f64]) {
    let rows = out.len();
    for (j, &ej) in e.iter().enumerate() {
        for (o, &lij) in out.iter_mut().zip(&l[j * rows..(j + 1) * rows]) {
            *o += lij * ej;
        }
    }
}

/// The first run of a `dim × R` block with a non-finite entry.
fn first_non_finite(block: &[f64], dim: usize) -> Option<usize> {
    block
        .chunks_exact(dim.max(1))
        .position(|c| c.iter().any(|v| !v.is_finite()))
}

fn check_block(what: &str, block: &[f64], dim: usize, step: usize) -> Result<()> {
    match first_non_finite(block, dim) {
        None => Ok(()),
        Some(run) => Err(Error::SimulationNotFinite {
            what: what.into(),
            run,
            step,
        }),
    }
}

/// Simulates `R = noise.shape().runs` runs of a policy in the nonlinear model
/// (docs/nonlinear.md §9), with the draws and conventions of
/// [`crate::linear::simulate`]:
///
/// ```text
/// x_0     = m_0 + L_0 e⁰                                  P_0 = L_0 L_0ᵀ
/// u_t     = μ_t(x_t)                      (ActionMode::Mean: the policy's mean action)
///         = μ_t(x_t) + chol(Σ_t) eᵘ_t     (ActionMode::Sampled; a mixture first picks a
///                                          component with the uniform draw s_t)
/// z_t     = h_t(x_t, u_t) + chol(R_t) eᵛ_t,   t = 0..T
/// x_{t+1} = f_t(x_t, u_t) + L_t eʷ_t,         t = 0..T−1   Q_t = L_t L_tᵀ
/// ```
///
/// The factors `L_0`, `L_t`, `chol(R_t)` are those the linear simulation uses for the same
/// covariances (Cholesky factors, or padded eigenvector factors for singular ones), and
/// the draws `e` are the [`Noise`]'s, so a linear model written as a nonlinear one gives
/// the linear simulation's rollout for the same noise, and policies simulated on the
/// same noise are compared with common random numbers. A learned policy about the final
/// linearisation is the affine policy of the policy file (for V-APCD the mixture with the
/// weights from each component's `state_mean`, `state_cov`), evaluated here through the
/// nonlinear `f_t`, `h_t`.
///
/// # Errors
/// [`Error::StepCount`] if the policy's or the noise's horizon is not the model's;
/// [`Error::Shape`] if the policy's or the noise's dimensions do not match the model's;
/// [`Error::SimulationNotFinite`] naming the run and the step where a state, an action or
/// a feature first stops being finite (the closed loop diverged).
pub fn simulate<P: BatchPolicy + ?Sized>(
    model: &NonlinearModel,
    policy: &P,
    noise: &Noise,
    mode: ActionMode,
) -> Result<Rollout> {
    let (n, m, p, horizon) = (
        model.state_dim(),
        model.action_dim(),
        model.feature_dim(),
        model.horizon(),
    );
    let runs = noise.shape().runs;
    crate::linear::check_simulation_inputs(policy, noise, horizon, n, m, p)?;

    let factors = Simulator::new(model.gaussian_parts());
    let fun = model.functions();
    let mut out = Rollout::new();
    // The checked noise has the model's horizon and dimensions.
    out.reshape(noise.shape());
    let (bn, bm, bp) = (n * runs, m * runs, p * runs);
    let mut x = DMatrix::zeros(n, runs);
    let mut u = DMatrix::zeros(m, runs);
    initial_states(&factors, noise, x.as_mut_slice());
    check_block("state", x.as_slice(), n, 0)?;
    out.states[..bn].copy_from_slice(x.as_slice());
    for t in 0..=horizon {
        match mode {
            ActionMode::Mean => policy.mean_actions(t, &x, &mut u),
            ActionMode::Sampled => policy.sample_actions(t, &x, noise.action_draws(t), &mut u),
        }
        shape("policy action", Some(t), u.nrows(), u.ncols(), m, runs)?;
        check_block("action", u.as_slice(), m, t)?;
        out.actions[t * bm..(t + 1) * bm].copy_from_slice(u.as_slice());
        let z = &mut out.features[t * bp..(t + 1) * bp];
        features(&factors, fun, t, noise, x.as_slice(), u.as_slice(), z);
        check_block("feature", z, p, t)?;
        if t < horizon {
            let next = &mut out.states[(t + 1) * bn..(t + 2) * bn];
            transition(&factors, fun, t, noise, x.as_slice(), u.as_slice(), next);
            check_block("state", next, n, t + 1)?;
            x.as_mut_slice().copy_from_slice(next);
        }
    }
    Ok(out)
}

/// `x_0 = m_0 + L_0 e⁰` for every run.
fn initial_states(factors: &Simulator, noise: &Noise, x: &mut [f64]) {
    let n = factors.initial_mean().len();
    let draws = noise.initial();
    for (r, col) in x.chunks_exact_mut(n.max(1)).enumerate() {
        col.copy_from_slice(factors.initial_mean());
        if let Some(l) = factors.initial_noise_factor() {
            add_factor_times(l, draws.column(r).as_slice(), col);
        }
    }
}

/// `z_t = h_t(x_t, u_t) + chol(R_t) eᵛ_t` for every run.
fn features(
    factors: &Simulator,
    fun: &dyn super::ModelFunctions,
    t: usize,
    noise: &Noise,
    x: &[f64],
    u: &[f64],
    z: &mut [f64],
) {
    let (n, m, p) = (fun.state_dim(), fun.action_dim(), fun.feature_dim());
    let draws = noise.measurement(t);
    let chol = factors.feature_noise_factor(t);
    for (r, zr) in z.chunks_exact_mut(p).enumerate() {
        fun.feature(t, &x[r * n..(r + 1) * n], &u[r * m..(r + 1) * m], zr);
        add_factor_times(chol, draws.column(r).as_slice(), zr);
    }
}

/// `x_{t+1} = f_t(x_t, u_t) + L_t eʷ_t` for every run.
fn transition(
    factors: &Simulator,
    fun: &dyn super::ModelFunctions,
    t: usize,
    noise: &Noise,
    x: &[f64],
    u: &[f64],
    next: &mut [f64],
) {
    let (n, m) = (fun.state_dim(), fun.action_dim());
    let draws = noise.process(t);
    let factor = factors.process_noise_factor(t);
    for (r, xr) in next.chunks_exact_mut(n).enumerate() {
        fun.transition(t, &x[r * n..(r + 1) * n], &u[r * m..(r + 1) * m], xr);
        if let Some(l) = factor {
            add_factor_times(l, draws.column(r).as_slice(), xr);
        }
    }
}
