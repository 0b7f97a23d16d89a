//! The discrete V-APCD against brute force: every trajectory of small random models
//! (`|X|, |U|, |Z| ≤ 3`, `T ≤ 4`, with and without zero probabilities and missing steps) is
//! enumerated, and the component policies, values, smoothing marginals, evidence and the
//! mixture are compared with the enumerated joint distribution.
#![allow(clippy::needless_range_loop)] // index loops mirror the equations

use crate::discrete_support as support;

use apcd::discrete::{vanilla, vanilla_component, DiscreteModel, SymbolDemonstrations};
use support::*;

const TOL: f64 = 1e-10;

/// The enumerated `p(x_t = x, u_t = u, Z^n)` for every `t, x, u`, and `p(Z^n)`.
fn joint(model: &DiscreteModel, demos: &SymbolDemonstrations, n: usize) -> (Vec<f64>, f64) {
    let (nx, nu, steps) = (model.state_dim(), model.action_dim(), model.horizon() + 1);
    let e = enumerate(model);
    let prior = prior_fn(model);
    let mut joint = vec![0.0; steps * nx * nu];
    let mut evidence = 0.0;
    for (xs, us) in e.states.iter().zip(&e.actions) {
        let p = path_probability(model, xs, us, &prior) * likelihood(model, demos, n, xs, us);
        evidence += p;
        for t in 0..steps {
            joint[(t * nx + xs[t]) * nu + us[t]] += p;
        }
    }
    (joint, evidence)
}

