//! Identities and behaviour of the discrete APCDs that need no enumeration: deterministic
//! transitions make V-APCD = N-APCD, mixtures of copies and of separately computed
//! components, impossible states, the policy interface and simulation, and the errors.
#![allow(clippy::needless_range_loop)] // index loops mirror the equations

use crate::discrete_support as support;

use apcd::discrete::{
    natural, sample_demonstrations, simulate, vanilla, vanilla_component, DiscreteModel,
    DiscreteParams, SymbolDemonstrations, TabularPolicy, VanillaSolution,
};
use apcd::{Demonstrations, Error, Policy, Steps};
use rand::RngExt;
use support::*;

/// Makes every transition deterministic: each `τ_t(·|x,u)` one-hot on a random state.
fn make_deterministic(rng: &mut rand_chacha::ChaCha8Rng, params: &mut DiscreteParams) {
    let x = params.state_dim;
    let one_hot = |rng: &mut rand_chacha::ChaCha8Rng| -> Vec<f64> {
        (0..params.state_dim * params.action_dim)
            .flat_map(|_| {
                let k = rng.random_range(0..x);
                (0..x).map(move |i| if i == k { 1.0 } else { 0.0 })
            })
            .collect()
    };
    params.transition = match &params.transition {
        Steps::Constant(_) => Steps::Constant(one_hot(rng)),
        Steps::PerStep(v) => Steps::PerStep((0..v.len()).map(|_| one_hot(rng)).collect()),
    };
}

#[test]
fn deterministic_transitions_make_vanilla_equal_natural_for_one_sequence() {
    let mut rng = rng(11);
    let mut checked = 0;
    for case in 0..200 {
        let shape = Shape {
            horizon: rng.random_range(0..=8),
            ..small_shape(&mut rng, [0.0, 0.4][case % 2])
        };
        let mut params = random_params(&mut rng, shape);
        make_deterministic(&mut rng, &mut params);
        let model = DiscreteModel::new(params).unwrap();
        assert!(model.is_deterministic());
        let demos = sampled_demos(&mut rng, &model, 1, 0.3);
        let nat = natural(&model, &demos).unwrap();
        let van = vanilla(&model, &demos).unwrap();
        let comp = &van.components()[0];
        for t in 0..=model.horizon() {
            for x in 0..model.state_dim() {
                assert!(
                    close(nat.value.v_at(t, x), comp.value.v_at(t, x), 1e-12),
                    "case {case}: V at ({t}, {x})"
                );
                for u in 0..model.action_dim() {
                    assert!(close(
                        nat.value.q_at(t, x, u),
                        comp.value.q_at(t, x, u),
                        1e-12
                    ));
                    assert!(
                        close(
                            nat.policy.probability(t, x, u),
                            comp.policy.probability(t, x, u),
                            1e-12
                        ),
                        "case {case}: π at ({t}, {x}, {u})"
                    );
                }
            }
        }
        assert_eq!(nat.impossible, comp.impossible);
        checked += 1;
    }
    assert_eq!(checked, 200);
}

#[test]
fn stochastic_transitions_make_them_differ() {
    let mut rng = rng(12);
    let shape = Shape {
        states: 3,
        actions: 2,
        features: 3,
        horizon: 3,
        zeros: 0.0,
    };
    let model = random_model(&mut rng, shape);
    assert!(!model.is_deterministic());
    let demos = sampled_demos(&mut rng, &model, 1, 0.0);
    let nat = natural(&model, &demos).unwrap();
    let van = vanilla(&model, &demos).unwrap();
    let gap = (0..3)
        .map(|x| (nat.value.v_at(0, x) - van.components()[0].value.v_at(0, x)).abs())
        .fold(0.0, f64::max);
    assert!(gap > 1e-3, "{gap}");
    // Jensen: E[V] ≥ −log E[exp(−V)], so V•_t ≥ V*_t.
    for t in 0..=3 {
        for x in 0..3 {
            assert!(nat.value.v_at(t, x) >= van.components()[0].value.v_at(t, x) - 1e-12);
        }
    }
}

