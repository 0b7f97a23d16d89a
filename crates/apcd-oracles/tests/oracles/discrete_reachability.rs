//! `DiscreteModel::unreachable_states` and the split of the V-APCD's impossible states
//! into unreachable and ruled out, against enumeration of every trajectory of small random
//! models with zero probabilities.
#![allow(clippy::needless_range_loop)] // index loops mirror the equations

use crate::discrete_support as support;

use apcd::discrete::{vanilla, SymbolDemonstrations};
use rand::RngExt;
use support::*;

/// `p(x_t = x)` under the prior closed loop, summed over every enumerated trajectory.
fn prior_marginals(model: &apcd::discrete::DiscreteModel) -> Vec<Vec<f64>> {
    let e = enumerate(model);
    let prior = prior_fn(model);
    let mut m = vec![vec![0.0; model.state_dim()]; model.horizon() + 1];
    for (xs, us) in e.states.iter().zip(&e.actions) {
        let p = path_probability(model, xs, us, &prior);
        for t in 0..xs.len() {
            m[t][xs[t]] += p;
        }
    }
    m
}

/// `p(x_t = x, Z)` of one demonstration, summed over every enumerated trajectory.
fn joint_marginals(
    model: &apcd::discrete::DiscreteModel,
    demos: &SymbolDemonstrations,
    n: usize,
) -> Vec<Vec<f64>> {
    let e = enumerate(model);
    let prior = prior_fn(model);
    let mut m = vec![vec![0.0; model.state_dim()]; model.horizon() + 1];
    for (xs, us) in e.states.iter().zip(&e.actions) {
        let p = path_probability(model, xs, us, &prior) * likelihood(model, demos, n, xs, us);
        for t in 0..xs.len() {
            m[t][xs[t]] += p;
        }
    }
    m
}

#[test]
fn unreachable_states_are_those_of_prior_probability_zero() {
    let mut rng = rng(31);
    let mut some_unreachable = 0;
    for case in 0..300 {
        let shape = small_shape(&mut rng, [0.0, 0.3, 0.6][case % 3]);
        let model = random_model(&mut rng, shape);
        let brute = prior_marginals(&model);
        let got = model.unreachable_states();
        assert_eq!(got.steps(), model.horizon() + 1);
        for t in 0..=model.horizon() {
            for x in 0..model.state_dim() {
                assert_eq!(
                    got.contains(t, x),
                    brute[t][x] == 0.0,
                    "case {case}: (t, x) = ({t}, {x}), p = {}",
                    brute[t][x]
                );
            }
        }
        some_unreachable += usize::from(!got.is_empty());
    }
    // The sparse models exercise the zeros.
    assert!(some_unreachable > 50, "{some_unreachable}");
}

#[test]
fn impossible_states_split_into_unreachable_and_ruled_out() {
    let mut rng = rng(32);
    let (mut ruled_out, mut unreachable) = (0, 0);
    for case in 0..300 {
        let shape = small_shape(&mut rng, [0.3, 0.6][case % 2]);
        let model = random_model(&mut rng, shape);
        let n = rng.random_range(1..=3);
        let demos = sampled_demos(&mut rng, &model, n, 0.3);
        let sol = vanilla(&model, &demos).unwrap();
        assert_eq!(sol.unreachable, model.unreachable_states());
        let prior = prior_marginals(&model);
        let joints: Vec<Vec<Vec<f64>>> =
            (0..n).map(|k| joint_marginals(&model, &demos, k)).collect();
        let split = sol.ruled_out();
        for t in 0..=model.horizon() {
            for x in 0..model.state_dim() {
                let reachable = prior[t][x] > 0.0;
                let passed = joints.iter().any(|j| j[t][x] > 0.0);
                assert_eq!(
                    sol.impossible.contains(t, x),
                    !passed,
                    "case {case} ({t}, {x})"
                );
                assert_eq!(sol.unreachable.contains(t, x), !reachable);
                assert_eq!(
                    split.contains(t, x),
                    reachable && !passed,
                    "case {case}: ({t}, {x})"
                );
            }
        }
        assert_eq!(
            split.count() + sol.unreachable.count(),
            sol.impossible.count(),
            "case {case}: unreachable is part of impossible"
        );
        ruled_out += split.count();
        unreachable += sol.unreachable.count();
    }
    assert!(
        ruled_out > 20 && unreachable > 20,
        "{ruled_out} {unreachable}"
    );
}

#[test]
fn nothing_observed_rules_nothing_out_and_is_counted() {
    let mut rng = rng(33);
    for case in 0..100 {
        let shape = small_shape(&mut rng, 0.4);
        let model = random_model(&mut rng, shape);
        let steps = model.horizon() + 1;
        let none =
            SymbolDemonstrations::new(model.feature_dim(), vec![vec![None; steps]; 2]).unwrap();
        assert_eq!(none.observed_entries(), 0);
        let sol = vanilla(&model, &none).unwrap();
        assert!(sol.ruled_out().is_empty(), "case {case}");
        assert_eq!(sol.impossible, sol.unreachable, "case {case}");
        let demos = sampled_demos(&mut rng, &model, 3, 0.5);
        let observed = (0..3)
            .flat_map(|n| (0..steps).map(move |t| (n, t)))
            .filter(|&(n, t)| demos.get(n, t).is_some())
            .count();
        assert_eq!(demos.observed_entries(), observed);
    }
    let linear = apcd::Demonstrations::new(
        2,
        vec![
            vec![vec![Some(1.0), None], vec![None, None]],
            vec![vec![Some(0.0), Some(2.0)], vec![None, Some(3.0)]],
        ],
    )
    .unwrap();
    assert_eq!(linear.observed_entries(), 4);
    let empty = apcd::Demonstrations::new(1, vec![vec![vec![None]; 3]]).unwrap();
    assert_eq!(empty.observed_entries(), 0);
}
