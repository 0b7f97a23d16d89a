//! A small ordered JSON tree, parsed with the path of the innermost value being read when
//! the parser fails (so that even a syntax error or a number that overflows `f64` can be
//! reported as "transition.Q at step 3"), and written with matrix rows on one line.

use std::cell::RefCell;
use std::fmt::{self, Write as _};

use serde::de::{self, DeserializeSeed, MapAccess, SeqAccess, Visitor};

/// A parsed JSON value. Objects keep their keys in file order.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Json {
    Null,
    Bool(bool),
    /// A non-negative integer.
    UInt(u64),
    /// A negative integer.
    Int(i64),
    Float(f64),
    String(String),
    Array(Vec<Json>),
    Object(Vec<(String, Json)>),
}

/// One step of the path to a value: an object key or an array index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Seg {
    Key(String),
    Index(usize),
}

/// A JSON parse failure: the parser's message (with line and column) and the path of the
/// innermost value it was reading.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ParseFailure {
    pub path: Vec<Seg>,
    pub message: String,
}

impl Json {
    /// The value as a 64-bit float, if it is a number.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Json::UInt(u) => Some(u as f64),
            Json::Int(i) => Some(i as f64),
            Json::Float(x) => Some(x),
            _ => None,
        }
    }

    /// A short description of the value's type, for messages ("a string", "null", …).
    pub fn describe(&self) -> String {
        match self {
            Json::Null => "null".into(),
            Json::Bool(b) => format!("{b}"),
            Json::UInt(_) | Json::Int(_) | Json::Float(_) => format!("the number {}", self),
            Json::String(s) => {
                let mut t: String = s.chars().take(40).collect();
                if t.len() < s.len() {
                    t.push('…');
                }
                format!("the string {t:?}")
            }
            Json::Array(_) => "an array".into(),
            Json::Object(_) => "an object".into(),
        }
    }

    /// Whether the value is a number, null, a boolean or a string.
    fn is_scalar(&self) -> bool {
        !matches!(self, Json::Array(_) | Json::Object(_))
    }

    /// A number; `null` for a non-finite one (JSON cannot hold it).
    pub fn number(x: f64) -> Json {
        if x.is_finite() {
            Json::Float(x)
        } else {
            Json::Null
        }
    }

    /// Writes the value with 2-space indentation; arrays of scalars (vectors, matrix rows,
    /// demonstration rows) stay on one line.
    pub fn pretty(&self) -> String {
        let mut s = String::new();
        self.write_pretty(&mut s, 0);
        s.push('\n');
        s
    }

    fn write_pretty(&self, out: &mut String, indent: usize) {
        let pad = |out: &mut String, k: usize| out.extend(std::iter::repeat_n(' ', 2 * k));
        match self {
            Json::Array(items) if items.is_empty() => out.push_str("[]"),
            Json::Array(items) if items.iter().all(Json::is_scalar) => {
                out.push('[');
                for (i, v) in items.iter().enumerate() {
                    if i > 0 {
                        out.push_str(", ");
                    }
                    let _ = write!(out, "{v}");
                }
                out.push(']');
            }
            Json::Array(items) => {
                out.push_str("[\n");
                for (i, v) in items.iter().enumerate() {
                    pad(out, indent + 1);
                    v.write_pretty(out, indent + 1);
                    out.push_str(if i + 1 < items.len() { ",\n" } else { "\n" });
                }
                pad(out, indent);
                out.push(']');
            }
            Json::Object(fields) if fields.is_empty() => out.push_str("{}"),
            Json::Object(fields) => {
                out.push_str("{\n");
                for (i, (k, v)) in fields.iter().enumerate() {
                    pad(out, indent + 1);
                    let _ = write!(out, "{}: ", Json::String(k.clone()));
                    v.write_pretty(out, indent + 1);
                    out.push_str(if i + 1 < fields.len() { ",\n" } else { "\n" });
                }
                pad(out, indent);
                out.push('}');
            }
            scalar => {
                let _ = write!(out, "{scalar}");
            }
        }
    }
}

/// Compact JSON.
impl fmt::Display for Json {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Json::Null => f.write_str("null"),
            Json::Bool(b) => write!(f, "{b}"),
            Json::UInt(u) => write!(f, "{u}"),
            Json::Int(i) => write!(f, "{i}"),
            Json::Float(x) => f.write_str(&format_f64(*x)),
            Json::String(s) => f.write_str(&serde_json::to_string(s).map_err(|_| fmt::Error)?),
            Json::Array(items) => {
                f.write_char('[')?;
                for (i, v) in items.iter().enumerate() {
                    if i > 0 {
                        f.write_char(',')?;
                    }
                    write!(f, "{v}")?;
                }
                f.write_char(']')
            }
            Json::Object(fields) => {
                f.write_char('{')?;
                for (i, (k, v)) in fields.iter().enumerate() {
                    if i > 0 {
                        f.write_char(',')?;
                    }
                    write!(f, "{}:{v}", Json::String(k.clone()))?;
                }
                f.write_char('}')
            }
        }
    }
}

/// The shortest decimal that reads back as exactly `x` (as serde_json writes it);
/// `null` for a non-finite `x`.
pub(crate) fn format_f64(x: f64) -> String {
    serde_json::to_string(&x).unwrap_or_else(|_| "null".into())
}

/// Parses a whole JSON document (a leading UTF-8 byte-order mark is skipped).
pub(crate) fn parse(bytes: &[u8]) -> Result<Json, ParseFailure> {
    let path = RefCell::new(Vec::new());
    let mut de = serde_json::Deserializer::from_slice(crate::io::without_bom(bytes));
    let result = Seed { path: &path }
        .deserialize(&mut de)
        .and_then(|v| de.end().map(|()| v));
    result.map_err(|e| ParseFailure {
        path: path.into_inner(),
        message: e.to_string(),
    })
}