#[test]
fn mixtures_of_copies_and_of_separate_components() {
    let mut rng = rng(13);
    for _ in 0..50 {
        let shape = small_shape(&mut rng, 0.3);
        let model = random_model(&mut rng, shape);
        let demos = sampled_demos(&mut rng, &model, 3, 0.2);
        // Copies of one sequence: the mixture is that component wherever the sequence
        // passes, the prior elsewhere.
        let copies =
            SymbolDemonstrations::new(model.feature_dim(), vec![demos.sequence(1); 4]).unwrap();
        let mix = vanilla(&model, &copies).unwrap();
        let one = vanilla_component(&model, &demos, 1).unwrap();
        for t in 0..=model.horizon() {
            for x in 0..model.state_dim() {
                let passes = one.marginals.probability(t, x) > 0.0;
                assert_eq!(mix.impossible.contains(t, x), !passes);
                let want = if passes {
                    one.policy.probabilities(t, x)
                } else {
                    model.prior_row(t, x).to_vec()
                };
                assert_rows_close(&mix.policy.probabilities(t, x), &want);
                assert!(close(mix.value(t)[x], one.value.v_at(t, x), 1e-12));
            }
        }
        // A mixture built from separately computed components is `vanilla` of the subset.
        let parts: Vec<_> = [2, 0]
            .iter()
            .map(|&n| vanilla_component(&model, &demos, n).unwrap())
            .collect();
        let mixed = VanillaSolution::from_components(&model, parts).unwrap();
        let direct = vanilla(&model, &demos.select(&[2, 0]).unwrap()).unwrap();
        assert_eq!(mixed.policy, direct.policy);
        assert_eq!(mixed.impossible, direct.impossible);
        for c in direct.components() {
            assert!(c.log_likelihood <= 1e-12);
            for t in 0..=model.horizon() {
                let s: f64 = c.marginals.probabilities(t).iter().sum();
                assert!((s - 1.0).abs() < 1e-12);
            }
        }
    }
    assert!(matches!(
        VanillaSolution::from_components(&revealing_model(2), vec![]),
        Err(Error::NoSequences)
    ));
}

fn assert_rows_close(a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!(close(*x, *y, 1e-12), "{a:?} vs {b:?}");
    }
}

/// A 3-state chain read without error: `z = x`; action 0 stays, action 1 moves right
/// (stays at the end).
fn revealing_model(horizon: usize) -> DiscreteModel {
    let (nx, nu) = (3, 2);
    let mut tau = vec![0.0; nx * nu * nx];
    let mut eps = vec![0.0; nx * nu * nx];
    for x in 0..nx {
        tau[(x * nu) * nx + x] = 1.0;
        tau[(x * nu + 1) * nx + (x + 1).min(nx - 1)] = 1.0;
        for u in 0..nu {
            eps[(x * nu + u) * nx + x] = 1.0;
        }
    }
    DiscreteModel::new(DiscreteParams {
        horizon,
        state_dim: nx,
        action_dim: nu,
        feature_dim: nx,
        initial: vec![0.5, 0.25, 0.25],
        transition: Steps::Constant(tau),
        prior: Steps::Constant(vec![0.5, 0.5, 0.9, 0.1, 0.5, 0.5]),
        emission: Steps::Constant(eps),
    })
    .unwrap()
}

