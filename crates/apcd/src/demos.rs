//! Feature-only demonstrations with missing entries (docs/derivation.md §1).

use std::borrow::Cow;
use std::collections::HashMap;

use crate::error::{Error, Result};

/// `N` feature sequences `Z^n = (z^n_0 .. z^n_T)`, each entry possibly missing.
///
/// A missing entry is marginalised out: it contributes nothing to `l(z|ξ)`; a step whose
/// entries are all missing contributes nothing at all. Internally every step carries the
/// set of its observed entries (interned, so sequences sharing a pattern share its
/// factorisations).
///
/// ```
/// use apcd::Demonstrations;
/// // Two sequences of three steps with two features; the second misses a step and an entry.
/// let demos = Demonstrations::new(2, vec![
///     vec![vec![Some(0.0), Some(1.0)], vec![Some(0.5), Some(1.5)], vec![Some(1.0), Some(2.0)]],
///     vec![vec![Some(0.1), Some(0.9)], vec![None, None], vec![Some(1.1), None]],
/// ])?;
/// assert_eq!(demos.len(), 2);
/// assert_eq!(demos.steps(), 3);
/// assert_eq!(demos.get(1, 2, 1), None);
/// # Ok::<(), apcd::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstrations {
    feature_dim: usize,
    steps: usize,
    sequences: usize,
    /// `values[(n·steps + t)·p + i]`; missing entries hold 0.
    values: Vec<f64>,
    /// Interned observation pattern of each `(n, t)`; empty when there is only one pattern
    /// (every step observes the same entries, the common case of recorded data), which is
    /// then the pattern of every step.
    pattern: Vec<u32>,
    /// The observed entry indices of each pattern.
    patterns: Vec<Vec<usize>>,
}

impl Demonstrations {
    /// Builds demonstrations from rows of optional values: `sequences[n][t][i]` is entry
    /// `i` of `z^n_t`, `None` where missing.
    ///
    /// # Errors
    /// No sequences ([`Error::NoSequences`]); no features ([`Error::ZeroDimension`]); sequences of different lengths or no steps
    /// ([`Error::SequenceLength`]); a row of the wrong width ([`Error::FeatureWidth`]);
    /// a NaN or infinite value ([`Error::FeatureNotFinite`]).
    pub fn new(feature_dim: usize, sequences: Vec<Vec<Vec<Option<f64>>>>) -> Result<Self> {
        let steps = sequences.first().ok_or(Error::NoSequences)?.len();
        if feature_dim == 0 {
            return Err(Error::ZeroDimension {
                what: "feature_dim".into(),
            });
        }
        let mut flat = Vec::with_capacity(sequences.len() * steps * feature_dim);
        for (n, seq) in sequences.iter().enumerate() {
            check_length(n, seq.len(), steps)?;
            for (t, row) in seq.iter().enumerate() {
                if row.len() != feature_dim {
                    return Err(Error::FeatureWidth {
                        sequence: n,
                        step: t,
                        expected: feature_dim,
                        found: row.len(),
                    });
                }
                flat.extend(row.iter().copied());
            }
        }
        Self::from_options(feature_dim, steps, sequences.len(), flat)
    }

    /// Builds demonstrations from a dense array in `(sequence, step, feature)` order
    /// (C order, as a NumPy array of shape `(N, T+1, p)`), NaN marking a missing entry.
    ///
    /// # Errors
    /// As [`Demonstrations::new`]; an infinite value is an error, NaN is "missing".
    pub fn from_nan_array(
        sequences: usize,
        steps: usize,
        feature_dim: usize,
        data: &[f64],
    ) -> Result<Self> {
        Self::from_nan(sequences, steps, feature_dim, Cow::Borrowed(data))
    }

    /// [`Demonstrations::from_nan_array`] taking the array by value: when every entry is
    /// observed (the common case of recorded data) the array becomes the demonstrations'
    /// values without a copy.
    ///
    /// # Errors
    /// As [`Demonstrations::from_nan_array`].
    pub fn from_nan_vec(
        sequences: usize,
        steps: usize,
        feature_dim: usize,
        data: Vec<f64>,
    ) -> Result<Self> {
        Self::from_nan(sequences, steps, feature_dim, Cow::Owned(data))
    }

