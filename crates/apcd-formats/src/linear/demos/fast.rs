//! The fast path of reading demonstrations for a model: well-formed JSON or `.npy` files
//! go straight into one flat array (NaN for missing) and [`Demonstrations::from_nan_array`],
//! without a JSON tree or a vector per row. Anything unexpected gives `None`, and the
//! caller reads the file again through the located-error readers, which say what is wrong.

use std::fmt;

use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};

use apcd::Demonstrations;

use super::npy::read_array;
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
            let a = read_array(bytes, std::path::Path::new("")).ok()?;
            let &[n, steps, p] = a.shape() else {
                return None;
            };
            if steps != shape.steps() || p != shape.feature_dim {
                return None;
            }
            let data = if a.is_standard_layout() {
                a.into_raw_vec_and_offset().0
            } else {
                a.iter().copied().collect()
            };
            (n, data)
        }
        DemoFormat::Csv => return None,
    };
    Demonstrations::from_nan_vec(sequences, shape.steps(), shape.feature_dim, data).ok()
}

/// `{"sequences": [...], "description": "…"}` into `(N, data)`.
fn json(bytes: &[u8], shape: DemoShape) -> Option<(usize, Vec<f64>)> {
    let mut out = Flat {
        shape,
        data: Vec::with_capacity(bytes.len() / 8),
        sequences: 0,
    };
    let mut de = serde_json::Deserializer::from_slice(bytes);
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
