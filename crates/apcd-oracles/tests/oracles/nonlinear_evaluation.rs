//! The evaluation of policies in nonlinear models (docs/nonlinear.md §9.10) against
//! independent computations: the particle estimate of `log p(Z; π)` against the exact
//! Kalman-filter value of a linear model written as a nonlinear one, and against a dense
//! quadrature of the pendulum's closed loop over one step; the MAP start against the
//! linear posterior mean and against the test's own objective; the noise-free closed loop
//! against the test's own pendulum equations.

use crate::common;
use crate::nonlinear_linear::as_nonlinear;

use std::sync::Arc;

use apcd::evaluation::{
    closed_loop_log_likelihood, feature_path, initial_state_map, noise_free_closed_loop,
    nonlinear_closed_loop, nonlinear_feature_path, nonlinear_particle_log_likelihood,
    posterior_initial_mean, ParticleSettings,
};
use apcd::linear::{InitialState, LinearGaussianPolicy, LinearGaussianStep, MixturePolicy, Prior};
use apcd::nonlinear::{NonlinearModel, NonlinearParams, Pendulum};
use apcd::{Demonstrations, Steps};
use common::*;
use nalgebra::{DMatrix, DVector};

const SETTINGS: ParticleSettings = ParticleSettings {
    particles: 2000,
    replicas: 16,
    seed: 3,
};

fn random_policy(
    r: &mut rand_chacha::ChaCha8Rng,
    n: usize,
    m: usize,
    horizon: usize,
) -> LinearGaussianPolicy {
    LinearGaussianPolicy::new(
        (0..=horizon)
            .map(|_| {
                LinearGaussianStep::new(
                    randn(r, m, n, 0.4),
                    randv(r, m, 0.5),
                    random_psd(r, m, m, 0.5),
                )
                .unwrap()
            })
            .collect(),
    )
}

#[test]
fn particle_estimate_in_a_linear_model_written_as_nonlinear_is_the_kalman_value() {
    let o = ModelOptions {
        n: 2,
        m: 1,
        p: 2,
        horizon: 6,
        time_varying: true,
        q_rank: 2,
        p0_rank: 1,
    };
    let mut r = rng(71);
    let model = random_model(&mut r, o);
    let nl = as_nonlinear(&model, true);
    let policy = random_policy(&mut r, o.n, o.m, o.horizon);
    let (xs, us) = noise_free_closed_loop(&model, &policy, &model.params().initial.mean);
    let mean = feature_path(&model, &xs, &us);
    let rows = mean
        .iter()
        .enumerate()
        .map(|(t, z)| {
            (0..o.p)
                .map(|i| (t != 3 || i == 1).then_some(z[i] + 0.5 * normal(&mut r)))
                .collect()
        })
        .collect();
    let demos = Demonstrations::new(o.p, vec![rows]).unwrap();
    let exact = closed_loop_log_likelihood(&model, &policy, &demos, 0).unwrap();
    let est = nonlinear_particle_log_likelihood(&nl, &policy, &demos, 0, SETTINGS, &|| {}).unwrap();
    eprintln!(
        "linear as nonlinear: exact {exact}, particle {} ± {}",
        est.log_likelihood, est.standard_error
    );
    assert!(
        est.standard_error > 0.0 && est.standard_error < 0.05,
        "se {}",
        est.standard_error
    );
    assert!(
        (est.log_likelihood - exact).abs() <= 3.5 * est.standard_error,
        "estimate {} ± {} vs exact {exact}",
        est.log_likelihood,
        est.standard_error
    );
    // Through a one-component mixture of the same policy (the V-APCD code path).
    let comp = apcd::linear::vanilla_component(&model, &demos, 0).unwrap();
    let exact_c = closed_loop_log_likelihood(&model, &comp.policy, &demos, 0).unwrap();
    let mix = MixturePolicy::new(vec![comp]);
    let est_c = nonlinear_particle_log_likelihood(&nl, &mix, &demos, 0, SETTINGS, &|| {}).unwrap();
    assert!(
        (est_c.log_likelihood - exact_c).abs() <= 3.5 * est_c.standard_error,
        "mixture: estimate {} ± {} vs exact {exact_c}",
        est_c.log_likelihood,
        est_c.standard_error
    );
}

