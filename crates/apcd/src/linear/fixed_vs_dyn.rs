//! For every entry of the table of fixed sizes (`dims::size_table`), the fixed-size path
//! equals the `Dyn` path (within 1e-12) for both APCDs and for the simulation.

use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::dims::{dyn_dims, size_table};
use super::natural::natural_impl;
use super::vanilla::vanilla_component_impl;
use super::{
    natural, vanilla_component, vanilla_component_standard, ActionMode, Emission, InitialState,
    LinearGaussianModel, LinearGaussianParams, MixturePolicy, Noise, Prior, Rollout, Simulator,
    Transition,
};
use crate::demos::Demonstrations;
use crate::steps::Steps;

const TOL: f64 = 1e-12;

/// The entries of the table, read from the table itself.
fn table() -> Vec<(usize, usize, usize)> {
    let mut sizes = Vec::new();
    for n in 1..=8 {
        for m in 1..=4 {
            for p in 1..=8 {
                macro_rules! fixed {
                    ($a:literal, $b:literal, $c:literal) => {
                        true
                    };
                }
                macro_rules! dynamic {
                    ($a:expr, $b:expr, $c:expr) => {{
                        let _ = ($a, $b, $c);
                        false
                    }};
                }
                if size_table!((n, m, p) fixed dynamic) {
                    sizes.push((n, m, p));
                }
            }
        }
    }
    sizes
}

fn normal(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| {
        scale * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
    })
}

