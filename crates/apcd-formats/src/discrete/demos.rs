//! Demonstrations of symbols: JSON `{"sequences": [[z_0, …, z_T], …]}` with `null` for
//! missing, CSV `sequence,step,z` with an empty field for missing.

use std::path::Path;

use apcd::discrete::SymbolDemonstrations;

use crate::atomic::write_atomic;
use crate::error::{FormatError, Location, Result};
use crate::json::Json;
use crate::sequences::{at_line, demo_at, read_csv, read_json, DemoFormat};

// Demonstrations

/// The shape symbol demonstrations must have to fit a discrete model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SymbolShape {
    /// `|Z|`, the number of feature symbols.
    pub features: usize,
    /// `T`: every sequence has `T + 1` steps.
    pub horizon: usize,
}

fn symbol_range(expect: Option<SymbolShape>) -> String {
    match expect {
        Some(e) => format!("an integer 0..={}", e.features - 1),
        None => "a non-negative integer".into(),
    }
}

fn out_of_range(z: u64, features: usize) -> String {
    format!(
        "symbol {z} is out of range (the model has {features} feature symbols: 0..={})",
        features - 1
    )
}

/// A symbol `< features` (with a model), as read from a file.
fn symbol(
    z: u64,
    expect: Option<SymbolShape>,
    error: impl Fn(String) -> FormatError,
) -> Result<usize> {
    match expect {
        Some(e) if z >= e.features as u64 => Err(error(out_of_range(z, e.features))),
        _ => usize::try_from(z).map_err(|_| error("symbol too large".into())),
    }
}

fn parse_json(
    bytes: &[u8],
    path: &Path,
    expect: Option<SymbolShape>,
) -> Result<Vec<Vec<Option<usize>>>> {
    let step = |_: &(), n: usize, t: usize, v: &Json| match v {
        Json::Null => Ok(None),
        Json::UInt(z) => symbol(*z, expect, |m| {
            FormatError::invalid(path, demo_at(n, Some(t), None), m)
        })
        .map(Some),
        other => {
            let hint = if matches!(other, Json::Array(_)) {
                " (discrete demonstrations hold one symbol per step, not a row)"
            } else {
                ""
            };
            Err(FormatError::invalid(
                path,
                demo_at(n, Some(t), None),
                format!(
                    "expected a symbol ({}) or null, found {}{hint}",
                    symbol_range(expect),
                    other.describe()
                ),
            ))
        }
    };
    let steps = expect.map(|e| e.horizon + 1);
    Ok(read_json(bytes, path, false, "symbols", steps, |_| (), step)?.1)
}

fn parse_csv(
    bytes: &[u8],
    path: &Path,
    expect: Option<SymbolShape>,
) -> Result<Vec<Vec<Option<usize>>>> {
    let header = |names: &[&str]| {
        if names != ["sequence", "step", "z"] {
            return Err(at_line(
                path,
                1,
                None,
                format!(
                    "the header must be sequence,step,z (one feature symbol per step), found {}",
                    crate::error::quoted(&names.join(","))
                ),
            ));
        }
        Ok(())
    };
    let row = |_: &(), record: &csv::StringRecord, line: u64| {
        let field = &record[2];
        if field.is_empty() {
            return Ok(None);
        }
        match field.parse::<u64>() {
            Ok(z) => symbol(z, expect, |m| at_line(path, line, Some("z"), m)).map(Some),
            Err(_) => Err(at_line(
                path,
                line,
                Some("z"),
                format!(
                    "expected a symbol ({}) or an empty field, found {}",
                    symbol_range(expect),
                    crate::error::quoted(field)
                ),
            )),
        }
    };
    let steps = expect.map(|e| e.horizon + 1);
    let empty = "empty file: expected a header sequence,step,z";
    Ok(read_csv(bytes, path, empty, steps, header, row)?.1)
}