/// Checks component `n`; returns how many `(t, x)` it reports impossible.
fn check_component(
    model: &DiscreteModel,
    demos: &SymbolDemonstrations,
    n: usize,
    case: &str,
) -> usize {
    let (nx, nu, steps) = (model.state_dim(), model.action_dim(), model.horizon() + 1);
    let c = vanilla_component(model, demos, n).unwrap();
    let (joint, evidence) = joint(model, demos, n);
    assert!(
        close(c.log_likelihood, evidence.ln(), TOL),
        "{case}: log p(Z) {} vs {}",
        c.log_likelihood,
        evidence.ln()
    );
    for t in 0..steps {
        let post = c.marginals.probabilities(t);
        assert!(
            (post.iter().sum::<f64>() - 1.0).abs() < 1e-12,
            "{case}: posterior at {t}"
        );
        for x in 0..nx {
            let row = &joint[(t * nx + x) * nu..(t * nx + x + 1) * nu];
            let px: f64 = row.iter().sum();
            // p(x_t = x | Z).
            assert!(
                close(post[x], px / evidence, TOL),
                "{case}: p(x_{t} = {x} | Z) {} vs {}",
                post[x],
                px / evidence
            );
            let pi = c.policy.probabilities(t, x);
            assert!(pi.iter().all(|p| p.is_finite()));
            assert!((pi.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            if px > 0.0 {
                // p(u_t = u | x_t = x, Z) from the whole joint.
                for u in 0..nu {
                    assert!(
                        close(pi[u], row[u] / px, TOL),
                        "{case}: π*_{t}({u}|{x}) {} vs {}",
                        pi[u],
                        row[u] / px
                    );
                }
            }
            // V* and Q* are the future likelihoods, wherever x is reachable or not.
            let fut: Vec<f64> = (0..nu)
                .map(|u| future_likelihood(model, demos, n, t, x, u))
                .collect();
            let prior = model.prior_row(t, x);
            let fx: f64 = fut.iter().zip(prior).map(|(f, r)| f * r).sum();
            assert!(
                close(c.value.v_at(t, x), -fx.ln(), TOL),
                "{case}: V*_{t}({x}) {} vs {}",
                c.value.v_at(t, x),
                -fx.ln()
            );
            for u in 0..nu {
                assert!(
                    close(c.value.q_at(t, x, u), -fut[u].ln(), TOL),
                    "{case}: Q*"
                );
            }
            if fx > 0.0 {
                assert!(!c.impossible.contains(t, x));
                for u in 0..nu {
                    assert!(
                        close(pi[u], prior[u] * fut[u] / fx, TOL),
                        "{case}: π*_{t}({u}|{x}) vs p(u | x, z_t..z_T)"
                    );
                }
            } else {
                // The rest of the demonstration is impossible from x: the prior, reported.
                assert!(
                    c.impossible.contains(t, x),
                    "{case}: ({t}, {x}) not reported"
                );
                for u in 0..nu {
                    assert!(close(pi[u], prior[u], 1e-14));
                }
            }
        }
    }
    c.impossible.count()
}

/// Checks the mixture; returns how many `(t, x)` it reports impossible.
fn check_mixture(model: &DiscreteModel, demos: &SymbolDemonstrations, case: &str) -> usize {
    let (nx, nu, steps) = (model.state_dim(), model.action_dim(), model.horizon() + 1);
    let sol = vanilla(model, demos).unwrap();
    assert_eq!(sol.components().len(), demos.len());
    let joints: Vec<(Vec<f64>, f64)> = (0..demos.len()).map(|n| joint(model, demos, n)).collect();
    for t in 0..steps {
        for x in 0..nx {
            // Σ_n p(ξ_t | Z^n) / Σ_n p(x_t | Z^n).
            let mut num = vec![0.0; nu];
            let mut den = 0.0;
            for (j, ev) in &joints {
                for u in 0..nu {
                    let p = j[(t * nx + x) * nu + u] / ev;
                    num[u] += p;
                    den += p;
                }
            }
            let pi = sol.policy.probabilities(t, x);
            if den > 0.0 {
                assert!(!sol.impossible.contains(t, x));
                for u in 0..nu {
                    assert!(
                        close(pi[u], num[u] / den, TOL),
                        "{case}: mixture π*_{t}({u}|{x}) {} vs {}",
                        pi[u],
                        num[u] / den
                    );
                }
                let w = sol.log_weights(t, x).unwrap();
                assert!((w.iter().map(|l| l.exp()).sum::<f64>() - 1.0).abs() < 1e-12);
            } else {
                assert!(
                    sol.impossible.contains(t, x),
                    "{case}: ({t}, {x}) not reported"
                );
                assert!(sol.log_weights(t, x).is_none());
                for u in 0..nu {
                    assert!(close(pi[u], model.prior_row(t, x)[u], 1e-14));
                }
            }
            // V̄ = −log mean_n exp(−V*^n).
            let mean: f64 = sol
                .components()
                .iter()
                .map(|c| (-c.value.v_at(t, x)).exp())
                .sum::<f64>()
                / demos.len() as f64;
            assert!(close(sol.value(t)[x], -mean.ln(), TOL), "{case}: V̄");
        }
    }
    sol.impossible.count()
}

#[test]
fn vanilla_components_equal_the_enumerated_conditionals() {
    let mut rng = rng(41);
    let mut impossible = 0;
    for case in 0..300 {
        let zeros = [0.0, 0.3, 0.6][case % 3];
        let shape = small_shape(&mut rng, zeros);
        let model = random_model(&mut rng, shape);
        let missing = [0.0, 0.3][case % 2];
        let n = 1 + case % 3;
        let demos = sampled_demos(&mut rng, &model, n, missing);
        for k in 0..n {
            impossible +=
                check_component(&model, &demos, k, &format!("case {case} {shape:?} seq {k}"));
        }
    }
    assert!(
        impossible > 100,
        "the sparse cases exercise impossible states ({impossible})"
    );
}

#[test]
fn vanilla_mixture_equals_the_enumerated_mixture() {
    let mut rng = rng(42);
    let mut impossible = 0;
    for case in 0..300 {
        let zeros = [0.0, 0.4][case % 2];
        let shape = small_shape(&mut rng, zeros);
        let model = random_model(&mut rng, shape);
        let n = 1 + case % 4;
        let demos = sampled_demos(&mut rng, &model, n, 0.25);
        impossible += check_mixture(&model, &demos, &format!("case {case} {shape:?} N {n}"));
    }
    assert!(
        impossible > 50,
        "the sparse cases exercise impossible states ({impossible})"
    );
}

#[test]
fn largest_small_models_with_every_step_missing_or_observed() {
    let mut rng = rng(43);
    for case in 0..20 {
        let shape = Shape {
            states: 3,
            actions: 3,
            features: 3,
            horizon: 4,
            zeros: if case % 2 == 0 { 0.0 } else { 0.5 },
        };
        let model = random_model(&mut rng, shape);
        let mut demos = sampled_demos(&mut rng, &model, 3, 0.0);
        if case % 4 == 1 {
            // One sequence entirely missing: its component is the prior closed loop.
            let mut s = demos.to_sequences();
            s[1] = vec![None; 5];
            demos = SymbolDemonstrations::new(3, s).unwrap();
            let c = vanilla_component(&model, &demos, 1).unwrap();
            assert!(c.log_likelihood.abs() < 1e-12);
            for t in 0..5 {
                for x in 0..3 {
                    for u in 0..3 {
                        assert!(close(
                            c.policy.probability(t, x, u),
                            model.prior_row(t, x)[u],
                            1e-14
                        ));
                    }
                }
            }
        }
        for k in 0..3 {
            check_component(&model, &demos, k, &format!("case {case} seq {k}"));
        }
        check_mixture(&model, &demos, &format!("case {case}"));
    }
}
