//! Demonstrations as a NumPy `.npy` array of shape `(N, T+1, p)`, float64 or float32, NaN
//! for a missing entry.

use std::path::Path;

use super::{DemoShape, FeatureTable};
use crate::error::{FormatError, Location, Result};
use crate::npy::{self, Kind, NpyError};

fn invalid(path: &Path, message: impl Into<String>) -> FormatError {
    FormatError::invalid(path, Location::File, message)
}

/// The shape and the entries (C order, float32 converted) of an `.npy` file of float64
/// or float32 numbers.
pub(super) fn read_array(bytes: &[u8], path: &Path) -> Result<(Vec<usize>, Vec<f64>)> {
    npy::read_f64(bytes, true).map_err(|e| match e {
        NpyError::Dtype(d) => invalid(
            path,
            format!("expected float64 or float32 data, found dtype {d}"),
        ),
        e => invalid(path, e.to_string()),
    })
}

/// The shape `(N, T+1, p)` and data offset of an `.npy` file whose header (in `head`, the
/// file's first bytes) is exactly the one NumPy writes for a 3-dimensional little-endian
/// float64 array in C order: version `x.0`, an ASCII dictionary with the keys `descr`,
/// `fortran_order` and `shape` in that order (spaces and a trailing comma as NumPy places
/// them), padded with spaces and ended by a newline. `None` for any other header, which the
/// general reader then reads or refuses.
pub(super) fn plain_f64_layout(head: &[u8]) -> Option<(Vec<u64>, usize)> {
    let h = npy::parse_header(head).ok()?;
    let &[n, steps, p] = h.shape.as_slice() else {
        return None;
    };
    if h.kind != Some((Kind::F64, false))
        || h.fortran_order
        || head.get(h.data_start.checked_sub(1)?) != Some(&b'\n')
        || !h.dict.is_ascii()
    {
        return None;
    }
    let compact: Vec<u8> = h.dict.bytes().filter(|&b| b != b' ').collect();
    let want = format!("{{'descr':'<f8','fortran_order':False,'shape':({n},{steps},{p})");
    let rest = compact.strip_prefix(want.as_bytes())?;
    matches!(rest, b"}" | b",}").then_some((h.shape, h.data_start))
}

#[cfg(test)]
pub(super) use crate::npy::with_dict as npy_with_header;

pub(super) fn parse(bytes: &[u8], path: &Path, expect: Option<DemoShape>) -> Result<FeatureTable> {
    let (shape, values) = read_array(bytes, path)?;
    let &[n_seq, steps, p] = shape.as_slice() else {
        return Err(invalid(
            path,
            format!(
                "expected a 3-dimensional array of shape (N, T+1, p), found shape {}",
                npy::shape_text(&shape)
            ),
        ));
    };
    if let Some(e) = expect {
        if steps != e.steps() || p != e.feature_dim {
            return Err(invalid(
                path,
                format!(
                    "array of shape {}: the model needs (N, {}, {}) (horizon + 1 = {} steps, feature_dim {})",
                    npy::shape_text(&shape),
                    e.steps(),
                    e.feature_dim,
                    e.steps(),
                    e.feature_dim
                ),
            ));
        }
    }
    if n_seq > 0 && (steps == 0 || p == 0) {
        // Nothing to read but a count of empty sequences, which may be any number.
        return Err(invalid(
            path,
            format!(
                "array of shape {}: a sequence needs at least one step and one feature",
                npy::shape_text(&shape)
            ),
        ));
    }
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
    npy::encode(&[n, steps, p], &data)
}

#[cfg(test)]
mod tests {
    use super::*;
    fn le_f32(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn read(bytes: &[u8]) -> Result<FeatureTable> {
        parse(bytes, Path::new("d.npy"), None)
    }

    #[test]
    fn float32_and_fortran_order_are_read() {
        let a = npy_with_header(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (1, 2, 2), }",
            &le_f32(&[1.5, f32::NAN, -2.0, 0.25]),
        );
        let t = read(&a).unwrap();
        assert_eq!(
            t.sequences()[0],
            vec![vec![Some(1.5), None], vec![Some(-2.0), Some(0.25)]]
        );
        // The same logical array stored in Fortran order.
        let f = npy_with_header(
            "{'descr': '<f8', 'fortran_order': True, 'shape': (1, 2, 2), }",
            &[1.5, -2.0, f64::NAN, 0.25]
                .iter()
                .flat_map(|x: &f64| x.to_le_bytes())
                .collect::<Vec<u8>>(),
        );
        assert_eq!(read(&f).unwrap(), t);
    }

    #[test]
    fn bad_arrays_are_reported() {
        assert_eq!(
            read(&npy::encode(&[2, 3], &[0.0; 6]))
                .unwrap_err()
                .to_string(),
            "d.npy: expected a 3-dimensional array of shape (N, T+1, p), found shape (2, 3)"
        );
        assert_eq!(
            read(&npy::encode(&[1, 2, 2], &[0i64; 4]))
                .unwrap_err()
                .to_string(),
            "d.npy: expected float64 or float32 data, found dtype '<i8'"
        );
        let a = npy::encode(&[2, 2, 1], &[0.0, 1.0, 2.0, f64::NEG_INFINITY]);
        assert_eq!(
            read(&a).unwrap_err().to_string(),
            "d.npy: sequence 1 at step 1, feature 0: not a finite number (-inf); a missing entry is NaN"
        );
        let e = read(b"not an npy file").unwrap_err().to_string();
        assert!(e.starts_with("d.npy: not a valid .npy file"), "{e}");
        let mut truncated = npy::encode(&[2, 2, 2], &[0.0; 8]);
        truncated.truncate(truncated.len() - 3);
        let e = read(&truncated).unwrap_err().to_string();
        assert!(
            e.starts_with("d.npy: the header declares shape (2, 2, 2)"),
            "{e}"
        );
    }

    #[test]
    fn empty_sequences_are_refused_whatever_their_number() {
        for shape in ["(1099511627776, 0, 2)", "(3, 51, 0)"] {
            let dict = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
            let e = read(&npy_with_header(&dict, &[])).unwrap_err().to_string();
            assert_eq!(
                e,
                format!("d.npy: array of shape {shape}: a sequence needs at least one step and one feature")
            );
        }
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
