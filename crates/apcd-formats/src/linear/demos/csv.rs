//! Demonstrations as CSV: a header `sequence,step,z0,…,z{p-1}`, then one line per step of
//! each sequence, steps `0..T` in order and the lines of a sequence together; an empty
//! feature field is missing.

use std::path::Path;

use super::{DemoShape, FeatureTable};
use crate::error::Result;
use crate::json::format_f64;
use crate::sequences::{at_line, read_csv};

pub(super) fn parse(bytes: &[u8], path: &Path, expect: Option<DemoShape>) -> Result<FeatureTable> {
    let header = |names: &[&str]| -> Result<(usize, Vec<String>)> {
        if names.len() < 2 || names[0] != "sequence" || names[1] != "step" {
            return Err(at_line(
                path,
                1,
                None,
                format!(
                    "the header must start with sequence,step (then z0,z1,...), found {}",
                    crate::error::quoted(&names.join(","))
                ),
            ));
        }
        let p = names.len() - 2;
        let columns: Vec<String> = (0..p).map(|i| format!("z{i}")).collect();
        for (i, name) in names[2..].iter().enumerate() {
            if *name != columns[i] {
                return Err(at_line(
                    path,
                    1,
                    None,
                    format!(
                        "header column {} must be {}, found {name:?}",
                        i + 3,
                        columns[i]
                    ),
                ));
            }
        }
        if let Some(e) = expect {
            if p != e.feature_dim {
                return Err(at_line(
                    path,
                    1,
                    None,
                    format!(
                        "the header has {p} feature columns, the model has feature_dim {}",
                        e.feature_dim
                    ),
                ));
            }
        } else if p == 0 {
            return Err(at_line(
                path,
                1,
                None,
                "the header has no feature column z0",
            ));
        }
        Ok((p, columns))
    };
    let row = |(p, columns): &(usize, Vec<String>), record: &csv::StringRecord, line: u64| {
        (0..*p)
            .map(|i| {
                let field = &record[i + 2];
                if field.is_empty() {
                    return Ok(None);
                }
                match field.parse::<f64>() {
                    Ok(x) if x.is_finite() => Ok(Some(x)),
                    Ok(_) => Err(at_line(
                        path,
                        line,
                        Some(&columns[i]),
                        format!(
                            "not a finite number ({}); leave the field empty for a missing entry",
                            crate::error::quoted(field)
                        ),
                    )),
                    Err(_) => Err(at_line(
                        path,
                        line,
                        Some(&columns[i]),
                        format!(
                            "expected a number or an empty field, found {}",
                            crate::error::quoted(field)
                        ),
                    )),
                }
            })
            .collect::<Result<Vec<_>>>()
    };
    let ((p, _), sequences) = read_csv(
        bytes,
        path,
        "empty file: expected a header sequence,step,z0,...",
        expect.map(|e| e.steps()),
        header,
        row,
    )?;
    Ok(FeatureTable::new(p, sequences))
}

