//! Demonstration files (docs/derivation.md §6): JSON, `.npy` and CSV, chosen by file extension.
//!
//! Every reader produces a [`FeatureTable`] — rows of optional numbers, checked for a
//! consistent shape and finite values — which is then turned into
//! [`apcd::Demonstrations`]. The table is independent of the model kind, so a reader for
//! other kinds of demonstrations (e.g. discrete features) can start from it.

mod csv;
mod fast;
mod json;
mod npy;

use std::path::Path;

use apcd::Demonstrations;

use crate::atomic::write_atomic;
use crate::error::{FormatError, Result};
use crate::sequences::DemoFormat;

/// The shape demonstrations must have to fit a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DemoShape {
    /// `p`, the number of features per step.
    pub feature_dim: usize,
    /// `T`, the model horizon: every sequence has `T + 1` steps.
    pub horizon: usize,
}

impl DemoShape {
    /// `T + 1`.
    pub fn steps(&self) -> usize {
        self.horizon + 1
    }
}

/// Feature sequences as read from a file: `sequences[n][t][i]`, `None` where missing.
///
/// A table returned by a reader of this crate is rectangular (every sequence has the same
/// number of steps, every row `feature_dim` entries) and holds finite numbers only; it may
/// hold no sequence at all.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureTable {
    feature_dim: usize,
    sequences: Vec<Vec<Vec<Option<f64>>>>,
}

impl FeatureTable {
    /// A table of `sequences[n][t][i]` with rows of `feature_dim` entries (not checked;
    /// [`FeatureTable::to_demonstrations`] checks).
    pub fn new(feature_dim: usize, sequences: Vec<Vec<Vec<Option<f64>>>>) -> Self {
        Self {
            feature_dim,
            sequences,
        }
    }

    /// The table of a set of demonstrations.
    pub fn from_demonstrations(demos: &Demonstrations) -> Self {
        Self::new(demos.feature_dim(), demos.to_rows())
    }

    /// `p`.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// `N`, the number of sequences.
    pub fn len(&self) -> usize {
        self.sequences.len()
    }

    /// Whether the table holds no sequence.
    pub fn is_empty(&self) -> bool {
        self.sequences.is_empty()
    }

    /// The number of steps of the first sequence (`None` without sequences).
    pub fn steps(&self) -> Option<usize> {
        self.sequences.first().map(Vec::len)
    }

    /// The rows, `sequences()[n][t][i]`.
    pub fn sequences(&self) -> &[Vec<Vec<Option<f64>>>] {
        &self.sequences
    }

    /// The rows, by value.
    pub fn into_sequences(self) -> Vec<Vec<Vec<Option<f64>>>> {
        self.sequences
    }

    /// The table as [`apcd::Demonstrations`].
    ///
    /// # Errors
    /// The library's: no sequences, sequences of different lengths, rows of the wrong
    /// width, non-finite values.
    pub fn to_demonstrations(&self) -> apcd::Result<Demonstrations> {
        if self.sequences.is_empty() {
            return Err(apcd::Error::NoSequences);
        }
        Demonstrations::new(self.feature_dim, self.sequences.clone())
    }
}

/// Reads a demonstration file of any format (by extension) into a [`FeatureTable`].
///
/// With `expect`, the sequences must have `horizon + 1` steps and `feature_dim` features,
/// and a mismatch is reported where it is found (the sequence, the step, the CSV line);
/// without, the shape is that of the first sequence and row.
///
/// # Errors
/// [`FormatError::UnknownFormat`], [`FormatError::Read`], [`FormatError::Json`], and
/// [`FormatError::Invalid`] for anything malformed: a ragged table, a non-number, an
/// infinite value, CSV steps that are not `0..T` in order, a wrong shape.
pub fn read_feature_table(path: &Path, expect: Option<DemoShape>) -> Result<FeatureTable> {
    let format = DemoFormat::from_path(path)?;
    let bytes = crate::io::read_file(path)?;
    parse_feature_table(&bytes, format, path, expect)
}

