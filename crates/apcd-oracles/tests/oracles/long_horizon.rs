//! A horizon of 100 000 steps (200 s of the paper's 2 ms planar mass): both recursions run
//! without losing symmetry or definiteness, and stay finite.

use crate::common;

use apcd::linear::{
    natural, vanilla_component, Emission, InitialState, LinearGaussianModel, LinearGaussianParams,
    Prior, Transition,
};
use apcd::{Demonstrations, Steps};
use nalgebra::{DMatrix, DVector, SymmetricEigen};

fn planar_mass(horizon: usize) -> LinearGaussianModel {
    let dt: f64 = 2e-3;
    let i2 = DMatrix::<f64>::identity(2, 2);
    let mut f = DMatrix::zeros(4, 6);
    f.view_mut((0, 0), (2, 2)).copy_from(&i2);
    f.view_mut((0, 2), (2, 2)).copy_from(&(&i2 * dt));
    f.view_mut((2, 2), (2, 2)).copy_from(&i2);
    f.view_mut((0, 4), (2, 2))
        .copy_from(&(&i2 * (dt * dt / 2.0)));
    f.view_mut((2, 4), (2, 2)).copy_from(&(&i2 * dt));
    let d = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 10f64.sqrt()]));
    let sw = &d * nalgebra::dmatrix![1.0, 0.5; 0.5, 1.0] * &d;
    let mut q = DMatrix::zeros(4, 4);
    q.view_mut((0, 0), (2, 2))
        .copy_from(&(&sw * (dt.powi(3) / 3.0)));
    q.view_mut((0, 2), (2, 2))
        .copy_from(&(&sw * (dt * dt / 2.0)));
    q.view_mut((2, 0), (2, 2))
        .copy_from(&(&sw * (dt * dt / 2.0)));
    q.view_mut((2, 2), (2, 2)).copy_from(&(&sw * dt));
    let mut g = DMatrix::zeros(2, 6);
    g[(0, 0)] = 1.0;
    g[(1, 1)] = 1.0;
    LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: 4,
        action_dim: 2,
        feature_dim: 2,
        initial: InitialState {
            mean: DVector::zeros(4),
            cov: DMatrix::identity(4, 4) * 0.1,
        },
        transition: Transition {
            matrix: Steps::Constant(f),
            offset: Steps::Constant(DVector::zeros(4)),
            cov: Steps::Constant(q),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(2, 4)),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * 1e4),
        },
        emission: Emission {
            matrix: Steps::Constant(g),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(nalgebra::dmatrix![0.1, -0.03; -0.03, 0.1]),
        },
    })
    .unwrap()
}

fn symmetric_psd(a: &DMatrix<f64>, strict: bool, what: &str) {
    let scale = a.amax().max(f64::MIN_POSITIVE);
    assert!(a.iter().all(|v| v.is_finite()), "{what}: not finite");
    assert_eq!(a, &a.transpose(), "{what}: not exactly symmetric");
    let min = SymmetricEigen::new(a.clone()).eigenvalues.min();
    if strict {
        assert!(
            a.clone().cholesky().is_some(),
            "{what}: not positive definite"
        );
    }
    assert!(
        min >= -1e-9 * scale,
        "{what}: eigenvalue {min:e} (scale {scale:e})"
    );
}

#[test]
fn hundred_thousand_steps_keep_symmetry_and_definiteness() {
    let horizon = 100_000;
    let model = planar_mass(horizon);
    let mut r = common::rng(3);
    // A slow figure eight with measurement noise, a few missing entries.
    let rows = (0..=horizon)
        .map(|t| {
            let s = t as f64 * 2e-3;
            let x = (0.5 * s).sin() + 0.3 * common::normal(&mut r);
            let y = 0.5 * (s).sin() + 0.3 * common::normal(&mut r);
            if t % 997 == 0 {
                vec![None, Some(y)]
            } else {
                vec![Some(x), Some(y)]
            }
        })
        .collect();
    let demos = Demonstrations::new(2, vec![rows]).unwrap();
    let nat = natural(&model, &demos).unwrap();
    let van = vanilla_component(&model, &demos, 0).unwrap();
    assert!(van.log_likelihood.is_finite());
    for t in (0..=horizon).step_by(101).chain([0, horizon]) {
        symmetric_psd(
            &nat.policy.cov(t).into_owned(),
            true,
            &format!("natural Σ* at {t}"),
        );
        symmetric_psd(
            &nat.value.hessian(t).into_owned(),
            false,
            &format!("natural V2 at {t}"),
        );
        symmetric_psd(
            &van.policy.cov(t).into_owned(),
            true,
            &format!("vanilla Σ* at {t}"),
        );
        symmetric_psd(
            &van.value.hessian(t).into_owned(),
            false,
            &format!("vanilla V2 at {t}"),
        );
        symmetric_psd(
            &van.marginals.cov(t).into_owned(),
            true,
            &format!("marginal C at {t}"),
        );
        assert!(van.marginals.mean(t).iter().all(|v| v.is_finite()));
        assert!(nat
            .policy
            .gain(t)
            .iter()
            .chain(nat.policy.offset(t).iter())
            .all(|v| v.is_finite()));
    }
}
