//! Closed-loop rollouts: 100 runs × 1000 steps of the docs/derivation.md §5 planar mass (n = 4, m = 2,
//! p = 2) under an N-APCD policy and V-APCD mixtures of 3 and 10 components.
//!
//! `cargo bench -p apcd-bench --bench rollout`

use apcd::linear::{
    natural, vanilla, ActionMode, Emission, InitialState, LinearGaussianModel,
    LinearGaussianParams, Noise, Prior, Rollout, Simulator, Transition,
};
use apcd::{Demonstrations, Steps};
use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{dmatrix, DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const RUNS: usize = 100;
const HORIZON: usize = 1000;
const DT: f64 = 2e-3;

/// The student model of docs/derivation.md §5 with prior variance `σ² = 10⁴`.
fn planar_mass() -> LinearGaussianModel {
    let dt = DT;
    let mut f = DMatrix::zeros(4, 6);
    for i in 0..2 {
        f[(i, i)] = 1.0;
        f[(i, 2 + i)] = dt;
        f[(2 + i, 2 + i)] = 1.0;
        f[(i, 4 + i)] = dt * dt / 2.0;
        f[(2 + i, 4 + i)] = dt;
    }
    let d = DMatrix::from_diagonal(&DVector::from_vec(vec![1.0, 10f64.sqrt()]));
    let sigma_w = &d * dmatrix![1.0, 0.5; 0.5, 1.0] * &d;
    let mut w = DMatrix::zeros(4, 4);
    w.view_mut((0, 0), (2, 2))
        .copy_from(&(&sigma_w * (dt.powi(3) / 3.0)));
    w.view_mut((0, 2), (2, 2))
        .copy_from(&(&sigma_w * (dt * dt / 2.0)));
    w.view_mut((2, 0), (2, 2))
        .copy_from(&(&sigma_w * (dt * dt / 2.0)));
    w.view_mut((2, 2), (2, 2)).copy_from(&(&sigma_w * dt));
    let mut g = DMatrix::zeros(2, 6);
    g[(0, 0)] = 1.0;
    g[(1, 1)] = 1.0;
    LinearGaussianModel::new(LinearGaussianParams {
        horizon: HORIZON,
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
            cov: Steps::Constant(w),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(2, 4)),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * 1e4),
        },
        emission: Emission {
            matrix: Steps::Constant(g),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(dmatrix![0.1, -0.03; -0.03, 0.1]),
        },
    })
    .unwrap()
}

/// Random demonstrations near the docs/derivation.md §5 reference: `z_t = a·r_t + b + noise`.
fn demos(sequences: usize) -> Demonstrations {
    let mut rng = ChaCha8Rng::seed_from_u64(sequences as u64);
    let normal = |rng: &mut ChaCha8Rng| -> f64 {
        <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
    };
    let mut data = Vec::with_capacity(sequences * (HORIZON + 1) * 2);
    for _ in 0..sequences {
        let a = 0.8 + 0.4 * rng.random::<f64>();
        let b = [0.1 * normal(&mut rng), 0.1 * normal(&mut rng)];
        for t in 0..=HORIZON {
            let s = t as f64 * DT;
            let r = [
                (std::f64::consts::PI * s).sin(),
                0.5 * (2.0 * std::f64::consts::PI * s).sin(),
            ];
            for i in 0..2 {
                data.push(a * r[i] + b[i] + 0.3 * normal(&mut rng));
            }
        }
    }
    Demonstrations::from_nan_array(sequences, HORIZON + 1, 2, &data).unwrap()
}

fn bench(c: &mut Criterion) {
    let model = planar_mass();
    let sim = Simulator::new(&model);
    let noise = Noise::for_model(&model, RUNS, 1);
    let linear = natural(&model, &demos(3)).unwrap().policy;
    let mix3 = vanilla(&model, &demos(3)).unwrap().policy;
    let mix10 = vanilla(&model, &demos(10)).unwrap().policy;

    let mut g = c.benchmark_group("rollout_R100_T1000_n4_m2_p2");
    g.sample_size(30);
    let mut out = Rollout::new();
    g.bench_function("noise_draws", |b| {
        b.iter(|| Noise::for_model(&model, RUNS, 1))
    });
    g.bench_function("linear_gaussian_mean", |b| {
        b.iter(|| {
            sim.run_into(&linear, &noise, ActionMode::Mean, &mut out)
                .unwrap()
        })
    });
    g.bench_function("linear_gaussian_sampled", |b| {
        b.iter(|| {
            sim.run_into(&linear, &noise, ActionMode::Sampled, &mut out)
                .unwrap()
        })
    });
    g.bench_function("linear_gaussian_mean_fresh_rollout", |b| {
        b.iter(|| sim.run(&linear, &noise, ActionMode::Mean).unwrap())
    });
    g.bench_function("mixture_3_mean", |b| {
        b.iter(|| {
            sim.run_into(&mix3, &noise, ActionMode::Mean, &mut out)
                .unwrap()
        })
    });
    g.bench_function("mixture_10_mean", |b| {
        b.iter(|| {
            sim.run_into(&mix10, &noise, ActionMode::Mean, &mut out)
                .unwrap()
        })
    });
    g.bench_function("mixture_10_sampled", |b| {
        b.iter(|| {
            sim.run_into(&mix10, &noise, ActionMode::Sampled, &mut out)
                .unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
