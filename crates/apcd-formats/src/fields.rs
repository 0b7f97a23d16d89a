//! Typed access to the fields of a parsed JSON document, with errors that name the field,
//! the step and the place inside the value.

use std::path::Path;

use nalgebra::{DMatrix, DVector};

use apcd::Steps;

use crate::error::{FormatError, Location, Result};
use crate::json::{Json, Seg};

/// Joins a dotted field name.
pub(crate) fn join(prefix: &str, key: &str) -> String {
    if prefix.is_empty() {
        key.to_string()
    } else {
        format!("{prefix}.{key}")
    }
}

/// The location of a field (with optional step and detail).
pub(crate) fn at(field: &str, step: Option<usize>, detail: Option<String>) -> Location {
    Location::Field {
        field: field.to_string(),
        step,
        detail,
    }
}

/// A JSON object being read, with its dotted name (`""` for the document root).
pub(crate) struct Obj<'a> {
    fields: &'a [(String, Json)],
    name: String,
    file: &'a Path,
}

impl<'a> Obj<'a> {
    /// The value `v` of field `name` as an object.
    pub fn new(v: &'a Json, name: &str, file: &'a Path) -> Result<Self> {
        match v {
            Json::Object(fields) => Ok(Self {
                fields,
                name: name.to_string(),
                file,
            }),
            other => Err(FormatError::invalid(
                file,
                if name.is_empty() {
                    Location::File
                } else {
                    Location::field(name)
                },
                format!("expected an object, found {}", other.describe()),
            )),
        }
    }

    /// The dotted name of `key` inside this object.
    pub fn child(&self, key: &str) -> String {
        join(&self.name, key)
    }

    /// Rejects keys that are not in `allowed` (a misspelt optional field would otherwise
    /// silently become zero).
    pub fn check_keys(&self, allowed: &[&str]) -> Result<()> {
        for (k, _) in self.fields {
            if !allowed.contains(&k.as_str()) {
                return Err(FormatError::invalid(
                    self.file,
                    Location::field(self.child(k)),
                    format!("unknown field (expected {})", list(allowed)),
                ));
            }
        }
        Ok(())
    }

    /// The value of `key`, if present.
    pub fn get(&self, key: &str) -> Option<&'a Json> {
        self.fields.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    /// The value of a required `key`.
    pub fn required(&self, key: &str) -> Result<&'a Json> {
        self.get(key).ok_or_else(|| {
            FormatError::invalid(
                self.file,
                Location::field(self.child(key)),
                "missing required field",
            )
        })
    }

    /// A required non-negative integer.
    pub fn usize(&self, key: &str) -> Result<usize> {
        let v = self.required(key)?;
        match v {
            Json::UInt(u) => usize::try_from(*u).map_err(|_| {
                FormatError::invalid(self.file, Location::field(self.child(key)), "too large")
            }),
            other => Err(FormatError::invalid(
                self.file,
                Location::field(self.child(key)),
                format!(
                    "expected a non-negative integer, found {}",
                    other.describe()
                ),
            )),
        }
    }

    /// The model's `"horizon"`: a non-negative integer of at most [`MAX_HORIZON`], so
    /// that `horizon + 1` steps is a number (`u64::MAX` would wrap to 0).
    pub fn horizon(&self) -> Result<usize> {
        let beyond = |h: &dyn std::fmt::Display| {
            FormatError::invalid(
                self.file,
                Location::field(self.child("horizon")),
                format!("{h} is beyond the limit of {MAX_HORIZON} steps"),
            )
        };
        match self.required("horizon")? {
            Json::UInt(u) if *u > MAX_HORIZON as u64 => Err(beyond(u)),
            _ => self.usize("horizon"),
        }
    }
}

/// The largest horizon a model file may declare: `horizon + 1` steps of at least one
/// number each, far beyond any file this program can hold in memory, and small enough
/// that `horizon + 1` (and the sizes derived from it) never overflow.
pub(crate) const MAX_HORIZON: usize = 1_000_000_000;

/// `"a, b or c"` with quotes.
fn list(items: &[&str]) -> String {
    let q: Vec<String> = items.iter().map(|s| format!("\"{s}\"")).collect();
    match q.len() {
        0 => String::new(),
        1 => q[0].clone(),
        n => format!("{} or {}", q[..n - 1].join(", "), q[n - 1]),
    }
}

/// A number at the given place.
fn number(v: &Json, file: &Path, field: &str, step: Option<usize>, detail: String) -> Result<f64> {
    v.as_f64().ok_or_else(|| {
        FormatError::invalid(
            file,
            at(field, step, Some(detail)),
            format!("expected a number, found {}", v.describe()),
        )
    })
}

