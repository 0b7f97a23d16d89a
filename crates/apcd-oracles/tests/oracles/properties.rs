//! Property tests over random models: every policy covariance the recursions return is
//! symmetric positive definite, every value Hessian symmetric positive semidefinite, and
//! the smoothing marginals are proper Gaussians.

use crate::common;

use apcd::linear::{natural, vanilla};
use common::*;
use nalgebra::{DMatrix, SymmetricEigen};
use rand::RngExt;

/// How many random cases each property is checked on.
const CASES: u64 = 256;

fn is_symmetric(a: &DMatrix<f64>) -> bool {
    (a - a.transpose()).amax() <= 1e-12 * a.amax().max(1.0)
}

fn min_eig(a: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(a.clone()).eigenvalues.min()
}

fn assert_spd(a: &DMatrix<f64>, what: &str) {
    assert!(is_symmetric(a), "{what} not symmetric: {a}");
    assert!(
        a.clone().cholesky().is_some(),
        "{what} not positive definite: {a}"
    );
}

fn assert_psd(a: &DMatrix<f64>, what: &str) {
    assert!(is_symmetric(a), "{what} not symmetric: {a}");
    let e = min_eig(a);
    assert!(
        e >= -1e-10 * a.amax().max(1.0),
        "{what} has eigenvalue {e}: {a}"
    );
}

/// Random case `k`: the model's sizes (`n` 1–4, `m` and `p` 1–3), horizon 0–11, constant or
/// time-varying, the ranks of `Q` and `P0` (0 to full), the seed of the model and its
/// demonstrations, 1–3 sequences and the share of missing entries (0–0.5), all drawn from
/// one seeded stream, so that a failing case is rerun alone from its `k`.
fn case(k: u64) -> (u64, ModelOptions, usize, f64) {
    let mut r = rng(0x9e37_79b9_0000 + k);
    let n = r.random_range(1..5);
    let o = ModelOptions {
        n,
        m: r.random_range(1..4),
        p: r.random_range(1..4),
        horizon: r.random_range(0..12),
        time_varying: r.random(),
        q_rank: r.random_range(0..=n),
        p0_rank: r.random_range(0..=n),
    };
    (
        r.random(),
        o,
        r.random_range(1..4),
        r.random_range(0.0..0.5),
    )
}

#[test]
fn natural_covariances_are_spd_and_values_psd() {
    for k in 0..CASES {
        let (seed, o, seqs, missing) = case(k);
        let at = |t: usize, what: &str| format!("case {k} ({o:?}, seed {seed}): {what} at {t}");
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, seqs, o.horizon + 1, o.p, missing);
        let sol = natural(&model, &demos).unwrap();
        for t in 0..=o.horizon {
            assert_spd(sol.policy.step(t).cov(), &at(t, "Σ*"));
            assert_psd(&sol.value.at(t).hessian, &at(t, "V2"));
        }
    }
}

#[test]
fn vanilla_covariances_are_spd_and_values_psd() {
    for k in 0..CASES {
        let (seed, o, seqs, missing) = case(k);
        let at = |t: usize, what: &str| format!("case {k} ({o:?}, seed {seed}): {what} at {t}");
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, seqs, o.horizon + 1, o.p, missing);
        let sol = vanilla(&model, &demos).unwrap();
        for c in sol.components() {
            assert!(c.log_likelihood.is_finite(), "{}", at(0, "log p(Z)"));
            for t in 0..=o.horizon {
                assert_spd(c.policy.step(t).cov(), &at(t, "Σ*"));
                assert_psd(&c.value.at(t).hessian, &at(t, "V2"));
                assert_psd(&c.marginals.at(t).cov, &at(t, "C"));
                assert!(
                    c.marginals.at(t).mean.iter().all(|v| v.is_finite()),
                    "{}",
                    at(t, "the smoothed mean")
                );
            }
        }
    }
}

#[test]
fn the_cases_cover_every_size_and_rank() {
    // The stream reaches each size, both kinds of model and the rank extremes (a change
    // of the drawing that stopped doing so would make the properties above weaker).
    let cases: Vec<_> = (0..CASES).map(case).collect();
    for n in 1..5 {
        assert!(cases.iter().any(|(_, o, _, _)| o.n == n && o.q_rank == 0));
        assert!(cases
            .iter()
            .any(|(_, o, _, _)| o.n == n && o.q_rank == n && o.p0_rank == 0));
    }
    for m in 1..4 {
        assert!(cases.iter().any(|(_, o, _, _)| o.m == m));
        assert!(cases.iter().any(|(_, o, _, _)| o.p == m));
    }
    assert!(cases.iter().any(|(_, o, _, _)| o.horizon == 0));
    assert!(cases.iter().any(|(_, o, _, _)| o.time_varying));
    assert!(cases.iter().any(|(_, o, _, _)| !o.time_varying));
    assert!(cases.iter().any(|&(_, _, s, _)| s == 3));
}
