//! Mutation fuzzing of every parser: model files (linear-Gaussian and discrete),
//! demonstrations (JSON, CSV, `.npy`; real-valued and symbols) and policy files (linear and
//! discrete, JSON and `.npz`). Inputs are the shipped examples and small hand-made files,
//! mutated by a seeded stream (byte edits, interesting-number substitutions, truncation,
//! splicing; for `.npz` archives also edits of the members, which are zipped again with
//! correct CRCs so that the mutations reach the arrays). Every input must give `Ok` or an
//! error whose message is one line of reasonable length: no panic, no abort (an allocation
//! failure kills the test binary), no hang.
//!
//! The default is 100 000 inputs per parser (`APCD_FUZZ_INPUTS` sets another number, e.g.
//! `APCD_FUZZ_INPUTS=10000000 cargo test --release -p apcd-formats --test formats -- fuzz` for a long
//! run; `APCD_FUZZ_SEED` another stream). A failing input is written to
//! `target/fuzz-failures/` and named in the panic message.

use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};

use apcd::linear::{
    natural, vanilla, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior,
    Transition,
};
use apcd::linear::{Quadratic, ValueFunctions};
use apcd::{Demonstrations, Steps};
use apcd_formats::discrete::{
    parse_demonstrations as parse_symbol_demonstrations, parse_policy as parse_discrete_policy,
};
use apcd_formats::linear::{
    is_npz, parse_feature_table, parse_policy, read_policy_bytes_for, read_policy_bytes_parts,
    LoadedPolicy, PolicyArrays, PolicyFile,
};
use apcd_formats::{parse_model, DemoFormat, FormatError, Model};
use nalgebra::{DMatrix, DVector};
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

/// Runs `parse` on `inputs()` mutations of `corpus` (by [`mutate`]); every error must be
/// one line.
fn fuzz(name: &str, corpus: &[Vec<u8>], parse: impl Fn(&[u8]) -> Result<(), FormatError>) {
    fuzz_with(name, corpus, mutate, parse)
}

