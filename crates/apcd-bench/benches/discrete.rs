//! Benchmarks of the discrete (tabular) recursions at the size of BENCHMARKS.md's discrete section:
//! `|X| = 100`, `|U| = 10`, `|Z| = 20`, `T = 1000`, `N = 10`.
//!
//! `cargo bench -p apcd-bench --bench discrete`
//!
//! The model is dense (every transition, prior and emission probability positive), so
//! every contraction does its full `X·U·X` work per step; the demonstrations are sampled
//! from the prior closed loop with 10 % of the steps missing. One backward or forward pass
//! is `T·X·U·X = 10⁸` multiply-adds.

use apcd::discrete::{
    natural, simulate, vanilla, vanilla_component, DiscreteModel, DiscreteParams,
    SymbolDemonstrations,
};
use apcd::Steps;
use criterion::{criterion_group, criterion_main, Criterion};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const X: usize = 100;
const U: usize = 10;
const Z: usize = 20;
const T: usize = 1000;
const N: usize = 10;

fn table(rng: &mut ChaCha8Rng, rows: usize, k: usize) -> Vec<f64> {
    (0..rows)
        .flat_map(|_| {
            let w: Vec<f64> = (0..k).map(|_| 0.01 + rng.random::<f64>().powi(4)).collect();
            let s: f64 = w.iter().sum();
            w.into_iter().map(move |p| p / s)
        })
        .collect()
}

fn model() -> DiscreteModel {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    DiscreteModel::new(DiscreteParams {
        horizon: T,
        state_dim: X,
        action_dim: U,
        feature_dim: Z,
        initial: table(&mut rng, 1, X),
        transition: Steps::Constant(table(&mut rng, X * U, X)),
        prior: Steps::Constant(table(&mut rng, X, U)),
        emission: Steps::Constant(table(&mut rng, X * U, Z)),
    })
    .unwrap()
}

fn demos(model: &DiscreteModel) -> SymbolDemonstrations {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let prior = model.prior_policy();
    let seqs = (0..N)
        .map(|_| {
            simulate(model, &prior, &mut rng)
                .unwrap()
                .features
                .into_iter()
                .map(|z| (rng.random::<f64>() >= 0.1).then_some(z))
                .collect()
        })
        .collect();
    SymbolDemonstrations::new(Z, seqs).unwrap()
}

fn bench(c: &mut Criterion) {
    let model = model();
    let d = demos(&model);
    let mut g = c.benchmark_group("discrete_X100_U10_Z20_T1000");
    g.sample_size(10);
    g.bench_function("natural_N10", |b| b.iter(|| natural(&model, &d).unwrap()));
    g.bench_function("vanilla_N10", |b| b.iter(|| vanilla(&model, &d).unwrap()));
    g.bench_function("vanilla_per_sequence", |b| {
        b.iter(|| vanilla_component(&model, &d, 0).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
