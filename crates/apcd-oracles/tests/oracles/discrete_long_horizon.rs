//! Long horizons (`T = 10 000`) with near-zero probabilities (`1e-300`, `1e-200`, …): both
//! discrete APCDs run without NaN, `log p(Z)` of demonstrations sampled from the model is
//! finite and equals a naive log-space forward algorithm, and the smoothing marginals
//! stay normalised, although the likelihoods are far below the smallest `f64`.
#![allow(clippy::needless_range_loop)] // index loops mirror the equations

use crate::discrete_support as support;

use apcd::discrete::{
    natural, simulate, vanilla, vanilla_component, DiscreteModel, DiscreteParams,
    SymbolDemonstrations,
};
use apcd::{log_sum_exp, Steps};
use rand::RngExt;
use support::*;

const HORIZON: usize = 10_000;

/// A random distribution whose entries are near zero (`1e-300 … 1e-5`) except one or two;
/// with `zeros`, some entries are exactly zero.
fn spiky(rng: &mut rand_chacha::ChaCha8Rng, k: usize, zeros: bool) -> Vec<f64> {
    let tiny = [1e-300, 1e-250, 1e-200, 1e-100, 1e-30, 1e-12, 1e-5];
    let big = rng.random_range(0..k);
    let mut w: Vec<f64> = (0..k)
        .map(|i| {
            if i == big {
                1.0
            } else if zeros && rng.random::<f64>() < 0.3 {
                0.0
            } else if rng.random::<f64>() < 0.2 {
                0.5 * rng.random::<f64>()
            } else {
                tiny[rng.random_range(0..tiny.len())]
            }
        })
        .collect();
    let s: f64 = w.iter().sum();
    w.iter_mut().for_each(|p| *p /= s);
    w
}

fn spiky_table(rng: &mut rand_chacha::ChaCha8Rng, rows: usize, k: usize, zeros: bool) -> Vec<f64> {
    (0..rows).flat_map(|_| spiky(rng, k, zeros)).collect()
}

fn model(seed: u64, zeros: bool) -> DiscreteModel {
    let mut rng = rng(seed);
    let (x, u, z) = (3, 2, 3);
    // Per-step emissions every 7 steps' pattern, to exercise per-step tables too.
    let emissions: Vec<Vec<f64>> = (0..7)
        .map(|_| spiky_table(&mut rng, x * u, z, zeros))
        .collect();
    DiscreteModel::new(DiscreteParams {
        horizon: HORIZON,
        state_dim: x,
        action_dim: u,
        feature_dim: z,
        initial: vec![1.0 / 3.0; 3],
        transition: Steps::Constant(spiky_table(&mut rng, x * u, x, zeros)),
        prior: Steps::Constant(spiky_table(&mut rng, x, u, zeros)),
        emission: Steps::PerStep((0..=HORIZON).map(|t| emissions[t % 7].clone()).collect()),
    })
    .unwrap()
}

/// `log p(Z)` by the textbook log-space forward algorithm (an independent, slow
/// implementation: one log-sum-exp per entry, no shifts or fallbacks).
fn naive_log_likelihood(model: &DiscreteModel, z: &[Option<usize>]) -> f64 {
    let (nx, nu) = (model.state_dim(), model.action_dim());
    let mut a: Vec<f64> = model.initial().iter().map(|p| p.ln()).collect();
    for t in 0..=model.horizon() {
        let mut j = vec![f64::NEG_INFINITY; nx * nu];
        for x in 0..nx {
            for u in 0..nu {
                let e = z[t].map_or(0.0, |s| model.emission_row(t, x, u)[s].ln());
                j[x * nu + u] = a[x] + model.prior_row(t, x)[u].ln() + e;
            }
        }
        if t == model.horizon() {
            return log_sum_exp(&j);
        }
        a = (0..nx)
            .map(|x2| {
                let terms: Vec<f64> = (0..nx * nu)
                    .map(|r| j[r] + model.transition_row(t, r / nu, r % nu)[x2].ln())
                    .collect();
                log_sum_exp(&terms)
            })
            .collect();
    }
    unreachable!()
}

