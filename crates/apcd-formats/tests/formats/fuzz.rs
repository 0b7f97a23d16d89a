//! Mutation fuzzing of every parser: model files (linear-Gaussian and discrete),
//! demonstrations (JSON, CSV, `.npy`; real-valued and symbols) and policy files (linear and
//! discrete). Inputs are the shipped examples and small hand-made files, mutated by a seeded
//! stream (byte edits, interesting-number substitutions, truncation, splicing). Every input
//! must give `Ok` or an error whose message is one line of reasonable length: no panic, no
//! abort (an allocation failure kills the test binary), no hang.
//!
//! The default is 100 000 inputs per parser (`APCD_FUZZ_INPUTS` sets another number, e.g.
//! `APCD_FUZZ_INPUTS=10000000 cargo test --release -p apcd-formats --test formats -- fuzz` for a long
//! run; `APCD_FUZZ_SEED` another stream). A failing input is written to
//! `target/fuzz-failures/` and named in the panic message.

use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use apcd_formats::discrete::{
    parse_demonstrations as parse_symbol_demonstrations, parse_policy as parse_discrete_policy,
};
use apcd_formats::linear::{parse_feature_table, parse_policy};
use apcd_formats::{parse_model, DemoFormat, FormatError};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn inputs() -> usize {
    std::env::var("APCD_FUZZ_INPUTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000)
}

fn seed() -> u64 {
    std::env::var("APCD_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2026)
}

fn example(rel: &str) -> Vec<u8> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples")
        .join(rel);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// Values that break parsers: extremes, non-numbers, wrong types, huge counts.
const TOKENS: &[&str] = &[
    "0",
    "-0",
    "1",
    "-1",
    "2",
    "1e308",
    "-1e308",
    "1e309",
    "1e-320",
    "4.9e-324",
    "1e15",
    "18446744073709551616",
    "9007199254740993",
    "0.5",
    "NaN",
    "Infinity",
    "null",
    "true",
    "\"x\"",
    "[]",
    "{}",
    "[[]]",
    "[null]",
    "[[1e308]]",
    "{\"per_step\": []}",
    "{\"per_step\": [[[1]]]}",
    ",",
    "\"",
    "[",
    "]",
    "{",
    "}",
    ":",
    "\n",
    "",
    "-",
    "e",
    ".",
];

fn mutate(rng: &mut ChaCha8Rng, base: &[u8], corpus: &[Vec<u8>]) -> Vec<u8> {
    let mut v = base.to_vec();
    let edits = 1 + rng.random_range(0..4);
    for _ in 0..edits {
        let len = v.len();
        match rng.random_range(0..8) {
            // Flip a byte.
            0 if len > 0 => {
                let i = rng.random_range(0..len);
                v[i] ^= 1 << rng.random_range(0..8);
            }
            // Overwrite with a random byte.
            1 if len > 0 => {
                let i = rng.random_range(0..len);
                v[i] = rng.random();
            }
            // Delete a stretch.
            2 if len > 0 => {
                let i = rng.random_range(0..len);
                let k = rng.random_range(1..=16.min(len - i));
                v.drain(i..i + k);
            }
            // Truncate.
            3 if len > 0 => v.truncate(rng.random_range(0..len)),
            // Replace a number (or any short run) by an interesting token.
            4 | 5 => {
                let tok = TOKENS[rng.random_range(0..TOKENS.len())].as_bytes();
                let starts: Vec<usize> = (0..len)
                    .filter(|&i| {
                        (v[i].is_ascii_digit() || v[i] == b'-')
                            && (i == 0 || !v[i - 1].is_ascii_alphanumeric())
                    })
                    .collect();
                let i = if starts.is_empty() {
                    rng.random_range(0..=len)
                } else {
                    starts[rng.random_range(0..starts.len())]
                };
                let mut j = i;
                while j < len && (v[j].is_ascii_digit() || b"-+.eE".contains(&v[j])) {
                    j += 1;
                }
                v.splice(i..j, tok.iter().copied());
            }
            // Duplicate a stretch of this input or splice in one of another.
            6 => {
                let other = &corpus[rng.random_range(0..corpus.len())];
                if !other.is_empty() {
                    let a = rng.random_range(0..other.len());
                    let b = (a + rng.random_range(1..64)).min(other.len());
                    let at = rng.random_range(0..=len);
                    v.splice(at..at, other[a..b].iter().copied());
                }
            }
            // Insert a random byte.
            _ => {
                let at = rng.random_range(0..=len);
                v.insert(at, rng.random());
            }
        }
    }
    v
}

/// Runs `parse` on `inputs()` mutations of `corpus`; every error must be one line.
fn fuzz(name: &str, corpus: &[Vec<u8>], parse: impl Fn(&[u8]) -> Result<(), FormatError>) {
    // The unmutated inputs must parse: otherwise the mutations explore nothing useful.
    for (i, c) in corpus.iter().enumerate() {
        if let Err(e) = parse(c) {
            panic!("{name}: seed input {i} does not parse: {e}");
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed() ^ fxhash(name));
    let (mut ok, mut rejected) = (0usize, 0usize);
    for k in 0..inputs() {
        let base = &corpus[rng.random_range(0..corpus.len())];
        let input = mutate(&mut rng, base, corpus);
        let outcome = panic::catch_unwind(AssertUnwindSafe(|| parse(&input)));
        let problem = match outcome {
            Ok(Ok(())) => {
                ok += 1;
                None
            }
            Ok(Err(e)) => {
                rejected += 1;
                let msg = e.to_string();
                if msg.contains('\n') || msg.len() > 400 || msg.is_empty() {
                    Some(format!("the error is not one short line: {msg:?}"))
                } else {
                    None
                }
            }
            Err(_) => Some("the parser panicked".to_string()),
        };
        if let Some(problem) = problem {
            let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("fuzz-failures");
            std::fs::create_dir_all(&dir).unwrap();
            let file = dir.join(format!("{name}-{k}"));
            std::fs::write(&file, &input).unwrap();
            panic!("{name}, input {k} ({}): {problem}", file.display());
        }
    }
    eprintln!("{name}: {ok} accepted, {rejected} rejected with one-line errors");
    assert!(
        rejected > 0,
        "{name}: no mutation was rejected: the fuzzer is not reaching the parser"
    );
}

/// A stable hash of a name, to give every parser its own stream.
fn fxhash(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    })
}

const SMALL_MODEL: &str = r#"{"horizon": 3, "state_dim": 2, "action_dim": 1, "feature_dim": 1,
 "initial": {"mean": [0, 0], "cov": [[0.01, 0], [0, 0.01]]},
 "transition": {"F": [[1, 0.1, 0.005], [0, 1, 0.1]], "f": [0, 0],
                "Q": {"per_step": [[[1e-4, 0], [0, 1e-4]], [[1e-4, 0], [0, 1e-4]], [[0, 0], [0, 0]]]}},
 "prior": {"K": [[0, 0]], "k": [0], "S": [[100]]},
 "emission": {"G": [[1, 0, 0]], "g": {"per_step": [[0], [0], [0], [0.5]]}, "R": [[0.01]]}}"#;