/// A matrix: an array of rows of equal length.
pub(crate) fn matrix(
    v: &Json,
    file: &Path,
    field: &str,
    step: Option<usize>,
) -> Result<DMatrix<f64>> {
    let Json::Array(rows) = v else {
        return Err(FormatError::invalid(
            file,
            at(field, step, None),
            format!(
                "expected a matrix (an array of rows), found {}",
                v.describe()
            ),
        ));
    };
    let mut data = Vec::new();
    let mut cols = 0;
    for (r, row) in rows.iter().enumerate() {
        let Json::Array(entries) = row else {
            return Err(FormatError::invalid(
                file,
                at(field, step, Some(format!("row {r}"))),
                format!(
                    "expected a row (an array of numbers), found {}",
                    row.describe()
                ),
            ));
        };
        if r == 0 {
            cols = entries.len();
        } else if entries.len() != cols {
            return Err(FormatError::invalid(
                file,
                at(field, step, Some(format!("row {r}"))),
                format!(
                    "ragged matrix: row {r} has length {}, row 0 has length {cols}",
                    entries.len()
                ),
            ));
        }
        for (c, e) in entries.iter().enumerate() {
            data.push(number(
                e,
                file,
                field,
                step,
                format!("row {r}, column {c}"),
            )?);
        }
    }
    Ok(DMatrix::from_row_slice(rows.len(), cols, &data))
}

/// A vector: an array of numbers.
pub(crate) fn vector(
    v: &Json,
    file: &Path,
    field: &str,
    step: Option<usize>,
) -> Result<DVector<f64>> {
    let Json::Array(entries) = v else {
        return Err(FormatError::invalid(
            file,
            at(field, step, None),
            format!(
                "expected a vector (an array of numbers), found {}",
                v.describe()
            ),
        ));
    };
    let data = entries
        .iter()
        .enumerate()
        .map(|(i, e)| number(e, file, field, step, format!("entry {i}")))
        .collect::<Result<Vec<_>>>()?;
    Ok(DVector::from_vec(data))
}

/// A parameter that is one value (the same at every step) or `{"per_step": [...]}`.
pub(crate) fn steps<T>(
    v: &Json,
    file: &Path,
    field: &str,
    one: impl Fn(&Json, &Path, &str, Option<usize>) -> Result<T>,
) -> Result<Steps<T>> {
    match v {
        Json::Object(_) => {
            let obj = Obj::new(v, field, file)?;
            obj.check_keys(&["per_step"])?;
            let list = obj.required("per_step")?;
            let Json::Array(items) = list else {
                return Err(FormatError::invalid(
                    file,
                    Location::field(obj.child("per_step")),
                    format!(
                        "expected an array with one entry per step, found {}",
                        list.describe()
                    ),
                ));
            };
            Ok(Steps::PerStep(
                items
                    .iter()
                    .enumerate()
                    .map(|(t, item)| one(item, file, field, Some(t)))
                    .collect::<Result<_>>()?,
            ))
        }
        _ => Ok(Steps::Constant(one(v, file, field, None)?)),
    }
}

/// A location for the path a JSON parse failure left: `field at step t, detail`.
///
/// `vectors` lists the fields whose single index is an entry (not a row).
pub(crate) fn location_of_path(path: &[Seg], vectors: &[&str]) -> Location {
    if path.is_empty() {
        return Location::File;
    }
    let mut field = String::new();
    let mut rest = path;
    while let Some((Seg::Key(k), tail)) = rest.split_first() {
        if k == "per_step" {
            if let Some((Seg::Index(t), tail)) = tail.split_first() {
                let mut loc = index_detail(&field, Some(*t), tail, vectors);
                if let Location::Field { field, .. } = &mut loc {
                    if field.is_empty() {
                        *field = "per_step".into();
                    }
                }
                return loc;
            }
        }
        field = join(&field, k);
        rest = tail;
    }
    index_detail(&field, None, rest, vectors)
}

