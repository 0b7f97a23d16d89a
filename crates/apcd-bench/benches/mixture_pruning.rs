//! The cost of one state's V-APCD mixture mean and sample with 10 000 components (issue 23
//! item 7, docs/derivation.md §3.5 "Pruning"), for instruction counts under callgrind
//! (BENCHMARKS.md, "Mixture pruning"). Not a criterion benchmark: a fixed amount of work
//! in `measure_*`, to be counted with
//!
//! ```sh
//! cargo bench -p apcd-bench --bench mixture_pruning --no-run
//! valgrind --tool=callgrind --collect-atstart=no \
//!     --toggle-collect='mixture_pruning::measure_*' target/release/deps/mixture_pruning-* one mean
//! ```
//!
//! Arguments: `one` (10 000 demonstrations of one motion: 1 cm noise about one path) or
//! `spread` (the same with each demonstration shifted by `N(0, 1 m²)`: components
//! thousands of nats apart), then `mean` (`mean_action` at 10 states per step) or
//! `sample` (`Policy::sample` at the same states, seeded), and optionally `warm`: twenty
//! calls per step before the measured ones, so that what is built on first use (the
//! seed's tables, the index of the components) is not counted — the cost per call of a
//! long `evaluate` or rollout. Prints a checksum of the results (the same before and
//! after a change that keeps the numbers).

use apcd::linear::{
    vanilla, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, MixturePolicy,
    Prior, Transition,
};
use apcd::{Demonstrations, Policy, Steps};
use nalgebra::{dmatrix, DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const HORIZON: usize = 10;
const DEMOS: usize = 10_000;
const STATES_PER_STEP: usize = 10;

/// examples/point_mass with a horizon of 10 steps.
fn point_mass() -> LinearGaussianModel {
    let dt: f64 = 0.02;
    let mut f = DMatrix::zeros(4, 6);
    for i in 0..2 {
        f[(i, i)] = 1.0;
        f[(i, 2 + i)] = dt;
        f[(2 + i, 2 + i)] = 1.0;
        f[(i, 4 + i)] = dt * dt / 2.0;
        f[(2 + i, 4 + i)] = dt;
    }
    let mut q = DMatrix::zeros(4, 4);
    for i in 0..2 {
        q[(i, i)] = dt.powi(3) / 3.0;
        q[(i, 2 + i)] = dt * dt / 2.0;
        q[(2 + i, i)] = dt * dt / 2.0;
        q[(2 + i, 2 + i)] = dt;
    }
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
            cov: DMatrix::identity(4, 4) * 0.01,
        },
        transition: Transition {
            matrix: Steps::Constant(f),
            offset: Steps::Constant(DVector::zeros(4)),
            cov: Steps::Constant(q),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(2, 4)),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * 100.0),
        },
        emission: Emission {
            matrix: Steps::Constant(g),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(dmatrix![1e-4, 0.0; 0.0, 1e-4]),
        },
    })
    .unwrap()
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
}

/// `z_t = (0.5 sin(π t / T), 0.3 t / T) + shift + 0.01 N(0, I)`, `shift = N(0, I)` per
/// demonstration if `spread`, else 0.
fn demos(spread: bool) -> Demonstrations {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let mut data = Vec::with_capacity(DEMOS * (HORIZON + 1) * 2);
    for _ in 0..DEMOS {
        let shift = if spread {
            [normal(&mut rng), normal(&mut rng)]
        } else {
            [0.0, 0.0]
        };
        for t in 0..=HORIZON {
            let s = t as f64 / HORIZON as f64;
            let r = [0.5 * (std::f64::consts::PI * s).sin(), 0.3 * s];
            for i in 0..2 {
                data.push(r[i] + shift[i] + 0.01 * normal(&mut rng));
            }
        }
    }
    Demonstrations::from_nan_array(DEMOS, HORIZON + 1, 2, &data).unwrap()
}

/// Per step, states near the smoothing means of a few components.
fn states(mix: &MixturePolicy) -> Vec<Vec<DVector<f64>>> {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    (0..HORIZON)
        .map(|t| {
            (0..STATES_PER_STEP)
                .map(|k| {
                    let c = &mix.components()[(k * 997) % DEMOS];
                    let mu = c.marginals.mean(t).into_owned();
                    mu.map(|v| v + 0.01 * normal(&mut rng))
                })
                .collect()
        })
        .collect()
}

#[inline(never)]
fn measure_mean(mix: &MixturePolicy, xs: &[Vec<DVector<f64>>]) -> f64 {
    let mut sum = 0.0;
    for (t, step) in xs.iter().enumerate() {
        for x in step {
            sum += mix.mean_action(t, x).sum();
        }
    }
    sum
}

#[inline(never)]
fn measure_sample(mix: &MixturePolicy, xs: &[Vec<DVector<f64>>]) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut sum = 0.0;
    for (t, step) in xs.iter().enumerate() {
        for x in step {
            sum += mix.sample(t, x, &mut rng).sum();
        }
    }
    sum
}

/// Twenty calls of each kind per step at its first state, outside the measured functions:
/// what is built on first use (after 16 calls per step, for the index) is built here.
#[inline(never)]
fn warm_up(mix: &MixturePolicy, xs: &[Vec<DVector<f64>>]) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (t, step) in xs.iter().enumerate() {
        for _ in 0..20 {
            std::hint::black_box(mix.mean_action(t, &step[0]));
            std::hint::black_box(mix.sample(t, &step[0], &mut rng));
        }
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (case, what, warm) = match args.as_slice() {
        [c, w, rest @ ..] if (c == "one" || c == "spread") && (w == "mean" || w == "sample") => {
            (c.clone(), w.clone(), rest.iter().any(|a| a == "warm"))
        }
        // `cargo bench` runs every bench target with `--bench`: nothing to do.
        _ => return,
    };
    let model = point_mass();
    let mix = vanilla(&model, &demos(case == "spread")).unwrap().policy;
    let xs = states(&mix);
    if warm {
        warm_up(&mix, &xs);
    }
    let checksum = if what == "mean" {
        measure_mean(&mix, &xs)
    } else {
        measure_sample(&mix, &xs)
    };
    println!(
        "{case} {what}: {} calls, checksum {:016x}",
        HORIZON * STATES_PER_STEP,
        checksum.to_bits()
    );
}
