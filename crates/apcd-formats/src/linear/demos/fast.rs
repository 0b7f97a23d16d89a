//! The fast path of reading demonstrations for a model: well-formed JSON or `.npy` files
//! go straight into one flat array (NaN for missing) and [`Demonstrations::from_nan_array`],
//! without a JSON tree or a vector per row. Anything unexpected gives `None`, and the
//! caller reads the file again through the located-error readers, which say what is wrong.

use std::fmt;
use std::fs::File;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};

use apcd::Demonstrations;

use super::npy::{plain_f64_layout, read_array};
use super::DemoShape;
use crate::sequences::DemoFormat;

/// The demonstrations in `bytes`, if the file is well formed and fits `shape`.
pub(super) fn demonstrations(
    bytes: &[u8],
    format: DemoFormat,
    shape: DemoShape,
) -> Option<Demonstrations> {
    let (sequences, data) = match format {
        DemoFormat::Json => json(bytes, shape)?,
        DemoFormat::Npy => {
            let (dims, data) = read_array(bytes, std::path::Path::new("")).ok()?;
            let &[n, steps, p] = dims.as_slice() else {
                return None;
            };
            if steps != shape.steps() || p != shape.feature_dim {
                return None;
            }
            (n, data)
        }
        DemoFormat::Csv => return None,
    };
    Demonstrations::from_nan_vec(sequences, shape.steps(), shape.feature_dim, data).ok()
}

/// The demonstrations of a little-endian float64 `.npy` file in C order of shape
/// `(N, T+1, p)` that fits `shape`, read from the file straight into their array: the
/// header from the first bytes, then the data converted chunk by chunk, so that the data is
/// held in memory once (as numbers), not also as the file's bytes. Any other `.npy` file
/// (float32, Fortran order, a header this reader does not parse, a size that does not match)
/// gives `None`, as does a file that cannot be read.
pub(super) fn npy_file(path: &Path, shape: DemoShape) -> Option<Demonstrations> {
    /// Enough for NumPy's headers, which pad the header to a multiple of 64 bytes.
    const HEAD: usize = 4096;
    /// Bytes converted per read (a multiple of 8).
    const CHUNK: usize = 1 << 16;
    // A pipe or a device is left to the general reader, before opening it: it can be read
    // only once.
    let meta = std::fs::metadata(path).ok()?;
    if !meta.is_file() {
        return None;
    }
    let mut file = File::open(path).ok()?;
    let file_len = file.metadata().ok()?.len();
    let mut head = Vec::with_capacity(HEAD);
    (&mut file).take(HEAD as u64).read_to_end(&mut head).ok()?;
    let (dims, data_start) = plain_f64_layout(&head)?;
    let &[n, steps, p] = dims.as_slice() else {
        return None;
    };
    if steps != shape.steps() as u64 || p != shape.feature_dim as u64 {
        return None;
    }
    let count = n.checked_mul(steps)?.checked_mul(p)?;
    if file_len.checked_sub(data_start as u64)? != count.checked_mul(8)? {
        return None;
    }
    let count = usize::try_from(count).ok()?;
    file.seek(SeekFrom::Start(data_start as u64)).ok()?;
    let mut data = Vec::with_capacity(count);
    let mut buf = vec![0u8; CHUNK.min(count.saturating_mul(8))];
    while data.len() < count {
        let bytes = &mut buf[..((count - data.len()) * 8).min(CHUNK)];
        file.read_exact(bytes).ok()?;
        data.extend(
            bytes
                .chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().expect("chunks of 8 bytes"))),
        );
    }
    Demonstrations::from_nan_vec(n as usize, shape.steps(), shape.feature_dim, data).ok()
}

/// `{"sequences": [...], "description": "…"}` into `(N, data)`.
fn json(bytes: &[u8], shape: DemoShape) -> Option<(usize, Vec<f64>)> {
    let mut out = Flat {
        shape,
        data: Vec::with_capacity(bytes.len() / 8),
        sequences: 0,
    };
    let mut de = serde_json::Deserializer::from_slice(crate::io::without_bom(bytes));
    de::Deserializer::deserialize_map(&mut de, Top(&mut out)).ok()?;
    de.end().ok()?;
    Some((out.sequences, out.data))
}

struct Flat {
    shape: DemoShape,
    data: Vec<f64>,
    sequences: usize,
}

/// An error that is never shown (the slow path reports the real one).
fn reject<E: de::Error>() -> E {
    E::custom("not on the fast path")
}

struct Top<'a>(&'a mut Flat);

