//! Generates the example in `examples/point_mass/` at the workspace root:
//!
//! - `model.json`: a planar unit point mass, `x = (p_x, p_y, v_x, v_y)`, force `u`,
//!   exact zero-order-hold discretisation with `dt = 0.02`, horizon `T = 50` (1 s),
//!   Brownian force noise, position features `z = p + v`, prior `K = 0`, `S = 100·I`;
//! - `demos.json`, `demos.npy`, `demos.csv`: the same 3 demonstrations in each format,
//!   the noisy positions of a PD teacher driving the mass to three goals, with a few
//!   missing entries and one fully missing step.
//!
//! ```text
//! cargo run -p apcd-formats --example make_point_mass            # writes examples/point_mass/
//! cargo run -p apcd-formats --example make_point_mass -- DIR     # writes DIR/
//! ```
//!
//! The output is bit-for-bit reproducible: a fixed ChaCha seed, and only `+ − × ÷` and
//! `sqrt` (no `sin`, `exp`, …, whose last bit may differ between platforms); Gaussian
//! noise is the sum of 12 uniforms minus 6. A test (`tests/formats/point_mass_example.rs`) checks
//! that the shipped files are exactly what this program writes.

use std::path::PathBuf;

use apcd::linear::{
    Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition,
};
use apcd::{Demonstrations, Steps};
use apcd_formats::linear::{encode_demonstrations, encode_model, DemoFormat};
use nalgebra::{DMatrix, DVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Time step (s).
pub const DT: f64 = 0.02;
/// Number of transitions.
pub const HORIZON: usize = 50;
/// Brownian force-noise intensity (N²·s), the same on both axes.
const FORCE_NOISE: f64 = 1.0;
/// Initial state variance (every component).
const INITIAL_VAR: f64 = 0.01;
/// Feature (position measurement) variance: 1 cm standard deviation.
const FEATURE_VAR: f64 = 1e-4;
/// Prior action variance `S = 100·I`.
const PRIOR_VAR: f64 = 100.0;
/// The teacher's goals, one per demonstration.
const GOALS: [[f64; 2]; 3] = [[1.0, 0.5], [0.8, -0.4], [-0.6, 0.7]];
/// The teacher's PD gains (critically damped, ω = 20 rad/s).
const KP: f64 = 400.0;
const KD: f64 = 40.0;
/// Missing entries `(sequence, step, feature)`; `None` = the whole step.
const MISSING: [(usize, usize, Option<usize>); 5] = [
    (0, 10, Some(1)),
    (0, 37, Some(0)),
    (1, 25, None),
    (1, 40, Some(1)),
    (2, 5, Some(0)),
];
/// The random seed.
const SEED: u64 = 2022;

/// `A = [[I, dt I], [0, I]]`.
fn a_matrix() -> DMatrix<f64> {
    let mut a = DMatrix::identity(4, 4);
    a[(0, 2)] = DT;
    a[(1, 3)] = DT;
    a
}

/// `B = [[dt²/2 I], [dt I]]`.
fn b_matrix() -> DMatrix<f64> {
    let mut b = DMatrix::zeros(4, 2);
    b[(0, 0)] = DT * DT / 2.0;
    b[(1, 1)] = DT * DT / 2.0;
    b[(2, 0)] = DT;
    b[(3, 1)] = DT;
    b
}

/// Per-axis `[[dt³/3, dt²/2], [dt²/2, dt]]·q`: (position, cross, velocity) entries.
fn noise_blocks() -> (f64, f64, f64) {
    (
        FORCE_NOISE * DT * DT * DT / 3.0,
        FORCE_NOISE * DT * DT / 2.0,
        FORCE_NOISE * DT,
    )
}

/// The process-noise covariance `Q` in the state order `(p_x, p_y, v_x, v_y)`.
fn q_matrix() -> DMatrix<f64> {
    let (pp, pv, vv) = noise_blocks();
    let mut q = DMatrix::zeros(4, 4);
    for i in 0..2 {
        q[(i, i)] = pp;
        q[(i, i + 2)] = pv;
        q[(i + 2, i)] = pv;
        q[(i + 2, i + 2)] = vv;
    }
    q
}

/// The model parameters.
pub fn model_params() -> LinearGaussianParams {
    let mut f = DMatrix::zeros(4, 6);
    f.view_mut((0, 0), (4, 4)).copy_from(&a_matrix());
    f.view_mut((0, 4), (4, 2)).copy_from(&b_matrix());
    let mut g = DMatrix::zeros(2, 6);
    g[(0, 0)] = 1.0;
    g[(1, 1)] = 1.0;
    LinearGaussianParams {
        horizon: HORIZON,
        state_dim: 4,
        action_dim: 2,
        feature_dim: 2,
        initial: InitialState {
            mean: DVector::zeros(4),
            cov: DMatrix::identity(4, 4) * INITIAL_VAR,
        },
        transition: Transition {
            matrix: Steps::Constant(f),
            offset: Steps::Constant(DVector::zeros(4)),
            cov: Steps::Constant(q_matrix()),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(2, 4)),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * PRIOR_VAR),
        },
        emission: Emission {
            matrix: Steps::Constant(g),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * FEATURE_VAR),
        },
    }
}