fn spd(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> DMatrix<f64> {
    let a = normal(rng, n, n, 1.0);
    (&a * a.transpose() + DMatrix::identity(n, n)) * scale
}

/// A random model of size `(n, m, p)` and three demonstrations with missing entries.
fn problem(n: usize, m: usize, p: usize, seed: u64) -> (LinearGaussianModel, Demonstrations) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let horizon = 6;
    let mut f = normal(&mut rng, n, n + m, 0.3);
    for i in 0..n {
        f[(i, i)] += 0.9;
    }
    let model = LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: n,
        action_dim: m,
        feature_dim: p,
        initial: InitialState {
            mean: normal(&mut rng, n, 1, 1.0).column(0).into_owned(),
            cov: spd(&mut rng, n, 0.2),
        },
        transition: Transition {
            matrix: Steps::Constant(f),
            offset: Steps::Constant(normal(&mut rng, n, 1, 0.1).column(0).into_owned()),
            cov: Steps::Constant(spd(&mut rng, n, 0.05)),
        },
        prior: Prior {
            gain: Steps::Constant(normal(&mut rng, m, n, 0.2)),
            offset: Steps::Constant(DVector::zeros(m)),
            cov: Steps::Constant(spd(&mut rng, m, 1.0)),
        },
        emission: Emission {
            matrix: Steps::Constant(normal(&mut rng, p, n + m, 1.0)),
            offset: Steps::Constant(DVector::zeros(p)),
            cov: Steps::Constant(spd(&mut rng, p, 0.1)),
        },
    })
    .expect("a valid model");
    let seqs = (0..3)
        .map(|s| {
            (0..=horizon)
                .map(|t| {
                    (0..p)
                        .map(|i| {
                            let z: f64 = StandardNormal.sample(&mut rng);
                            ((s + t + i) % 5 != 0).then_some(z)
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    (
        model,
        Demonstrations::new(p, seqs).expect("valid demonstrations"),
    )
}

fn close<'a>(
    what: &str,
    a: impl IntoIterator<Item = &'a f64>,
    b: impl IntoIterator<Item = &'a f64>,
) {
    let (a, b): (Vec<f64>, Vec<f64>) = (
        a.into_iter().copied().collect(),
        b.into_iter().copied().collect(),
    );
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b) {
        assert!(
            (x - y).abs() <= TOL * (1.0 + x.abs().max(y.abs())),
            "{what}: {x} vs {y}"
        );
    }
}

#[test]
fn the_table_holds_the_papers_size() {
    assert!(table().contains(&(4, 2, 2)));
}

#[test]
fn fixed_size_recursions_equal_the_dyn_path() {
    for (k, (n, m, p)) in table().into_iter().enumerate() {
        let (model, demos) = problem(n, m, p, 100 + k as u64);
        let fixed = natural(&model, &demos).unwrap();
        let dynamic = natural_impl(dyn_dims(n, m, p), &model, &demos).unwrap();
        for t in 0..=model.horizon() {
            let what = format!("N-APCD ({n}, {m}, {p}) step {t}");
            close(
                &what,
                fixed.policy.gain(t).iter(),
                dynamic.policy.gain(t).iter(),
            );
            close(
                &what,
                fixed.policy.offset(t).iter(),
                dynamic.policy.offset(t).iter(),
            );
            close(
                &what,
                fixed.policy.cov(t).iter(),
                dynamic.policy.cov(t).iter(),
            );
            close(
                &what,
                fixed.value.hessian(t).iter(),
                dynamic.value.hessian(t).iter(),
            );
            close(
                &what,
                fixed.value.gradient(t).iter(),
                dynamic.value.gradient(t).iter(),
            );
        }
        for seq in 0..demos.len() {
            let a = vanilla_component_standard(&model, &demos, seq).unwrap();
            let b = vanilla_component_impl(dyn_dims(n, m, p), &model, &demos, seq)
                .unwrap()
                .0;
            let what = format!("V-APCD ({n}, {m}, {p}) sequence {seq}");
            close(&what, &[a.log_likelihood], &[b.log_likelihood]);
            for t in 0..=model.horizon() {
                close(&what, a.policy.gain(t).iter(), b.policy.gain(t).iter());
                close(&what, a.policy.offset(t).iter(), b.policy.offset(t).iter());
                close(&what, a.policy.cov(t).iter(), b.policy.cov(t).iter());
                close(&what, a.value.hessian(t).iter(), b.value.hessian(t).iter());
                close(
                    &what,
                    a.marginals.mean(t).iter(),
                    b.marginals.mean(t).iter(),
                );
                close(&what, a.marginals.cov(t).iter(), b.marginals.cov(t).iter());
            }
        }
    }
}

#[test]
fn fixed_size_simulation_equals_the_dyn_path() {
    for (k, (n, m, p)) in table().into_iter().enumerate() {
        let (model, demos) = problem(n, m, p, 200 + k as u64);
        let sim = Simulator::new(&model);
        let noise = Noise::for_model(&model, 7, 3 + k as u64);
        let lin = natural(&model, &demos).unwrap().policy;
        let mix = MixturePolicy::new(
            (0..demos.len())
                .map(|s| vanilla_component(&model, &demos, s).unwrap())
                .collect(),
        );
        for mode in [ActionMode::Mean, ActionMode::Sampled] {
            let (mut a, mut b) = (Rollout::new(), Rollout::new());
            sim.run_into_impl(&lin, &noise, mode, &mut a, false)
                .unwrap();
            sim.run_into_impl(&lin, &noise, mode, &mut b, true).unwrap();
            let what = format!("linear policy ({n}, {m}, {p}) {mode:?}");
            close(&what, a.states(), b.states());
            close(&what, a.features(), b.features());
            sim.run_into_impl(&mix, &noise, mode, &mut a, false)
                .unwrap();
            sim.run_into_impl(&mix, &noise, mode, &mut b, true).unwrap();
            let what = format!("mixture ({n}, {m}, {p}) {mode:?}");
            close(&what, a.states(), b.states());
            close(&what, a.actions(), b.actions());
            close(&what, a.features(), b.features());
        }
    }
}

/// Random tracking weights and a per-step reference for a model of size `(n, m)`.
fn tracking_weights(
    rng: &mut ChaCha8Rng,
    n: usize,
    m: usize,
    horizon: usize,
) -> (DMatrix<f64>, DMatrix<f64>, Steps<DVector<f64>>) {
    let wx = spd(rng, n, 2.0);
    let wu = spd(rng, m, 0.5);
    let reference = (0..=horizon)
        .map(|_| normal(rng, n, 1, 1.0).column(0).into_owned())
        .collect();
    (wx, wu, Steps::PerStep(reference))
}

#[test]
fn costs_only_simulation_equals_the_costs_of_the_full_rollout_bit_for_bit() {
    // Every entry of the table and two sizes outside it (the run-time kernels); 7 and 1
    // runs so that the cost kernel's groups of runs leave a remainder or are empty.
    let mut sizes = table();
    sizes.extend([(9, 2, 3), (3, 5, 2)]);
    for (k, (n, m, p)) in sizes.into_iter().enumerate() {
        let (model, demos) = problem(n, m, p, 400 + k as u64);
        let mut rng = ChaCha8Rng::seed_from_u64(900 + k as u64);
        let (wx, wu, reference) = tracking_weights(&mut rng, n, m, model.horizon());
        let sim = Simulator::new(&model);
        let lin = natural(&model, &demos).unwrap().policy;
        let mix = MixturePolicy::new(
            (0..demos.len())
                .map(|s| vanilla_component(&model, &demos, s).unwrap())
                .collect(),
        );
        for runs in [7, 1] {
            let noise = Noise::for_model(&model, runs, 11 + k as u64);
            for mode in [ActionMode::Mean, ActionMode::Sampled] {
                let policies: [(&str, &dyn super::BatchPolicy); 2] =
                    [("linear policy", &lin), ("mixture", &mix)];
                for (name, policy) in policies {
                    let what = format!("{name} ({n}, {m}, {p}) {runs} runs {mode:?}");
                    let mut full = Rollout::new();
                    sim.run_into(policy, &noise, mode, &mut full).unwrap();
                    let want = super::tracking_costs(&full, &wx, &wu, &reference).unwrap();
                    let got = sim
                        .tracking_costs(policy, &noise, mode, &wx, &wu, &reference)
                        .unwrap();
                    assert_eq!(
                        got.iter().map(|c| c.to_bits()).collect::<Vec<_>>(),
                        want.iter().map(|c| c.to_bits()).collect::<Vec<_>>(),
                        "{what}: {got:?} vs {want:?}"
                    );
                    let weights = super::simulate::TrackingWeights {
                        state: &wx,
                        action: &wu,
                        reference: &reference,
                    };
                    let dynamic = sim
                        .tracking_costs_impl(policy, &noise, mode, &weights, true)
                        .unwrap();
                    close(&format!("{what} (Dyn)"), &got, &dynamic);
                }
            }
        }
    }
}