/// [`fuzz`] with another mutator (`mutator(rng, base, corpus)` gives one input).
fn fuzz_with(
    name: &str,
    corpus: &[Vec<u8>],
    mutator: impl Fn(&mut ChaCha8Rng, &[u8], &[Vec<u8>]) -> Vec<u8>,
    parse: impl Fn(&[u8]) -> Result<(), FormatError>,
) {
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
        let input = mutator(&mut rng, base, corpus);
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

// ---------------------------------------------------------------------------------------
// `.npz` policy files: the zip reader, the `.npy` members, the shapes and the numbers.
// ---------------------------------------------------------------------------------------

/// The stored (uncompressed) entries of a zip archive, as the archives of the corpus are
/// written (no comment, no extra fields); `None` for anything else.
fn unzip(b: &[u8]) -> Option<Vec<(Vec<u8>, Vec<u8>)>> {
    let u16_at = |o: usize| Some(u16::from_le_bytes(b.get(o..o + 2)?.try_into().ok()?) as usize);
    let u32_at = |o: usize| Some(u32::from_le_bytes(b.get(o..o + 4)?.try_into().ok()?) as usize);
    let eocd = b.len().checked_sub(22)?;
    let (count, mut o) = (u16_at(eocd + 10)?, u32_at(eocd + 16)?);
    let mut entries = Vec::new();
    for _ in 0..count {
        let (size, name_len, local) = (u32_at(o + 20)?, u16_at(o + 28)?, u32_at(o + 42)?);
        let name = b.get(o + 46..o + 46 + name_len)?.to_vec();
        let start = local + 30 + u16_at(local + 26)? + u16_at(local + 28)?;
        entries.push((name, b.get(start..start + size)?.to_vec()));
        o += 46 + name_len + u16_at(o + 30)? + u16_at(o + 32)?;
    }
    Some(entries)
}

/// A zip archive of stored entries with correct CRC-32s (what `numpy.savez` writes).
fn zip(entries: &[(Vec<u8>, Vec<u8>)]) -> Vec<u8> {
    let (mut out, mut central) = (Vec::new(), Vec::new());
    let le16 = |v: &mut Vec<u8>, x: usize| v.extend_from_slice(&(x as u16).to_le_bytes());
    let le32 = |v: &mut Vec<u8>, x: usize| v.extend_from_slice(&(x as u32).to_le_bytes());
    for (name, data) in entries {
        let (crc, offset) = (crc32fast::hash(data) as usize, out.len());
        le32(&mut out, 0x0403_4b50);
        for x in [20, 0, 0, 0, 0x21] {
            le16(&mut out, x);
        }
        for x in [crc, data.len(), data.len()] {
            le32(&mut out, x);
        }
        le16(&mut out, name.len());
        le16(&mut out, 0);
        out.extend_from_slice(name);
        out.extend_from_slice(data);
        le32(&mut central, 0x0201_4b50);
        for x in [20, 20, 0, 0, 0, 0x21] {
            le16(&mut central, x);
        }
        for x in [crc, data.len(), data.len()] {
            le32(&mut central, x);
        }
        for x in [name.len(), 0, 0, 0, 0] {
            le16(&mut central, x);
        }
        le32(&mut central, 0);
        le32(&mut central, offset);
        central.extend_from_slice(name);
    }
    let cd_offset = out.len();
    out.extend_from_slice(&central);
    le32(&mut out, 0x0605_4b50);
    for x in [0, 0, entries.len(), entries.len()] {
        le16(&mut out, x);
    }
    le32(&mut out, central.len());
    le32(&mut out, cd_offset);
    le16(&mut out, 0);
    out
}

/// Numbers a policy array must not hold, or that break the checks: NaN, infinities,
/// negative or huge variances, the extremes of `f64`.
const NUMBERS: &[f64] = &[
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
    0.0,
    -0.0,
    -1.0,
    1e308,
    -1e308,
    5e-324,
    1e-300,
    1e300,
];

/// The member names a policy archive has or might have.
const MEMBERS: &[&str] = &[
    "meta.npy",
    "gain.npy",
    "offset.npy",
    "cov.npy",
    "value_hessian.npy",
    "value_gradient.npy",
    "state_mean.npy",
    "state_cov.npy",
    "log_likelihood.npy",
    "weights.npy",
    "gain",
];

/// Where the data of a version 1.0 `.npy` member start (after its header), if it is one.
fn npy_data_start(member: &[u8]) -> Option<usize> {
    if member.get(..8)? != b"\x93NUMPY\x01\x00" {
        return None;
    }
    Some(10 + u16::from_le_bytes([*member.get(8)?, *member.get(9)?]) as usize)
}

/// Writes one of [`NUMBERS`] over a random entry of a float64 member's data (not the
/// byte strings of `meta`).
fn overwrite_number(rng: &mut ChaCha8Rng, member: &mut [u8]) {
    let Some(start) = npy_data_start(member) else {
        return;
    };
    let is_f64 = member
        .get(10..start)
        .is_some_and(|h| h.windows(5).any(|w| w == b"'<f8'"));
    if is_f64 && member.len() >= start + 8 {
        let slots = (member.len() - start) / 8;
        let at = start + 8 * rng.random_range(0..slots);
        let x = NUMBERS[rng.random_range(0..NUMBERS.len())];
        member[at..at + 8].copy_from_slice(&x.to_le_bytes());
    }
}

/// A float64 `.npy` member with one dimension of its shape changed (by one, to 0 or to 1)
/// and data of the new size (the old data, cut or repeated): shapes that disagree between
/// arrays, in files that are otherwise well formed.
fn reshape(rng: &mut ChaCha8Rng, member: &[u8]) -> Option<Vec<u8>> {
    let start = npy_data_start(member)?;
    let header = std::str::from_utf8(member.get(10..start)?).ok()?;
    let open = header.find("'shape': (")? + "'shape': (".len();
    let close = open + header[open..].find(')')?;
    let mut shape: Vec<usize> = header[open..close]
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .map(|d| d.parse().ok())
        .collect::<Option<_>>()?;
    if shape.is_empty() {
        return None;
    }
    let i = rng.random_range(0..shape.len());
    shape[i] = match rng.random_range(0..4) {
        0 => shape[i] + 1,
        1 => shape[i].saturating_sub(1),
        2 => 0,
        _ => 1,
    };
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let tuple = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let old = member.get(start..)?;
    // At most 1 MB of data: a mutated header may declare any size.
    let len = shape
        .iter()
        .try_fold(8usize, |a, &d| a.checked_mul(d))
        .filter(|&l| l <= 1 << 20)?;
    let data: Vec<u8> = old.iter().copied().cycle().take(len).collect();
    if data.len() < len {
        return None;
    }
    let dict = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {tuple}, }}");
    Some(npy(1, &dict, &data))
}

