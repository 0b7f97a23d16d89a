//! Library and file errors as Python exceptions.
//!
//! Every error of the `apcd` library and of `apcd-formats` becomes an `apcd.ModelError`
//! (a subclass of `ValueError`) whose message is the one line `apcd` prints after
//! `apcd: error: `, with the attributes `field` (e.g. `"transition.F"`, `"demonstrations"`;
//! `None` if the error is not about one field) and `step` (the time step, or `None`).

use apcd_formats::{FormatError, Location};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeWarning, PyValueError};
use pyo3::prelude::*;

create_exception!(
    apcd,
    ModelError,
    PyValueError,
    "A model, demonstration set, policy or file that apcd rejects.\n\n\
     A ValueError whose message is the one line the `apcd` command prints, with the\n\
     attributes `field` (the model field, e.g. \"transition.F\", \"demonstrations\", or\n\
     None) and `step` (the time step, or None); `sequence` names the demonstration\n\
     where that applies."
);

create_exception!(
    apcd,
    ConvergenceWarning,
    PyRuntimeWarning,
    "A nonlinear APCD whose iteration did not converge (the command line's warning line).\n\n\
     The result is still returned, with `converged` False; pass\n\
     `require_convergence=True` to raise ModelError instead."
);

/// Where an error is: field, step and sequence.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Place {
    /// The field.
    pub field: Option<String>,
    /// The step.
    pub step: Option<usize>,
    /// The demonstration.
    pub sequence: Option<usize>,
}

impl Place {
    /// A field, without step.
    pub fn field(field: impl Into<String>) -> Self {
        Place {
            field: Some(field.into()),
            ..Place::default()
        }
    }
}

/// The lines of a message joined into one, as the command line prints it.
fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// An `apcd.ModelError` with the given message and place.
pub fn model_error(message: &str, place: Place) -> PyErr {
    Python::attach(|py| {
        let err = ModelError::new_err(one_line(message));
        let value = err.value(py);
        // Setting attributes on a fresh exception instance cannot fail in practice; if it
        // did, the exception would still carry its message.
        let _ = value.setattr("field", place.field);
        let _ = value.setattr("step", place.step);
        let _ = value.setattr("sequence", place.sequence);
        err
    })
}

/// The field, step and sequence a library error names.
pub fn library_place(e: &apcd::Error) -> Place {
    use apcd::Error as E;
    let demos = |step: Option<usize>, sequence: Option<usize>| Place {
        field: Some("demonstrations".into()),
        step,
        sequence,
    };
    match e {
        E::Shape { what, step, .. }
        | E::NotFinite { what, step }
        | E::NotSymmetric { what, step, .. }
        | E::NotPositiveDefinite { what, step }
        | E::Overflow { what, step, .. }
        | E::NotPositiveSemidefinite { what, step, .. }
        | E::Invalid { what, step, .. } => Place {
            field: Some(what.clone()),
            step: *step,
            sequence: None,
        },
        E::StepCount { what, .. } | E::ZeroDimension { what } => Place::field(what.clone()),
        E::NoSequences => demos(None, None),
        E::SequenceLength { sequence, .. } => demos(None, Some(*sequence)),
        E::FeatureWidth { sequence, step, .. } | E::FeatureNotFinite { sequence, step, .. } => {
            demos(Some(*step), Some(*sequence))
        }
        E::DemonstrationMismatch { .. } => demos(None, None),
        E::SimulationNotFinite { step, .. } => Place {
            field: Some("simulation".into()),
            step: Some(*step),
            sequence: None,
        },
        E::NeuroticBreakdown { step, .. } => Place {
            field: Some("risk".into()),
            step: Some(*step),
            sequence: None,
        },
        _ => Place::default(),
    }
}

/// A library error as `apcd.ModelError`.
pub fn library_error(e: apcd::Error) -> PyErr {
    model_error(&e.to_string(), library_place(&e))
}

/// A file error as `apcd.ModelError` (the message names the file, as on the command line).
pub fn format_error(e: FormatError) -> PyErr {
    let place = match &e {
        FormatError::Json { location, .. } | FormatError::Invalid { location, .. } => {
            match location {
                Location::Field { field, step, .. } => Place {
                    field: Some(field.clone()),
                    step: *step,
                    sequence: None,
                },
                Location::Demo { sequence, step, .. } => Place {
                    field: Some("demonstrations".into()),
                    step: *step,
                    sequence: *sequence,
                },
                _ => Place::default(),
            }
        }
        FormatError::Model { source, .. } | FormatError::Demonstrations { source, .. } => {
            library_place(source)
        }
        FormatError::NonFinitePolicy { field, step, .. } => Place {
            field: Some((*field).to_string()),
            step: Some(*step),
            sequence: None,
        },
        FormatError::UnsupportedKind { .. } => Place::field("kind"),
        _ => Place::default(),
    };
    model_error(&e.to_string(), place)
}

/// The Python type name of `obj` as the user would write it, for `TypeError` messages:
/// `apcd.DiscreteModel` for the package's classes (so that "expected apcd.X, found
/// apcd.Y" compares like with like), `str`, `numpy.ndarray` for others.
pub fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .fully_qualified_name()
        .map(|n| n.to_string())
        .unwrap_or_default()
}

/// `Result<T, apcd::Error>` → `PyResult<T>`.
pub trait LibResult<T> {
    /// Converts the error into `apcd.ModelError`.
    fn py(self) -> PyResult<T>;
}

impl<T> LibResult<T> for apcd::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(library_error)
    }
}

impl<T> LibResult<T> for apcd_formats::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(format_error)
    }
}
