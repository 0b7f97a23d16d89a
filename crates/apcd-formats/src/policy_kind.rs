//! What a policy file that a strict reader refused is: of another kind (a discrete policy
//! given for a linear-Gaussian model, a nonlinear model's policy for a discrete one), or of
//! one method with the layout of the other. A reader that fails asks [`diagnose`] for one
//! line saying so, instead of serde's "unknown field `kind`".
//!
//! The file is read a second time, only after a failure, by a deserializer that keeps no
//! values (`IgnoredAny`): which fields are there, not what they hold.

use std::path::Path;

use serde::de::IgnoredAny;
use serde::Deserialize;

use crate::error::{FormatError, Location};

/// The kind of model the reader reads policies for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Reader {
    /// [`crate::linear`]: the policy file of a linear-Gaussian model.
    LinearGaussian,
    /// [`crate::nonlinear`]: a linear-Gaussian policy file, possibly with the nonlinear
    /// extras (`iterations`, `nominal_state`, …).
    Nonlinear,
    /// [`crate::discrete`].
    Discrete,
}

/// What the message says after the file's kind: why the file does not fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Context {
    /// Read for a model of the reader's kind: "the model is linear-Gaussian".
    Model,
    /// Read by itself: "expected a linear-Gaussian policy file".
    File,
}

/// The fields of a policy file that tell its kind and layout, at any level where a
/// policy file of some kind has them.
#[derive(Deserialize)]
struct Top {
    method: Option<serde_json::Value>,
    kind: Option<serde_json::Value>,
    horizon: Option<IgnoredAny>,
    iterations: Option<IgnoredAny>,
    converged: Option<IgnoredAny>,
    steps: Option<Vec<StepKeys>>,
    components: Option<Vec<ComponentKeys>>,
}

/// The fields of a vanilla component that tell a nonlinear model's file.
#[derive(Deserialize)]
struct ComponentKeys {
    iterations: Option<IgnoredAny>,
    converged: Option<IgnoredAny>,
    steps: Option<Vec<StepKeys>>,
}

/// The fields of a step that tell a nonlinear model's file.
#[derive(Deserialize)]
struct StepKeys {
    nominal_state: Option<IgnoredAny>,
    nominal_action: Option<IgnoredAny>,
}

/// The kind of policy file the fields show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FileKind {
    /// `"kind": "discrete"`.
    Discrete,
    /// A linear-Gaussian file with a nonlinear model's extras; the field that shows it.
    Nonlinear(&'static str),
    /// `"horizon"` and no `"kind"`.
    LinearGaussian,
}

impl Top {
    /// The first nonlinear extra the file has (top level, components, steps).
    fn nonlinear_field(&self) -> Option<&'static str> {
        let step = |s: &StepKeys| {
            if s.nominal_state.is_some() {
                Some("nominal_state")
            } else if s.nominal_action.is_some() {
                Some("nominal_action")
            } else {
                None
            }
        };
        let run = |iterations: &Option<IgnoredAny>, converged: &Option<IgnoredAny>| {
            if iterations.is_some() {
                Some("iterations")
            } else if converged.is_some() {
                Some("converged")
            } else {
                None
            }
        };
        let steps = |s: &Option<Vec<StepKeys>>| s.iter().flatten().find_map(step);
        run(&self.iterations, &self.converged)
            .or_else(|| {
                self.components
                    .iter()
                    .flatten()
                    .find_map(|c| run(&c.iterations, &c.converged))
            })
            .or_else(|| steps(&self.steps))
            .or_else(|| {
                self.components
                    .iter()
                    .flatten()
                    .find_map(|c| steps(&c.steps))
            })
    }
}

/// A noun phrase for a kind of model.
fn model_name(reader: Reader) -> &'static str {
    match reader {
        Reader::LinearGaussian => "linear-Gaussian",
        Reader::Nonlinear => "nonlinear",
        Reader::Discrete => "discrete",
    }
}

