//! What the demonstration readers of every kind share: the CSV layout
//! `sequence,step,…` with one line per step and the lines of a sequence together, and the
//! JSON layout `{"sequences": [[step_0, …, step_T], …]}`, both with located errors.
//!
//! A reader of one kind (features, symbols) gives only what differs: the header check and
//! the cell parsing (CSV), the parsing of one step (JSON), and the words that name it.

use std::path::Path;

use crate::error::{FormatError, Location, Result};
use crate::fields::{location_of_path, Obj};
use crate::json::{self, Json, Seg};

/// A demonstration file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DemoFormat {
    /// `{"sequences": [[row_0, …, row_T], …]}`, `null` for a missing row or entry.
    Json,
    /// A NumPy array of shape `(N, T+1, p)`, float64 or float32, NaN for missing.
    Npy,
    /// A header `sequence,step,z0,…,z{p-1}`, then one line per step; an empty field is
    /// missing.
    Csv,
}

impl DemoFormat {
    /// The format of a file, from its extension (`.json`, `.npy` or `.csv`, in any case).
    ///
    /// # Errors
    /// [`FormatError::UnknownFormat`] for any other extension or none.
    pub fn from_path(path: &Path) -> Result<Self> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        match ext.as_deref() {
            Some("json") => Ok(DemoFormat::Json),
            Some("npy") => Ok(DemoFormat::Npy),
            Some("csv") => Ok(DemoFormat::Csv),
            _ => Err(FormatError::UnknownFormat {
                path: path.to_path_buf(),
            }),
        }
    }

    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            DemoFormat::Json => "json",
            DemoFormat::Npy => "npy",
            DemoFormat::Csv => "csv",
        }
    }
}

/// `"1 step"`, `"3 steps"`.
pub(crate) fn count(n: usize, word: &str) -> String {
    if n == 1 {
        format!("1 {word}")
    } else {
        format!("{n} {word}s")
    }
}

/// Checks the number of steps of a sequence, given that of sequence 0 or the model's
/// `horizon + 1` (`steps`).
pub(crate) fn check_steps(
    found: usize,
    first: Option<usize>,
    steps: Option<usize>,
) -> Result<(), String> {
    if let Some(steps) = steps {
        if found != steps {
            return Err(format!(
                "has {}, the model needs horizon + 1 = {steps}",
                count(found, "step")
            ));
        }
    } else if let Some(first) = first {
        if found != first {
            return Err(format!(
                "has {}, sequence 0 has {first}",
                count(found, "step")
            ));
        }
    }
    Ok(())
}

/// The location `sequence n at step t, feature i`.
pub(crate) fn demo_at(sequence: usize, step: Option<usize>, feature: Option<usize>) -> Location {
    Location::Demo {
        sequence: Some(sequence),
        step,
        feature,
    }
}

/// An error at a CSV line (and column).
pub(crate) fn at_line(
    path: &Path,
    line: u64,
    column: Option<&str>,
    message: impl Into<String>,
) -> FormatError {
    FormatError::invalid(
        path,
        Location::Line {
            line,
            column: column.map(str::to_string),
        },
        message,
    )
}

/// A CSV sequence being read.
struct Current<R> {
    label: String,
    rows: Vec<R>,
    last_line: u64,
}