/// The pendulum of these checks: `Δt = 0.1`, `l = 1`, `m = 1`, `g = 9.81`, `b = 0.2`.
const PEND: (f64, f64, f64, f64, f64) = (0.1, 1.0, 1.0, 9.81, 0.2);

fn pendulum_model(horizon: usize) -> NonlinearModel {
    let (dt, l, mass, g, b) = PEND;
    NonlinearModel::new(NonlinearParams {
        horizon,
        functions: Arc::new(Pendulum::new(dt, l, mass, g, b).unwrap()),
        initial: InitialState {
            mean: DVector::from_vec(vec![0.5, 0.0]),
            cov: DMatrix::from_diagonal(&DVector::from_vec(vec![0.04, 0.09])),
        },
        process_cov: Steps::Constant(DMatrix::from_diagonal(&DVector::from_vec(vec![1e-3, 4e-3]))),
        prior: Prior {
            gain: Steps::Constant(DMatrix::from_row_slice(1, 2, &[-0.3, -0.1])),
            offset: Steps::Constant(DVector::from_vec(vec![0.1])),
            cov: Steps::Constant(DMatrix::from_element(1, 1, 0.5)),
        },
        feature_cov: Steps::Constant(DMatrix::from_diagonal(&DVector::from_vec(vec![0.01, 0.01]))),
    })
    .unwrap()
}

/// The policy `u_t ~ N(K x + k, Σ)` of the quadrature check.
const GAIN: [f64; 2] = [-1.0, -0.5];
const OFFSET: f64 = 0.2;
const SIGMA: f64 = 0.25;

fn pendulum_policy(horizon: usize) -> LinearGaussianPolicy {
    LinearGaussianPolicy::new(
        (0..=horizon)
            .map(|_| {
                LinearGaussianStep::new(
                    DMatrix::from_row_slice(1, 2, &GAIN),
                    DVector::from_vec(vec![OFFSET]),
                    DMatrix::from_element(1, 1, SIGMA),
                )
                .unwrap()
            })
            .collect(),
    )
}

/// `log N(z; (sin θ, −cos θ), 0.01 I)` (l = 1).
fn log_feature_density(z: [f64; 2], theta: f64) -> f64 {
    let r = 0.01;
    let (a, b) = (z[0] - theta.sin(), z[1] + theta.cos());
    -(2.0 * std::f64::consts::PI * r).ln() - 0.5 * (a * a + b * b) / r
}

/// `log p(z_0, z_1; π)` of the pendulum's closed loop over one step by dense quadrature
/// (the trapezoidal rule, spectrally accurate for these smooth Gaussian integrands): the
/// features depend on `θ` only, and given `x_0` the next angle is Gaussian,
/// `θ_1 = θ_0 + Δt θ̇_1 + w_θ` with `u_0 ~ N(K x_0 + k, Σ)` entering linearly:
///
/// `p(Z) = ∫ N(x_0; m_0, P_0) N(z_0; h(θ_0), R) ∫ N(θ_1; μ(x_0), s²) N(z_1; h(θ_1), R) dθ_1 dx_0`,
///
/// `μ(x_0) = θ_0 + Δt (θ̇_0 + Δt a(x_0, K x_0 + k))`, `s² = (Δt²/(m l²))² Σ + Q_θθ`.
fn pendulum_quadrature(z: [[f64; 2]; 2]) -> f64 {
    let (dt, l, mass, g, b) = PEND;
    let (s0, s1) = (0.04f64.sqrt(), 0.09f64.sqrt());
    let q_theta = 1e-3;
    let gain_u = dt * dt / (mass * l * l);
    let s = (gain_u * gain_u * SIGMA + q_theta).sqrt();
    let h = 0.05;
    let nodes: Vec<f64> = (-200..=200).map(|i| i as f64 * h).collect();
    let phi = |e: f64| (-0.5 * e * e).exp() / (2.0 * std::f64::consts::PI).sqrt();
    let mut total = 0.0;
    for &e0 in &nodes {
        let th0 = 0.5 + s0 * e0;
        let outer0 = phi(e0) * log_feature_density(z[0], th0).exp();
        for &e1 in &nodes {
            let dth0 = s1 * e1;
            let u = GAIN[0] * th0 + GAIN[1] * dth0 + OFFSET;
            let acc = -(g / l) * th0.sin() - b * dth0 / (mass * l * l) + u / (mass * l * l);
            let mu = th0 + dt * (dth0 + dt * acc);
            let inner: f64 = nodes
                .iter()
                .map(|&e2| phi(e2) * log_feature_density(z[1], mu + s * e2).exp())
                .sum::<f64>()
                * h;
            total += outer0 * phi(e1) * inner;
        }
    }
    (total * h * h).ln()
}

