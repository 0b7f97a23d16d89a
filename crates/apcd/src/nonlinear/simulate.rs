//! Closed-loop simulation of a nonlinear model under a policy, with the common random
//! numbers of the linear simulation ([`crate::linear::Noise`]): [`simulate`].

use nalgebra::{DMatrix, DMatrixView};

use super::model::NonlinearModel;
use crate::error::{Error, Result};
use crate::linalg::check_shape as shape;
use crate::linear::{ActionMode, BatchPolicy, Noise, Rollout, Simulator};

/// `out += L e` for a column-major `rows × rows` factor `L`.
#[inline]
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
        let (xs, us) = (x.as_slice(), u.as_slice());
        // z_t = h_t(x_t, u_t) + chol(R_t) eᵛ_t
        let z = &mut out.features[t * bp..(t + 1) * bp];
        let h = |x: &[f64], u: &[f64], z: &mut [f64]| fun.feature(t, x, u, z);
        let chol = Some(factors.feature_noise_factor(t));
        noisy_step((n, m), xs, us, h, chol, noise.measurement(t), z);
        check_block("feature", z, p, t)?;
        if t < horizon {
            // x_{t+1} = f_t(x_t, u_t) + L_t eʷ_t
            let next = &mut out.states[(t + 1) * bn..(t + 2) * bn];
            let f = |x: &[f64], u: &[f64], next: &mut [f64]| fun.transition(t, x, u, next);
            let l = factors.process_noise_factor(t);
            noisy_step((n, m), xs, us, f, l, noise.process(t), next);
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

/// `out_r = g(x_r, u_r) + L e_r` for every run `r` of the step (`n × R` states `x`,
/// `m × R` actions `u`, the `dim × R` block `out`), with `e_r` column `r` of the `dim × R`
/// draws and `L` column-major `dim × dim` (no `L e_r` for `L = None`): the features
/// `z_t = h_t(x_t, u_t) + chol(R_t) eᵛ_t` and the transition
/// `x_{t+1} = f_t(x_t, u_t) + L_t eʷ_t` of every run.
fn noisy_step(
    (n, m): (usize, usize),
    x: &[f64],
    u: &[f64],
    g: impl Fn(&[f64], &[f64], &mut [f64]),
    factor: Option<&[f64]>,
    draws: DMatrixView<'_, f64>,
    out: &mut [f64],
) {
    for (r, out_r) in out.chunks_exact_mut(draws.nrows()).enumerate() {
        g(&x[r * n..(r + 1) * n], &u[r * m..(r + 1) * m], out_r);
        if let Some(l) = factor {
            add_factor_times(l, draws.column(r).as_slice(), out_r);
        }
    }
}