/// One mutation of a `.npz` archive: mostly of its members, zipped again with correct
/// CRCs so that the mutations reach the arrays: numbers written over entries of well-formed
/// arrays (NaN, infinities, negative variances), shapes changed consistently, members
/// dropped, renamed, duplicated or taken from another archive, a member's bytes mutated as
/// any file's ([`mutate`]); sometimes the archive's own bytes.
fn mutate_npz(rng: &mut ChaCha8Rng, base: &[u8], corpus: &[Vec<u8>]) -> Vec<u8> {
    let Some(mut entries) = unzip(base) else {
        return mutate(rng, base, corpus);
    };
    if entries.is_empty() || rng.random_range(0..10) == 0 {
        return mutate(rng, base, corpus);
    }
    // Only numbers: the archive stays well formed, the checks of the values are reached.
    if rng.random_range(0..3) == 0 {
        for _ in 0..1 + rng.random_range(0..3) {
            let i = rng.random_range(0..entries.len());
            overwrite_number(rng, &mut entries[i].1);
        }
        return zip(&entries);
    }
    let edits = 1 + rng.random_range(0..3);
    for _ in 0..edits {
        if entries.is_empty() {
            break;
        }
        let i = rng.random_range(0..entries.len());
        match rng.random_range(0..10) {
            // The member's bytes (header dictionary, shape, data) as any file's.
            0 | 1 => {
                let other: Vec<Vec<u8>> = entries.iter().map(|(_, d)| d.clone()).collect();
                entries[i].1 = mutate(rng, &entries[i].1, &other);
            }
            2 | 3 => overwrite_number(rng, &mut entries[i].1),
            4 | 5 => {
                if let Some(m) = reshape(rng, &entries[i].1) {
                    entries[i].1 = m;
                }
            }
            // Drop a member.
            6 => {
                entries.remove(i);
            }
            // Rename or duplicate a member.
            7 => {
                let name = MEMBERS[rng.random_range(0..MEMBERS.len())]
                    .as_bytes()
                    .to_vec();
                if rng.random() {
                    entries[i].0 = name;
                } else {
                    let data = entries[i].1.clone();
                    entries.push((name, data));
                }
            }
            // A member of another archive (a natural policy's array in a vanilla one).
            _ => {
                let other = &corpus[rng.random_range(0..corpus.len())];
                if let Some(o) = unzip(other).filter(|o| !o.is_empty()) {
                    let (name, data) = o[rng.random_range(0..o.len())].clone();
                    match entries.iter_mut().find(|(n, _)| *n == name) {
                        Some(e) => e.1 = data,
                        None => entries.push((name, data)),
                    }
                }
            }
        }
    }
    let out = zip(&entries);
    if rng.random_range(0..16) == 0 {
        mutate(rng, &out, corpus)
    } else {
        out
    }
}

/// A linear-Gaussian model of the given horizon and dimensions (zero dynamics, unit prior
/// and emission covariances), to check a policy file against its own sizes as a library
/// reading it without a model does.
fn shape_model(horizon: usize, n: usize, m: usize) -> Option<LinearGaussianModel> {
    LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: n,
        action_dim: m,
        feature_dim: 1,
        initial: InitialState {
            mean: DVector::zeros(n),
            cov: DMatrix::zeros(n, n),
        },
        transition: Transition {
            matrix: Steps::Constant(DMatrix::zeros(n, n + m)),
            offset: Steps::Constant(DVector::zeros(n)),
            cov: Steps::Constant(DMatrix::zeros(n, n)),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(m, n)),
            offset: Steps::Constant(DVector::zeros(m)),
            cov: Steps::Constant(DMatrix::identity(m, m)),
        },
        emission: Emission {
            matrix: Steps::Constant(DMatrix::zeros(1, n + m)),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(DMatrix::identity(1, 1)),
        },
    })
    .ok()
}

