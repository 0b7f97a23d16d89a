//! A model whose scales leave double precision fails with an overflow error that names
//! the model field of the extreme scale — not "not positive definite" of a matrix inside
//! the recursion the user never wrote. Seeded random models with one entry of the
//! transition blown up to 1e150, so that `Fᵀ V2 F` passes `√f64::MAX`.

use crate::common;

use apcd::linear::{natural, vanilla, LinearGaussianModel};
use apcd::{Error, Steps};
use common::*;

/// `model` with `F[0][0]` (every step) set to `value`.
fn with_huge_transition(model: &LinearGaussianModel, value: f64) -> LinearGaussianModel {
    let mut p = model.params().clone();
    p.transition.matrix = p.transition.matrix.map(|f| {
        let mut f = f.clone();
        f[(0, 0)] = value;
        f
    });
    LinearGaussianModel::new(p).unwrap()
}

fn assert_overflow(e: Error, cause: &str) {
    match &e {
        Error::Overflow {
            cause: Some(c),
            step: Some(_),
            ..
        } => assert_eq!(c, cause, "{e}"),
        _ => panic!("expected an overflow naming {cause:?}, found: {e}"),
    }
    assert!(e.to_string().contains("overflows double precision"), "{e}");
}

#[test]
fn both_methods_name_the_field_that_overflows() {
    for seed in 0..8 {
        let mut g = rng(9100 + seed);
        let o = ModelOptions {
            n: 2 + (seed as usize % 3),
            m: 1 + (seed as usize % 2),
            p: 2,
            horizon: 12,
            time_varying: seed % 2 == 0,
            q_rank: 2,
            p0_rank: 2,
        };
        let model = random_model(&mut g, o);
        let demos = random_demos(&mut g, 3, 13, 2, 0.1);
        // The model as it is learns.
        natural(&model, &demos).unwrap();
        vanilla(&model, &demos).unwrap();
        let huge = with_huge_transition(&model, 1e150);
        let cause = "transition.F has entries of 1e150";
        assert_overflow(natural(&huge, &demos).unwrap_err(), cause);
        assert_overflow(vanilla(&huge, &demos).unwrap_err(), cause);
    }
}

/// `R = 10⁻³⁰⁰ I` is within double precision for the V-APCD's square-root form
/// (docs/derivation.md §3.7: its factors are of `10¹⁵⁰`, its `V2` of `10³⁰⁰ < f64::MAX`),
/// so it learns (before that form: an overflow of `I + Lᵀ V2 L`); `R = 10⁻³²⁰ I` needs a
/// `V2` of `10³²⁰`, which is not a double: an overflow that names the feature noise.
#[test]
fn a_tiny_feature_noise_is_named_as_the_extreme_scale() {
    let mut g = rng(9200);
    let o = ModelOptions {
        n: 3,
        m: 1,
        p: 2,
        horizon: 10,
        time_varying: false,
        q_rank: 3,
        p0_rank: 3,
    };
    let model = random_model(&mut g, o);
    let demos = random_demos(&mut g, 2, 11, 2, 0.0);
    let with_r = |r: f64| {
        let mut p = model.params().clone();
        p.emission.cov = Steps::Constant(nalgebra::DMatrix::identity(2, 2) * r);
        LinearGaussianModel::new(p).unwrap()
    };
    let sol = vanilla(&with_r(1e-300), &demos).unwrap();
    for c in sol.components() {
        assert!(c.log_likelihood.is_finite());
        for t in 0..=10 {
            let s = c.policy.step(t);
            assert!(s.gain().iter().chain(s.cov().iter()).all(|v| v.is_finite()));
            assert!(c.marginals.at(t).mean.iter().all(|v| v.is_finite()));
        }
    }
    let e = vanilla(&with_r(1e-320), &demos).unwrap_err();
    assert_overflow(e, "emission.R has a diagonal entry of 1e-320");
}
