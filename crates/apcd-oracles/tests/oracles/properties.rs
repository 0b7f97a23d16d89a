//! Property tests over random models: every policy covariance the recursions return is
//! symmetric positive definite, every value Hessian symmetric positive semidefinite, and
//! the smoothing marginals are proper Gaussians.

use crate::common;

use apcd::linear::{natural, vanilla};
use common::*;
use nalgebra::{DMatrix, SymmetricEigen};
use proptest::prelude::*;

fn is_symmetric(a: &DMatrix<f64>) -> bool {
    (a - a.transpose()).amax() <= 1e-12 * a.amax().max(1.0)
}

fn min_eig(a: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(a.clone()).eigenvalues.min()
}

fn check_spd(a: &DMatrix<f64>, what: &str) -> Result<(), TestCaseError> {
    prop_assert!(is_symmetric(a), "{what} not symmetric: {a}");
    prop_assert!(
        a.clone().cholesky().is_some(),
        "{what} not positive definite: {a}"
    );
    Ok(())
}

fn check_psd(a: &DMatrix<f64>, what: &str) -> Result<(), TestCaseError> {
    prop_assert!(is_symmetric(a), "{what} not symmetric: {a}");
    let e = min_eig(a);
    prop_assert!(
        e >= -1e-10 * a.amax().max(1.0),
        "{what} has eigenvalue {e}: {a}"
    );
    Ok(())
}

fn options() -> impl Strategy<Value = (u64, ModelOptions, usize, f64)> {
    (
        1usize..5,
        1usize..4,
        1usize..4,
        0usize..12,
        any::<bool>(),
        any::<u64>(),
        1usize..4,
        0.0..0.5f64,
    )
        .prop_flat_map(|(n, m, p, horizon, tv, seed, seqs, missing)| {
            (0..=n, 0..=n).prop_map(move |(q_rank, p0_rank)| {
                (
                    seed,
                    ModelOptions {
                        n,
                        m,
                        p,
                        horizon,
                        time_varying: tv,
                        q_rank,
                        p0_rank,
                    },
                    seqs,
                    missing,
                )
            })
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn natural_covariances_are_spd_and_values_psd((seed, o, seqs, missing) in options()) {
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, seqs, o.horizon + 1, o.p, missing);
        let sol = natural(&model, &demos).unwrap();
        for t in 0..=o.horizon {
            check_spd(sol.policy.step(t).cov(), &format!("Σ* at {t}"))?;
            check_psd(&sol.value.at(t).hessian, &format!("V2 at {t}"))?;
        }
    }

    #[test]
    fn vanilla_covariances_are_spd_and_values_psd((seed, o, seqs, missing) in options()) {
        let mut r = rng(seed);
        let model = random_model(&mut r, o);
        let demos = random_demos(&mut r, seqs, o.horizon + 1, o.p, missing);
        let sol = vanilla(&model, &demos).unwrap();
        for c in sol.components() {
            prop_assert!(c.log_likelihood.is_finite());
            for t in 0..=o.horizon {
                check_spd(c.policy.step(t).cov(), &format!("Σ* at {t}"))?;
                check_psd(&c.value.at(t).hessian, &format!("V2 at {t}"))?;
                check_psd(&c.marginals.at(t).cov, &format!("C at {t}"))?;
                prop_assert!(c.marginals.at(t).mean.iter().all(|v| v.is_finite()));
            }
        }
    }
}