impl<'de> Visitor<'de> for Top<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a demonstrations object")
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let (mut sequences, mut description) = (false, false);
        while let Some(key) = map.next_key::<std::borrow::Cow<'de, str>>()? {
            match &*key {
                "sequences" if !sequences => {
                    sequences = true;
                    map.next_value_seed(Sequences(self.0))?;
                }
                "description" if !description => {
                    description = true;
                    map.next_value::<String>()?;
                }
                _ => return Err(reject()),
            }
        }
        if sequences {
            Ok(())
        } else {
            Err(reject())
        }
    }
}

struct Sequences<'a>(&'a mut Flat);

impl<'de> DeserializeSeed<'de> for Sequences<'_> {
    type Value = ();

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Sequences<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array of sequences")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        while seq.next_element_seed(Sequence(self.0))?.is_some() {
            self.0.sequences += 1;
        }
        Ok(())
    }
}

struct Sequence<'a>(&'a mut Flat);

impl<'de> DeserializeSeed<'de> for Sequence<'_> {
    type Value = ();

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for Sequence<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("an array of rows")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut steps = 0;
        while seq.next_element_seed(Row(self.0))?.is_some() {
            steps += 1;
            if steps > self.0.shape.steps() {
                return Err(reject());
            }
        }
        if steps == self.0.shape.steps() {
            Ok(())
        } else {
            Err(reject())
        }
    }
}

struct Row<'a>(&'a mut Flat);

impl<'de> DeserializeSeed<'de> for Row<'_> {
    type Value = ();

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Row<'_> {
    type Value = ();

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a row or null")
    }

    fn visit_unit<E: de::Error>(self) -> Result<(), E> {
        let p = self.0.shape.feature_dim;
        self.0.data.extend(std::iter::repeat_n(f64::NAN, p));
        Ok(())
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let p = self.0.shape.feature_dim;
        let mut k = 0;
        while let Some(x) = seq.next_element::<Option<f64>>()? {
            k += 1;
            if k > p {
                return Err(reject());
            }
            self.0.data.push(x.unwrap_or(f64::NAN));
        }
        if k == p {
            Ok(())
        } else {
            Err(reject())
        }
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let _ = map.next_key::<IgnoredAny>()?;
        Err(reject())
    }
}

#[cfg(test)]
mod tests {
    use super::super::npy::npy_with_header;
    use super::*;
    use crate::linear::demos::parse_feature_table;
    use std::path::Path;

    const SHAPE: DemoShape = DemoShape {
        feature_dim: 2,
        horizon: 2,
    };

    fn slow(bytes: &[u8], format: DemoFormat) -> Option<Demonstrations> {
        let name = format!("d.{}", format.extension());
        parse_feature_table(bytes, format, Path::new(&name), Some(SHAPE))
            .ok()?
            .to_demonstrations()
            .ok()
    }

