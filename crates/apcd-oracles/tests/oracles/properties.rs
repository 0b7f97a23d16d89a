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

/// A random case: the seed of the model and demonstrations, the model's options, the
/// number of sequences and the share of missing entries.
type Case = (u64, ModelOptions, usize, f64);

/// Random case `k`: the model's sizes (`n` 1–4, `m` and `p` 1–3), horizon 0–11, constant or
/// time-varying, the ranks of `Q` and `P0` (0 to full), the seed of the model and its
/// demonstrations, 1–3 sequences and the share of missing entries (0–0.5), all drawn from
/// one seeded stream. A failure names its `k`; to rerun that case alone, loop over `k..=k`
/// instead of `0..CASES`.
fn case(k: u64) -> Case {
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
        let sol = natural(&model, &demos).unwrap_or_else(|e| panic!("{}: {e}", at(0, "N-APCD")));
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
        let sol = vanilla(&model, &demos).unwrap_or_else(|e| panic!("{}: {e}", at(0, "V-APCD")));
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
    // The stream reaches every size, both noise-rank extremes of Q and of P0 at every n,
    // an intermediate rank, both ends of the horizon and of the number of sequences, both
    // kinds of model and most of the range of the missing share (a change of the drawing
    // that stopped doing so would make the properties above weaker).
    let cases: Vec<_> = (0..CASES).map(case).collect();
    let reached = |what: &str, hit: &dyn Fn(&Case) -> bool| {
        assert!(cases.iter().any(hit), "no case with {what} in {CASES}");
    };
    for n in 1..5 {
        reached(&format!("n = {n}, rank Q = 0"), &|c| {
            c.1.n == n && c.1.q_rank == 0
        });
        reached(&format!("n = {n}, rank Q = n"), &|c| {
            c.1.n == n && c.1.q_rank == n
        });
        reached(&format!("n = {n}, rank P0 = 0"), &|c| {
            c.1.n == n && c.1.p0_rank == 0
        });
        reached(&format!("n = {n}, rank P0 = n"), &|c| {
            c.1.n == n && c.1.p0_rank == n
        });
    }
    reached("0 < rank Q < n", &|c| 0 < c.1.q_rank && c.1.q_rank < c.1.n);
    for k in 1..4 {
        reached(&format!("m = {k}"), &|c| c.1.m == k);
        reached(&format!("p = {k}"), &|c| c.1.p == k);
        reached(&format!("{k} sequences"), &|c| c.2 == k);
    }
    reached("T = 0", &|c| c.1.horizon == 0);
    reached("T = 11", &|c| c.1.horizon == 11);
    reached("a time-varying model", &|c| c.1.time_varying);
    reached("a constant model", &|c| !c.1.time_varying);
    reached("missing share < 0.05", &|c| c.3 < 0.05);
    reached("missing share > 0.45", &|c| c.3 > 0.45);
}
