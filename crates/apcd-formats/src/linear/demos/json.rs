//! Demonstrations as JSON: `{"sequences": [[row_0, …, row_T], …]}`, `null` for a missing
//! row or entry.

use std::path::Path;

use super::{DemoShape, FeatureTable};
use crate::error::{FormatError, Location, Result};
use crate::json::Json;
use crate::sequences::{count, demo_at as at, read_json};

/// The width of the rows, and the sequence and step of the row that set it (`None` for
/// the model's).
type Width = Option<(usize, Option<(usize, usize)>)>;

pub(super) fn parse(bytes: &[u8], path: &Path, expect: Option<DemoShape>) -> Result<FeatureTable> {
    // The width: the model's, or that of the first row that is not null.
    let prepare = |seqs: &[Json]| -> Width {
        match expect {
            Some(e) => Some((e.feature_dim, None)),
            None => seqs.iter().enumerate().find_map(|(n, s)| match s {
                Json::Array(rows) => rows.iter().enumerate().find_map(|(t, r)| match r {
                    Json::Array(entries) => Some((entries.len(), Some((n, t)))),
                    _ => None,
                }),
                _ => None,
            }),
        }
    };
    let step = |width: &Width, n: usize, t: usize, row: &Json| -> Result<Vec<Option<f64>>> {
        match row {
            Json::Null => {
                let Some((p, _)) = *width else {
                    return Err(FormatError::invalid(
                        path,
                        Location::field("sequences"),
                        "cannot tell the number of features: every row is null",
                    ));
                };
                Ok(vec![None; p])
            }
            Json::Array(entries) => {
                let (p, first) = width.expect("a row that is not null sets the width");
                if entries.len() != p {
                    let msg = match first {
                        None => format!(
                            "has {}, the model has feature_dim {p}",
                            count(entries.len(), "feature")
                        ),
                        Some((n0, t0)) => format!(
                            "has {}, sequence {n0} at step {t0} has {p}",
                            count(entries.len(), "feature")
                        ),
                    };
                    return Err(FormatError::invalid(path, at(n, Some(t), None), msg));
                }
                entries
                    .iter()
                    .enumerate()
                    .map(|(i, e)| match e {
                        Json::Null => Ok(None),
                        e => e.as_f64().map(Some).ok_or_else(|| {
                            FormatError::invalid(
                                path,
                                at(n, Some(t), Some(i)),
                                format!("expected a number or null, found {}", e.describe()),
                            )
                        }),
                    })
                    .collect()
            }
            other => Err(FormatError::invalid(
                path,
                at(n, Some(t), None),
                format!(
                    "expected a row (an array of numbers or nulls) or null, found {}",
                    other.describe()
                ),
            )),
        }
    };
    let (width, sequences) = read_json(
        bytes,
        path,
        true,
        "rows",
        expect.map(|e| e.steps()),
        prepare,
        step,
    )?;
    let p = width.map_or(0, |(p, _)| p);
    Ok(FeatureTable::new(p, sequences))
}

/// `{"sequences": [...]}` with one row per line; a fully missing row is `null`.
pub(super) fn encode(table: &FeatureTable) -> Vec<u8> {
    let seqs = table
        .sequences()
        .iter()
        .map(|s| {
            Json::Array(
                s.iter()
                    .map(|row| {
                        if row.iter().all(Option::is_none) && !row.is_empty() {
                            Json::Null
                        } else {
                            Json::Array(
                                row.iter()
                                    .map(|v| v.map_or(Json::Null, Json::number))
                                    .collect(),
                            )
                        }
                    })
                    .collect(),
            )
        })
        .collect();
    let doc = Json::Object(vec![("sequences".into(), Json::Array(seqs))]);
    // A sequence of rows that are all null would print on one line; that is fine.
    doc.pretty().into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str, expect: Option<DemoShape>) -> Result<FeatureTable> {
        parse(text.as_bytes(), Path::new("d.json"), expect)
    }

    fn err(text: &str) -> String {
        read(text, None).unwrap_err().to_string()
    }

    #[test]
    fn null_rows_and_entries_are_missing() {
        let t = read(r#"{"sequences": [[null, [1, null], [2.5, 3]]]}"#, None).unwrap();
        assert_eq!(t.feature_dim(), 2);
        assert_eq!(
            t.sequences()[0],
            vec![
                vec![None, None],
                vec![Some(1.0), None],
                vec![Some(2.5), Some(3.0)]
            ]
        );
        let shape = DemoShape {
            feature_dim: 1,
            horizon: 1,
        };
        let t = read(r#"{"sequences": [[null, null]]}"#, Some(shape)).unwrap();
        assert_eq!(t.sequences()[0], vec![vec![None], vec![None]]);
        assert_eq!(
            err(r#"{"sequences": [[null, null]]}"#),
            "d.json: sequences: cannot tell the number of features: every row is null"
        );
    }

    #[test]
    fn malformed_demonstrations_are_located() {
        assert_eq!(
            err(r#"{"sequence": []}"#),
            "d.json: sequence: unknown field (expected \"sequences\" or \"description\")"
        );
        assert_eq!(err(r#"{}"#), "d.json: sequences: missing required field");
        assert_eq!(
            err(r#"{"sequences": {}}"#),
            "d.json: sequences: expected an array of sequences, found an object"
        );
        assert_eq!(
            err(r#"{"sequences": [[[1]], 5]}"#),
            "d.json: sequence 1: expected an array of rows (one per step), found the number 5"
        );
        assert_eq!(
            err(r#"{"sequences": [[[1], [2]], [[1]]]}"#),
            "d.json: sequence 1: has 1 step, sequence 0 has 2"
        );
        assert_eq!(
            err(r#"{"sequences": [[[1, 2], [2]]]}"#),
            "d.json: sequence 0 at step 1: has 1 feature, sequence 0 at step 0 has 2"
        );
        assert_eq!(
            err(r#"{"sequences": [[[1, 2], [2, "x"]]]}"#),
            "d.json: sequence 0 at step 1, feature 1: expected a number or null, found the string \"x\""
        );
        assert_eq!(
            err(r#"{"sequences": [[[1, 2], 3]]}"#),
            "d.json: sequence 0 at step 1: expected a row (an array of numbers or nulls) or null, found the number 3"
        );
        let e = err(r#"{"sequences": [[[1, 2], [3, 1e999]]]}"#);
        assert!(
            e.starts_with(
                "d.json: sequence 0 at step 1, feature 1: invalid JSON: number out of range"
            ),
            "{e}"
        );
        let e = err(r#"{"sequences": [[[1, 2], [3, 4]]"#);
        assert!(
            e.starts_with("d.json: sequence 1: invalid JSON: EOF while parsing a list at line 1"),
            "{e}"
        );
    }
}