#[test]
fn impossible_states_get_the_prior_and_are_reported() {
    let model = revealing_model(3);
    let demos = SymbolDemonstrations::new(
        3,
        vec![
            vec![Some(0), Some(1), None, Some(2)],
            vec![Some(1), Some(1), Some(2), Some(2)],
        ],
    )
    .unwrap();
    let nat = natural(&model, &demos).unwrap();
    let van = vanilla(&model, &demos).unwrap();
    // No demonstration is at state 2 at t = 0 or 1: the mixture is the prior there.
    assert_eq!(van.impossible.at(0), &[2]);
    assert_eq!(van.impossible.at(1), &[0, 2]);
    assert_eq!(van.impossible.at(3), &[0, 1]);
    for (t, x) in van.impossible.iter() {
        assert_rows_close(&van.policy.probabilities(t, x), model.prior_row(t, x));
    }
    // Component 0 from state 1 at t = 0: z_0 = 0 is impossible.
    assert!(van.components()[0].impossible.contains(0, 1));
    assert_eq!(van.components()[0].value.v_at(0, 1), f64::INFINITY);
    // The two demonstrations disagree at t = 0, so N-APCD finds every state impossible
    // there, and the objective is infinite for every policy.
    assert_eq!(nat.impossible.at(0), &[0, 1, 2]);
    assert_eq!(nat.expected_cost(&model), f64::INFINITY);
    // From t = 1 on both say x = 1, then 2 at t = 3 (and t = 2 for the second).
    assert_eq!(nat.impossible.at(1), &[0, 2]);
    assert_eq!(nat.policy.most_likely(1, 1), 1);
    assert_eq!(nat.policy.probability(1, 1, 1), 1.0);
    for (t, x) in nat.impossible.iter() {
        assert_rows_close(&nat.policy.probabilities(t, x), model.prior_row(t, x));
        assert_eq!(nat.value.v_at(t, x), f64::INFINITY);
    }
    for t in 0..=3 {
        for x in 0..3 {
            for p in nat.policy.probabilities(t, x) {
                assert!(p.is_finite());
            }
            for p in van.policy.probabilities(t, x) {
                assert!(p.is_finite());
            }
            assert!(!van.value(t)[x].is_nan() && !nat.value.v_at(t, x).is_nan());
        }
    }
    // One demonstration alone: the initial states it rules out are impossible, the
    // objective from the others finite.
    let first = demos.select(&[0]).unwrap();
    let nat = natural(&model, &first).unwrap();
    assert_eq!(nat.impossible.at(0), &[1, 2]);
    assert!(nat.value.v_at(0, 0).is_finite());
}

#[test]
fn demonstrations_impossible_under_the_model_are_errors_naming_the_step() {
    let model = revealing_model(3);
    // State 2 cannot go back to 0.
    let demos = SymbolDemonstrations::new(
        3,
        vec![
            vec![Some(0), None, Some(1), Some(1)],
            vec![Some(2), Some(2), None, Some(0)],
        ],
    )
    .unwrap();
    let want = "demonstrations: sequence 1 at step 3: impossible under the model: \
                no state and action reachable under the prior emits symbol 0 here (p(z_0..z_3) = 0)";
    assert_eq!(vanilla(&model, &demos).unwrap_err().to_string(), want);
    assert_eq!(natural(&model, &demos).unwrap_err().to_string(), want);
    assert!(vanilla_component(&model, &demos, 0).is_ok());
    // Not fitting the model.
    let short = SymbolDemonstrations::new(3, vec![vec![Some(0); 3]]).unwrap();
    assert_eq!(
        natural(&model, &short).unwrap_err().to_string(),
        "demonstrations: number of steps (horizon + 1) is 3, the model has 4"
    );
    let wide = SymbolDemonstrations::new(4, vec![vec![Some(0); 4]]).unwrap();
    assert_eq!(
        vanilla(&model, &wide).unwrap_err().to_string(),
        "demonstrations: number of feature symbols is 4, the model has 3"
    );
}

