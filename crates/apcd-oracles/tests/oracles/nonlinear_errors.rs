//! Validation of nonlinear models and options, and non-convergence reported as a result,
//! not an error (docs/nonlinear.md §9.1, §9.3).

use std::sync::Arc;

use apcd::linear::{InitialState, Prior};
use apcd::nonlinear::{
    self, IterationOptions, NonlinearModel, NonlinearParams, Pendulum, PlanarArm,
};
use apcd::{Demonstrations, Error, Steps};
use nalgebra::{DMatrix, DVector};

fn params(q: Steps<DMatrix<f64>>, r: DMatrix<f64>) -> NonlinearParams {
    NonlinearParams {
        horizon: 20,
        functions: Arc::new(Pendulum::new(0.05, 1.0, 1.0, 9.81, 0.1).unwrap()),
        initial: InitialState {
            mean: DVector::from_vec(vec![0.5, 0.0]),
            cov: DMatrix::identity(2, 2) * 0.01,
        },
        process_cov: q,
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(1, 2)),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(DMatrix::identity(1, 1) * 4.0),
        },
        feature_cov: Steps::Constant(r),
    }
}

fn good() -> NonlinearParams {
    params(
        Steps::Constant(DMatrix::identity(2, 2) * 1e-4),
        DMatrix::identity(2, 2) * 0.01,
    )
}

#[test]
fn gaussian_parts_are_validated_with_the_file_field_names() {
    let mut q = vec![DMatrix::identity(2, 2) * 1e-4; 20];
    q[7][(1, 1)] = -1.0;
    let e = NonlinearModel::new(params(Steps::PerStep(q), DMatrix::identity(2, 2))).unwrap_err();
    assert!(
        matches!(&e, Error::NotPositiveSemidefinite { what, step: Some(7), .. } if what == "process_cov"),
        "{e}"
    );
    let e = NonlinearModel::new(params(
        Steps::PerStep(vec![DMatrix::identity(2, 2); 19]),
        DMatrix::identity(2, 2),
    ))
    .unwrap_err();
    assert!(
        matches!(&e, Error::StepCount { what, expected: 20, found: 19 } if what == "process_cov"),
        "{e}"
    );
    let e = NonlinearModel::new(params(
        Steps::Constant(DMatrix::identity(2, 2)),
        DMatrix::zeros(2, 2),
    ))
    .unwrap_err();
    assert!(
        matches!(&e, Error::NotPositiveDefinite { what, .. } if what == "feature_cov"),
        "{e}"
    );
}

#[test]
fn builtin_model_parameters_are_validated() {
    assert!(PlanarArm::new(vec![1.0], [0.0, 0.0], 0.1).is_err());
    assert!(PlanarArm::new(vec![1.0, 1.0, 1.0, 1.0], [0.0, 0.0], 0.1).is_err());
    assert!(PlanarArm::new(vec![1.0, -1.0], [0.0, 0.0], 0.1).is_err());
    assert!(PlanarArm::new(vec![1.0, 1.0], [0.0, f64::NAN], 0.1).is_err());
    assert!(PlanarArm::new(vec![1.0, 1.0], [0.0, 0.0], 0.0).is_err());
    let e = Pendulum::new(0.1, 0.0, 1.0, 9.81, 0.0).unwrap_err();
    assert!(
        matches!(&e, Error::Invalid { what, .. } if what == "length"),
        "{e}"
    );
}

#[test]
fn options_are_validated() {
    let model = NonlinearModel::new(good()).unwrap();
    let demos = Demonstrations::new(2, vec![vec![vec![Some(0.4), Some(-0.9)]; 21]]).unwrap();
    for (o, what) in [
        (
            IterationOptions {
                max_iterations: 0,
                ..Default::default()
            },
            "max_iterations",
        ),
        (
            IterationOptions {
                tolerance: -1.0,
                ..Default::default()
            },
            "tolerance",
        ),
        (
            IterationOptions {
                damping_factor: 1.0,
                ..Default::default()
            },
            "damping_factor",
        ),
    ] {
        let e = nonlinear::vanilla(&model, &demos, &o).unwrap_err();
        assert!(
            matches!(&e, Error::Invalid { what: w, .. } if w == what),
            "{e}"
        );
        let e = nonlinear::natural(&model, &demos, &o).unwrap_err();
        assert!(
            matches!(&e, Error::Invalid { what: w, .. } if w == what),
            "{e}"
        );
    }
}

#[test]
fn non_convergence_is_reported_not_an_error() {
    let model = NonlinearModel::new(good()).unwrap();
    // The tip swings from one side to the other: far from the prior's rollout.
    let rows: Vec<Vec<Option<f64>>> = (0..=20)
        .map(|t| {
            let th = -1.2 + 0.12 * t as f64;
            vec![Some(th.sin()), Some(-th.cos())]
        })
        .collect();
    let demos = Demonstrations::new(2, vec![rows.clone(), rows]).unwrap();
    let two = IterationOptions {
        max_iterations: 2,
        ..Default::default()
    };
    let v = nonlinear::vanilla(&model, &demos, &two).unwrap();
    assert!(!v.converged());
    assert!(v.components().iter().all(|c| c.iteration.iterations <= 2));
    let n = nonlinear::natural(&model, &demos, &two).unwrap();
    assert!(!n.iteration.converged);
    // With the defaults both converge, and the mixture has one component per sequence.
    let v = nonlinear::vanilla(&model, &demos, &Default::default()).unwrap();
    assert!(v.converged());
    assert_eq!(v.policy.components().len(), 2);
    assert!(
        nonlinear::natural(&model, &demos, &Default::default())
            .unwrap()
            .iteration
            .converged
    );
}

#[test]
fn demonstrations_must_fit() {
    let model = NonlinearModel::new(good()).unwrap();
    let demos = Demonstrations::new(2, vec![vec![vec![Some(0.0), Some(0.0)]; 5]]).unwrap();
    assert!(nonlinear::vanilla(&model, &demos, &Default::default()).is_err());
    assert!(nonlinear::natural(&model, &demos, &Default::default()).is_err());
}