    fn from_nan(
        sequences: usize,
        steps: usize,
        feature_dim: usize,
        data: Cow<'_, [f64]>,
    ) -> Result<Self> {
        if sequences == 0 {
            return Err(Error::NoSequences);
        }
        if feature_dim == 0 {
            return Err(Error::ZeroDimension {
                what: "feature_dim".into(),
            });
        }
        if steps == 0 {
            return Err(Error::SequenceLength {
                sequence: 0,
                expected: 1,
                found: 0,
            });
        }
        assert_eq!(
            data.len(),
            sequences * steps * feature_dim,
            "data length must be sequences·steps·feature_dim"
        );
        // Every entry observed and finite (the common case of recorded data): one pattern,
        // the values copied as they are.
        if crate::linear::kernels::all_finite(&data) {
            return Ok(Self {
                feature_dim,
                steps,
                sequences,
                values: data.into_owned(),
                pattern: Vec::new(),
                patterns: vec![(0..feature_dim).collect()],
            });
        }
        Self::build(feature_dim, steps, sequences, |i| {
            let x = data[i];
            (!x.is_nan()).then_some(x)
        })
    }

    fn from_options(
        feature_dim: usize,
        steps: usize,
        sequences: usize,
        flat: Vec<Option<f64>>,
    ) -> Result<Self> {
        Self::build(feature_dim, steps, sequences, |i| flat[i])
    }

