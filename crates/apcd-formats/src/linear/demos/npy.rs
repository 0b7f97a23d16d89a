//! Demonstrations as a NumPy `.npy` array of shape `(N, T+1, p)`, float64 or float32, NaN
//! for a missing entry.

use std::path::Path;

use ndarray::{Array3, ArrayD};
use ndarray_npy::{ReadNpyError, ReadNpyExt, WriteNpyExt};

use super::{DemoShape, FeatureTable};
use crate::error::{FormatError, Location, Result};

fn invalid(path: &Path, message: impl Into<String>) -> FormatError {
    FormatError::invalid(path, Location::File, message)
}

fn npy_error(path: &Path, e: ReadNpyError) -> FormatError {
    let message = match e {
        ReadNpyError::WrongDescriptor(d) => {
            format!("expected float64 or float32 data, found dtype {d}")
        }
        ReadNpyError::Io(e) => format!("not a readable .npy file: {e}"),
        // ndarray-npy's header errors draw a multi-line caret diagram: keep its first line.
        e => {
            let text = e.to_string();
            let first = text.lines().next().unwrap_or("").trim();
            format!("not a valid .npy file: {first}")
        }
    };
    invalid(path, message)
}

/// The array of an `.npy` file as float64, after checking that its header does not declare
/// more data than the file holds.
pub(super) fn read_array(bytes: &[u8], path: &Path) -> Result<ArrayD<f64>> {
    check_declared_size(bytes, path)?;
    match ArrayD::<f64>::read_npy(bytes) {
        Ok(a) => Ok(a),
        Err(ReadNpyError::WrongDescriptor(_)) => match ArrayD::<f32>::read_npy(bytes) {
            Ok(a) => Ok(a.mapv(f64::from)),
            Err(e) => Err(npy_error(path, e)),
        },
        Err(e) => Err(npy_error(path, e)),
    }
}

fn shape_text(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(usize::to_string).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// What an `.npy` header declares.
struct Layout {
    shape: Vec<u64>,
    /// Bytes per item.
    item: u64,
    /// The format's minor version.
    minor: u8,
    /// Where the header dictionary (with its padding and newline) lies in the file; the
    /// data starts at its end.
    header: std::ops::Range<usize>,
}

/// The shape and item size an `.npy` header declares, and where the header and the data
/// lie; `None` when the header cannot be read this way (the full reader then reports what
/// is wrong).
fn declared_layout(bytes: &[u8]) -> Option<Layout> {
    let rest = bytes.strip_prefix(b"\x93NUMPY")?;
    let (&major, rest) = rest.split_first()?;
    let (&minor, rest) = rest.split_first()?;
    let (len, header_start) = match major {
        1 => (
            u16::from_le_bytes([*rest.first()?, *rest.get(1)?]) as usize,
            10usize,
        ),
        2 | 3 => {
            let b: [u8; 4] = rest.get(..4)?.try_into().ok()?;
            (u32::from_le_bytes(b) as usize, 12)
        }
        _ => return None,
    };
    let range = header_start..header_start.checked_add(len)?;
    let header = std::str::from_utf8(bytes.get(range.clone())?).ok()?;
    let descr = header.split("'descr'").nth(1)?;
    let item: u64 = descr
        .split('\'')
        .nth(1)?
        .trim_start_matches(['<', '>', '|', '='])
        .get(1..)?
        .parse()
        .ok()?;
    let shape_text = header.split("'shape'").nth(1)?;
    let inner = shape_text.split('(').nth(1)?.split(')').next()?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.trim_end_matches('L').parse::<u64>().ok())
        .collect::<Option<Vec<u64>>>()?;
    Some(Layout {
        shape,
        item,
        minor,
        header: range,
    })
}

