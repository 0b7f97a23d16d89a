//! The library's error type.
//!
//! Every variant names *what* went wrong (a model field such as `"emission.R"`, or a
//! demonstration) and, where it applies, the time *step*, so that a message can be traced
//! back to the offending entry of a model file.

use std::fmt;

/// A time step of a per-step parameter, or `None` for a parameter that is the same at
/// every step.
pub type Step = Option<usize>;

/// Writes `" at step t"` for `Some(t)` and nothing for `None`.
pub(crate) struct AtStep(pub Step);

impl fmt::Display for AtStep {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(t) => write!(f, " at step {t}"),
            None => Ok(()),
        }
    }
}

/// Writes a number for a message: positional where that is short (`0.9`, `1.1`, `250`),
/// scientific otherwise (`1e308`, `-1e-12`), in each case the shortest digits that read
/// back to the same `f64`.
pub(crate) struct Num(pub f64);

impl fmt::Display for Num {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let x = self.0;
        let a = x.abs();
        if x == 0.0 || !x.is_finite() || (1e-4..1e6).contains(&a) {
            write!(f, "{x}")
        } else {
            write!(f, "{x:e}")
        }
    }
}

#[cfg(test)]
mod num_tests {
    use super::Num;

    #[test]
    fn numbers_in_messages_are_short_and_exact() {
        for (x, s) in [
            (0.9, "0.9"),
            (1.1, "1.1"),
            (250.0, "250"),
            (0.0, "0"),
            (1e308, "1e308"),
            (-1e-12, "-1e-12"),
            (1.0000000001e300, "1.0000000001e300"),
            (f64::NAN, "NaN"),
            (f64::NEG_INFINITY, "-inf"),
            (123456.0, "123456"),
            (1234567.0, "1.234567e6"),
        ] {
            assert_eq!(Num(x).to_string(), s);
            if x.is_finite() {
                assert_eq!(s.parse::<f64>().unwrap(), x);
            }
        }
    }
}

