//! The discrete N-APCD minimises `Σ_n KL(p(Ξ;π) ‖ p(Ξ|Z^n))` (docs/derivation.md §2): the objective,
//! computed by enumerating every trajectory, is below that of perturbed policies, equals
//! `N·E_{p(x_0)}[V•_0] + Σ_n log p(Z^n)`, and the same check catches wrong policies.
#![allow(clippy::needless_range_loop)] // index loops mirror the equations

use crate::discrete_support as support;

use apcd::discrete::{natural, vanilla, DiscreteModel, SymbolDemonstrations, TabularPolicy};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use support::*;

/// `Σ_n KL(p(Ξ;π) ‖ p(Ξ|Z^n))` by enumeration (`+∞` if `π` reaches a trajectory some
/// demonstration rules out).
fn objective(model: &DiscreteModel, demos: &SymbolDemonstrations, pi: &[f64]) -> f64 {
    let (nx, nu) = (model.state_dim(), model.action_dim());
    let policy = |t: usize, x: usize, u: usize| pi[(t * nx + x) * nu + u];
    let prior = prior_fn(model);
    let e = enumerate(model);
    let evidence: Vec<f64> = (0..demos.len())
        .map(|n| {
            e.states
                .iter()
                .zip(&e.actions)
                .map(|(xs, us)| {
                    path_probability(model, xs, us, &prior) * likelihood(model, demos, n, xs, us)
                })
                .sum()
        })
        .collect();
    let mut total = 0.0;
    for (xs, us) in e.states.iter().zip(&e.actions) {
        let p = path_probability(model, xs, us, &policy);
        if p == 0.0 {
            continue;
        }
        let p_rho = path_probability(model, xs, us, &prior);
        for (n, ev) in evidence.iter().enumerate() {
            let post = p_rho * likelihood(model, demos, n, xs, us) / ev;
            if post == 0.0 {
                return f64::INFINITY;
            }
            total += p * (p.ln() - post.ln());
        }
    }
    total
}

fn probabilities(p: &TabularPolicy) -> Vec<f64> {
    (0..=p.horizon())
        .flat_map(|t| (0..p.state_dim()).flat_map(move |x| p.probabilities(t, x)))
        .collect()
}

/// `π'(·|x) ∝ π(·|x) exp(σ g)` at every step and state, `g` standard-normal-ish (the
/// support is kept).
fn perturb(rng: &mut ChaCha8Rng, pi: &[f64], nu: usize, sigma: f64) -> Vec<f64> {
    let mut out = pi.to_vec();
    for row in out.chunks_mut(nu) {
        for p in row.iter_mut() {
            let g: f64 = (0..4).map(|_| rng.random::<f64>()).sum::<f64>() - 2.0;
            *p *= (sigma * g).exp();
        }
        let s: f64 = row.iter().sum();
        row.iter_mut().for_each(|p| *p /= s);
    }
    out
}

/// A direction `d` (per row summing to zero on the support) and the policies `π ± δ·d`.
fn directional_pair(
    rng: &mut ChaCha8Rng,
    pi: &[f64],
    nu: usize,
    delta: f64,
) -> (Vec<f64>, Vec<f64>) {
    let plus = perturb(rng, pi, nu, delta);
    // The mirror image: log π − (log π' − log π), renormalised.
    let mut minus: Vec<f64> = pi
        .iter()
        .zip(&plus)
        .map(|(&p, &q)| if p > 0.0 { p * p / q } else { 0.0 })
        .collect();
    for row in minus.chunks_mut(nu) {
        let s: f64 = row.iter().sum();
        row.iter_mut().for_each(|p| *p /= s);
    }
    (plus, minus)
}

