//! The policy objects: log-densities are normalised densities, sampling draws from them
//! (fixed seed, tolerances from the Monte Carlo standard error), and the mean action is the
//! density's mean.

use crate::common;

use apcd::linear::{natural, vanilla};
use apcd::Policy;
use common::*;
use nalgebra::DVector;

fn one_d_model(seed: u64) -> (apcd::linear::LinearGaussianModel, apcd::Demonstrations) {
    let o = ModelOptions {
        n: 2,
        m: 1,
        p: 1,
        horizon: 3,
        time_varying: true,
        q_rank: 2,
        p0_rank: 2,
    };
    let mut r = rng(seed);
    let model = random_model(&mut r, o);
    let demos = random_demos(&mut r, 3, 4, 1, 0.0);
    (model, demos)
}

/// `∫ exp(log π(u|x)) du = 1`, `∫ u π(u|x) du = mean action` by the trapezoid rule (m = 1).
fn check_normalised<P: Policy<State = DVector<f64>, Action = DVector<f64>>>(
    p: &P,
    x: &DVector<f64>,
    what: &str,
) {
    for t in 0..=p.horizon() {
        let mean = p.action(t, x)[0];
        let (lo, hi, k) = (mean - 60.0, mean + 60.0, 240_000);
        let h = (hi - lo) / k as f64;
        let (mut mass, mut first) = (0.0, 0.0);
        for i in 0..=k {
            let u = lo + i as f64 * h;
            let w = if i == 0 || i == k { 0.5 } else { 1.0 };
            let d = p.log_density(t, x, &DVector::from_element(1, u)).exp();
            mass += w * d * h;
            first += w * u * d * h;
        }
        assert!((mass - 1.0).abs() < 1e-6, "{what}: mass {mass} at step {t}");
        assert!(
            (first - mean).abs() < 1e-6 * (1.0 + mean.abs()),
            "{what}: mean {first} vs {mean}"
        );
    }
}

#[test]
fn log_densities_are_normalised_with_the_mean_action_as_mean() {
    let (model, demos) = one_d_model(1);
    let x = DVector::from_vec(vec![0.3, -0.2]);
    check_normalised(&natural(&model, &demos).unwrap().policy, &x, "natural");
    check_normalised(
        &vanilla(&model, &demos).unwrap().policy,
        &x,
        "vanilla mixture",
    );
}

#[test]
fn samples_have_the_policy_moments() {
    let (model, demos) = one_d_model(2);
    let x = DVector::from_vec(vec![-0.4, 0.7]);
    let nat = natural(&model, &demos).unwrap().policy;
    let van = vanilla(&model, &demos).unwrap().policy;
    let mut r = rng(77);
    let k = 40_000;
    for t in 0..=3 {
        for (name, mean, var, draw) in [
            (
                "natural",
                nat.action(t, &x)[0],
                nat.cov(t)[(0, 0)],
                &nat as &dyn Policy<State = DVector<f64>, Action = DVector<f64>>,
            ),
            ("vanilla", van.action(t, &x)[0], f64::NAN, &van),
        ] {
            let s: Vec<f64> = (0..k).map(|_| draw.sample(t, &x, &mut r)[0]).collect();
            let m = s.iter().sum::<f64>() / k as f64;
            let v = s.iter().map(|u| (u - m) * (u - m)).sum::<f64>() / (k - 1) as f64;
            let se = (v / k as f64).sqrt();
            assert!(
                (m - mean).abs() < 5.0 * se,
                "{name} step {t}: sample mean {m} vs {mean} (se {se})"
            );
            if var.is_finite() {
                // Var of the sample variance of a Gaussian: 2σ⁴/(k−1).
                let se_v = (2.0 * var * var / (k - 1) as f64).sqrt();
                assert!(
                    (v - var).abs() < 5.0 * se_v,
                    "{name} step {t}: sample var {v} vs {var}"
                );
            }
        }
    }
}