/// An approximately standard normal number: the sum of 12 uniforms on `[0, 1)` minus 6
/// (exactly reproducible arithmetic).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    (0..12).map(|_| rng.random::<f64>()).sum::<f64>() - 6.0
}

/// The teacher's reference position and velocity at step `t` towards `goal`: a quintic
/// "minimum-jerk" path from the origin.
fn reference(goal: [f64; 2], t: usize) -> ([f64; 2], [f64; 2]) {
    let total = HORIZON as f64 * DT;
    let s = t as f64 / HORIZON as f64;
    let pos = s * s * s * (10.0 + s * (-15.0 + 6.0 * s));
    let vel = s * s * (30.0 + s * (-60.0 + 30.0 * s)) / total;
    (
        [goal[0] * pos, goal[1] * pos],
        [goal[0] * vel, goal[1] * vel],
    )
}

/// The three demonstrations: the teacher's noisy positions, steps `0..=T`.
pub fn demonstrations() -> Demonstrations {
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let (a, b) = (a_matrix(), b_matrix());
    // Per-axis Cholesky factor of [[pp, pv], [pv, vv]].
    let (pp, pv, vv) = noise_blocks();
    let l11 = pp.sqrt();
    let l21 = pv / l11;
    let l22 = (vv - l21 * l21).sqrt();
    let sequences = GOALS
        .iter()
        .enumerate()
        .map(|(n, &goal)| {
            let mut x = DVector::from_fn(4, |_, _| INITIAL_VAR.sqrt() * normal(&mut rng));
            let mut rows = Vec::with_capacity(HORIZON + 1);
            for t in 0..=HORIZON {
                let mut row: Vec<Option<f64>> = (0..2)
                    .map(|i| Some(x[i] + FEATURE_VAR.sqrt() * normal(&mut rng)))
                    .collect();
                for &(sn, st, which) in &MISSING {
                    if (sn, st) == (n, t) {
                        match which {
                            Some(i) => row[i] = None,
                            None => row.iter_mut().for_each(|v| *v = None),
                        }
                    }
                }
                rows.push(row);
                if t < HORIZON {
                    let (r, rv) = reference(goal, t);
                    let u =
                        DVector::from_fn(2, |i, _| KP * (r[i] - x[i]) + KD * (rv[i] - x[i + 2]));
                    let mut next = &a * &x + &b * u;
                    for i in 0..2 {
                        let (e1, e2) = (normal(&mut rng), normal(&mut rng));
                        next[i] += l11 * e1;
                        next[i + 2] += l21 * e1 + l22 * e2;
                    }
                    x = next;
                }
            }
            rows
        })
        .collect();
    Demonstrations::new(2, sequences).expect("valid demonstrations")
}

/// The files of the example: `(name, contents)`.
pub fn files() -> Vec<(&'static str, Vec<u8>)> {
    let params = model_params();
    LinearGaussianModel::new(params.clone()).expect("a valid model");
    let demos = demonstrations();
    let description = "Planar unit point mass, x = (p_x, p_y, v_x, v_y), u = force, \
         dt = 0.02, T = 50 (1 s), Brownian force noise; features: positions. \
         Generated by crates/apcd-formats/examples/make_point_mass.rs.";
    vec![
        (
            "model.json",
            encode_model(&params, Some(description)).into_bytes(),
        ),
        (
            "demos.json",
            encode_demonstrations(&demos, DemoFormat::Json),
        ),
        ("demos.npy", encode_demonstrations(&demos, DemoFormat::Npy)),
        ("demos.csv", encode_demonstrations(&demos, DemoFormat::Csv)),
    ]
}

/// The default output directory, `examples/point_mass/` at the workspace root.
pub fn default_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass")
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args_os()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(default_dir);
    std::fs::create_dir_all(&dir)?;
    for (name, bytes) in files() {
        let path = dir.join(name);
        apcd_formats::write_atomic(&path, &bytes)?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
