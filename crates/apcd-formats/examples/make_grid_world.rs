//! Generates the example in `examples/grid_world/` at the workspace root:
//!
//! - `model.json`: a discrete model (`"kind": "discrete"`) of a 5 × 4 grid world (rows
//!   0–4 from the bottom, columns 0–3; state `x = 4·row + column`), horizon `T = 12`;
//!   actions 0 = up, 1 = down, 2 = left, 3 = right, 4 = stay; the intended move happens
//!   with probability 3/4, each of the other four moves with 1/16 (a move into a wall
//!   stays); the prior picks every action with probability 1/5; the feature is a noisy
//!   reading of the row: the true row with probability 3/4, each other row with 1/16;
//!   the start is anywhere on the bottom row;
//! - `demos.json`, `demos.csv`: the same 3 demonstrations in each format: the row readings
//!   of a teacher who climbs to the top row (at once; after waiting 3 steps; with a rest
//!   half-way), with a few readings missing.
//!
//! ```text
//! cargo run -p apcd-formats --example make_grid_world            # writes examples/grid_world/
//! cargo run -p apcd-formats --example make_grid_world -- DIR     # writes DIR/
//! ```
//!
//! The output is bit-for-bit reproducible: a fixed seed for a SplitMix64 generator written
//! out below, and probabilities that are binary fractions (sampling compares exact sums).
//! A test (`crates/apcd-cli/tests/cli/discrete.rs`) checks that the shipped files are
//! exactly what this program writes.

use std::path::PathBuf;

use apcd::discrete::{DiscreteModel, DiscreteParams, SymbolDemonstrations};
use apcd::Steps;
use apcd_formats::discrete::{encode_demonstrations, encode_model, DemoFormat};

/// Rows of the grid (the feature reads the row).
pub const ROWS: usize = 5;
/// Columns of the grid.
pub const COLUMNS: usize = 4;
/// `|X|`.
pub const STATES: usize = ROWS * COLUMNS;
/// `|U|`: up, down, left, right, stay.
pub const ACTIONS: usize = 5;
/// The action names, in order.
pub const ACTION_NAMES: [&str; ACTIONS] = ["up", "down", "left", "right", "stay"];
/// Number of transitions.
pub const HORIZON: usize = 12;
/// Probability of the intended move.
const INTENDED: f64 = 0.75;
/// Probability of each of the four other moves.
const SLIP: f64 = 0.0625;
/// Probability that the row is read correctly.
const READ: f64 = 0.75;
/// Probability of reading any one of the other rows.
const MISREAD: f64 = (1.0 - READ) / (ROWS - 1) as f64;
/// The teacher's plans: the steps at which it stays instead of climbing.
const RESTS: [&[usize]; 3] = [&[], &[0, 1, 2], &[3, 4, 5]];
/// Missing readings `(sequence, step)`.
const MISSING: [(usize, usize); 4] = [(0, 4), (1, 7), (1, 8), (2, 11)];
/// The random seed.
const SEED: u64 = 2024;

/// The state of `(row, column)`.
pub fn state(row: usize, column: usize) -> usize {
    row * COLUMNS + column
}

/// Where action `u` leads from `x` if it succeeds (a wall: nowhere).
fn target(x: usize, u: usize) -> usize {
    let (r, c) = (x / COLUMNS, x % COLUMNS);
    let (r, c) = match u {
        0 => ((r + 1).min(ROWS - 1), c),
        1 => (r.saturating_sub(1), c),
        2 => (r, c.saturating_sub(1)),
        3 => (r, (c + 1).min(COLUMNS - 1)),
        _ => (r, c),
    };
    state(r, c)
}

/// The model parameters.
pub fn model_params() -> DiscreteParams {
    let mut transition = vec![0.0; STATES * ACTIONS * STATES];
    let mut emission = vec![0.0; STATES * ACTIONS * ROWS];
    for x in 0..STATES {
        let row = x / COLUMNS;
        for u in 0..ACTIONS {
            let r = x * ACTIONS + u;
            for v in 0..ACTIONS {
                transition[r * STATES + target(x, v)] += if v == u { INTENDED } else { SLIP };
            }
            let e = &mut emission[r * ROWS..(r + 1) * ROWS];
            e.fill(MISREAD);
            e[row] = READ;
        }
    }
    let mut initial = vec![0.0; STATES];
    for c in 0..COLUMNS {
        initial[state(0, c)] = 1.0 / COLUMNS as f64;
    }
    DiscreteParams {
        horizon: HORIZON,
        state_dim: STATES,
        action_dim: ACTIONS,
        feature_dim: ROWS,
        initial,
        transition: Steps::Constant(transition),
        prior: Steps::Constant(vec![1.0 / ACTIONS as f64; STATES * ACTIONS]),
        emission: Steps::Constant(emission),
    }
}

/// SplitMix64 (Steele, Lea & Flood 2014): a tiny generator whose output is the same on
/// every platform.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform on `[0, 1)` with 53 random bits.
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// An index drawn from `probs` by inverse CDF.
    fn pick(&mut self, probs: &[f64]) -> usize {
        let r = self.uniform();
        let mut acc = 0.0;
        let mut last = 0;
        for (i, &p) in probs.iter().enumerate() {
            if p > 0.0 {
                acc += p;
                last = i;
                if r < acc {
                    return i;
                }
            }
        }
        last
    }
}

/// The three demonstrations: the teacher's row readings, steps `0..=T`.
pub fn demonstrations() -> SymbolDemonstrations {
    let params = model_params();
    let model = DiscreteModel::new(params).expect("a valid model");
    let mut rng = SplitMix64(SEED);
    let sequences = RESTS
        .iter()
        .enumerate()
        .map(|(n, rests)| {
            let mut x = rng.pick(model.initial());
            (0..=HORIZON)
                .map(|t| {
                    let top = x / COLUMNS == ROWS - 1;
                    let u = if top || rests.contains(&t) { 4 } else { 0 };
                    let z = rng.pick(model.emission_row(t, x, u));
                    if t < HORIZON {
                        x = rng.pick(model.transition_row(t, x, u));
                    }
                    (!MISSING.contains(&(n, t))).then_some(z)
                })
                .collect()
        })
        .collect();
    SymbolDemonstrations::new(ROWS, sequences).expect("valid demonstrations")
}

/// The files of the example: `(name, contents)`.
pub fn files() -> Vec<(&'static str, Vec<u8>)> {
    let params = model_params();
    let demos = demonstrations();
    let description = "Grid world, 5 rows x 4 columns, x = 4*row + column (row 0 at the \
         bottom); actions up, down, left, right, stay (the intended move with probability \
         3/4, each other one 1/16); features: a noisy reading of the row (3/4 correct, 1/16 each other row). \
         Generated by crates/apcd-formats/examples/make_grid_world.rs.";
    vec![
        (
            "model.json",
            encode_model(&params, Some(description)).into_bytes(),
        ),
        (
            "demos.json",
            encode_demonstrations(&demos, DemoFormat::Json),
        ),
        ("demos.csv", encode_demonstrations(&demos, DemoFormat::Csv)),
    ]
}

/// The default output directory, `examples/grid_world/` at the workspace root.
pub fn default_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/grid_world")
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
