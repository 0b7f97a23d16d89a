//! Parameters that are either the same at every step or given once per step.

use crate::error::{Error, Result, Step};

/// A model parameter that is either the same at every time step or given per step.
///
/// The kind is stated, never guessed from shapes: a per-step parameter with one entry for
/// a horizon of one is still per-step.
///
/// ```
/// use apcd::Steps;
/// let c = Steps::Constant(2.0);
/// assert_eq!(*c.at(7), 2.0);
/// let p = Steps::PerStep(vec![1.0, 2.0, 3.0]);
/// assert_eq!(*p.at(1), 2.0);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub enum Steps<T> {
    /// The same value at every step.
    Constant(T),
    /// One value per step, `values[t]` at step `t`.
    PerStep(Vec<T>),
}

impl<T> Steps<T> {
    /// The value at step `t`.
    ///
    /// # Panics
    /// If the parameter is per step and `t` is out of range (a validated model never is).
    #[inline]
    pub fn at(&self, t: usize) -> &T {
        match self {
            Steps::Constant(v) => v,
            Steps::PerStep(vs) => &vs[t],
        }
    }

    /// Whether the value is the same at every step.
    pub fn is_constant(&self) -> bool {
        matches!(self, Steps::Constant(_))
    }

    /// The entries with their step (`None` for a constant).
    pub fn entries(&self) -> Box<dyn Iterator<Item = (Step, &T)> + '_> {
        match self {
            Steps::Constant(v) => Box::new(std::iter::once((None, v))),
            Steps::PerStep(vs) => Box::new(vs.iter().enumerate().map(|(t, v)| (Some(t), v))),
        }
    }

    /// Maps every entry, keeping the kind.
    pub fn map<U>(&self, mut f: impl FnMut(&T) -> U) -> Steps<U> {
        match self {
            Steps::Constant(v) => Steps::Constant(f(v)),
            Steps::PerStep(vs) => Steps::PerStep(vs.iter().map(f).collect()),
        }
    }

    /// Maps every entry with its step through a fallible function, keeping the kind.
    pub fn try_map<U, E>(
        &self,
        mut f: impl FnMut(Step, &T) -> Result<U, E>,
    ) -> Result<Steps<U>, E> {
        Ok(match self {
            Steps::Constant(v) => Steps::Constant(f(None, v)?),
            Steps::PerStep(vs) => Steps::PerStep(
                vs.iter()
                    .enumerate()
                    .map(|(t, v)| f(Some(t), v))
                    .collect::<Result<_, E>>()?,
            ),
        })
    }

    /// Checks that a per-step parameter has exactly `expected` entries.
    pub fn check_len(&self, what: &str, expected: usize) -> Result<()> {
        match self {
            Steps::PerStep(vs) if vs.len() != expected => Err(Error::StepCount {
                what: what.to_string(),
                expected,
                found: vs.len(),
            }),
            _ => Ok(()),
        }
    }
}

impl<T> From<T> for Steps<T> {
    fn from(v: T) -> Self {
        Steps::Constant(v)
    }
}