/// "a discrete policy file (\"kind\": \"discrete\")" and the like.
fn describe(kind: FileKind) -> String {
    match kind {
        FileKind::Discrete => "a discrete policy file (\"kind\": \"discrete\")".into(),
        FileKind::Nonlinear(field) => {
            format!("a nonlinear model's policy file (it has \"{field}\")")
        }
        FileKind::LinearGaussian => "a linear-Gaussian policy file (it has \"horizon\")".into(),
    }
}

/// Whether `reader` reads files of `kind` (a nonlinear model reads linear-Gaussian files
/// too).
fn accepts(reader: Reader, kind: FileKind) -> bool {
    matches!(
        (reader, kind),
        (Reader::LinearGaussian, FileKind::LinearGaussian)
            | (
                Reader::Nonlinear,
                FileKind::LinearGaussian | FileKind::Nonlinear(_)
            )
            | (Reader::Discrete, FileKind::Discrete)
    )
}

/// The kind of policy file `top` is, `None` if its fields do not tell.
fn kind_of(top: &Top, kind: Option<&str>) -> Option<FileKind> {
    if kind == Some(crate::model::KIND_DISCRETE) {
        return Some(FileKind::Discrete);
    }
    if top.kind.is_some() {
        return None;
    }
    if let Some(field) = top.nonlinear_field() {
        return Some(FileKind::Nonlinear(field));
    }
    top.horizon.is_some().then_some(FileKind::LinearGaussian)
}

/// The mismatch between a file's `"method"` and its layout, for a file of the reader's
/// kind: a linear-Gaussian natural file has `"steps"`, a vanilla one `"components"`; a
/// discrete natural file has `"steps"`, a vanilla one `"steps"` and `"components"`.
fn method_mismatch(reader: Reader, top: &Top, method: &str) -> Option<String> {
    let (steps, components) = (top.steps.is_some(), top.components.is_some());
    let layout = match (reader, method) {
        (Reader::Discrete, "natural") if components => "a vanilla policy file (\"components\")",
        (Reader::Discrete, "vanilla") if steps && !components => {
            "a natural policy file (no \"components\")"
        }
        (_, "natural") if components && !steps && reader != Reader::Discrete => {
            "a vanilla policy file (\"components\", no \"steps\")"
        }
        (_, "vanilla") if steps && !components && reader != Reader::Discrete => {
            "a natural policy file (\"steps\", no \"components\")"
        }
        _ => return None,
    };
    Some(format!("\"{method}\", but the layout of {layout}"))
}

/// One line saying what the policy file in `bytes` is, if it is of another kind than
/// `reader` reads or its method disagrees with its layout; `None` if the fields do not
/// tell (the strict reader's own error then stands).
pub(crate) fn diagnose(
    bytes: &[u8],
    path: &Path,
    reader: Reader,
    context: Context,
) -> Option<FormatError> {
    let bytes = crate::io::without_bom(bytes);
    let top: Top = serde_json::from_slice(bytes).ok()?;
    diagnose_top(top, path, reader, context)
}

/// [`diagnose`] of a file read from `r` (its byte-order mark skipped), streamed.
pub(crate) fn diagnose_reader(
    r: impl std::io::Read,
    path: &Path,
    reader: Reader,
    context: Context,
) -> Option<FormatError> {
    let top: Top = serde_json::from_reader(r).ok()?;
    diagnose_top(top, path, reader, context)
}

/// [`diagnose`] of the fields read.
fn diagnose_top(top: Top, path: &Path, reader: Reader, context: Context) -> Option<FormatError> {
    fn text(v: &Option<serde_json::Value>) -> Option<&str> {
        v.as_ref().and_then(serde_json::Value::as_str)
    }
    let (method, kind) = (text(&top.method), text(&top.kind));
    let file_kind = kind_of(&top, kind);
    if let Some(k) = file_kind.filter(|&k| !accepts(reader, k)) {
        let why = match context {
            Context::Model => format!("the model is {}", model_name(reader)),
            Context::File => format!("expected a {} policy file", model_name(reader)),
        };
        return Some(FormatError::invalid(
            path,
            Location::File,
            format!("{}; {why}", describe(k)),
        ));
    }
    let message = method_mismatch(reader, &top, method?)?;
    Some(FormatError::invalid(
        path,
        Location::field("method"),
        message,
    ))
}