/// The `.npz` archives of a natural and a vanilla policy of [`SMALL_MODEL`] (two
/// sequences, one with missing entries), and of a vanilla policy with one component.
fn npz_corpus() -> Vec<Vec<u8>> {
    let Model::LinearGaussian(model) =
        parse_model(SMALL_MODEL.as_bytes(), Path::new("m.json")).unwrap()
    else {
        unreachable!()
    };
    let seq = |z: [Option<f64>; 4]| z.iter().map(|&x| vec![x]).collect::<Vec<_>>();
    let two = Demonstrations::new(
        1,
        vec![
            seq([Some(0.0), Some(0.1), None, Some(0.3)]),
            seq([Some(0.0), None, Some(-0.2), None]),
        ],
    )
    .unwrap();
    let one = Demonstrations::new(1, vec![seq([Some(0.5), None, None, Some(1.0)])]).unwrap();
    let path = Path::new("p.npz");
    vec![
        PolicyArrays::natural(&natural(&model, &two).unwrap())
            .unwrap()
            .to_npz(path)
            .unwrap(),
        PolicyArrays::vanilla(&vanilla(&model, &two).unwrap())
            .unwrap()
            .to_npz(path)
            .unwrap(),
        PolicyArrays::vanilla(&vanilla(&model, &one).unwrap())
            .unwrap()
            .to_npz(path)
            .unwrap(),
    ]
}

/// The `.npz` policy reader (`PolicyArrays::from_npz`) and the checks of every policy
/// file read back for a model (`PolicyFile::to_policy`, against a model of the file's
/// own sizes, as `load_policy` without a model does): no panic, no abort, one-line errors.
#[test]
fn npz_policy_files() {
    let corpus = npz_corpus();
    let path = Path::new("p.npz");
    fuzz_with("policy-npz", &corpus, mutate_npz, |b| {
        let arrays = PolicyArrays::from_npz(b, path)?;
        let file = arrays.to_file();
        let (h, n, m) = (arrays.horizon, arrays.state_dim, arrays.action_dim);
        if let Some(model) = shape_model(h, n, m) {
            file.to_policy(&model, path)?;
        }
        Ok(())
    });
}

// ---------------------------------------------------------------------------------------
// The one-pass reader (`read_policy_for`, `read_policy_parts`) against the tree reader
// (`parse_policy` / `PolicyArrays::from_npz`, then `PolicyFile::to_policy`): the same
// policy, or the same error.
// ---------------------------------------------------------------------------------------

/// A message without serde's position (` at line L column C`): the tree reader's errors
/// of the fields had none, the one-pass reader's may.
fn without_position(s: &str) -> String {
    match s.rfind(" at line ") {
        Some(i)
            if s[i + 9..]
                .split(" column ")
                .all(|p| !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit())) =>
        {
            s[..i].to_string()
        }
        _ => s.to_string(),
    }
}

/// Whether two policies read back are the same, number for number.
fn same_policy(a: &LoadedPolicy, b: &LoadedPolicy) -> bool {
    match (a, b) {
        (LoadedPolicy::Natural(a), LoadedPolicy::Natural(b)) => a == b,
        (LoadedPolicy::Vanilla(a), LoadedPolicy::Vanilla(b)) => {
            a.components().len() == b.components().len()
                && a.components().iter().zip(b.components()).all(|(x, y)| {
                    x.policy == y.policy
                        && x.value == y.value
                        && x.marginals == y.marginals
                        && x.log_likelihood.to_bits() == y.log_likelihood.to_bits()
                })
        }
        _ => false,
    }
}

/// The value functions of a natural policy file read as a tree.
fn tree_value(file: &PolicyFile) -> Option<ValueFunctions> {
    let PolicyFile::Natural(f) = file else {
        return None;
    };
    let quads: Vec<Quadratic> = f
        .steps
        .iter()
        .map(|s| Quadratic {
            hessian: DMatrix::from_fn(s.value_hessian.len(), s.value_hessian.len(), |i, j| {
                s.value_hessian[i][j]
            }),
            gradient: DVector::from_vec(s.value_gradient.clone()),
        })
        .collect();
    Some(ValueFunctions::from_quadratics(&quads))
}