#[test]
fn natural_apcd_is_below_every_perturbed_policy() {
    let mut rng = rng(7);
    let (mut compared, mut infinite) = (0, 0);
    for case in 0..120 {
        let shape = small_shape(&mut rng, [0.0, 0.0, 0.3][case % 3]);
        let mut model = random_model(&mut rng, shape);
        let n = 1 + case % 3;
        let demos = sampled_demos(&mut rng, &model, n, 0.2);
        let sol = natural(&model, &demos).unwrap();
        let pi = probabilities(&sol.policy);
        let mut j = objective(&model, &demos, &pi);
        // J = N·E_{p(x0)}[V•_0] + Σ_n log p(Z^n).
        let ev: f64 = vanilla(&model, &demos)
            .unwrap()
            .components()
            .iter()
            .map(|c| c.log_likelihood)
            .sum();
        let v0 = sol.expected_cost(&model);
        assert!(
            close(j, n as f64 * v0 + ev, 1e-10),
            "case {case}: J {j} vs N·E[V•_0] + Σ log p(Z) {}",
            n as f64 * v0 + ev
        );
        if j == f64::INFINITY {
            // Some initial state makes a demonstration impossible for every policy. The
            // recursion does not depend on p(x_0): from the other initial states the
            // policy is still optimal.
            infinite += 1;
            let mut params = model.params().clone();
            for (p, v) in params.initial.iter_mut().zip(sol.value.v(0)) {
                if *v == f64::INFINITY {
                    *p = 0.0;
                }
            }
            let s: f64 = params.initial.iter().sum();
            if s == 0.0 {
                continue;
            }
            params.initial.iter_mut().for_each(|p| *p /= s);
            model = DiscreteModel::new(params).unwrap();
            let again = natural(&model, &demos).unwrap();
            assert_eq!(probabilities(&again.policy), pi);
            j = objective(&model, &demos, &pi);
            assert!(j.is_finite(), "case {case}");
        }
        for sigma in [1e-3, 0.1, 1.0] {
            for _ in 0..5 {
                let other = perturb(&mut rng, &pi, model.action_dim(), sigma);
                let jo = objective(&model, &demos, &other);
                assert!(
                    jo >= j - 1e-12 * (1.0 + j.abs()),
                    "case {case}: a perturbed policy (σ = {sigma}) has J {jo} < J(π•) = {j}"
                );
                compared += 1;
            }
        }
        // Mixing in the prior leaves the support (J = ∞) or costs more.
        let mixed: Vec<f64> = pi
            .iter()
            .zip(probabilities(&model.prior_policy()))
            .map(|(p, r)| 0.9 * p + 0.1 * r)
            .collect();
        assert!(objective(&model, &demos, &mixed) >= j - 1e-12 * (1.0 + j.abs()));
    }
    assert!(compared > 1000, "{compared}");
    assert!(infinite > 0, "no case with an infinite objective");
}

/// The check has power: for a policy that is not the N-APCD some small perturbation
/// lowers the objective.
fn some_perturbation_improves(
    rng: &mut ChaCha8Rng,
    model: &DiscreteModel,
    demos: &SymbolDemonstrations,
    pi: &[f64],
) -> bool {
    let j = objective(model, demos, pi);
    (0..20).any(|_| {
        let (plus, minus) = directional_pair(rng, pi, model.action_dim(), 1e-3);
        objective(model, demos, &plus) < j || objective(model, demos, &minus) < j
    })
}

#[test]
fn the_check_catches_wrong_policies() {
    let mut rng = rng(8);
    for case in 0..20 {
        // Dense models with stochastic transitions: every policy has a finite objective,
        // and V-APCD ≠ N-APCD.
        let shape = Shape {
            states: 3,
            actions: 2,
            features: 3,
            horizon: 3,
            zeros: 0.0,
        };
        let model = random_model(&mut rng, shape);
        let demos = sampled_demos(&mut rng, &model, 2, 0.0);
        let sol = natural(&model, &demos).unwrap();
        let natural_pi = probabilities(&sol.policy);
        assert!(
            !some_perturbation_improves(&mut rng, &model, &demos, &natural_pi),
            "case {case}: the N-APCD was improved"
        );
        let vanilla_pi = probabilities(&vanilla(&model, &demos).unwrap().policy);
        assert!(
            some_perturbation_improves(&mut rng, &model, &demos, &vanilla_pi),
            "case {case}: the V-APCD passed as the N-APCD"
        );
        let prior_pi = probabilities(&model.prior_policy());
        assert!(
            some_perturbation_improves(&mut rng, &model, &demos, &prior_pi),
            "case {case}: the prior passed as the N-APCD"
        );
        // The N-APCD with its steps shifted by one is wrong too.
        let nx_nu = model.state_dim() * model.action_dim();
        let mut shifted = natural_pi.clone();
        shifted.rotate_left(nx_nu);
        assert!(
            some_perturbation_improves(&mut rng, &model, &demos, &shifted),
            "case {case}: a shifted N-APCD passed"
        );
    }
}

#[test]
fn n_apcd_of_copies_is_the_n_apcd_of_one_sequence() {
    let mut rng = rng(9);
    for _ in 0..50 {
        let shape = small_shape(&mut rng, 0.2);
        let model = random_model(&mut rng, shape);
        let one = sampled_demos(&mut rng, &model, 1, 0.3);
        let three =
            SymbolDemonstrations::new(model.feature_dim(), vec![one.sequence(0); 3]).unwrap();
        let (a, b) = match (natural(&model, &one), natural(&model, &three)) {
            (Ok(a), Ok(b)) => (a, b),
            (a, b) => panic!("a sampled demonstration is possible: {a:?} {b:?}"),
        };
        for t in 0..=model.horizon() {
            for x in 0..model.state_dim() {
                assert!(close(a.value.v_at(t, x), b.value.v_at(t, x), 1e-12));
                for u in 0..model.action_dim() {
                    assert!(close(
                        a.policy.probability(t, x, u),
                        b.policy.probability(t, x, u),
                        1e-12
                    ));
                }
            }
        }
    }
}