    /// Builds the rows from `entry(i)`, entry `i` in `(sequence, step, feature)` order
    /// (`None` = missing). A row observing the same entries as the row before reuses its
    /// pattern without a lookup (the common case: every entry observed), and a pattern's
    /// entry list is allocated only when it is first seen.
    fn build(
        feature_dim: usize,
        steps: usize,
        sequences: usize,
        entry: impl Fn(usize) -> Option<f64>,
    ) -> Result<Self> {
        let rows = sequences * steps;
        let mut values = Vec::with_capacity(rows * feature_dim);
        let mut pattern = Vec::with_capacity(rows);
        let mut patterns: Vec<Vec<usize>> = Vec::new();
        let mut index: HashMap<Vec<usize>, u32> = HashMap::new();
        let mut observed = Vec::with_capacity(feature_dim);
        let mut last: Option<u32> = None;
        for row_index in 0..rows {
            observed.clear();
            for i in 0..feature_dim {
                match entry(row_index * feature_dim + i) {
                    Some(x) if !x.is_finite() => {
                        return Err(Error::FeatureNotFinite {
                            sequence: row_index / steps,
                            step: row_index % steps,
                            entry: i,
                        })
                    }
                    Some(x) => {
                        observed.push(i);
                        values.push(x);
                    }
                    None => values.push(0.0),
                }
            }
            let id = match last {
                Some(id) if patterns[id as usize] == observed => id,
                _ => match index.get(observed.as_slice()) {
                    Some(&id) => id,
                    None => {
                        let id = patterns.len() as u32;
                        patterns.push(observed.clone());
                        index.insert(observed.clone(), id);
                        id
                    }
                },
            };
            last = Some(id);
            pattern.push(id);
        }
        if patterns.len() == 1 {
            pattern = Vec::new();
        }
        Ok(Self {
            feature_dim,
            steps,
            sequences,
            values,
            pattern,
            patterns,
        })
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

    /// `p`, the width of a row.
    pub fn feature_dim(&self) -> usize {
        self.feature_dim
    }

    /// Entry `i` of `z^n_t`, `None` where missing.
    pub fn get(&self, n: usize, t: usize, i: usize) -> Option<f64> {
        let obs = &self.patterns[self.pattern_id(n, t)];
        obs.contains(&i).then(|| self.row(n, t)[i])
    }

    /// The row `z^n_t`, with 0 in missing entries (see [`Demonstrations::observed`]).
    pub fn row(&self, n: usize, t: usize) -> &[f64] {
        let p = self.feature_dim;
        let start = (n * self.steps + t) * p;
        &self.values[start..start + p]
    }

    /// The indices of the observed entries of `z^n_t`.
    pub fn observed(&self, n: usize, t: usize) -> &[usize] {
        &self.patterns[self.pattern_id(n, t)]
    }

    /// The number of observed entries over every sequence and step (0 when everything
    /// is missing: then the demonstrations carry no information and an APCD is the
    /// prior's closed loop).
    pub fn observed_entries(&self) -> usize {
        if self.pattern.is_empty() {
            return self.sequences * self.steps * self.patterns[0].len();
        }
        self.pattern
            .iter()
            .map(|&id| self.patterns[id as usize].len())
            .sum()
    }

    /// The interned id of the observation pattern of `z^n_t`.
    pub(crate) fn pattern_id(&self, n: usize, t: usize) -> usize {
        if self.pattern.is_empty() {
            0
        } else {
            self.pattern[n * self.steps + t] as usize
        }
    }

    /// The observed entry indices of pattern `id`.
    pub(crate) fn pattern(&self, id: usize) -> &[usize] {
        &self.patterns[id]
    }

    /// The number of distinct observation patterns.
    pub(crate) fn pattern_count(&self) -> usize {
        self.patterns.len()
    }

    /// The demonstrations as nested rows of optional values (the inverse of
    /// [`Demonstrations::new`]).
    pub fn to_rows(&self) -> Vec<Vec<Vec<Option<f64>>>> {
        (0..self.sequences)
            .map(|n| {
                (0..self.steps)
                    .map(|t| (0..self.feature_dim).map(|i| self.get(n, t, i)).collect())
                    .collect()
            })
            .collect()
    }

    /// The sub-collection of the given sequences, in the given order (repeats allowed).
    ///
    /// # Errors
    /// [`Error::NoSequences`] if `which` is empty.
    ///
    /// # Panics
    /// If an index is out of range.
    pub fn select(&self, which: &[usize]) -> Result<Self> {
        if which.is_empty() {
            return Err(Error::NoSequences);
        }
        let row = self.steps * self.feature_dim;
        let mut values = Vec::with_capacity(which.len() * row);
        let mut pattern = Vec::new();
        for &n in which {
            assert!(
                n < self.sequences,
                "sequence {n} out of range ({} sequences)",
                self.sequences
            );
            values.extend_from_slice(&self.values[n * row..(n + 1) * row]);
            // Nothing to copy when the demonstrations have one pattern.
            let ids = self.pattern.get(n * self.steps..(n + 1) * self.steps);
            pattern.extend_from_slice(ids.unwrap_or_default());
        }
        Ok(Self {
            feature_dim: self.feature_dim,
            steps: self.steps,
            sequences: which.len(),
            values,
            pattern,
            patterns: self.patterns.clone(),
        })
    }

    /// Checks that the demonstrations fit a model with `feature_dim` features and
    /// `horizon + 1` steps.
    pub fn check_fits(&self, feature_dim: usize, horizon: usize) -> Result<()> {
        check_fit(
            "feature dimension",
            feature_dim,
            self.feature_dim,
            horizon,
            self.steps,
        )
    }
}

/// The length check shared by the linear and discrete demonstrations: sequence `n`, of
/// `len` steps, must have the `steps` steps of the first sequence, and those must be at
/// least one.
///
/// # Errors
/// [`Error::SequenceLength`] naming the sequence (expecting at least one step).
pub(crate) fn check_length(n: usize, len: usize, steps: usize) -> Result<()> {
    if len != steps || steps == 0 {
        return Err(Error::SequenceLength {
            sequence: n,
            expected: steps.max(1),
            found: len,
        });
    }
    Ok(())
}

/// The fit check shared by the linear and discrete demonstrations: `width` (the feature
/// dimension or the number of feature symbols, named `what`) must be `expected`, and the
/// number of steps `horizon + 1`.
pub(crate) fn check_fit(
    what: &str,
    expected: usize,
    width: usize,
    horizon: usize,
    steps: usize,
) -> Result<()> {
    if width != expected {
        return Err(Error::DemonstrationMismatch {
            what: what.into(),
            expected,
            found: width,
        });
    }
    if steps != horizon + 1 {
        return Err(Error::DemonstrationMismatch {
            what: "number of steps (horizon + 1)".into(),
            expected: horizon + 1,
            found: steps,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {

    /// The dense fast path of `from_nan_array` (and `from_nan_vec`) builds exactly what the
    /// general path (and `new`) builds; NaN entries and non-finite values take the general
    /// path.
    #[test]
    fn nan_arrays_match_rows() {
        let (n, steps, p) = (3, 4, 2);
        let dense: Vec<f64> = (0..n * steps * p)
            .map(|k| (k as f64 * 0.37).sin())
            .collect();
        let rows = |data: &[f64]| -> Vec<Vec<Vec<Option<f64>>>> {
            (0..n)
                .map(|a| {
                    (0..steps)
                        .map(|t| {
                            (0..p)
                                .map(|i| {
                                    let x = data[(a * steps + t) * p + i];
                                    (!x.is_nan()).then_some(x)
                                })
                                .collect()
                        })
                        .collect()
                })
                .collect()
        };
        let fast = Demonstrations::from_nan_array(n, steps, p, &dense).unwrap();
        assert_eq!(fast, Demonstrations::new(p, rows(&dense)).unwrap());
        let mut holes = dense.clone();
        holes[3] = f64::NAN;
        holes[10] = f64::NAN;
        holes[11] = f64::NAN;
        let general = Demonstrations::from_nan_array(n, steps, p, &holes).unwrap();
        assert_eq!(general, Demonstrations::new(p, rows(&holes)).unwrap());
        // By value: the same, on both paths.
        assert_eq!(
            Demonstrations::from_nan_vec(n, steps, p, dense.clone()).unwrap(),
            fast
        );
        assert_eq!(
            Demonstrations::from_nan_vec(n, steps, p, holes.clone()).unwrap(),
            general
        );
        assert_eq!(general.observed(0, 1), &[0]);
        // The observed-entry count, against counting the rows' entries.
        let count = |d: &Demonstrations| -> usize {
            d.to_rows()
                .iter()
                .flatten()
                .flatten()
                .filter(|x| x.is_some())
                .count()
        };
        assert_eq!(fast.observed_entries(), n * steps * p);
        assert_eq!(general.observed_entries(), count(&general));
        assert_eq!(general.observed_entries(), n * steps * p - 3);
        // A selection from fully observed demonstrations is what building its rows gives.
        let picked = fast.select(&[2, 0]).unwrap();
        let rows = rows(&dense);
        assert_eq!(
            picked,
            Demonstrations::new(p, vec![rows[2].clone(), rows[0].clone()]).unwrap()
        );
        assert_eq!(picked.observed(1, 3), &[0, 1]);
        assert_eq!(picked.observed_entries(), 2 * steps * p);
        let mut inf = dense;
        inf[5] = f64::INFINITY;
        assert!(matches!(
            Demonstrations::from_nan_array(n, steps, p, &inf),
            Err(Error::FeatureNotFinite {
                sequence: 0,
                step: 2,
                entry: 1
            })
        ));
    }
    use super::*;

    #[test]
    fn select_equals_rebuilding_from_rows() {
        let demos = Demonstrations::new(
            2,
            vec![
                vec![vec![Some(1.0), None], vec![Some(2.0), Some(3.0)]],
                vec![vec![None, None], vec![Some(4.0), Some(5.0)]],
                vec![vec![Some(6.0), Some(7.0)], vec![None, Some(8.0)]],
            ],
        )
        .unwrap();
        let picked = demos.select(&[2, 0, 2]).unwrap();
        let rows = demos.to_rows();
        let want = Demonstrations::new(2, vec![rows[2].clone(), rows[0].clone(), rows[2].clone()])
            .unwrap();
        assert_eq!(picked.to_rows(), want.to_rows());
        for n in 0..3 {
            for t in 0..2 {
                assert_eq!(picked.observed(n, t), want.observed(n, t));
                assert_eq!(picked.row(n, t), want.row(n, t));
            }
        }
        assert_eq!(demos.select(&[]), Err(Error::NoSequences));
    }
}