#[test]
fn model_validation_names_field_step_and_entry() {
    let good = revealing_model(2).params().clone();
    let err = |f: &dyn Fn(&mut DiscreteParams)| {
        let mut p = good.clone();
        f(&mut p);
        DiscreteModel::new(p).unwrap_err().to_string()
    };
    assert_eq!(err(&|p| p.state_dim = 0), "states: must be at least 1");
    assert_eq!(err(&|p| p.feature_dim = 0), "features: must be at least 1");
    assert_eq!(
        err(&|p| p.initial = vec![0.5, 0.5]),
        "initial: expected 3 entries (states = 3), found 2"
    );
    assert_eq!(
        err(&|p| p.initial = vec![0.5, 0.6, -0.1]),
        "initial: state 2: negative probability -0.1"
    );
    assert_eq!(
        err(&|p| p.initial = vec![0.5, f64::NAN, 0.5]),
        "initial: state 1: not a finite number (NaN)"
    );
    assert_eq!(
        err(&|p| p.transition = Steps::PerStep(vec![p.transition.at(0).clone()])),
        "transition: expected 2 per-step entries, found 1"
    );
    assert_eq!(
        err(&|p| {
            let mut t = p.transition.at(0).clone();
            t[3 * 3] = 0.1; // row 3 = state 1, action 1: now sums to 1.1
            p.transition = Steps::PerStep(vec![p.transition.at(0).clone(), t]);
        }),
        "transition at step 1: state 1, action 1: sums to 1.1, not 1 (tolerance 1e-9)"
    );
    assert_eq!(
        err(&|p| p.transition = Steps::Constant(vec![1.0; 17])),
        "transition: expected 18 entries (states × actions × states = 3 × 2 × 3), found 17"
    );
    assert_eq!(
        err(&|p| p.prior = Steps::Constant(vec![0.5, 0.5, 0.9, 0.1, 0.5, 0.4])),
        "prior: state 2: sums to 0.9, not 1 (tolerance 1e-9)"
    );
    assert_eq!(
        err(&|p| {
            let mut e = p.emission.at(0).clone();
            e[(2 * 2 + 1) * 3 + 1] = f64::INFINITY;
            p.emission = Steps::PerStep(vec![e.clone(), e.clone(), e]);
        }),
        "emission at step 0: state 2, action 1, symbol 1: not a finite number (inf)"
    );
    // Within the tolerance is fine, beyond is not; zeros are allowed everywhere.
    assert!(DiscreteModel::new({
        let mut p = good.clone();
        p.initial = vec![0.5 + 5e-10, 0.25, 0.25];
        p
    })
    .is_ok());
    assert!(err(&|p| p.initial = vec![0.5 + 2e-9, 0.25, 0.25]).starts_with("initial: sums to"));
    // A horizon of 0: one step, no transition.
    let mut p = good.clone();
    p.horizon = 0;
    p.transition = Steps::PerStep(vec![]);
    let m = DiscreteModel::new(p).unwrap();
    let demos = SymbolDemonstrations::new(3, vec![vec![Some(1)]]).unwrap();
    let van = vanilla(&m, &demos).unwrap();
    assert!(close(
        van.components()[0].log_likelihood,
        0.25f64.ln(),
        1e-15
    ));
    assert_rows_close(&van.policy.probabilities(0, 1), &[0.9, 0.1]);
    let nat = natural(&m, &demos).unwrap();
    assert_rows_close(&nat.policy.probabilities(0, 1), &[0.9, 0.1]);
}