/// Parses the contents of a demonstration file of the given format (see
/// [`read_feature_table`]); `path` is only used in error messages.
pub fn parse_feature_table(
    bytes: &[u8],
    format: DemoFormat,
    path: &Path,
    expect: Option<DemoShape>,
) -> Result<FeatureTable> {
    match format {
        DemoFormat::Json => json::parse(bytes, path, expect),
        DemoFormat::Npy => npy::parse(bytes, path, expect),
        DemoFormat::Csv => csv::parse(bytes, path, expect),
    }
}

fn demonstrations(table: &FeatureTable, path: &Path) -> Result<Demonstrations> {
    table
        .to_demonstrations()
        .map_err(|source| FormatError::Demonstrations {
            path: path.to_path_buf(),
            source,
        })
}

/// Reads demonstrations, inferring their shape (see [`read_feature_table`]).
///
/// # Errors
/// As [`read_feature_table`]; [`FormatError::Demonstrations`] if there is no sequence.
pub fn read_demonstrations(path: &Path) -> Result<Demonstrations> {
    demonstrations(&read_feature_table(path, None)?, path)
}

/// Reads demonstrations for a model with `feature_dim` features and horizon `horizon`
/// (every sequence has `horizon + 1` steps).
///
/// # Errors
/// As [`read_feature_table`]; [`FormatError::Demonstrations`] if there is no sequence.
pub fn read_demonstrations_for(
    path: &Path,
    feature_dim: usize,
    horizon: usize,
) -> Result<Demonstrations> {
    let expect = DemoShape {
        feature_dim,
        horizon,
    };
    let format = DemoFormat::from_path(path)?;
    if format == DemoFormat::Npy {
        if let Some(demos) = fast::npy_file(path, expect) {
            return Ok(demos);
        }
    }
    let bytes = crate::io::read_file(path)?;
    if let Some(demos) = fast::demonstrations(&bytes, format, expect) {
        return Ok(demos);
    }
    // Something is wrong (or the format has no fast path): read again, to say what.
    demonstrations(
        &parse_feature_table(&bytes, format, path, Some(expect))?,
        path,
    )
}

/// Encodes a feature table in a format; reading the bytes back gives the same table bit
/// for bit (JSON and CSV write the shortest decimal that reads back exactly).
pub fn encode_feature_table(table: &FeatureTable, format: DemoFormat) -> Vec<u8> {
    match format {
        DemoFormat::Json => json::encode(table),
        DemoFormat::Npy => npy::encode(table),
        DemoFormat::Csv => csv::encode(table),
    }
}

/// Encodes demonstrations in a format (see [`encode_feature_table`]).
pub fn encode_demonstrations(demos: &Demonstrations, format: DemoFormat) -> Vec<u8> {
    encode_feature_table(&FeatureTable::from_demonstrations(demos), format)
}