/// The shape `(N, T+1, p)` and data offset of an `.npy` file whose header (in `head`, the
/// file's first bytes) is exactly the one NumPy writes for a 3-dimensional little-endian
/// float64 array in C order: version `x.0`, an ASCII dictionary with the keys `descr`,
/// `fortran_order` and `shape` in that order (spaces and a trailing comma as NumPy places
/// them), padded with spaces and ended by a newline. `None` for any other header, which the
/// general reader then reads or refuses.
pub(super) fn plain_f64_layout(head: &[u8]) -> Option<(Vec<u64>, usize)> {
    let layout = declared_layout(head)?;
    let &[n, steps, p] = layout.shape.as_slice() else {
        return None;
    };
    let (&last, dict) = head.get(layout.header.clone())?.split_last()?;
    if layout.minor != 0 || last != b'\n' || !dict.is_ascii() {
        return None;
    }
    let compact: Vec<u8> = dict.iter().copied().filter(|&b| b != b' ').collect();
    let want = format!("{{'descr':'<f8','fortran_order':False,'shape':({n},{steps},{p})");
    let rest = compact.strip_prefix(want.as_bytes())?;
    matches!(rest, b"}" | b",}").then_some((layout.shape, layout.header.end))
}

/// An `.npy` (version 1.0) file of the header dictionary `dict`, padded as NumPy pads it,
/// followed by the bytes `data`: for tests of headers the writer would not produce.
#[cfg(test)]
pub(super) fn npy_with_header(dict: &str, data: &[u8]) -> Vec<u8> {
    let mut header = dict.to_string();
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    bytes
}

/// Refuses a file whose header declares more data than the file holds, before anything is
/// allocated for it (a 200-byte file may claim a shape of `(3, 10⁹, 2)`).
fn check_declared_size(bytes: &[u8], path: &Path) -> Result<()> {
    let Some(Layout {
        shape,
        item,
        header,
        ..
    }) = declared_layout(bytes)
    else {
        return Ok(());
    };
    let held = bytes.len().saturating_sub(header.end) as u64;
    let needed = shape.iter().try_fold(item, |acc, &k| acc.checked_mul(k));
    let shape_usize: Vec<usize> = shape.iter().map(|&k| k as usize).collect();
    match needed {
        Some(needed) if needed <= held => Ok(()),
        _ => Err(invalid(
            path,
            format!(
                "the header declares shape {} of {item}-byte numbers ({}), but the file holds {held} bytes of data",
                shape_text(&shape_usize),
                match needed {
                    Some(b) => bytes_text(b),
                    None => "more bytes than can be counted".to_string(),
                }
            ),
        )),
    }
}

/// A byte count for a message: `212 bytes`, `3.5 MB`, `48.0 GB`.
fn bytes_text(b: u64) -> String {
    let x = b as f64;
    if x >= 1e9 {
        format!("{:.1} GB", x / 1e9)
    } else if x >= 1e6 {
        format!("{:.1} MB", x / 1e6)
    } else {
        format!("{b} bytes")
    }
}

pub(super) fn parse(bytes: &[u8], path: &Path, expect: Option<DemoShape>) -> Result<FeatureTable> {
    let a = read_array(bytes, path)?;
    let shape = a.shape().to_vec();
    let &[n_seq, steps, p] = shape.as_slice() else {
        return Err(invalid(
            path,
            format!(
                "expected a 3-dimensional array of shape (N, T+1, p), found shape {}",
                shape_text(&shape)
            ),
        ));
    };
    if let Some(e) = expect {
        if steps != e.steps() || p != e.feature_dim {
            return Err(invalid(
                path,
                format!(
                    "array of shape {}: the model needs (N, {}, {}) (horizon + 1 = {} steps, feature_dim {})",
                    shape_text(&shape),
                    e.steps(),
                    e.feature_dim,
                    e.steps(),
                    e.feature_dim
                ),
            ));
        }
    }
    // `iter` visits the array in logical (C) order whatever the memory layout.
    let values: Vec<f64> = a.iter().copied().collect();
    let mut sequences = Vec::with_capacity(n_seq);
    for n in 0..n_seq {
        let mut rows = Vec::with_capacity(steps);
        for t in 0..steps {
            let start = (n * steps + t) * p;
            let row = values[start..start + p]
                .iter()
                .enumerate()
                .map(|(i, &x)| {
                    if x.is_nan() {
                        Ok(None)
                    } else if x.is_finite() {
                        Ok(Some(x))
                    } else {
                        Err(FormatError::invalid(
                            path,
                            Location::Demo {
                                sequence: Some(n),
                                step: Some(t),
                                feature: Some(i),
                            },
                            format!("not a finite number ({x}); a missing entry is NaN"),
                        ))
                    }
                })
                .collect::<Result<Vec<_>>>()?;
            rows.push(row);
        }
        sequences.push(rows);
    }
    Ok(FeatureTable::new(p, sequences))
}

