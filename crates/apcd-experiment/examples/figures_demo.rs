//! Draws figures 2–4 from synthetic data shaped like the paper's experiment (a planar unit
//! mass tracking a figure eight under a linear feedback controller, 100 experiments with
//! common random numbers, a 7 × 7 sweep for both methods).
//!
//! ```text
//! cargo run --release -p apcd-experiment --example figures_demo -- /tmp/apcd-figures
//! ```
//!
//! The data are made up (no APCD is learned here): this shows the figures, nothing more.
//! The tests of `figures.rs` use the same generators.

use std::f64::consts::PI;
use std::path::PathBuf;

use apcd_experiment::figures::{
    figure2, figure3_with_rows, figure4, StudentFigure, SweepFigure, TeacherFigure,
};
use apcd_experiment::report::Row;
use nalgebra::{dmatrix, DMatrix, DVector};

/// Sample period (s).
pub const DT: f64 = 2e-3;
/// Number of transitions.
pub const HORIZON: usize = 1000;
/// Number of experiments.
pub const EXPERIMENTS: usize = 100;

/// Positions or features over `t = 0..=T`.
type Trace = Vec<[f64; 2]>;

/// SplitMix64 with Box–Muller: a tiny deterministic normal generator.
struct Normal(u64);

impl Normal {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn sample(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
    }
}

/// `r(s) = (sin(π s), 0.5 sin(2π s))` and its first two derivatives.
fn reference_at(s: f64) -> ([f64; 2], [f64; 2], [f64; 2]) {
    (
        [(PI * s).sin(), 0.5 * (2.0 * PI * s).sin()],
        [PI * (PI * s).cos(), PI * (2.0 * PI * s).cos()],
        [
            -PI * PI * (PI * s).sin(),
            -2.0 * PI * PI * (2.0 * PI * s).sin(),
        ],
    )
}

/// The reference `r_t = (p*, v*)`, `t = 0..=T`.
pub fn reference() -> Vec<DVector<f64>> {
    (0..=HORIZON)
        .map(|t| {
            let (p, v, _) = reference_at(t as f64 * DT);
            DVector::from_vec(vec![p[0], p[1], v[0], v[1]])
        })
        .collect()
}

/// A time-varying controller `u = L_t x + l_t` that tracks `r` shifted by `shift`, with
/// the gains scaled by `scale`.
fn controller(scale: f64, shift: [f64; 2]) -> (Vec<DMatrix<f64>>, Vec<DVector<f64>>) {
    let (kp, kd, c, cd) = (420.0, 28.0, 35.0, 4.0);
    let (c2, cd2) = (-60.0, 9.0);
    let mut gains = Vec::new();
    let mut offsets = Vec::new();
    for t in 0..=HORIZON {
        let left = (HORIZON - t) as f64 * DT;
        // Settled over most of the horizon, relaxing in the last 0.1 s (and a little
        // stronger at the start, where the initial error is large).
        let s =
            scale * (1.0 - (-left / 0.04).exp()) * (1.0 + 0.25 * (-(t as f64 * DT) / 0.15).exp());
        let l = dmatrix![
            -kp * s, -c * s, -kd * s, -cd * s;
            -c2 * s, -0.8 * kp * s, -cd2 * s, -1.2 * kd * s
        ];
        let (p, v, a) = reference_at(t as f64 * DT);
        let r = DVector::from_vec(vec![p[0] + shift[0], p[1] + shift[1], v[0], v[1]]);
        let k = DVector::from_vec(a.to_vec()) - &l * r;
        gains.push(l);
        offsets.push(k);
    }
    (gains, offsets)
}

/// One experiment under a controller: positions, features and cost, with the noise of
/// experiment `i` (common random numbers).
fn simulate(i: usize, gains: &[DMatrix<f64>], offsets: &[DVector<f64>]) -> (Trace, Trace, f64) {
    let mut rng = Normal(0x5EED_0000 + i as u64);
    // Σ_w = D C D, D = diag(1, √10), C = [[1, .5], [.5, 1]]; R = 0.1 [[1, −.3], [−.3, 1]].
    let sw = dmatrix![1.0, 0.5 * 10f64.sqrt(); 0.5 * 10f64.sqrt(), 10.0]
        .cholesky()
        .expect("pd")
        .l();
    let rr = (dmatrix![1.0, -0.3; -0.3, 1.0] * 0.1)
        .cholesky()
        .expect("pd")
        .l();
    let mut x = DVector::from_fn(4, |_, _| 0.1f64.sqrt() * rng.sample());
    let (mut paths, mut features, mut cost) = (Vec::new(), Vec::new(), 0.0);
    let reference = reference();
    for t in 0..=HORIZON {
        let u = &gains[t] * &x + &offsets[t];
        let e = [x[0] - reference[t][0], x[1] - reference[t][1]];
        cost += 1e4 * (e[0] * e[0] + e[1] * e[1]) + x[2] * x[2] + x[3] * x[3] + u.norm_squared();
        paths.push([x[0], x[1]]);
        let m = &rr * DVector::from_vec(vec![rng.sample(), rng.sample()]);
        features.push([x[0] + m[0], x[1] + m[1]]);
        let w = &sw * DVector::from_vec(vec![rng.sample(), rng.sample()]) * DT.sqrt();
        let (px, py) = (
            x[0] + DT * x[2] + 0.5 * DT * DT * u[0],
            x[1] + DT * x[3] + 0.5 * DT * DT * u[1],
        );
        x[2] += DT * u[0] + w[0];
        x[3] += DT * u[1] + w[1];
        x[0] = px;
        x[1] = py;
    }
    (paths, features, cost)
}