/// Writes demonstrations atomically, in the format of the file's extension.
///
/// # Errors
/// [`FormatError::UnknownFormat`], [`FormatError::Write`].
pub fn write_demonstrations(path: &Path, demos: &Demonstrations) -> Result<()> {
    let format = DemoFormat::from_path(path)?;
    write_atomic(path, &encode_demonstrations(demos, format))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_by_extension() {
        assert_eq!(
            DemoFormat::from_path(Path::new("a/b.json")).unwrap(),
            DemoFormat::Json
        );
        assert_eq!(
            DemoFormat::from_path(Path::new("b.NPY")).unwrap(),
            DemoFormat::Npy
        );
        assert_eq!(
            DemoFormat::from_path(Path::new("b.Csv")).unwrap(),
            DemoFormat::Csv
        );
        for bad in ["b.txt", "b", "b.json.gz", ".csv"] {
            assert!(
                matches!(
                    DemoFormat::from_path(Path::new(bad)),
                    Err(FormatError::UnknownFormat { .. })
                ),
                "{bad}"
            );
        }
        assert_eq!(
            DemoFormat::from_path(Path::new("d"))
                .unwrap_err()
                .to_string(),
            "d: unknown demonstration format (no extension) (expected a .json, .npy or .csv file)"
        );
    }

    fn table() -> FeatureTable {
        FeatureTable::new(
            2,
            vec![
                vec![
                    vec![Some(0.1), Some(-2.0)],
                    vec![None, Some(1.0 / 3.0)],
                    vec![None, None],
                ],
                vec![
                    vec![Some(1e-300), Some(4.0)],
                    vec![Some(5.5), None],
                    vec![Some(-0.0), Some(123456789.0)],
                ],
            ],
        )
    }

    #[test]
    fn every_format_round_trips_exactly() {
        let t = table();
        for f in [DemoFormat::Json, DemoFormat::Npy, DemoFormat::Csv] {
            let bytes = encode_feature_table(&t, f);
            let name = format!("d.{}", f.extension());
            let back = parse_feature_table(&bytes, f, Path::new(&name), None).unwrap();
            assert_eq!(back, t, "{f:?}");
            let shape = DemoShape {
                feature_dim: 2,
                horizon: 2,
            };
            let back = parse_feature_table(&bytes, f, Path::new(&name), Some(shape)).unwrap();
            assert_eq!(back, t, "{f:?}");
        }
    }

    #[test]
    fn shape_mismatches_are_reported_in_every_format() {
        let t = table();
        let wrong_steps = DemoShape {
            feature_dim: 2,
            horizon: 3,
        };
        let wrong_width = DemoShape {
            feature_dim: 3,
            horizon: 2,
        };
        let msg = |f: DemoFormat, s: DemoShape| {
            let name = format!("d.{}", f.extension());
            parse_feature_table(&encode_feature_table(&t, f), f, Path::new(&name), Some(s))
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            msg(DemoFormat::Json, wrong_steps),
            "d.json: sequence 0: has 3 steps, the model needs horizon + 1 = 4"
        );
        assert_eq!(
            msg(DemoFormat::Json, wrong_width),
            "d.json: sequence 0 at step 0: has 2 features, the model has feature_dim 3"
        );
        assert_eq!(
            msg(DemoFormat::Npy, wrong_steps),
            "d.npy: array of shape (2, 3, 2): the model needs (N, 4, 2) (horizon + 1 = 4 steps, feature_dim 2)"
        );
        assert_eq!(
            msg(DemoFormat::Npy, wrong_width),
            "d.npy: array of shape (2, 3, 2): the model needs (N, 3, 3) (horizon + 1 = 3 steps, feature_dim 3)"
        );
        assert_eq!(
            msg(DemoFormat::Csv, wrong_steps),
            "d.csv: line 4: sequence \"0\" ends at step 2: has 3 steps, the model needs horizon + 1 = 4"
        );
        assert_eq!(
            msg(DemoFormat::Csv, wrong_width),
            "d.csv: line 1: the header has 2 feature columns, the model has feature_dim 3"
        );
    }

    #[test]
    fn zero_sequences_read_as_an_empty_table() {
        for (f, bytes) in [
            (DemoFormat::Json, b"{\"sequences\": []}".to_vec()),
            (DemoFormat::Csv, b"sequence,step,z0\n".to_vec()),
            (
                DemoFormat::Npy,
                encode_feature_table(&FeatureTable::new(1, vec![]), DemoFormat::Npy),
            ),
        ] {
            let t = parse_feature_table(&bytes, f, Path::new("d"), None).unwrap();
            assert!(t.is_empty(), "{f:?}");
            assert_eq!(
                demonstrations(&t, Path::new("d")).unwrap_err().to_string(),
                "d: demonstrations: no sequences"
            );
        }
    }
}