#[test]
fn particle_estimate_in_the_pendulum_is_the_dense_quadrature() {
    let model = pendulum_model(1);
    let policy = pendulum_policy(1);
    // Features near where the pendulum swings (θ ≈ 0.55, then 0.5).
    let z = [
        [0.55f64.sin() + 0.03, -0.55f64.cos()],
        [0.5f64.sin(), -0.5f64.cos() - 0.02],
    ];
    let demos = Demonstrations::new(
        2,
        vec![z
            .iter()
            .map(|r| r.iter().map(|&v| Some(v)).collect())
            .collect()],
    )
    .unwrap();
    let quad = pendulum_quadrature(z);
    let est =
        nonlinear_particle_log_likelihood(&model, &policy, &demos, 0, SETTINGS, &|| {}).unwrap();
    eprintln!(
        "pendulum: quadrature {quad}, particle {} ± {}",
        est.log_likelihood, est.standard_error
    );
    assert!(quad.is_finite());
    assert!(
        est.standard_error > 0.0 && est.standard_error < 0.02,
        "se {}",
        est.standard_error
    );
    assert!(
        (est.log_likelihood - quad).abs() <= 3.5 * est.standard_error,
        "estimate {} ± {} vs quadrature {quad}",
        est.log_likelihood,
        est.standard_error
    );
}

#[test]
fn map_start_of_a_linear_model_is_the_kalman_posterior_mean() {
    for (seed, p0_rank) in [(5u64, 2usize), (6, 1), (7, 0)] {
        let o = ModelOptions {
            n: 2,
            m: 2,
            p: 3,
            horizon: 2,
            time_varying: true,
            q_rank: 2,
            p0_rank,
        };
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let nl = as_nonlinear(&model, true);
        let rows = (0..=o.horizon)
            .map(|t| {
                (0..o.p)
                    .map(|i| (t > 0 || i != 1).then(|| normal(&mut r)))
                    .collect()
            })
            .collect();
        let demos = Demonstrations::new(o.p, vec![rows]).unwrap();
        let want = posterior_initial_mean(&model, &demos, 0).unwrap();
        let got = initial_state_map(&nl, &demos, 0).unwrap();
        assert!(
            (&got - &want).amax() < 1e-10 * (1.0 + want.amax()),
            "P_0 of rank {p0_rank}: {got} vs {want}"
        );
    }
}