/// Figure 2's data: the controller, 100 tracked paths and their feature sequences.
pub fn synthetic_teacher() -> (TeacherFigure, Vec<f64>) {
    let (gains, offsets) = controller(1.0, [0.0, 0.0]);
    let mut paths = Vec::new();
    let mut features = Vec::new();
    let mut costs = Vec::new();
    for i in 0..EXPERIMENTS {
        let (p, z, j) = simulate(i, &gains, &offsets);
        paths.push(p);
        features.push(z);
        costs.push(j);
    }
    (
        TeacherFigure {
            dt: DT,
            gains,
            offsets,
            reference: reference(),
            paths,
            features,
        },
        costs,
    )
}

/// Figure 3's data: a vanilla-like student (one of three slightly wrong controllers per
/// experiment) and a natural-like one (one slightly shifted controller).
pub fn synthetic_students(teacher_costs: &[f64]) -> Vec<StudentFigure> {
    let mut out = Vec::new();
    for method in ["natural", "vanilla"] {
        let mut paths = Vec::new();
        let mut costs = Vec::new();
        for i in 0..EXPERIMENTS {
            let (scale, shift) = match method {
                "natural" => (1.03, [0.03, -0.02]),
                _ => {
                    let k = i % 3;
                    (
                        1.0 + 0.1 * k as f64,
                        [0.12 * (k as f64 - 1.0), 0.08 * (1.0 - k as f64)],
                    )
                }
            };
            let (g, o) = controller(scale, shift);
            let (p, _, j) = simulate(i, &g, &o);
            paths.push(p);
            costs.push(j);
        }
        out.push(StudentFigure {
            method: method.into(),
            sigma2: 1e4,
            demos: vec![3, 17, 41],
            reference: reference(),
            paths,
            student_costs: costs,
            teacher_costs: teacher_costs.to_vec(),
        });
    }
    out
}

/// Figure 4's data: both methods, `σ² = 10⁰ … 10⁶`, `N ∈ {1, 2, 3, 5, 10, 20, 50}`.
pub fn synthetic_sweep() -> SweepFigure {
    let ns = [1usize, 2, 3, 5, 10, 20, 50];
    let ps = [50usize, 108, 75, 44, 21, 10, 1];
    let mut rows = Vec::new();
    for method in ["natural", "vanilla"] {
        for k in 0..=6 {
            let sigma2 = 10f64.powi(k);
            for (&n, &p) in ns.iter().zip(&ps) {
                let nf = n as f64;
                let excess = match method {
                    // Close to the teacher, better with more demonstrations.
                    "natural" => 0.02 + 0.25 / nf.sqrt() * (1.0 + 3.0 / (1.0 + sigma2)),
                    // Far off at small σ², converging slowly.
                    _ => 0.15 + 400.0 / sigma2.powf(0.7) * (1.0 + 1.0 / nf) + 0.4 / nf,
                };
                let mean = 1.0 + excess;
                let std = if p > 1 { 0.3 * excess } else { 0.0 };
                rows.push(Row {
                    method: method.into(),
                    sigma2,
                    sigma2_tuned: None,
                    n,
                    subsets: p,
                    ratio_mean: mean,
                    ratio_std: std,
                    ratio_min: if p > 1 { 1.0 + 0.4 * excess } else { mean },
                    ratio_max: if p > 1 { 1.0 + 2.2 * excess } else { mean },
                    ce_ratio_mean: mean * 1.05,
                });
            }
        }
    }
    SweepFigure { rows }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // By default into the system's temporary directory, never into the repository.
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("apcd-figures"));
    let (teacher, costs) = synthetic_teacher();
    let sweep = synthetic_sweep();
    let mut files = figure2(&teacher, &dir)?;
    files.extend(figure3_with_rows(
        &synthetic_students(&costs),
        &sweep.rows,
        &dir,
    )?);
    files.extend(figure4(&sweep, 1.0, &dir)?);
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}