const SMALL_DISCRETE: &str = r#"{"kind": "discrete", "horizon": 2, "states": 2, "actions": 2, "features": 2,
 "initial": [0.5, 0.5],
 "transition": [[[0.9, 0.1], [0.1, 0.9]], [[0.5, 0.5], [0.2, 0.8]]],
 "prior": {"per_step": [[[0.5, 0.5], [0.5, 0.5]], [[0.3, 0.7], [0.5, 0.5]], [[1, 0], [0, 1]]]},
 "emission": [[[0.8, 0.2], [0.8, 0.2]], [[0.1, 0.9], [0.1, 0.9]]]}"#;

#[test]
fn model_files() {
    let corpus = vec![
        SMALL_MODEL.as_bytes().to_vec(),
        example("point_mass/model.json"),
        SMALL_DISCRETE.as_bytes().to_vec(),
    ];
    fuzz("model", &corpus, |b| {
        parse_model(b, Path::new("m.json")).map(|_| ())
    });
}

#[test]
fn discrete_model_files() {
    let corpus = vec![
        SMALL_DISCRETE.as_bytes().to_vec(),
        example("grid_world/model.json"),
    ];
    fuzz("discrete-model", &corpus, |b| {
        parse_model(b, Path::new("m.json")).map(|_| ())
    });
}

#[test]
fn demonstrations_json() {
    let corpus = vec![
        example("point_mass/demos.json"),
        br#"{"sequences": [[[0.5, null], null, [1e-3, -2]], [[1, 2], [3, 4], [5, 6]]]}"#.to_vec(),
    ];
    fuzz("demos-json", &corpus, |b| {
        parse_feature_table(b, DemoFormat::Json, Path::new("d.json"), None).map(|_| ())
    });
}

#[test]
fn demonstrations_csv() {
    let corpus = vec![
        example("point_mass/demos.csv"),
        b"sequence,step,z0,z1\na,0,1.5,\na,1,,2\nb,0,0,0\nb,1,1e-3,-4\n".to_vec(),
    ];
    fuzz("demos-csv", &corpus, |b| {
        parse_feature_table(b, DemoFormat::Csv, Path::new("d.csv"), None).map(|_| ())
    });
}