/// Parses symbol demonstrations (JSON or CSV, see the module documentation); `path` is
/// only used in error messages. With `expect`, every sequence must have `horizon + 1`
/// steps and every symbol be `< features`, and a mismatch is reported where it is found;
/// without, the number of symbols is the largest symbol plus one.
///
/// # Errors
/// [`FormatError::Json`] and [`FormatError::Invalid`] naming the sequence and the step
/// (JSON) or the line and column (CSV); [`FormatError::UnknownFormat`] for `.npy` (not a
/// format of the discrete kind); [`FormatError::Demonstrations`] for a file without
/// sequences.
///
/// ```
/// use std::path::Path;
/// use apcd_formats::discrete::{parse_demonstrations, DemoFormat, SymbolShape};
///
/// let shape = SymbolShape { features: 3, horizon: 2 };
/// let d = parse_demonstrations(
///     b"sequence,step,z\nrun,0,0\nrun,1,\nrun,2,2\n", DemoFormat::Csv, Path::new("d.csv"), Some(shape))?;
/// assert_eq!(d.sequence(0), vec![Some(0), None, Some(2)]);
/// let e = parse_demonstrations(
///     br#"{"sequences": [[0, 1, 3]]}"#, DemoFormat::Json, Path::new("d.json"), Some(shape)).unwrap_err();
/// assert_eq!(e.to_string(),
///     "d.json: sequence 0 at step 2: symbol 3 is out of range (the model has 3 feature symbols: 0..=2)");
/// # Ok::<(), apcd_formats::FormatError>(())
/// ```
pub fn parse_demonstrations(
    bytes: &[u8],
    format: DemoFormat,
    path: &Path,
    expect: Option<SymbolShape>,
) -> Result<SymbolDemonstrations> {
    let seqs =
        match format {
            DemoFormat::Json => parse_json(bytes, path, expect)?,
            DemoFormat::Csv => parse_csv(bytes, path, expect)?,
            DemoFormat::Npy => return Err(FormatError::invalid(
                path,
                Location::File,
                "discrete demonstrations are .json or .csv files (.npy holds real-valued features)",
            )),
        };
    let features = match expect {
        Some(e) => e.features,
        None => seqs.iter().flatten().flatten().max().map_or(1, |m| m + 1),
    };
    SymbolDemonstrations::new(features, seqs).map_err(|source| FormatError::Demonstrations {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads symbol demonstrations for a discrete model with `features` symbols and horizon
/// `horizon` (see [`parse_demonstrations`]).
///
/// # Errors
/// As [`parse_demonstrations`]; [`FormatError::Read`]; [`FormatError::UnknownFormat`]
/// for an extension other than `.json`, `.csv` (or `.npy`).
pub fn read_demonstrations_for(
    path: &Path,
    features: usize,
    horizon: usize,
) -> Result<SymbolDemonstrations> {
    read_symbols(path, Some(SymbolShape { features, horizon }))
}

/// Reads symbol demonstrations, inferring their shape (see
/// [`parse_demonstrations`]).
///
/// # Errors
/// As [`read_demonstrations_for`].
pub fn read_demonstrations(path: &Path) -> Result<SymbolDemonstrations> {
    read_symbols(path, None)
}

fn read_symbols(path: &Path, expect: Option<SymbolShape>) -> Result<SymbolDemonstrations> {
    let format = DemoFormat::from_path(path)?;
    let bytes = crate::io::read_file(path)?;
    parse_demonstrations(&bytes, format, path, expect)
}

/// Encodes symbol demonstrations as JSON (one sequence per line) or CSV (sequences
/// labelled `0..N-1`); reading the bytes back gives the same demonstrations.
///
/// # Panics
/// For [`DemoFormat::Npy`], not a format of the discrete kind.
pub fn encode_demonstrations(demos: &SymbolDemonstrations, format: DemoFormat) -> Vec<u8> {
    match format {
        DemoFormat::Json => {
            let seqs = (0..demos.len())
                .map(|n| {
                    Json::Array(
                        demos
                            .sequence(n)
                            .into_iter()
                            .map(|z| z.map_or(Json::Null, |z| Json::UInt(z as u64)))
                            .collect(),
                    )
                })
                .collect();
            Json::Object(vec![("sequences".into(), Json::Array(seqs))])
                .pretty()
                .into_bytes()
        }
        DemoFormat::Csv => {
            let mut out = String::from("sequence,step,z\n");
            for n in 0..demos.len() {
                for (t, z) in demos.sequence(n).into_iter().enumerate() {
                    out.push_str(&format!("{n},{t},"));
                    if let Some(z) = z {
                        out.push_str(&z.to_string());
                    }
                    out.push('\n');
                }
            }
            out.into_bytes()
        }
        DemoFormat::Npy => panic!("discrete demonstrations are .json or .csv files"),
    }
}

/// Writes symbol demonstrations atomically, in the format of the file's extension.
///
/// # Errors
/// [`FormatError::UnknownFormat`] (also for `.npy`), [`FormatError::Write`].
pub fn write_demonstrations(path: &Path, demos: &SymbolDemonstrations) -> Result<()> {
    let format = match DemoFormat::from_path(path)? {
        DemoFormat::Npy => {
            return Err(FormatError::UnknownFormat {
                path: path.to_path_buf(),
            })
        }
        f => f,
    };
    write_atomic(path, &encode_demonstrations(demos, format))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demonstrations_in_both_formats() {
        let shape = SymbolShape {
            features: 3,
            horizon: 2,
        };
        let d = SymbolDemonstrations::new(
            3,
            vec![vec![Some(0), None, Some(2)], vec![None, None, Some(1)]],
        )
        .unwrap();
        for f in [DemoFormat::Json, DemoFormat::Csv] {
            let bytes = encode_demonstrations(&d, f);
            let name = format!("d.{}", f.extension());
            let back = parse_demonstrations(&bytes, f, Path::new(&name), Some(shape));
            assert_eq!(back.unwrap(), d, "{f:?}");
            let inferred = parse_demonstrations(&bytes, f, Path::new(&name), None).unwrap();
            assert_eq!(inferred, d, "{f:?}");
        }
        assert_eq!(
            String::from_utf8(encode_demonstrations(&d, DemoFormat::Json)).unwrap(),
            "{\n  \"sequences\": [\n    [0, null, 2],\n    [null, null, 1]\n  ]\n}\n"
        );
        assert_eq!(
            String::from_utf8(encode_demonstrations(&d, DemoFormat::Csv)).unwrap(),
            "sequence,step,z\n0,0,0\n0,1,\n0,2,2\n1,0,\n1,1,\n1,2,1\n"
        );
    }

    fn demo_err(text: &str, format: DemoFormat) -> String {
        let shape = SymbolShape {
            features: 3,
            horizon: 2,
        };
        let name = format!("d.{}", format.extension());
        parse_demonstrations(text.as_bytes(), format, Path::new(&name), Some(shape))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn bad_demonstrations_are_located() {
        let j = |t: &str| demo_err(t, DemoFormat::Json);
        assert_eq!(
            j(r#"{"sequences": []}"#),
            "d.json: demonstrations: no sequences"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, 1]]}"#),
            "d.json: sequence 0: has 2 steps, the model needs horizon + 1 = 3"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, 1, 2], [0, 3, 1]]}"#),
            "d.json: sequence 1 at step 1: symbol 3 is out of range (the model has 3 feature symbols: 0..=2)"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, 1.5, 2]]}"#),
            "d.json: sequence 0 at step 1: expected a symbol (an integer 0..=2) or null, found the number 1.5"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, [1], 2]]}"#),
            "d.json: sequence 0 at step 1: expected a symbol (an integer 0..=2) or null, found an array (discrete demonstrations hold one symbol per step, not a row)"
        );
        assert_eq!(
            j(r#"{"sequences": [[0, -1, 2]]}"#),
            "d.json: sequence 0 at step 1: expected a symbol (an integer 0..=2) or null, found the number -1"
        );
        assert!(j(r#"{"sequences": [[0, 1, 2]"#).starts_with("d.json: sequence 1: invalid JSON"));
        let c = |t: &str| demo_err(t, DemoFormat::Csv);
        assert_eq!(
            c("sequence,step,z0\n"),
            "d.csv: line 1: the header must be sequence,step,z (one feature symbol per step), found \"sequence,step,z0\""
        );
        assert_eq!(
            c("sequence,step,z\na,0,0\na,1,x\n"),
            "d.csv: line 3, column z: expected a symbol (an integer 0..=2) or an empty field, found \"x\""
        );
        assert_eq!(
            c("sequence,step,z\na,0,0\na,1,5\n"),
            "d.csv: line 3, column z: symbol 5 is out of range (the model has 3 feature symbols: 0..=2)"
        );
        assert_eq!(
            c("sequence,step,z\na,0,0\na,2,1\n"),
            "d.csv: line 3, column step: sequence \"a\": expected step 1, found 2 (steps must be 0, 1, ... in order)"
        );
        assert_eq!(
            c("sequence,step,z\na,0,0\na,1,1\n"),
            "d.csv: line 3: sequence \"a\" ends at step 1: has 2 steps, the model needs horizon + 1 = 3"
        );
        assert_eq!(
            c("sequence,step,z\n"),
            "d.csv: demonstrations: no sequences"
        );
        assert_eq!(
            demo_err("", DemoFormat::Npy),
            "d.npy: discrete demonstrations are .json or .csv files (.npy holds real-valued features)"
        );
    }
}
