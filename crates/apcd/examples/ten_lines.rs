//! The README's "library in ten lines", compiled by `cargo test` so it cannot rot.
//!
//! `cargo run -p apcd --example ten_lines`

use apcd::linear::{
    natural, vanilla, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior,
    Transition,
};
use apcd::{Demonstrations, Policy, Steps};
use nalgebra::{dmatrix, dvector};

fn learn(params: LinearGaussianParams, rows: Vec<Vec<Vec<Option<f64>>>>) -> apcd::Result<()> {
    let model = LinearGaussianModel::new(params)?; // validated once: shapes, PSD, finite
    let demos = Demonstrations::new(model.feature_dim(), rows)?; // None = missing entry
    let nat = natural(&model, &demos)?; // N-APCD: policy + value quadratics
    let u0 = nat.policy.action(0, &model.params().initial.mean); // K*_0 x + k*_0
    let van = vanilla(&model, &demos)?; // V-APCD mixture
    let evidence: Vec<f64> = van.components().iter().map(|c| c.log_likelihood).collect();
    println!("u0 = {u0}, log p(Z^n) = {evidence:?}");
    Ok(())
}

fn main() -> apcd::Result<()> {
    // A scalar integrator x' = x + u observed with noise, T = 3.
    let params = LinearGaussianParams {
        horizon: 3,
        state_dim: 1,
        action_dim: 1,
        feature_dim: 1,
        initial: InitialState {
            mean: dvector![0.0],
            cov: dmatrix![0.1],
        },
        transition: Transition {
            matrix: Steps::Constant(dmatrix![1.0, 1.0]),
            offset: Steps::Constant(dvector![0.0]),
            cov: Steps::Constant(dmatrix![0.01]),
        },
        prior: Prior {
            gain: Steps::Constant(dmatrix![0.0]),
            offset: Steps::Constant(dvector![0.0]),
            cov: Steps::Constant(dmatrix![1.0]),
        },
        emission: Emission {
            matrix: Steps::Constant(dmatrix![1.0, 0.0]),
            offset: Steps::Constant(dvector![0.0]),
            cov: Steps::Constant(dmatrix![0.1]),
        },
    };
    let rows = vec![
        vec![
            vec![Some(0.0)],
            vec![Some(1.0)],
            vec![None],
            vec![Some(3.0)],
        ],
        vec![
            vec![Some(0.0)],
            vec![Some(-1.0)],
            vec![Some(-2.0)],
            vec![Some(-3.0)],
        ],
    ];
    learn(params, rows)
}