/// The one-pass reader of `input` against the tree reader, for a model of the file's own
/// sizes (as Python's `load_policy` without a model) and for `model`: the same policy and
/// value functions, or errors that say the same (up to serde's position). The result is
/// the one-pass reader's by itself.
fn agree(input: &[u8], path: &Path, model: &LinearGaussianModel) -> Result<(), FormatError> {
    type Read = Result<LoadedPolicy, String>;
    let tree = |b: &[u8]| -> Result<PolicyFile, FormatError> {
        if is_npz(path) {
            Ok(PolicyArrays::from_npz(b, path)?.to_file())
        } else {
            parse_policy(b, path)
        }
    };
    let no_model = || FormatError::Read {
        path: path.to_path_buf(),
        source: std::io::Error::other("no model of these sizes"),
    };
    // A model of the file's sizes, if they are small enough to build one (a mutated file
    // can declare any size).
    let shape_model = |h: usize, n: usize, m: usize| {
        (h <= 1000 && n <= 100 && m <= 100)
            .then(|| shape_model(h, n, m))
            .flatten()
    };
    let sizes = |h, n, m| shape_model(h, n, m).map(|_| ()).ok_or_else(no_model);
    let model_of = |h, n, m| shape_model(h, n, m).ok_or_else(no_model);
    let text = |e: FormatError| without_position(&e.to_string());
    let check = |what: &str, old: Read, new: Read| {
        let same = match (&old, &new) {
            (Ok(a), Ok(b)) => same_policy(a, b),
            (Err(a), Err(b)) => a == b,
            _ => false,
        };
        // serde's derived structs also took an array of the fields' values in order
        // (`[gain, offset, …]` for a step); the one-pass reader takes the objects of the
        // layout only.
        let array_for_struct =
            matches!(&new, Err(e) if e.contains("invalid type: sequence, expected struct"));
        if !same && array_for_struct {
            return;
        }
        let show = |r: &Read| match r {
            Ok(_) => "Ok".to_string(),
            Err(e) => e.clone(),
        };
        assert!(
            same,
            "{what}: the tree reader gives {:?}, the one-pass reader {:?}",
            show(&old),
            show(&new)
        );
    };
    // Read by itself.
    let file = tree(input);
    let new = read_policy_bytes_parts(input, path, &sizes, &model_of);
    let old = match &file {
        Err(e) => Some(Err(e.to_string())),
        Ok(f) => {
            let (h, n, m) = match f {
                PolicyFile::Natural(p) => (p.horizon, p.state_dim, p.action_dim),
                PolicyFile::Vanilla(p) => (p.horizon, p.state_dim, p.action_dim),
            };
            shape_model(h, n, m).map(|model| f.to_policy(&model, path).map_err(text))
        }
    };
    if let Some(old) = old {
        let old = old.map_err(|e| without_position(&e));
        if let (Ok(_), Ok(parts)) = (&old, &new) {
            let old_value = file.as_ref().ok().and_then(tree_value);
            assert!(
                parts.value == old_value,
                "by itself: the value functions differ"
            );
        }
        let new = match &new {
            Ok(p) => Ok(p.policy.clone()),
            Err(e) => Err(without_position(&e.to_string())),
        };
        check("by itself", old, new);
    }
    // For a model.
    let old = tree(input)
        .and_then(|f| f.to_policy(model, path))
        .map_err(text);
    let for_model = read_policy_bytes_for(input, path, model).map_err(text);
    check("for the model", old, for_model);
    new.map(|_| ())
}

/// The one-pass JSON reader agrees with the tree reader on mutated policy files.
#[test]
fn one_pass_json_policies_agree_with_the_tree_reader() {
    let corpus = vec![
        NATURAL_POLICY.as_bytes().to_vec(),
        VANILLA_POLICY.as_bytes().to_vec(),
    ];
    let path = Path::new("p.json");
    fuzz("policy-one-pass", &corpus, |b| {
        // The natural seed's sizes for one input in two, the vanilla seed's otherwise.
        let model = if b.len() % 2 == 0 {
            shape_model(1, 2, 1)
        } else {
            shape_model(1, 1, 1)
        };
        agree(b, path, &model.unwrap())
    });
}

/// The one-pass `.npz` reader agrees with the tree reader on mutated archives.
#[test]
fn one_pass_npz_policies_agree_with_the_tree_reader() {
    let corpus = npz_corpus();
    let path = Path::new("p.npz");
    let model = shape_model(3, 2, 1).unwrap();
    fuzz_with("policy-npz-one-pass", &corpus, mutate_npz, |b| {
        agree(b, path, &model)
    });
}