#[test]
fn symbol_demonstrations_validate_and_convert() {
    assert_eq!(
        SymbolDemonstrations::new(3, vec![]).unwrap_err(),
        Error::NoSequences
    );
    assert_eq!(
        SymbolDemonstrations::new(3, vec![vec![Some(0)], vec![Some(1), None]])
            .unwrap_err()
            .to_string(),
        "demonstrations: sequence 1 has 2 steps, expected 1"
    );
    assert_eq!(
        SymbolDemonstrations::new(3, vec![vec![]])
            .unwrap_err()
            .to_string(),
        "demonstrations: sequence 0 has 0 steps, expected 1"
    );
    assert_eq!(
        SymbolDemonstrations::new(2, vec![vec![Some(0), None, Some(5)]])
            .unwrap_err()
            .to_string(),
        "demonstrations: sequence 0 at step 2: symbol 5 is out of range (2 feature symbols: 0..=1)"
    );
    let d = SymbolDemonstrations::new(3, vec![vec![Some(2), None, Some(0)]]).unwrap();
    let real = d.to_demonstrations();
    assert_eq!(real.get(0, 0, 0), Some(2.0));
    assert_eq!(real.get(0, 1, 0), None);
    assert_eq!(
        SymbolDemonstrations::from_demonstrations(&real, 3).unwrap(),
        d
    );
    let bad = Demonstrations::new(1, vec![vec![vec![Some(1.5)]]]).unwrap();
    assert_eq!(
        SymbolDemonstrations::from_demonstrations(&bad, 3)
            .unwrap_err()
            .to_string(),
        "demonstrations: sequence 0 at step 0: 1.5 is not a symbol (an integer 0..=2)"
    );
    assert_eq!(d.to_sequences(), vec![vec![Some(2), None, Some(0)]]);
}

#[test]
fn tabular_policies_validate_sample_and_pick_the_most_likely_action() {
    assert!(TabularPolicy::from_probabilities(2, 2, vec![0.5, 0.5, 0.2]).is_err());
    assert_eq!(
        TabularPolicy::from_probabilities(2, 2, vec![0.5, 0.5, 0.2, 0.7])
            .unwrap_err()
            .to_string(),
        "policy at step 0: state 1: not a distribution (entries non-negative, summing to 1 within 1e-9)"
    );
    let lp = vec![0.0, f64::NEG_INFINITY, 0.3f64.ln(), 0.7f64.ln()];
    let pi = TabularPolicy::from_log_probabilities(2, 2, lp.clone()).unwrap();
    assert_eq!(pi.log_probabilities(0, 1), &lp[2..]);
    assert!(TabularPolicy::from_log_probabilities(2, 2, vec![0.0, f64::NAN, 0.0, 0.0]).is_err());

    // Empirical frequencies of `sample` match the probabilities; zero is never drawn.
    let probs = vec![0.1, 0.0, 0.6, 0.3, 0.25, 0.25, 0.25, 0.25];
    let pi = TabularPolicy::from_probabilities(2, 4, probs.clone()).unwrap();
    assert_eq!(pi.action(0, &0), 2);
    assert_eq!(pi.action(0, &1), 0); // ties: the smallest action
    assert_eq!(pi.log_density(0, &0, &1), f64::NEG_INFINITY);
    assert_eq!(pi.log_density(0, &0, &9), f64::NEG_INFINITY);
    assert!(close(pi.log_density(0, &0, &3), 0.3f64.ln(), 1e-15));
    let mut rng = rng(14);
    let draws = 200_000;
    let mut counts = [0usize; 4];
    for _ in 0..draws {
        counts[pi.sample(0, &0, &mut rng)] += 1;
    }
    assert_eq!(counts[1], 0);
    for u in 0..4 {
        let f = counts[u] as f64 / draws as f64;
        // 5 standard deviations.
        let sd = (probs[u] * (1.0 - probs[u]) / draws as f64).sqrt();
        assert!((f - probs[u]).abs() <= 5.0 * sd + 1e-12, "{u}: {f}");
    }
}