#[test]
fn map_start_of_the_pendulum_minimises_its_negative_log_posterior() {
    let model = pendulum_model(3);
    // The test's own J over ξ_0 = (θ, θ̇, u): prior N(m_ξ, P_ξ) of x_0 ~ N(m_0, P_0),
    // u_0 ~ ρ_0 (K = (-0.3, -0.1), k = 0.1, S = 0.5), and z_0 = h(θ) + v.
    let m0 = [0.5, 0.0];
    let p0 = DMatrix::from_diagonal(&DVector::from_vec(vec![0.04, 0.09]));
    let k = DMatrix::from_row_slice(1, 2, &[-0.3, -0.1]);
    let mut pxi = DMatrix::zeros(3, 3);
    pxi.view_mut((0, 0), (2, 2)).copy_from(&p0);
    let kp = &k * &p0;
    pxi.view_mut((2, 0), (1, 2)).copy_from(&kp);
    pxi.view_mut((0, 2), (2, 1)).copy_from(&kp.transpose());
    pxi[(2, 2)] = (&kp * k.transpose())[(0, 0)] + 0.5;
    let mxi = DVector::from_vec(vec![m0[0], m0[1], -0.3 * m0[0] - 0.1 * m0[1] + 0.1]);
    let pinv = pxi.clone().try_inverse().unwrap();
    for (i, theta) in [0.9f64, 1.6, -0.4].into_iter().enumerate() {
        let z = [theta.sin() + 0.05, -theta.cos()];
        let rows = vec![vec![Some(z[0]), Some(z[1])]; 4];
        let demos = Demonstrations::new(2, vec![rows]).unwrap();
        let j = |xi: &DVector<f64>| {
            let d = xi - &mxi;
            0.5 * d.dot(&(&pinv * &d)) - log_feature_density(z, xi[0])
        };
        let x0 = initial_state_map(&model, &demos, 0).unwrap();
        // The action at the MAP given x_0: the prior's conditional mean (z_0 does not
        // see u_0).
        let u = mxi[2]
            + (pxi.view((2, 0), (1, 2)) * p0.clone().try_inverse().unwrap())
                .dot(&(&x0 - DVector::from_vec(m0.to_vec())).transpose());
        let star = DVector::from_vec(vec![x0[0], x0[1], u]);
        let j0 = j(&star);
        for c in 0..3 {
            let hstep = 1e-5;
            let mut a = star.clone();
            a[c] += hstep;
            let mut b = star.clone();
            b[c] -= hstep;
            let grad = (j(&a) - j(&b)) / (2.0 * hstep);
            assert!(grad.abs() < 1e-6, "case {i}: ∂J/∂ξ_{c} = {grad:.2e}");
        }
        let mut r = rng(90 + i as u64);
        for _ in 0..50 {
            let d = randv(&mut r, 3, 0.05);
            assert!(j(&(&star + &d)) >= j0, "case {i}: a perturbation lowers J");
        }
        // Beyond the prior mean: z_0 moved the start.
        assert!((x0[0] - m0[0]).abs() > 1e-3, "case {i}: {x0}");
    }
}

#[test]
fn noise_free_closed_loop_follows_the_pendulum_equations() {
    let (dt, l, mass, g, b) = PEND;
    let horizon = 20;
    let model = pendulum_model(horizon);
    let policy = pendulum_policy(horizon);
    let x0 = DVector::from_vec(vec![0.7, -0.2]);
    let (xs, us) = nonlinear_closed_loop(&model, &policy, &x0).unwrap();
    let zs = nonlinear_feature_path(&model, &xs, &us).unwrap();
    let mut x = [0.7, -0.2];
    for t in 0..=horizon {
        let u = GAIN[0] * x[0] + GAIN[1] * x[1] + OFFSET;
        assert!((xs[t][0] - x[0]).abs() < 1e-13 && (xs[t][1] - x[1]).abs() < 1e-13);
        assert!((us[t][0] - u).abs() < 1e-13);
        assert!((zs[t][0] - l * x[0].sin()).abs() < 1e-13);
        assert!((zs[t][1] + l * x[0].cos()).abs() < 1e-13);
        let acc = -(g / l) * x[0].sin() - b * x[1] / (mass * l * l) + u / (mass * l * l);
        let w = x[1] + dt * acc;
        x = [x[0] + dt * w, w];
    }
}
