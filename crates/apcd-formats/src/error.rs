//! The error type of the formats layer.
//!
//! Every error names the file it is about and, where it applies, *where* in the file: a
//! model field and step (`transition.F at step 3`), a demonstration entry (`sequence 1 at
//! step 7, feature 0`) or a CSV line (`line 12, column z1`). Errors of the `apcd` library
//! (validation of a model or of demonstrations) are wrapped with the file name.

use std::fmt;
use std::io;
use std::path::{Path, PathBuf};

/// Where in a file an error is.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum Location {
    /// A JSON field such as `transition.F`, with the step of a per-step field and an
    /// optional detail inside the value (`row 2`, `row 0, column 1`, `entry 3`).
    Field {
        /// The dotted field name, e.g. `"transition.F"`.
        field: String,
        /// The step of a per-step field (`{"per_step": [...]}`).
        step: Option<usize>,
        /// Where inside the value, e.g. `"row 0, column 1"`.
        detail: Option<String>,
    },
    /// An entry of a set of demonstrations (0-based sequence, step and feature).
    Demo {
        /// The sequence.
        sequence: Option<usize>,
        /// The step.
        step: Option<usize>,
        /// The feature entry.
        feature: Option<usize>,
    },
    /// A line (1-based) of a text file, and optionally a named column of it.
    Line {
        /// The line number.
        line: u64,
        /// The column's header name.
        column: Option<String>,
    },
    /// The file as a whole (its structure or its shape).
    File,
}

impl Location {
    /// A field location without step or detail.
    pub fn field(field: impl Into<String>) -> Self {
        Location::Field {
            field: field.into(),
            step: None,
            detail: None,
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Field {
                field,
                step,
                detail,
            } => {
                f.write_str(&field_name(field))?;
                if let Some(t) = step {
                    write!(f, " at step {t}")?;
                }
                if let Some(d) = detail {
                    write!(f, ", {d}")?;
                }
                Ok(())
            }
            Location::Demo {
                sequence,
                step,
                feature,
            } => {
                let mut parts = Vec::new();
                if let Some(n) = sequence {
                    parts.push(format!("sequence {n}"));
                }
                if let Some(t) = step {
                    parts.push(format!("at step {t}"));
                }
                let mut s = parts.join(" ");
                if let Some(i) = feature {
                    if !s.is_empty() {
                        s.push_str(", ");
                    }
                    s.push_str(&format!("feature {i}"));
                }
                if s.is_empty() {
                    s.push_str("demonstrations");
                }
                f.write_str(&s)
            }
            Location::Line { line, column } => {
                write!(f, "line {line}")?;
                if let Some(c) = column {
                    write!(f, ", column {c}")?;
                }
                Ok(())
            }
            Location::File => f.write_str("file"),
        }
    }
}

/// Writes `"<location>: "`, or nothing for [`Location::File`].
struct Prefix<'a>(&'a Location);

impl fmt::Display for Prefix<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Location::File => Ok(()),
            l => write!(f, "{l}: "),
        }
    }
}

/// Errors reading or writing model, demonstration and policy files.
///
/// The `Display` form is one line that starts with the file name, e.g.
/// `model.json: transition.F at step 3: expected 4x6, found 4x5`.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FormatError {
    /// The file could not be read.
    #[error("{}: cannot read: {source}", .path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: io::Error,
    },
    /// The file could not be written.
    #[error("{}: cannot write: {source}", .path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: io::Error,
    },
    /// The file is not valid JSON (including numbers too large for a 64-bit float, which
    /// JSON has no other way to spell).
    #[error("{}: {}invalid JSON: {}", .path.display(), Prefix(.location), Clean(.message))]
    Json {
        /// The file.
        path: PathBuf,
        /// The innermost field or entry the parser was reading.
        location: Location,
        /// The parser's message, with line and column.
        message: String,
    },
    /// A value of the wrong type, shape or range, a missing or unknown field, a ragged
    /// matrix, a CSV line that does not fit the header, …
    #[error("{}: {}{}", .path.display(), Prefix(.location), Clean(.message))]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Where in the file.
        location: Location,
        /// What is wrong.
        message: String,
    },
    /// The model in the file was rejected by the `apcd` library (wrong shape or step
    /// count, a covariance that is not positive (semi)definite, …); the library's message
    /// names the field and the step.
    #[error("{}: {source}", .path.display())]
    Model {
        /// The file.
        path: PathBuf,
        /// The library's error.
        source: apcd::Error,
    },
    /// The demonstrations in the file were rejected by the `apcd` library.
    #[error("{}: {source}", .path.display())]
    Demonstrations {
        /// The file.
        path: PathBuf,
        /// The library's error.
        source: apcd::Error,
    },
    /// A model file of a kind this version cannot read yet.
    #[error("{}: kind: \"{kind}\" models are not supported yet", .path.display())]
    UnsupportedKind {
        /// The file.
        path: PathBuf,
        /// The `"kind"` given.
        kind: String,
    },
    /// A demonstration file whose extension is not `.json`, `.npy` or `.csv`.
    #[error(
        "{}: unknown demonstration format {} (expected a .json, .npy or .csv file)",
        .path.display(),
        describe_extension(.path)
    )]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// A learned policy holds a NaN or an infinity, so it cannot be written as JSON.
    #[error("learned policy: {field} at step {step}{}: not a finite number", component_suffix(*.component))]
    NonFinitePolicy {
        /// The policy field, e.g. `"cov"`.
        field: &'static str,
        /// The vanilla component, if any.
        component: Option<usize>,
        /// The step.
        step: usize,
    },
}