/// Errors returned when a model or data set is built, or when a recursion fails.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A matrix or vector has the wrong shape.
    #[error("{what}{}: expected {expected_rows}x{expected_cols}, found {rows}x{cols}", AtStep(*step))]
    Shape {
        /// The field, e.g. `"transition.F"`.
        what: String,
        /// The step of a per-step field.
        step: Step,
        /// Expected number of rows.
        expected_rows: usize,
        /// Expected number of columns.
        expected_cols: usize,
        /// Number of rows found.
        rows: usize,
        /// Number of columns found.
        cols: usize,
    },
    /// A per-step field has the wrong number of entries.
    #[error("{what}: expected {expected} per-step entries, found {found}")]
    StepCount {
        /// The field.
        what: String,
        /// The number of entries required (`T` for the transition, `T+1` otherwise).
        expected: usize,
        /// The number given.
        found: usize,
    },
    /// A simulated closed loop whose state, action or feature stopped being finite.
    #[error(
        "simulation: run {run} at step {step}: the {what} is not finite (the closed loop diverged)"
    )]
    SimulationNotFinite {
        /// `"state"`, `"action"` or `"feature"`.
        what: String,
        /// The run (0-based).
        run: usize,
        /// The step.
        step: usize,
    },
    /// A NaN or infinite number where a finite one is required.
    #[error("{what}{}: contains a non-finite number", AtStep(*step))]
    NotFinite {
        /// The field.
        what: String,
        /// The step.
        step: Step,
    },
    /// A covariance that is not symmetric.
    #[error("{what}{}: not symmetric (largest asymmetry {asymmetry:.3e})", AtStep(*step))]
    NotSymmetric {
        /// The field.
        what: String,
        /// The step.
        step: Step,
        /// `max |A_ij - A_ji|`.
        asymmetry: f64,
    },
    /// A matrix that must be positive definite is not.
    #[error("{what}{}: not positive definite", AtStep(*step))]
    NotPositiveDefinite {
        /// The field or the quantity inside a recursion.
        what: String,
        /// The step.
        step: Step,
    },
    /// A covariance that must be positive semidefinite has a negative eigenvalue.
    #[error(
        "{what}{}: not positive semidefinite (smallest eigenvalue {min_eigenvalue:.3e})",
        AtStep(*step)
    )]
    NotPositiveSemidefinite {
        /// The field.
        what: String,
        /// The step.
        step: Step,
        /// The smallest eigenvalue found.
        min_eigenvalue: f64,
    },
    /// A set of demonstrations with no sequence in it.
    #[error("demonstrations: no sequences")]
    NoSequences,
    /// A model dimension or horizon that is zero.
    #[error("{what}: must be at least 1")]
    ZeroDimension {
        /// The dimension, e.g. `"state_dim"`.
        what: String,
    },
    /// A demonstration whose length does not match the others' (or the model's
    /// `horizon + 1`).
    #[error("demonstrations: sequence {sequence} has {found} steps, expected {expected}")]
    SequenceLength {
        /// The sequence (0-based).
        sequence: usize,
        /// `T + 1`.
        expected: usize,
        /// The number of steps given.
        found: usize,
    },
    /// A demonstration row whose width does not match the feature dimension.
    #[error("demonstrations: sequence {sequence} at step {step} has {found} features, expected {expected}")]
    FeatureWidth {
        /// The sequence (0-based).
        sequence: usize,
        /// The step.
        step: usize,
        /// The model's feature dimension.
        expected: usize,
        /// The width given.
        found: usize,
    },
    /// A non-finite feature value (missing entries are `None`, not NaN).
    #[error(
        "demonstrations: sequence {sequence} at step {step}, feature {entry}: not a finite number"
    )]
    FeatureNotFinite {
        /// The sequence (0-based).
        sequence: usize,
        /// The step.
        step: usize,
        /// The feature entry.
        entry: usize,
    },
    /// Demonstrations built for other dimensions than the model's.
    #[error("demonstrations: {what} is {found}, the model has {expected}")]
    DemonstrationMismatch {
        /// `"feature dimension"` or `"number of steps"`.
        what: String,
        /// The model's value.
        expected: usize,
        /// The demonstrations' value.
        found: usize,
    },
    /// A value that must be a probability or a valid index is not.
    #[error("{what}{}: {message}", AtStep(*step))]
    Invalid {
        /// The field.
        what: String,
        /// The step.
        step: Step,
        /// What is wrong.
        message: String,
    },
    /// A quantity of a recursion left the range of double precision (an entry beyond
    /// `±1.8e308`, or the NaN an infinity makes): the model's scales are too far apart, not
    /// a matrix that is "not positive definite". `cause` names the model field of the most
    /// extreme scale, once the error has passed the entry point that knows the model.
    #[error("{what}{}: overflows double precision{}", AtStep(*step), Cause(cause))]
    Overflow {
        /// The quantity inside the recursion, e.g. `"policy precision S⁻¹ + Quu"`.
        what: String,
        /// The step.
        step: Step,
        /// E.g. `"transition.F has entries of 1e150"`.
        cause: Option<String>,
    },
    /// The risk-sensitive (LQER) recursion broke down ("neurotic breakdown", docs/derivation.md §4):
    /// `N = I − λ W_t P_{t+1}` has an eigenvalue `≤ 0` at `step`, so `E[exp(λ/2 · J)]` is
    /// infinite for every policy; a smaller risk parameter `λ` is needed.
    #[error(
        "neurotic breakdown at step {step}: N = I − λ W P has eigenvalue {min_eigenvalue:.3e} ≤ 0 (risk parameter too large)"
    )]
    NeuroticBreakdown {
        /// The step `t` whose gain `L_t` could not be computed.
        step: usize,
        /// The smallest eigenvalue of `N`.
        min_eigenvalue: f64,
    },
}

/// Writes `" (cause)"` for `Some(cause)`.
struct Cause<'a>(&'a Option<String>);

impl fmt::Display for Cause<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(c) => write!(f, " ({c})"),
            None => Ok(()),
        }
    }
}

impl Error {
    pub(crate) fn not_pd(what: impl Into<String>, step: Step) -> Self {
        Error::NotPositiveDefinite {
            what: what.into(),
            step,
        }
    }

    /// The error for a matrix whose factorisation failed: [`Error::Overflow`] if an entry
    /// is not finite (the inputs were finite, so a number overflowed on the way) or beyond
    /// `√f64::MAX ≈ 1.3e154`, where the products of a factorisation overflow or round away
    /// everything smaller; else [`Error::NotPositiveDefinite`].
    pub(crate) fn not_pd_or_overflow<'a>(
        what: impl Into<String>,
        step: Step,
        entries: impl IntoIterator<Item = &'a f64>,
    ) -> Self {
        let sqrt_max = f64::MAX.sqrt();
        if entries.into_iter().all(|v| v.abs() <= sqrt_max) {
            Self::not_pd(what, step)
        } else {
            Error::Overflow {
                what: what.into(),
                step,
                cause: None,
            }
        }
    }

    /// An [`Error::Overflow`] without a cause gets `cause()` (the entry point that knows
    /// the model names its most extreme field); any other error is returned as it is.
    pub(crate) fn with_overflow_cause(self, cause: impl FnOnce() -> String) -> Self {
        match self {
            Error::Overflow {
                what,
                step,
                cause: None,
            } => Error::Overflow {
                what,
                step,
                cause: Some(cause()),
            },
            e => e,
        }
    }
}

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