/// An `.npy` file of header `dict` (version `major`.0, padded to 64 bytes) and `data`.
fn npy(major: u8, dict: &str, data: &[u8]) -> Vec<u8> {
    let prefix = if major == 1 { 10 } else { 12 };
    let mut header = dict.to_string();
    while (prefix + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut b = b"\x93NUMPY".to_vec();
    b.extend_from_slice(&[major, 0]);
    if major == 1 {
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
    } else {
        b.extend_from_slice(&(header.len() as u32).to_le_bytes());
    }
    b.extend_from_slice(header.as_bytes());
    b.extend_from_slice(data);
    b
}

#[test]
fn demonstrations_npy() {
    // The shipped file, and the other layouts a reader meets: Fortran order, big-endian,
    // float32, version 2.0 and 3.0 headers, NumPy's trailing comma.
    let f8: Vec<u8> = (0..12)
        .flat_map(|k| (k as f64 * 0.5).to_le_bytes())
        .collect();
    let be: Vec<u8> = (0..12)
        .flat_map(|k| (k as f64 - 3.0).to_be_bytes())
        .collect();
    let f4: Vec<u8> = (0..12)
        .flat_map(|k| (k as f32 * 0.25).to_le_bytes())
        .collect();
    let corpus = vec![
        example("point_mass/demos.npy"),
        npy(
            1,
            "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 3, 2), }",
            &f8,
        ),
        npy(
            1,
            "{'descr': '>f8', 'fortran_order': False, 'shape': (3, 2, 2), }",
            &be,
        ),
        npy(
            1,
            "{'descr': '<f4', 'fortran_order': True, 'shape': (1, 6, 2), }",
            &f4,
        ),
        npy(
            2,
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2, 3)}",
            &f8,
        ),
        npy(
            3,
            "{'descr': '<f8', 'fortran_order': True, 'shape': (1, 4, 3), }",
            &f8,
        ),
    ];
    fuzz("demos-npy", &corpus, |b| {
        parse_feature_table(b, DemoFormat::Npy, Path::new("d.npy"), None).map(|_| ())
    });
}

#[test]
fn symbol_demonstrations() {
    let corpus = vec![
        example("grid_world/demos.json"),
        example("grid_world/demos.csv"),
        br#"{"sequences": [[0, null, 1], [1, 1, 0]]}"#.to_vec(),
        b"sequence,step,z\nx,0,1\nx,1,\nx,2,0\n".to_vec(),
    ];
    fuzz("symbols", &corpus, |b| {
        let format = if b.first() == Some(&b'{') {
            DemoFormat::Json
        } else {
            DemoFormat::Csv
        };
        parse_symbol_demonstrations(b, format, Path::new("d"), None).map(|_| ())
    });
}

const NATURAL_POLICY: &str = r#"{"method": "natural", "horizon": 1, "state_dim": 2, "action_dim": 1,
 "steps": [{"gain": [[-1, -0.5]], "offset": [0.25], "cov": [[0.5]], "value_hessian": [[2, 0], [0, 1]], "value_gradient": [0, 1]},
           {"gain": [[0, 0]], "offset": [0], "cov": [[1]], "value_hessian": [[1, 0], [0, 0]], "value_gradient": [0.5, 0]}]}"#;

const VANILLA_POLICY: &str = r#"{"method": "vanilla", "horizon": 1, "state_dim": 1, "action_dim": 1,
 "components": [{"log_likelihood": -3.5, "steps": [
   {"gain": [[-1]], "offset": [0.25], "cov": [[0.5]], "state_mean": [0], "state_cov": [[1]], "value_hessian": [[2]], "value_gradient": [0]},
   {"gain": [[0]], "offset": [0], "cov": [[1]], "state_mean": [1], "state_cov": [[0.5]], "value_hessian": [[1]], "value_gradient": [0.5]}]}]}"#;

#[test]
fn policy_files() {
    let corpus = vec![
        NATURAL_POLICY.as_bytes().to_vec(),
        VANILLA_POLICY.as_bytes().to_vec(),
    ];
    fuzz("policy", &corpus, |b| {
        parse_policy(b, Path::new("p.json")).map(|_| ())
    });
}

const DISCRETE_POLICY: &str = r#"{"method": "natural", "kind": "discrete",
 "steps": [{"probabilities": [[0.25, 0.75], [0.5, 0.5]], "value": [0.1, null]},
           {"probabilities": [[1, 0], [0.5, 0.5]], "value": [0, 0]}]}"#;

#[test]
fn discrete_policy_files() {
    let corpus = vec![DISCRETE_POLICY.as_bytes().to_vec()];
    fuzz("discrete-policy", &corpus, |b| {
        parse_discrete_policy(b, Path::new("p.json")).map(|_| ())
    });
}