/// Reads a CSV file of sequences: a header `sequence,step,…` checked by `header` (which
/// gives what `row` needs), then one line per step, the lines of a sequence together and
/// its steps `0, 1, …` in order (`steps` of them with a model, as many as sequence 0's
/// without). `row` parses the fields of a line after `sequence,step`; `empty` is the
/// message for a file without a header.
pub(crate) fn read_csv<H, R>(
    bytes: &[u8],
    path: &Path,
    empty: &str,
    steps: Option<usize>,
    header: impl FnOnce(&[&str]) -> Result<H>,
    mut row: impl FnMut(&H, &csv::StringRecord, u64) -> Result<R>,
) -> Result<(H, Vec<Vec<R>>)> {
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let mut records = reader.records();
    let csv_error = |e: csv::Error| {
        let line = e.position().map_or(0, |p| p.line());
        let message = match e.kind() {
            csv::ErrorKind::Utf8 { err, .. } => format!("not valid UTF-8 ({err})"),
            _ => e.to_string(),
        };
        at_line(path, line, None, message)
    };

    let first = match records.next() {
        Some(r) => r.map_err(csv_error)?,
        None => return Err(at_line(path, 1, None, empty)),
    };
    let names: Vec<&str> = first.iter().collect();
    let head = header(&names)?;
    let width = first.len();

    let mut done: Vec<(String, Vec<R>)> = Vec::new();
    let mut current: Option<Current<R>> = None;
    let finish = |c: Current<R>, done: &mut Vec<(String, Vec<R>)>| -> Result<()> {
        let first = done.first().map(|(_, rows)| rows.len());
        check_steps(c.rows.len(), first, steps).map_err(|m| {
            at_line(
                path,
                c.last_line,
                None,
                format!(
                    "sequence {} ends at step {}: {m}",
                    crate::error::quoted(&c.label),
                    c.rows.len() - 1
                ),
            )
        })?;
        done.push((c.label, c.rows));
        Ok(())
    };

    for record in records {
        let record = record.map_err(csv_error)?;
        let line = record.position().map_or(0, |p| p.line());
        if record.len() != width {
            return Err(at_line(
                path,
                line,
                None,
                format!("has {} fields, the header has {width}", record.len()),
            ));
        }
        let label = &record[0];
        if label.is_empty() {
            return Err(at_line(
                path,
                line,
                Some("sequence"),
                "empty sequence label",
            ));
        }
        let step: usize = record[1].parse().map_err(|_| {
            at_line(
                path,
                line,
                Some("step"),
                format!(
                    "expected a step number (0, 1, ...), found {}",
                    crate::error::quoted(&record[1])
                ),
            )
        })?;
        if current.as_ref().is_none_or(|c| c.label != label) {
            if let Some(c) = current.take() {
                finish(c, &mut done)?;
            }
            if done.iter().any(|(l, _)| l == label) {
                return Err(at_line(
                    path,
                    line,
                    Some("sequence"),
                    format!(
                        "sequence {label:?} continues after other sequences (the lines of a sequence must be together)"
                    ),
                ));
            }
            current = Some(Current {
                label: label.to_string(),
                rows: Vec::new(),
                last_line: line,
            });
        }
        let c = current.as_mut().expect("just set");
        let expected = c.rows.len();
        if step != expected {
            return Err(at_line(
                path,
                line,
                Some("step"),
                format!("sequence {label:?}: expected step {expected}, found {step} (steps must be 0, 1, ... in order)"),
            ));
        }
        if let Some(steps) = steps {
            if step >= steps {
                return Err(at_line(
                    path,
                    line,
                    Some("step"),
                    format!("sequence {label:?} has more than horizon + 1 = {steps} steps"),
                ));
            }
        }
        let r = row(&head, &record, line)?;
        c.rows.push(r);
        c.last_line = line;
    }
    if let Some(c) = current.take() {
        finish(c, &mut done)?;
    }
    Ok((head, done.into_iter().map(|(_, rows)| rows).collect()))
}

/// The location of a JSON parse failure: `sequence n at step t` (`, feature i` with
/// `features`) inside `"sequences"`, the field otherwise.
fn parse_location(path: &[Seg], features: bool) -> Location {
    let index = |i: usize| match path.get(i) {
        Some(Seg::Index(k)) => Some(*k),
        _ => None,
    };
    match path.first() {
        Some(Seg::Key(k)) if k == "sequences" && index(1).is_some() => Location::Demo {
            sequence: index(1),
            step: index(2),
            feature: if features { index(3) } else { None },
        },
        _ => location_of_path(path, &[]),
    }
}

/// Reads a JSON file `{"sequences": [[step_0, …, step_T], …]}` (and an optional
/// `"description"`): every sequence an array of `what` (`steps` of them with a model, as
/// many as sequence 0's without). `prepare` sees all the sequences first and gives what
/// `step` needs; `step` parses the value of sequence `n` at step `t`. With `features`, a
/// parse failure inside a step names the feature too.
pub(crate) fn read_json<C, R>(
    bytes: &[u8],
    path: &Path,
    features: bool,
    what: &str,
    steps: Option<usize>,
    prepare: impl FnOnce(&[Json]) -> C,
    mut step: impl FnMut(&C, usize, usize, &Json) -> Result<R>,
) -> Result<(C, Vec<Vec<R>>)> {
    let root = json::parse(bytes).map_err(|e| FormatError::Json {
        path: path.to_path_buf(),
        location: parse_location(&e.path, features),
        message: e.message,
    })?;
    let obj = Obj::new(&root, "", path)?;
    obj.check_keys(&["sequences", "description"])?;
    let list = obj.required("sequences")?;
    let Json::Array(seqs) = list else {
        return Err(FormatError::invalid(
            path,
            Location::field("sequences"),
            format!("expected an array of sequences, found {}", list.describe()),
        ));
    };
    let context = prepare(seqs);
    let mut out: Vec<Vec<R>> = Vec::with_capacity(seqs.len());
    for (n, s) in seqs.iter().enumerate() {
        let Json::Array(items) = s else {
            return Err(FormatError::invalid(
                path,
                demo_at(n, None, None),
                format!(
                    "expected an array of {what} (one per step), found {}",
                    s.describe()
                ),
            ));
        };
        check_steps(items.len(), out.first().map(Vec::len), steps)
            .map_err(|m| FormatError::invalid(path, demo_at(n, None, None), m))?;
        let seq = items
            .iter()
            .enumerate()
            .map(|(t, v)| step(&context, n, t, v))
            .collect::<Result<Vec<_>>>()?;
        out.push(seq);
    }
    Ok((context, out))
}