/// The header, then `n,t,z0,…` per step with sequences labelled `0..N-1`.
pub(super) fn encode(table: &FeatureTable) -> Vec<u8> {
    let mut out = String::from("sequence,step");
    for i in 0..table.feature_dim() {
        out.push_str(&format!(",z{i}"));
    }
    out.push('\n');
    for (n, seq) in table.sequences().iter().enumerate() {
        for (t, row) in seq.iter().enumerate() {
            out.push_str(&format!("{n},{t}"));
            for v in row {
                out.push(',');
                if let Some(x) = v {
                    out.push_str(&format_f64(*x));
                }
            }
            out.push('\n');
        }
    }
    out.into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str, expect: Option<DemoShape>) -> Result<FeatureTable> {
        parse(text.as_bytes(), Path::new("d.csv"), expect)
    }

    fn err(text: &str) -> String {
        read(text, None).unwrap_err().to_string()
    }

    #[test]
    fn reads_labels_missing_fields_and_whitespace() {
        let t = read(
            "sequence,step,z0,z1\nrun-a,0,1,2\nrun-a,1,,2.5\n\nrun-b, 0 , 3 ,\nrun-b,1,,\n",
            None,
        )
        .unwrap();
        assert_eq!(t.feature_dim(), 2);
        assert_eq!(
            t.sequences(),
            &[
                vec![vec![Some(1.0), Some(2.0)], vec![None, Some(2.5)]],
                vec![vec![Some(3.0), None], vec![None, None]],
            ]
        );
        // Scientific notation and a CRLF file.
        let t = read("sequence,step,z0\r\n0,0,1e-3\r\n0,1,-2E2\r\n", None).unwrap();
        assert_eq!(t.sequences()[0], vec![vec![Some(1e-3)], vec![Some(-200.0)]]);
    }

    #[test]
    fn errors_give_the_line() {
        assert_eq!(
            err(""),
            "d.csv: line 1: empty file: expected a header sequence,step,z0,..."
        );
        assert_eq!(
            err("seq,step,z0\n"),
            "d.csv: line 1: the header must start with sequence,step (then z0,z1,...), found \"seq,step,z0\""
        );
        assert_eq!(
            err("sequence,step,z0,y\n"),
            "d.csv: line 1: header column 4 must be z1, found \"y\""
        );
        assert_eq!(
            err("sequence,step\n"),
            "d.csv: line 1: the header has no feature column z0"
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,1\n0,1\n"),
            "d.csv: line 3: has 2 fields, the header has 3"
        );
        assert_eq!(
            err("sequence,step,z0\n0,1,1\n"),
            "d.csv: line 2, column step: sequence \"0\": expected step 0, found 1 (steps must be 0, 1, ... in order)"
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,1\n0,2,1\n"),
            "d.csv: line 3, column step: sequence \"0\": expected step 1, found 2 (steps must be 0, 1, ... in order)"
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,1\n0,x,1\n"),
            "d.csv: line 3, column step: expected a step number (0, 1, ...), found \"x\""
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,1\n0,-1,1\n"),
            "d.csv: line 3, column step: expected a step number (0, 1, ...), found \"-1\""
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,1\n0,1,abc\n"),
            "d.csv: line 3, column z0: expected a number or an empty field, found \"abc\""
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,inf\n"),
            "d.csv: line 2, column z0: not a finite number (\"inf\"); leave the field empty for a missing entry"
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,NaN\n"),
            "d.csv: line 2, column z0: not a finite number (\"NaN\"); leave the field empty for a missing entry"
        );
        assert_eq!(
            err("sequence,step,z0\n,0,1\n"),
            "d.csv: line 2, column sequence: empty sequence label"
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,1\n0,1,1\n1,0,1\n1,1,1\n0,2,1\n"),
            "d.csv: line 6, column sequence: sequence \"0\" continues after other sequences (the lines of a sequence must be together)"
        );
        assert_eq!(
            err("sequence,step,z0\n0,0,1\n0,1,1\n1,0,1\n2,0,1\n"),
            "d.csv: line 4: sequence \"1\" ends at step 0: has 1 step, sequence 0 has 2"
        );
        let shape = DemoShape {
            feature_dim: 1,
            horizon: 1,
        };
        assert_eq!(
            read("sequence,step,z0\n0,0,1\n0,1,1\n0,2,1\n", Some(shape))
                .unwrap_err()
                .to_string(),
            "d.csv: line 4, column step: sequence \"0\" has more than horizon + 1 = 2 steps"
        );
        assert_eq!(
            read("sequence,step,z0\n0,0,1\n0,1,1\na,0,1\n", Some(shape))
                .unwrap_err()
                .to_string(),
            "d.csv: line 4: sequence \"a\" ends at step 0: has 1 step, the model needs horizon + 1 = 2"
        );
        let e = parse(b"sequence,step,z0\n0,0,\xff\n", Path::new("d.csv"), None)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("d.csv: line 2: not valid UTF-8"), "{e}");
    }
}