fn check(model: &DiscreteModel, demos: &SymbolDemonstrations) {
    let (nx, nu) = (model.state_dim(), model.action_dim());
    let van = vanilla(model, demos).unwrap();
    for (n, c) in van.components().iter().enumerate() {
        assert!(
            c.log_likelihood.is_finite(),
            "log p(Z^{n}) = {}",
            c.log_likelihood
        );
        let naive = naive_log_likelihood(model, &demos.sequence(n));
        assert!(
            close(c.log_likelihood, naive, 1e-9),
            "log p(Z^{n}) {} vs naive {naive}",
            c.log_likelihood
        );
        for t in 0..=model.horizon() {
            let post = c.marginals.log_probabilities(t);
            assert!(post.iter().all(|l| !l.is_nan() && *l <= 1e-12));
            let s: f64 = post.iter().map(|l| l.exp()).sum();
            assert!((s - 1.0).abs() < 1e-9, "posterior at {t} sums to {s}");
            for x in 0..nx {
                assert!(!c.value.v_at(t, x).is_nan());
                for u in 0..nu {
                    assert!(!c.value.q_at(t, x, u).is_nan());
                }
                let p = c.policy.log_probabilities(t, x);
                assert!(p.iter().all(|l| !l.is_nan()));
                assert!((log_sum_exp(p)).abs() < 1e-9);
            }
        }
    }
    let nat = natural(model, demos).unwrap();
    for t in 0..=model.horizon() {
        for x in 0..nx {
            for sol_row in [
                nat.policy.log_probabilities(t, x),
                van.policy.log_probabilities(t, x),
            ] {
                assert!(sol_row.iter().all(|l| !l.is_nan()));
                assert!((log_sum_exp(sol_row)).abs() < 1e-9, "step {t}, state {x}");
            }
            assert!(!nat.value.v_at(t, x).is_nan());
            assert!(!van.value(t)[x].is_nan());
        }
    }
}

#[test]
fn near_zero_probabilities_over_ten_thousand_steps() {
    for (seed, zeros) in [(1, false), (2, true), (3, true)] {
        let model = model(seed, zeros);
        let mut rng = rng(100 + seed);
        let prior = model.prior_policy();
        let mut seqs: Vec<Vec<Option<usize>>> = (0..2)
            .map(|_| simulate(&model, &prior, &mut rng).unwrap().demonstration())
            .collect();
        // Some missing steps.
        for s in &mut seqs {
            for t in (0..=HORIZON).step_by(97) {
                s[t] = None;
            }
        }
        let demos = SymbolDemonstrations::new(3, seqs).unwrap();
        check(&model, &demos);
    }
}

#[test]
fn a_demonstration_through_rare_events_keeps_full_precision() {
    // Dense model; the demonstration is sampled from a policy that is not the prior and
    // then forced through a 1e-300 emission every 1000 steps.
    let model = model(4, false);
    let mut rng = rng(5);
    let teacher = apcd::discrete::TabularPolicy::from_probabilities(
        3,
        2,
        (0..=HORIZON)
            .flat_map(|_| [0.5, 0.5, 0.5, 0.5, 0.5, 0.5])
            .collect(),
    )
    .unwrap();
    let run = simulate(&model, &teacher, &mut rng).unwrap();
    let mut z = run.demonstration();
    for t in (500..HORIZON).step_by(1000) {
        // The least likely symbol of the true state and action.
        let row = model.emission_row(t, run.states[t], run.actions[t]);
        let rare = (0..3)
            .min_by(|&a, &b| row[a].partial_cmp(&row[b]).unwrap())
            .unwrap();
        z[t] = Some(rare);
    }
    let demos = SymbolDemonstrations::new(3, vec![z]).unwrap();
    check(&model, &demos);
    // p(Z) is far below the smallest positive f64: only log space can hold it.
    let l = vanilla_component(&model, &demos, 0).unwrap().log_likelihood;
    assert!(l < -2000.0 && l.is_finite(), "{l}");
}