fn index_detail(field: &str, step: Option<usize>, rest: &[Seg], vectors: &[&str]) -> Location {
    let idx: Option<Vec<usize>> = rest
        .iter()
        .map(|s| match s {
            Seg::Index(i) => Some(*i),
            Seg::Key(_) => None,
        })
        .collect();
    let detail = match idx.as_deref() {
        Some([]) => None,
        Some([i]) if vectors.contains(&field) => Some(format!("entry {i}")),
        Some([r]) => Some(format!("row {r}")),
        Some([r, c]) => Some(format!("row {r}, column {c}")),
        _ => Some(
            rest.iter()
                .map(|s| match s {
                    Seg::Index(i) => format!("[{i}]"),
                    Seg::Key(k) => format!(".{k}"),
                })
                .collect(),
        ),
    };
    let field = if field.is_empty() { "(root)" } else { field };
    at(field, step, detail)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::json::parse;

    fn file() -> &'static Path {
        Path::new("f.json")
    }

    #[test]
    fn matrices_vectors_and_steps() {
        let v = parse(b"[[1, 2, 3], [4, 5, 6]]").unwrap();
        let m = matrix(&v, file(), "x", None).unwrap();
        assert_eq!(m, DMatrix::from_row_slice(2, 3, &[1., 2., 3., 4., 5., 6.]));
        let v = parse(b"[]").unwrap();
        assert_eq!(matrix(&v, file(), "x", None).unwrap().shape(), (0, 0));
        let v = parse(b"[1, -2.5]").unwrap();
        assert_eq!(
            vector(&v, file(), "x", None).unwrap(),
            DVector::from_vec(vec![1.0, -2.5])
        );
        let v = parse(br#"{"per_step": [[1], [2]]}"#).unwrap();
        let s = steps(&v, file(), "x", vector).unwrap();
        assert_eq!(
            s,
            Steps::PerStep(vec![
                DVector::from_vec(vec![1.0]),
                DVector::from_vec(vec![2.0])
            ])
        );
    }

    type MatrixReader = fn(&Json, &Path, &str, Option<usize>) -> Result<DMatrix<f64>>;

    #[test]
    fn bad_values_are_located() {
        let err = |text: &[u8], f: MatrixReader| {
            let v = parse(text).unwrap();
            steps(&v, file(), "transition.F", f)
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            err(b"[[1, 2], [3]]", matrix),
            "f.json: transition.F, row 1: ragged matrix: row 1 has length 1, row 0 has length 2"
        );
        assert_eq!(
            err(br#"{"per_step": [[[1]], [[1, "a"]]]}"#, matrix),
            "f.json: transition.F at step 1, row 0, column 1: expected a number, found the string \"a\""
        );
        assert_eq!(
            err(br#"{"per_step": [[[1]], [1]]}"#, matrix),
            "f.json: transition.F at step 1, row 0: expected a row (an array of numbers), found the number 1"
        );
        assert_eq!(
            err(b"3", matrix),
            "f.json: transition.F: expected a matrix (an array of rows), found the number 3"
        );
        assert_eq!(
            err(br#"{"perstep": []}"#, matrix),
            "f.json: transition.F.perstep: unknown field (expected \"per_step\")"
        );
        assert_eq!(
            err(br#"{"per_step": 2}"#, matrix),
            "f.json: transition.F.per_step: expected an array with one entry per step, found the number 2"
        );
        let v = parse(b"[1, null]").unwrap();
        assert_eq!(
            vector(&v, file(), "prior.k", Some(4))
                .unwrap_err()
                .to_string(),
            "f.json: prior.k at step 4, entry 1: expected a number, found null"
        );
    }

    #[test]
    fn objects_check_keys_and_integers() {
        let v = parse(br#"{"horizon": 2.5, "n": -1, "ok": 3}"#).unwrap();
        let o = Obj::new(&v, "", file()).unwrap();
        assert_eq!(o.usize("ok").unwrap(), 3);
        assert_eq!(
            o.usize("horizon").unwrap_err().to_string(),
            "f.json: horizon: expected a non-negative integer, found the number 2.5"
        );
        assert_eq!(
            o.usize("n").unwrap_err().to_string(),
            "f.json: n: expected a non-negative integer, found the number -1"
        );
        assert_eq!(
            o.usize("missing").unwrap_err().to_string(),
            "f.json: missing: missing required field"
        );
        assert_eq!(
            o.check_keys(&["horizon", "n"]).unwrap_err().to_string(),
            "f.json: ok: unknown field (expected \"horizon\" or \"n\")"
        );
    }

    #[test]
    fn parse_paths_become_locations() {
        let p = |segs: Vec<Seg>| location_of_path(&segs, &["transition.f"]).to_string();
        use Seg::{Index as I, Key as K};
        assert_eq!(
            p(vec![
                K("transition".into()),
                K("Q".into()),
                K("per_step".into()),
                I(3),
                I(0),
                I(1)
            ]),
            "transition.Q at step 3, row 0, column 1"
        );
        assert_eq!(
            p(vec![K("transition".into()), K("f".into()), I(2)]),
            "transition.f, entry 2"
        );
        assert_eq!(p(vec![K("horizon".into())]), "horizon");
        assert_eq!(location_of_path(&[], &[]), Location::File);
    }
}