    #[test]
    fn the_fast_path_reads_what_the_located_readers_read() {
        let good = br#"{"description": "x", "sequences": [[[1, 2.5], null, [null, -3e-7]],
                        [[0, 0], [1e300, 2], [3, 4]]]}"#;
        let fast = demonstrations(good, DemoFormat::Json, SHAPE).unwrap();
        assert_eq!(Some(&fast), slow(good, DemoFormat::Json).as_ref());
        assert_eq!(fast.get(0, 1, 0), None);
        assert_eq!(fast.get(0, 2, 1), Some(-3e-7));
        let npy = super::super::encode_demonstrations(&fast, DemoFormat::Npy);
        assert_eq!(demonstrations(&npy, DemoFormat::Npy, SHAPE).unwrap(), fast);
    }

    fn le_bytes(values: impl IntoIterator<Item = f64>) -> Vec<u8> {
        values.into_iter().flat_map(f64::to_le_bytes).collect()
    }

    #[test]
    fn an_npy_file_read_in_chunks_is_the_array_the_general_reader_reads() {
        let dir = tempfile::tempdir().unwrap();
        // 8 193 sequences of 3 steps and 2 features: 393 264 bytes of data, six full
        // chunks and a partial one; a NaN (missing) and a negative zero among them.
        let n = 8193;
        let values: Vec<f64> = (0..n * 6)
            .map(|i| match i {
                7 => f64::NAN,
                8 => -0.0,
                _ => (i as f64).sin() * 1e3,
            })
            .collect();
        let bytes = npy_with_header(
            &format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({n}, 3, 2), }}"),
            &le_bytes(values.iter().copied()),
        );
        let path = dir.path().join("d.npy");
        std::fs::write(&path, &bytes).unwrap();
        let direct = npy_file(&path, SHAPE).expect("the direct reader takes this file");
        assert_eq!(Some(&direct), slow(&bytes, DemoFormat::Npy).as_ref());
        assert_eq!(direct.get(1, 0, 1), None);
        assert_eq!(
            direct.get(1, 1, 0).map(f64::to_bits),
            Some((-0.0f64).to_bits())
        );
        assert_eq!(direct.get(n - 1, 2, 1), Some(values[n * 6 - 1]));
    }

    #[test]
    fn an_npy_file_in_any_other_layout_is_left_to_the_general_reader() {
        let dir = tempfile::tempdir().unwrap();
        let six = le_bytes((0..6).map(f64::from));
        let with = |dict: &str| npy_with_header(dict, &six);
        let c = "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 3, 2), }";
        let mut minor_version_1 = with(c);
        minor_version_1[7] = 1;
        let mut no_newline = with(c);
        let end = no_newline.len() - six.len() - 1;
        no_newline[end] = b' ';
        let cases: Vec<(&str, Vec<u8>)> = vec![
            // 48 bytes of data, as many as the shape needs in float64: the dtype refuses.
            (
                "float32",
                with("{'descr': '<f4', 'fortran_order': False, 'shape': (1, 3, 2), }"),
            ),
            (
                "big-endian",
                with("{'descr': '>f8', 'fortran_order': False, 'shape': (1, 3, 2), }"),
            ),
            (
                "native order",
                with("{'descr': '=f8', 'fortran_order': False, 'shape': (1, 3, 2), }"),
            ),
            (
                "no byte order",
                with("{'descr': 'f8', 'fortran_order': False, 'shape': (1, 3, 2), }"),
            ),
            (
                "Fortran order",
                with("{'descr': '<f8', 'fortran_order': True, 'shape': (1, 3, 2), }"),
            ),
            (
                "another shape",
                with("{'descr': '<f8', 'fortran_order': False, 'shape': (1, 2, 3), }"),
            ),
            (
                "two dimensions",
                with("{'descr': '<f8', 'fortran_order': False, 'shape': (3, 2), }"),
            ),
            (
                "keys in another order",
                with("{'fortran_order': False, 'descr': '<f8', 'shape': (1, 3, 2), }"),
            ),
            (
                "a repeated key",
                with(
                    "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 3, 2), 'descr': '<f4'}",
                ),
            ),
            (
                "another key",
                with("{'descr': '<f8', 'fortran_order': False, 'shape': (1, 3, 2), 'x': 1}"),
            ),
            (
                "not ASCII",
                with("{'descr': '<f8', 'fortran_order': False, 'shape': (1, 3, 2), }\u{a0}"),
            ),
            ("minor version 1", minor_version_1),
            ("no final newline", no_newline),
            (
                "no sequences",
                npy_with_header(
                    "{'descr': '<f8', 'fortran_order': False, 'shape': (0, 3, 2), }",
                    &[],
                ),
            ),
            ("truncated", npy_with_header(c, &six[..40])),
            (
                "trailing bytes",
                npy_with_header(c, &[six.clone(), vec![0; 8]].concat()),
            ),
            ("not npy", b"NUMPY".to_vec()),
        ];
        for (what, bytes) in cases {
            let path = dir.path().join("d.npy");
            std::fs::write(&path, &bytes).unwrap();
            assert!(npy_file(&path, SHAPE).is_none(), "{what}");
        }
        assert!(npy_file(&dir.path().join("missing.npy"), SHAPE).is_none());
        assert!(npy_file(dir.path(), SHAPE).is_none(), "a directory");
        // The same file in the plain layout, with or without the trailing comma, is taken and
        // reads as the general reader reads it.
        for dict in [
            c,
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 3, 2)}",
        ] {
            let plain = npy_with_header(dict, &six);
            let path = dir.path().join("d.npy");
            std::fs::write(&path, &plain).unwrap();
            let direct = npy_file(&path, SHAPE).expect("the plain layout is taken");
            assert_eq!(Some(direct), slow(&plain, DemoFormat::Npy), "{dict}");
        }
    }

    #[test]
    fn anything_unusual_leaves_the_fast_path() {
        for bad in [
            &br#"{"sequences": []}"#[..],
            br#"{"sequences": [[[1, 2], [1, 2]]]}"#,
            br#"{"sequences": [[[1, 2], [1, 2], [1, 2, 3]]]}"#,
            br#"{"sequences": [[[1, 2], [1, 2], [1]]]}"#,
            br#"{"sequences": [[[1, 2], [1, 2], [1, "x"]]]}"#,
            br#"{"sequences": [[[1, 2], [1, 2], {"a": 1}]]}"#,
            br#"{"sequences": [[[1, 2], [1, 2], [1, 1e999]]]}"#,
            br#"{"sequences": [[[1, 2], [1, 2], [1, 2]]], "extra": 1}"#,
            br#"{"sequences": [], "sequences": []}"#,
            br#"{"sequences": [[[1, 2], [1, 2], [1, 2]]]} trailing"#,
            br#"[]"#,
        ] {
            assert!(
                demonstrations(bad, DemoFormat::Json, SHAPE).is_none(),
                "{}",
                String::from_utf8_lossy(bad)
            );
        }
    }
}
