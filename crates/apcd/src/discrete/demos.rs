//! Demonstrations of feature symbols with missing steps.

use crate::demos::Demonstrations;
use crate::error::{Error, Result};

/// Marks a missing step in the flat storage.
const MISSING: u32 = u32::MAX;

/// `N` sequences of feature symbols `Z^n = (z^n_0 .. z^n_T)`, `z^n_t ∈ {0, …, |Z|−1}`, a step
/// possibly missing.
///
/// The symbol counterpart of [`Demonstrations`] (which holds real-valued feature rows),
/// with the same rules: a missing step is marginalised out and contributes nothing to
/// `l(z|ξ)`; every sequence has the same number of steps `T + 1`; there is at least one
/// sequence. [`SymbolDemonstrations::from_demonstrations`] and
/// [`SymbolDemonstrations::to_demonstrations`] convert to and from one-feature
/// [`Demonstrations`] holding the symbols as numbers.
///
/// ```
/// use apcd::discrete::SymbolDemonstrations;
/// // Two sequences of four steps over 3 symbols; the second misses step 2.
/// let demos = SymbolDemonstrations::new(3, vec![
///     vec![Some(0), Some(1), Some(2), Some(2)],
///     vec![Some(0), Some(0), None, Some(1)],
/// ])?;
/// assert_eq!((demos.len(), demos.steps(), demos.feature_dim()), (2, 4, 3));
/// assert_eq!(demos.get(1, 2), None);
/// assert_eq!(demos.get(0, 1), Some(1));
/// assert_eq!(
///     SymbolDemonstrations::new(3, vec![vec![Some(3)]]).unwrap_err().to_string(),
///     "demonstrations: sequence 0 at step 0: symbol 3 is out of range (3 feature symbols: 0..=2)"
/// );
/// # Ok::<(), apcd::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SymbolDemonstrations {
    features: usize,
    steps: usize,
    sequences: usize,
    /// `symbols[n·steps + t]`, [`MISSING`] where missing.
    symbols: Vec<u32>,
}

impl SymbolDemonstrations {
    /// Builds demonstrations from sequences of optional symbols over `features` symbols:
    /// `sequences[n][t]` is `z^n_t`, `None` where missing.
    ///
    /// # Errors
    /// No sequences ([`Error::NoSequences`]); no symbols ([`Error::ZeroDimension`]);
    /// sequences of different lengths or of no step ([`Error::SequenceLength`]); a symbol
    /// `≥ features` ([`Error::Invalid`] naming the sequence and the step).
    pub fn new(features: usize, sequences: Vec<Vec<Option<usize>>>) -> Result<Self> {
        let steps = sequences.first().ok_or(Error::NoSequences)?.len();
        if features == 0 {
            return Err(Error::ZeroDimension {
                what: "features".into(),
            });
        }
        if features >= MISSING as usize {
            return Err(Error::Invalid {
                what: "features".into(),
                step: None,
                message: format!("at most {} feature symbols are supported", MISSING - 1),
            });
        }
        let mut symbols = Vec::with_capacity(sequences.len() * steps);
        for (n, seq) in sequences.iter().enumerate() {
            crate::demos::check_length(n, seq.len(), steps)?;
            for (t, z) in seq.iter().enumerate() {
                symbols.push(match *z {
                    None => MISSING,
                    Some(z) if z < features => z as u32,
                    Some(z) => return Err(out_of_range(n, t, z, features)),
                });
            }
        }
        Ok(Self {
            features,
            steps,
            sequences: sequences.len(),
            symbols,
        })
    }

