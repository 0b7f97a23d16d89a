//! docs/derivation.md §3.6 fact 1: the V-APCD of one sequence equals `p(u_t | x_t, Z)` from conditioning
//! the joint Gaussian of the whole horizon; its marginals and `log p(Z)` equal the joint's.
//! The mixture over several sequences is checked against the same oracle.

use crate::common;

use apcd::linear::{
    vanilla, vanilla_component, vanilla_component_square_root, vanilla_component_standard,
    VanillaComponent,
};
use apcd::Policy;
use common::*;
use nalgebra::DVector;

const TOL: f64 = 1e-8;

/// Both forms of the V-APCD (docs/derivation.md §3.2–3.5 and §3.7) against the oracle;
/// on these well-scaled models `vanilla_component` is the standard form, bit for bit.
fn check_component(o: ModelOptions, seed: u64, missing: f64) {
    let mut r = rng(seed);
    let model = random_model(&mut r, o);
    let demos = random_demos(&mut r, 1, o.horizon + 1, o.p, missing);
    let c = vanilla_component(&model, &demos, 0).unwrap();
    let standard = vanilla_component_standard(&model, &demos, 0).unwrap();
    assert_eq!(
        c.log_likelihood.to_bits(),
        standard.log_likelihood.to_bits()
    );
    assert_eq!(c.policy, standard.policy);
    assert_eq!(c.marginals, standard.marginals);
    let sqrt = vanilla_component_square_root(&model, &demos, 0).unwrap();
    for (form, c) in [("standard", c), ("square root", sqrt)] {
        check_against_oracle(
            &model,
            &demos,
            &c,
            &format!("{form}, seed {seed}, {o:?}, missing {missing}"),
        );
    }
}

fn check_against_oracle(
    model: &apcd::linear::LinearGaussianModel,
    demos: &apcd::Demonstrations,
    c: &VanillaComponent,
    ctx: &str,
) {
    let (marginals, ll) = brute_force_marginals(model, demos, 0);
    assert!(
        (c.log_likelihood - ll).abs() <= TOL * (1.0 + ll.abs()),
        "{ctx}: log p(Z) {} vs brute force {ll}",
        c.log_likelihood
    );
    for (t, (mu, cm)) in marginals.iter().enumerate() {
        let (gain, offset, cov, v2, v1) = brute_force_conditional(model, demos, 0, t);
        let s = c.policy.step(t);
        assert_close(s.gain(), &gain, TOL, &format!("{ctx}: gain at {t}"));
        assert_close_v(s.offset(), &offset, TOL, &format!("{ctx}: offset at {t}"));
        assert_close(s.cov(), &cov, TOL, &format!("{ctx}: cov at {t}"));
        assert_close(
            &c.value.at(t).hessian,
            &v2,
            TOL,
            &format!("{ctx}: V2 at {t}"),
        );
        assert_close_v(
            &c.value.at(t).gradient,
            &v1,
            TOL,
            &format!("{ctx}: V1 at {t}"),
        );
        assert_close_v(
            &c.marginals.at(t).mean,
            mu,
            TOL,
            &format!("{ctx}: state mean at {t}"),
        );
        assert_close(
            &c.marginals.at(t).cov,
            cm,
            TOL,
            &format!("{ctx}: state cov at {t}"),
        );
    }
}

fn opts(
    n: usize,
    m: usize,
    p: usize,
    horizon: usize,
    tv: bool,
    q_rank: usize,
    p0_rank: usize,
) -> ModelOptions {
    ModelOptions {
        n,
        m,
        p,
        horizon,
        time_varying: tv,
        q_rank,
        p0_rank,
    }
}

#[test]
fn vanilla_matches_conditioning_constant_full_rank() {
    for seed in 0..6 {
        check_component(opts(2, 1, 2, 3, false, 2, 2), seed, 0.0);
    }
}

/// The paper's size `(n, m, p) = (4, 2, 2)`, which runs on the fixed-size path.
#[test]
fn vanilla_matches_conditioning_at_the_papers_size() {
    for seed in 40..44 {
        check_component(opts(4, 2, 2, 3, seed % 2 == 1, 4, 4), seed, 0.0);
    }
    for seed in 44..46 {
        check_component(opts(4, 2, 2, 3, false, 2, 4), seed, 0.3);
    }
}