#[test]
fn simulation_follows_the_closed_loop() {
    let mut rng = rng(15);
    let shape = Shape {
        states: 2,
        actions: 2,
        features: 2,
        horizon: 2,
        zeros: 0.3,
    };
    let model = random_model(&mut rng, shape);
    let prior = model.prior_policy();
    // The trajectory probabilities of the closed loop sum to 1 over every trajectory
    // and features, and sampled frequencies match them.
    let mut total = 0.0;
    let e = enumerate(&model);
    let mut table = std::collections::HashMap::new();
    for (xs, us) in e.states.iter().zip(&e.actions) {
        for zk in 0..8usize {
            let zs = vec![zk & 1, (zk >> 1) & 1, (zk >> 2) & 1];
            let run = apcd::discrete::Trajectory {
                states: xs.clone(),
                actions: us.clone(),
                features: zs,
            };
            let p = run.log_probability(&model, &prior).exp();
            total += p;
            if p > 0.0 {
                table.insert(run, p);
            }
        }
    }
    assert!((total - 1.0).abs() < 1e-12);
    let draws = 100_000;
    let mut counts = std::collections::HashMap::new();
    for _ in 0..draws {
        let run = simulate(&model, &prior, &mut rng).unwrap();
        assert!(
            table.contains_key(&run),
            "an impossible trajectory was drawn"
        );
        *counts.entry(run).or_insert(0usize) += 1;
    }
    for (run, p) in &table {
        let f = *counts.get(run).unwrap_or(&0) as f64 / draws as f64;
        let sd = (p * (1.0 - p) / draws as f64).sqrt();
        assert!((f - p).abs() <= 5.0 * sd + 1e-9, "{run:?}: {f} vs {p}");
    }
    let demos = sample_demonstrations(&model, &prior, 5, &mut rng).unwrap();
    assert_eq!((demos.len(), demos.steps()), (5, 3));
    assert!(sample_demonstrations(&model, &prior, 0, &mut rng).is_err());
}

#[test]
fn batched_components_equal_single_ones() {
    // `vanilla` contracts blocks of ≥ 6 sequences with τ_t by one matrix product
    // (models with ≥ 6 states); `vanilla_component` runs one sequence alone.
    let mut rng = rng(16);
    for (case, zeros) in [0.0, 0.5, 0.8].into_iter().enumerate() {
        let shape = Shape {
            states: 7,
            actions: 3,
            features: 4,
            horizon: 30,
            zeros,
        };
        let mut params = random_params(&mut rng, shape);
        // A few near-zero probabilities, so that both paths need their exact fallbacks.
        if let Steps::Constant(e) = &mut params.emission {
            for row in e.chunks_mut(4) {
                let k = rng.random_range(0..4);
                let moved = row[k] - 1e-300;
                if moved > 0.0 {
                    row[k] = 1e-300;
                    row[(k + 1) % 4] += moved;
                }
            }
        }
        let model = DiscreteModel::new(params).unwrap();
        let demos = sampled_demos(&mut rng, &model, 20, 0.2);
        let all = vanilla(&model, &demos).unwrap();
        for (n, c) in all.components().iter().enumerate() {
            let one = vanilla_component(&model, &demos, n).unwrap();
            assert!(
                close(c.log_likelihood, one.log_likelihood, 1e-12),
                "case {case}"
            );
            assert_eq!(c.impossible, one.impossible);
            for t in 0..=30 {
                for x in 0..7 {
                    assert!(close(c.value.v_at(t, x), one.value.v_at(t, x), 1e-12));
                    assert!(close(
                        c.marginals.probability(t, x),
                        one.marginals.probability(t, x),
                        1e-12
                    ));
                    assert_rows_close(
                        &c.policy.probabilities(t, x),
                        &one.policy.probabilities(t, x),
                    );
                }
            }
        }
    }
}

/// As the linear simulation, a policy of another horizon is a typed error, not a panic.
#[test]
fn simulating_a_policy_of_another_horizon_is_a_step_count_error() {
    let mut r = rng(91);
    let mut shape = small_shape(&mut r, 0.0);
    let model = random_model(&mut r, shape);
    shape.horizon += 1;
    let longer = random_model(&mut r, shape);
    match simulate(&model, &longer.prior_policy(), &mut r) {
        Err(Error::StepCount {
            what,
            expected,
            found,
        }) => {
            assert_eq!(what, "policy");
            assert_eq!(
                (expected, found),
                (model.horizon() + 1, model.horizon() + 2)
            );
        }
        other => panic!("expected a step-count error, got {other:?}"),
    }
    assert!(simulate(&model, &model.prior_policy(), &mut r).is_ok());
}