/// A float64 array of shape `(N, T+1, p)` in C order, NaN for missing entries.
pub(super) fn encode(table: &FeatureTable) -> Vec<u8> {
    let n = table.len();
    let steps = table.steps().unwrap_or(0);
    let p = table.feature_dim();
    let data: Vec<f64> = table
        .sequences()
        .iter()
        .flatten()
        .flatten()
        .map(|v| v.unwrap_or(f64::NAN))
        .collect();
    let a = Array3::from_shape_vec((n, steps, p), data).expect("a rectangular table");
    let mut out = Vec::new();
    a.write_npy(&mut out)
        .expect("writing to memory cannot fail");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array2, ShapeBuilder};

    fn npy<T: ndarray_npy::WritableElement, D: ndarray::Dimension>(
        a: &ndarray::Array<T, D>,
    ) -> Vec<u8> {
        let mut out = Vec::new();
        a.write_npy(&mut out).unwrap();
        out
    }

    fn read(bytes: &[u8]) -> Result<FeatureTable> {
        parse(bytes, Path::new("d.npy"), None)
    }

    #[test]
    fn float32_and_fortran_order_are_read() {
        let a = Array3::from_shape_vec((1, 2, 2), vec![1.5f32, f32::NAN, -2.0, 0.25]).unwrap();
        let t = read(&npy(&a)).unwrap();
        assert_eq!(
            t.sequences()[0],
            vec![vec![Some(1.5), None], vec![Some(-2.0), Some(0.25)]]
        );
        // The same logical array stored in Fortran order.
        let mut f = Array3::<f64>::zeros((1, 2, 2).f());
        f.assign(&a.mapv(f64::from));
        assert!(!f.is_standard_layout());
        assert_eq!(read(&npy(&f)).unwrap(), t);
    }

    #[test]
    fn bad_arrays_are_reported() {
        let a = Array2::<f64>::zeros((2, 3));
        assert_eq!(
            read(&npy(&a)).unwrap_err().to_string(),
            "d.npy: expected a 3-dimensional array of shape (N, T+1, p), found shape (2, 3)"
        );
        let a = Array3::<i64>::zeros((1, 2, 2));
        assert_eq!(
            read(&npy(&a)).unwrap_err().to_string(),
            "d.npy: expected float64 or float32 data, found dtype '<i8'"
        );
        let a = Array3::from_shape_vec((2, 2, 1), vec![0.0, 1.0, 2.0, f64::NEG_INFINITY]).unwrap();
        assert_eq!(
            read(&npy(&a)).unwrap_err().to_string(),
            "d.npy: sequence 1 at step 1, feature 0: not a finite number (-inf); a missing entry is NaN"
        );
        let e = read(b"not an npy file").unwrap_err().to_string();
        assert!(e.starts_with("d.npy: not a valid .npy file"), "{e}");
        let mut truncated = npy(&Array3::<f64>::zeros((2, 2, 2)));
        truncated.truncate(truncated.len() - 3);
        let e = read(&truncated).unwrap_err().to_string();
        assert!(
            e.starts_with("d.npy: the header declares shape (2, 2, 2)"),
            "{e}"
        );
    }

    /// A header that claims far more data than the file has: refused before allocating.
    fn with_shape(shape: &str) -> Vec<u8> {
        let dict = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
        npy_with_header(&dict, &[0u8; 96])
    }

    #[test]
    fn declared_shapes_larger_than_the_file_are_refused() {
        let e = read(&with_shape("(3, 1000000000, 2)"))
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "d.npy: the header declares shape (3, 1000000000, 2) of 8-byte numbers (48.0 GB), but the file holds 96 bytes of data"
        );
        let e = read(&with_shape("(1000000000000, 51, 2)"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("(1000000000000, 51, 2)"), "{e}");
        let e = read(&with_shape(
            "(18446744073709551615, 18446744073709551615, 2)",
        ))
        .unwrap_err()
        .to_string();
        assert!(e.contains("more bytes than can be counted"), "{e}");
        // A header that fits its data is read as before.
        let ok = read(&with_shape("(1, 3, 4)")).unwrap();
        assert_eq!(ok.len(), 1);
    }
}