#[test]
fn vanilla_matches_conditioning_time_varying() {
    for seed in 10..16 {
        check_component(opts(3, 2, 2, 4, true, 3, 3), seed, 0.0);
    }
}

#[test]
fn vanilla_matches_conditioning_with_missing_entries() {
    for seed in 20..30 {
        check_component(opts(3, 1, 3, 4, seed % 2 == 0, 3, 3), seed, 0.35);
    }
}

#[test]
fn vanilla_matches_conditioning_singular_q_and_p0() {
    // Rank-deficient process noise, known or rank-deficient initial state.
    for seed in 30..36 {
        check_component(opts(3, 2, 1, 4, seed % 2 == 1, 1, 0), seed, 0.0);
        check_component(opts(3, 1, 2, 3, true, 2, 1), seed + 100, 0.3);
    }
}

#[test]
fn vanilla_matches_conditioning_deterministic_dynamics() {
    for seed in 40..44 {
        check_component(opts(2, 2, 2, 3, seed % 2 == 0, 0, 2), seed, 0.2);
    }
}

#[test]
fn vanilla_matches_conditioning_more_features_than_states() {
    // Features of state and action, p > n: V2 is full rank.
    for seed in 50..54 {
        check_component(opts(2, 2, 4, 3, true, 2, 2), seed, 0.25);
    }
}

#[test]
fn horizon_zero_is_a_single_conditioning() {
    for seed in 60..63 {
        check_component(opts(2, 1, 2, 0, false, 2, 2), seed, 0.0);
    }
}

/// The mixture `π*_t(u|x) = Σ_n w_n(x) π*^n_t(u|x)`, `w_n ∝ p(x_t=x|Z^n)`, with every
/// ingredient from the brute-force oracle.
#[test]
fn mixture_matches_brute_force_mixture() {
    for seed in 70..74 {
        let o = opts(2, 1, 2, 3, seed % 2 == 0, 2, 2);
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, 3, o.horizon + 1, o.p, 0.2);
        let sol = vanilla(&model, &demos).unwrap();
        let oracle: Vec<_> = (0..3)
            .map(|s| brute_force_marginals(&model, &demos, s))
            .collect();
        for t in 0..=o.horizon {
            let conds: Vec<_> = (0..3)
                .map(|s| brute_force_conditional(&model, &demos, s, t))
                .collect();
            for _ in 0..3 {
                let x = randv(&mut r, 2, 1.0);
                let u = randv(&mut r, 1, 1.0);
                let log_w: Vec<f64> = (0..3)
                    .map(|s| {
                        let (mu, c) = &oracle[s].0[t];
                        gaussian_logpdf(&x, mu, c)
                    })
                    .collect();
                let lse = apcd::log_sum_exp(&log_w);
                let mut mean = DVector::zeros(1);
                let mut dens = vec![];
                for s in 0..3 {
                    let (k, kk, cov, _, _) = &conds[s];
                    let ms = k * &x + kk;
                    mean += &ms * (log_w[s] - lse).exp();
                    dens.push(log_w[s] - lse + gaussian_logpdf(&u, &ms, cov));
                }
                assert_close_v(&sol.policy.action(t, &x), &mean, 1e-7, "mixture mean");
                let want = apcd::log_sum_exp(&dens);
                let got = sol.policy.log_density(t, &x, &u);
                assert!(
                    (got - want).abs() < 1e-7 * (1.0 + want.abs()),
                    "mixture density {got} vs {want}"
                );
            }
        }
    }
}

fn gaussian_logpdf(x: &DVector<f64>, mu: &DVector<f64>, c: &nalgebra::DMatrix<f64>) -> f64 {
    let chol = c.clone().cholesky().unwrap();
    let r = x - mu;
    let w = chol.l().solve_lower_triangular(&r).unwrap();
    let logdet = 2.0 * chol.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
    -0.5 * (w.norm_squared() + logdet + r.len() as f64 * (2.0 * std::f64::consts::PI).ln())
}