/// Deserializes a [`Json`], keeping the path of the value being read: on success every
/// pushed segment is popped again; on failure the segments of the failing value stay.
struct Seed<'p> {
    path: &'p RefCell<Vec<Seg>>,
}

impl<'de> DeserializeSeed<'de> for Seed<'_> {
    type Value = Json;

    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> Result<Json, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Seed<'_> {
    type Value = Json;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a JSON value")
    }

    fn visit_bool<E>(self, v: bool) -> Result<Json, E> {
        Ok(Json::Bool(v))
    }

    fn visit_u64<E>(self, v: u64) -> Result<Json, E> {
        Ok(Json::UInt(v))
    }

    fn visit_i64<E>(self, v: i64) -> Result<Json, E> {
        Ok(if v >= 0 {
            Json::UInt(v as u64)
        } else {
            Json::Int(v)
        })
    }

    fn visit_f64<E>(self, v: f64) -> Result<Json, E> {
        Ok(Json::Float(v))
    }

    fn visit_str<E>(self, v: &str) -> Result<Json, E> {
        Ok(Json::String(v.to_owned()))
    }

    fn visit_string<E>(self, v: String) -> Result<Json, E> {
        Ok(Json::String(v))
    }

    fn visit_unit<E>(self) -> Result<Json, E> {
        Ok(Json::Null)
    }

    fn visit_none<E>(self) -> Result<Json, E> {
        Ok(Json::Null)
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Json, A::Error> {
        let mut items = Vec::new();
        loop {
            self.path.borrow_mut().push(Seg::Index(items.len()));
            match seq.next_element_seed(Seed { path: self.path })? {
                Some(v) => {
                    self.path.borrow_mut().pop();
                    items.push(v);
                }
                None => {
                    self.path.borrow_mut().pop();
                    return Ok(Json::Array(items));
                }
            }
        }
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Json, A::Error> {
        let mut fields: Vec<(String, Json)> = Vec::new();
        while let Some(key) = map.next_key::<String>()? {
            self.path.borrow_mut().push(Seg::Key(key.clone()));
            if fields.iter().any(|(k, _)| *k == key) {
                return Err(de::Error::custom(format_args!("duplicate field \"{key}\"")));
            }
            let v = map.next_value_seed(Seed { path: self.path })?;
            self.path.borrow_mut().pop();
            fields.push((key, v));
        }
        Ok(Json::Object(fields))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_in_order_with_number_kinds() {
        let v = parse(br#"{"b": [1, -2, 3.5, null], "a": {"x": true, "y": "s"}}"#).unwrap();
        assert_eq!(
            v,
            Json::Object(vec![
                (
                    "b".into(),
                    Json::Array(vec![
                        Json::UInt(1),
                        Json::Int(-2),
                        Json::Float(3.5),
                        Json::Null
                    ])
                ),
                (
                    "a".into(),
                    Json::Object(vec![
                        ("x".into(), Json::Bool(true)),
                        ("y".into(), Json::String("s".into()))
                    ])
                ),
            ])
        );
    }

    #[test]
    fn failure_keeps_the_path_of_the_failing_value() {
        let e = parse(b"{\"t\": {\"Q\": {\"per_step\": [[[1, 0]], [[1, 1e999]]]}}}").unwrap_err();
        assert_eq!(
            e.path,
            vec![
                Seg::Key("t".into()),
                Seg::Key("Q".into()),
                Seg::Key("per_step".into()),
                Seg::Index(1),
                Seg::Index(0),
                Seg::Index(1)
            ]
        );
        assert!(e.message.contains("number out of range"), "{}", e.message);
        assert!(e.message.contains("line 1"), "{}", e.message);
    }

    #[test]
    fn syntax_errors_duplicates_and_trailing_characters() {
        let e = parse(b"{\"a\": [1, 2,]}").unwrap_err();
        assert_eq!(e.path, vec![Seg::Key("a".into()), Seg::Index(2)]);
        let e = parse(b"{\"a\": 1, \"a\": 2}").unwrap_err();
        assert!(e.message.contains("duplicate field \"a\""), "{}", e.message);
        assert_eq!(e.path, vec![Seg::Key("a".into())]);
        let e = parse(b"{} x").unwrap_err();
        assert!(e.message.contains("trailing characters"), "{}", e.message);
        let e = parse(b"[NaN]").unwrap_err();
        assert_eq!(e.path, vec![Seg::Index(0)]);
        assert!(parse(b"").is_err());
    }

    #[test]
    fn numbers_round_trip_exactly() {
        for x in [
            0.1,
            1.0 / 3.0,
            2.0f64.sqrt() * 1e-300,
            -123456.789e10,
            5e-324,
        ] {
            let s = Json::Float(x).to_string();
            assert_eq!(parse(s.as_bytes()).unwrap(), Json::Float(x), "{s}");
        }
    }

    #[test]
    fn pretty_keeps_rows_on_one_line() {
        let v = Json::Object(vec![
            ("n".into(), Json::UInt(2)),
            (
                "m".into(),
                Json::Array(vec![
                    Json::Array(vec![Json::Float(1.0), Json::Float(0.5)]),
                    Json::Array(vec![Json::Null, Json::Float(-2.0)]),
                ]),
            ),
            ("e".into(), Json::Array(vec![])),
        ]);
        assert_eq!(
            v.pretty(),
            "{\n  \"n\": 2,\n  \"m\": [\n    [1.0, 0.5],\n    [null, -2.0]\n  ],\n  \"e\": []\n}\n"
        );
        assert_eq!(parse(v.pretty().as_bytes()).unwrap(), v);
    }
}
