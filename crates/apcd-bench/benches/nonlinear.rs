//! Benchmarks of the nonlinear APCDs (targets in BENCHMARKS.md): the 2-link
//! planar arm, `T = 1000`, learning from noisy hand positions.
//!
//! `cargo bench -p apcd-bench --bench nonlinear -- --warm-up-time 1 --measurement-time 3`

use std::sync::Arc;

use apcd::linear::{InitialState, Prior};
use apcd::nonlinear::{
    natural, vanilla_component, IterationOptions, NonlinearModel, NonlinearParams, PlanarArm,
};
use apcd::{Demonstrations, Steps};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const T: usize = 1000;
const DT: f64 = 2e-3;

/// The arm with Brownian joint-acceleration noise (intensity 1), hand noise 1 cm, a
/// broad prior `ρ = N(0, 10² I)`.
fn arm_model() -> NonlinearModel {
    let arm = PlanarArm::new(vec![1.0, 0.8], [0.0, 0.0], DT).unwrap();
    let mut q = DMatrix::zeros(4, 4);
    for i in 0..2 {
        q[(i, i)] = DT.powi(3) / 3.0;
        q[(i, 2 + i)] = DT * DT / 2.0;
        q[(2 + i, i)] = DT * DT / 2.0;
        q[(2 + i, 2 + i)] = DT;
    }
    NonlinearModel::new(NonlinearParams {
        horizon: T,
        functions: Arc::new(arm),
        initial: InitialState {
            mean: DVector::from_vec(vec![0.3, 0.9, 0.0, 0.0]),
            cov: DMatrix::identity(4, 4) * 1e-2,
        },
        process_cov: Steps::Constant(q),
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(2, 4)),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * 100.0),
        },
        feature_cov: Steps::Constant(DMatrix::identity(2, 2) * 1e-4),
    })
    .unwrap()
}

/// `N` hand-position sequences of the arm swinging its joints sinusoidally, with process
/// and feature noise.
fn demos(model: &NonlinearModel, sequences: usize) -> Demonstrations {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut normal = move || -> f64 { StandardNormal.sample(&mut rng) };
    let f = model.functions();
    let seqs = (0..sequences)
        .map(|_| {
            let mut x = vec![0.3 + 0.1 * normal(), 0.9 + 0.1 * normal(), 0.0, 0.0];
            (0..=T)
                .map(|t| {
                    let s = t as f64 * DT;
                    let u = [-4.0 * (2.0 * s).sin(), 6.0 * (3.0 * s).cos()];
                    let mut z = [0.0; 2];
                    f.feature(t, &x, &u, &mut z);
                    let mut next = vec![0.0; 4];
                    f.transition(t, &x, &u, &mut next);
                    for (i, v) in next.iter_mut().enumerate() {
                        *v += if i < 2 { 0.0 } else { DT.sqrt() * normal() };
                    }
                    x = next;
                    z.iter().map(|v| Some(v + 0.01 * normal())).collect()
                })
                .collect()
        })
        .collect();
    Demonstrations::new(2, seqs).unwrap()
}

fn bench(c: &mut Criterion) {
    let model = arm_model();
    let options = IterationOptions::default();
    let one = demos(&model, 1);
    let fifty = demos(&model, 50);
    let v = vanilla_component(&model, &one, 0, &options).unwrap();
    eprintln!(
        "V-APCD arm T=1000: {} iterations, converged {}",
        v.iteration.iterations, v.iteration.converged
    );
    let n = natural(&model, &fifty, &options).unwrap();
    eprintln!(
        "N-APCD arm T=1000 N=50: {} iterations, converged {}",
        n.iteration.iterations, n.iteration.converged
    );
    let mut g = c.benchmark_group("nonlinear");
    g.sample_size(20);
    g.bench_function("vanilla arm T=1000 per demonstration", |b| {
        b.iter(|| vanilla_component(&model, &one, 0, &options).unwrap())
    });
    g.bench_function("natural arm T=1000 N=50", |b| {
        b.iter(|| natural(&model, &fifty, &options).unwrap())
    });
    // Breakdown: one linearisation, and the exact linear recursions on it.
    let xi = model.prior_rollout().unwrap();
    g.bench_function("linearise arm T=1000", |b| {
        b.iter(|| model.linear_model(model.linearise(&xi).unwrap()).unwrap())
    });
    let lm = model.linear_model(model.linearise(&xi).unwrap()).unwrap();
    g.bench_function("linear V-APCD of the linearised arm T=1000", |b| {
        b.iter(|| apcd::linear::vanilla_component(&lm, &one, 0).unwrap())
    });
    g.bench_function("linear N-APCD of the linearised arm T=1000 N=50", |b| {
        b.iter(|| apcd::linear::natural(&lm, &fifty).unwrap())
    });
    g.finish();
    bench_panda(c);
}

/// The Franka Panda of `examples/panda` (`panda_link0 → panda_hand`, 7 joints: state 14,
/// action 7, features the hand position, 3), `T = 1000`: one linearisation of the serial
/// arm about a trajectory against the exact linear V-APCD pass of the same sizes on it —
/// together one Gauss–Newton iteration (docs/nonlinear.md §9.3, §9.9).
fn bench_panda(c: &mut Criterion) {
    let urdf =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/panda/panda.urdf");
    let chain = apcd_formats::urdf::read_urdf(&urdf)
        .unwrap()
        .chain("panda_link0", "panda_hand", &urdf)
        .unwrap();
    let arm =
        apcd::nonlinear::SerialArm::new(chain, vec![apcd::nonlinear::ArmFeature::Position], 0.005)
            .unwrap();
    let q0 = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
    let mut m0 = DVector::zeros(14);
    m0.rows_mut(0, 7).copy_from(&DVector::from_row_slice(&q0));
    let model = NonlinearModel::new(NonlinearParams {
        horizon: T,
        functions: Arc::new(arm.clone()),
        initial: InitialState {
            mean: m0,
            cov: DMatrix::identity(14, 14) * 1e-6,
        },
        process_cov: Steps::Constant(DMatrix::identity(14, 14) * 1e-6),
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(7, 14)),
            offset: Steps::Constant(DVector::zeros(7)),
            cov: Steps::Constant(DMatrix::identity(7, 7)),
        },
        feature_cov: Steps::Constant(DMatrix::identity(3, 3) * 1e-5),
    })
    .unwrap();
    // A swinging trajectory and its hand positions as the demonstration.
    let xi: Vec<DVector<f64>> = (0..=T)
        .map(|t| {
            let s = t as f64 * 0.005;
            let mut v = DVector::zeros(21);
            for j in 0..7 {
                v[j] = q0[j] + 0.3 * (s + j as f64).sin();
                v[7 + j] = 0.3 * (s + j as f64).cos();
            }
            v
        })
        .collect();
    let f = model.functions();
    let seq = xi
        .iter()
        .map(|v| {
            let mut z = [0.0; 3];
            f.feature(0, &v.as_slice()[..14], &v.as_slice()[14..], &mut z);
            z.iter().map(|&x| Some(x)).collect()
        })
        .collect();
    let demos = Demonstrations::new(3, vec![seq]).unwrap();
    let mut g = c.benchmark_group("panda");
    g.sample_size(10);
    g.bench_function("linearise Panda T=1000", |b| {
        b.iter(|| model.linear_model(model.linearise(&xi).unwrap()).unwrap())
    });
    let lm = model.linear_model(model.linearise(&xi).unwrap()).unwrap();
    g.bench_function("linear V-APCD of the linearised Panda T=1000", |b| {
        b.iter(|| apcd::linear::vanilla_component(&lm, &demos, 0).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