    /// The symbols of one-feature [`Demonstrations`]: every observed entry must be an
    /// integer in `0..features`.
    ///
    /// # Errors
    /// Demonstrations with more than one feature ([`Error::DemonstrationMismatch`]); an
    /// entry that is not an integer or out of range ([`Error::Invalid`]).
    pub fn from_demonstrations(demos: &Demonstrations, features: usize) -> Result<Self> {
        if demos.feature_dim() != 1 {
            return Err(Error::DemonstrationMismatch {
                what: "feature dimension".into(),
                expected: 1,
                found: demos.feature_dim(),
            });
        }
        let sequences = (0..demos.len())
            .map(|n| {
                (0..demos.steps())
                    .map(|t| match demos.get(n, t, 0) {
                        None => Ok(None),
                        Some(v) if v >= 0.0 && v.fract() == 0.0 && v < features as f64 => {
                            Ok(Some(v as usize))
                        }
                        Some(v) if v >= 0.0 && v.fract() == 0.0 => {
                            Err(out_of_range(n, t, v as usize, features))
                        }
                        Some(v) => Err(Error::Invalid {
                            what: format!("demonstrations: sequence {n}"),
                            step: Some(t),
                            message: format!(
                                "{v} is not a symbol (an integer 0..={})",
                                features - 1
                            ),
                        }),
                    })
                    .collect::<Result<Vec<_>>>()
            })
            .collect::<Result<Vec<_>>>()?;
        Self::new(features, sequences)
    }

    /// The symbols as one-feature [`Demonstrations`] (missing steps missing).
    pub fn to_demonstrations(&self) -> Demonstrations {
        let rows = (0..self.sequences)
            .map(|n| {
                (0..self.steps)
                    .map(|t| vec![self.get(n, t).map(|z| z as f64)])
                    .collect()
            })
            .collect();
        Demonstrations::new(1, rows).expect("valid demonstrations")
    }

    /// `N`, the number of sequences.
    pub fn len(&self) -> usize {
        self.sequences
    }

    /// Always `false`: demonstrations hold at least one sequence.
    pub fn is_empty(&self) -> bool {
        self.sequences == 0
    }

    /// `T + 1`, the number of steps of every sequence.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// `|Z|`, the number of feature symbols.
    pub fn feature_dim(&self) -> usize {
        self.features
    }

    /// `z^n_t`, `None` where missing.
    pub fn get(&self, n: usize, t: usize) -> Option<usize> {
        match self.symbols[n * self.steps + t] {
            MISSING => None,
            z => Some(z as usize),
        }
    }

    /// The number of observed (not missing) steps over every sequence (0 when everything
    /// is missing: then the demonstrations carry no information and an APCD is the prior).
    pub fn observed_entries(&self) -> usize {
        self.symbols.iter().filter(|&&z| z != MISSING).count()
    }

    /// The sequence `Z^n`.
    pub fn sequence(&self, n: usize) -> Vec<Option<usize>> {
        (0..self.steps).map(|t| self.get(n, t)).collect()
    }

    /// All sequences, `to_sequences()[n][t] = z^n_t` (the inverse of
    /// [`SymbolDemonstrations::new`]).
    pub fn to_sequences(&self) -> Vec<Vec<Option<usize>>> {
        (0..self.sequences).map(|n| self.sequence(n)).collect()
    }

    /// The sub-collection of the given sequences, in the given order.
    ///
    /// # Errors
    /// [`Error::NoSequences`] for an empty selection.
    ///
    /// # Panics
    /// If an index is out of range.
    pub fn select(&self, which: &[usize]) -> Result<Self> {
        Self::new(
            self.features,
            which.iter().map(|&n| self.sequence(n)).collect(),
        )
    }

    /// Checks that the demonstrations fit a model with `features` symbols and
    /// `horizon + 1` steps.
    ///
    /// # Errors
    /// [`Error::DemonstrationMismatch`].
    pub fn check_fits(&self, features: usize, horizon: usize) -> Result<()> {
        crate::demos::check_fit(
            "number of feature symbols",
            features,
            self.features,
            horizon,
            self.steps,
        )
    }
}

fn out_of_range(n: usize, t: usize, z: usize, features: usize) -> Error {
    Error::Invalid {
        what: format!("demonstrations: sequence {n}"),
        step: Some(t),
        message: format!(
            "symbol {z} is out of range ({features} feature symbols: 0..={})",
            features - 1
        ),
    }
}