fn describe_extension(path: &Path) -> String {
    match path.extension() {
        Some(e) => format!("'.{}'", e.to_string_lossy()),
        None => "(no extension)".to_string(),
    }
}

fn component_suffix(c: Option<usize>) -> String {
    c.map(|c| format!(" of component {c}")).unwrap_or_default()
}

impl FormatError {
    /// The file the error is about (`None` for [`FormatError::NonFinitePolicy`]).
    pub fn path(&self) -> Option<&Path> {
        match self {
            FormatError::Read { path, .. }
            | FormatError::Write { path, .. }
            | FormatError::Json { path, .. }
            | FormatError::Invalid { path, .. }
            | FormatError::Model { path, .. }
            | FormatError::Demonstrations { path, .. }
            | FormatError::UnsupportedKind { path, .. }
            | FormatError::UnknownFormat { path } => Some(path),
            FormatError::NonFinitePolicy { .. } => None,
        }
    }

    pub(crate) fn invalid(path: &Path, location: Location, message: impl Into<String>) -> Self {
        FormatError::Invalid {
            path: path.to_path_buf(),
            location,
            message: message.into(),
        }
    }
}

/// The result type of this crate.
pub type Result<T, E = FormatError> = std::result::Result<T, E>;

/// A message as one line of bounded length: control characters (a newline inside a JSON
/// string that the parser quotes back) are escaped, and the text is cut after 300 characters.
struct Clean<'a>(&'a str);

impl fmt::Display for Clean<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const MAX: usize = 300;
        for (i, c) in self.0.chars().enumerate() {
            if i == MAX {
                return f.write_str("…");
            }
            if c.is_control() {
                write!(f, "{}", c.escape_default())?;
            } else {
                write!(f, "{c}")?;
            }
        }
        Ok(())
    }
}

/// A field name for a message: names come from the file's keys, so control characters are
/// escaped and a long name is cut (a key may be anything).
fn field_name(field: &str) -> String {
    if field.len() <= 80 && !field.chars().any(char::is_control) {
        return field.to_string();
    }
    let escaped: String = field.chars().flat_map(char::escape_default).collect();
    let mut cut: String = escaped.chars().take(80).collect();
    if cut.len() < escaped.len() {
        cut.push('…');
    }
    cut
}

/// Text from the input quoted for an error message, escaped and cut to 40 characters, so
/// that a message stays one short line whatever the file holds (`"1,9,0.019…"`).
pub(crate) fn quoted(text: &str) -> String {
    const MAX: usize = 40;
    let mut chars = text.chars();
    let head: String = chars.by_ref().take(MAX).collect();
    if chars.next().is_some() {
        format!("{:?}…", head)
    } else {
        format!("{head:?}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locations_render() {
        let l = Location::Field {
            field: "transition.F".into(),
            step: Some(3),
            detail: Some("row 1".into()),
        };
        assert_eq!(l.to_string(), "transition.F at step 3, row 1");
        let l = Location::Demo {
            sequence: Some(1),
            step: Some(7),
            feature: Some(0),
        };
        assert_eq!(l.to_string(), "sequence 1 at step 7, feature 0");
        let l = Location::Demo {
            sequence: Some(2),
            step: None,
            feature: None,
        };
        assert_eq!(l.to_string(), "sequence 2");
        let l = Location::Line {
            line: 4,
            column: Some("z1".into()),
        };
        assert_eq!(l.to_string(), "line 4, column z1");
    }

    #[test]
    fn errors_name_the_file() {
        let e = FormatError::invalid(
            Path::new("m.json"),
            Location::field("horizon"),
            "missing required field",
        );
        assert_eq!(e.to_string(), "m.json: horizon: missing required field");
        let e = FormatError::invalid(Path::new("d.npy"), Location::File, "bad shape");
        assert_eq!(e.to_string(), "d.npy: bad shape");
        let e = FormatError::UnknownFormat {
            path: "d.txt".into(),
        };
        assert_eq!(
            e.to_string(),
            "d.txt: unknown demonstration format '.txt' (expected a .json, .npy or .csv file)"
        );
    }
}
