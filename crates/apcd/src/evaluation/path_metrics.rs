//! Distances between an executed path and a demonstration, as the learning-from-
//! demonstration literature reports them (docs/path_metrics.md): the dynamic-time-warping
//! distance, the discrete Fréchet distance and the swept error area.
//!
//! A path is a sequence of points of one dimension `p`, given as slices. Every function
//! checks its inputs (at least one point, the same dimension throughout, finite entries) and
//! returns [`Error::Invalid`] naming the path (`"path a"`, `"path b"`) and the point
//! instead of a NaN. DTW and Fréchet take `O(|a|·|b|)` time and `O(|b|)` memory (one row of
//! the dynamic programme).

use crate::error::{Error, Result};

/// The Euclidean distance `‖x − y‖₂` of two points of the same dimension.
fn euclidean(x: &[f64], y: &[f64]) -> f64 {
    x.iter()
        .zip(y)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        .sqrt()
}

/// Checks one path: at least one point, every point of dimension `dim` (`≥ 1`), every
/// entry finite. `what` names the path in the error.
fn check_path(what: &str, path: &[&[f64]], dim: usize) -> Result<()> {
    let invalid = |step: Option<usize>, message: String| Error::Invalid {
        what: what.into(),
        step,
        message,
    };
    if path.is_empty() {
        return Err(invalid(
            None,
            "has no points (a path needs at least one)".into(),
        ));
    }
    if dim == 0 {
        return Err(invalid(None, "its points have no coordinates".into()));
    }
    for (t, x) in path.iter().enumerate() {
        if x.len() != dim {
            return Err(invalid(
                Some(t),
                format!(
                    "a point of dimension {}, expected {dim} (the dimension of the first point of path a)",
                    x.len()
                ),
            ));
        }
        if let Some(j) = x.iter().position(|v| !v.is_finite()) {
            return Err(invalid(
                Some(t),
                format!("coordinate {j} is not finite ({})", x[j]),
            ));
        }
    }
    Ok(())
}

/// Checks both paths against the dimension of `a`'s first point.
fn check_pair(a: &[&[f64]], b: &[&[f64]]) -> Result<()> {
    let dim = a.first().map_or(0, |x| x.len());
    check_path("path a", a, dim)?;
    check_path("path b", b, dim)
}

/// The dynamic programme shared by DTW and Fréchet over the grid of point pairs
/// `(i, j)`: `C(0, 0) = d(a_0, b_0)` and
/// `C(i, j) = combine(d(a_i, b_j), min{C(i−1, j), C(i, j−1), C(i−1, j−1)})` over the cells
/// that exist, returning `C(|a|−1, |b|−1)`. One row of `C` is kept.
fn monotone_alignment(a: &[&[f64]], b: &[&[f64]], combine: impl Fn(f64, f64) -> f64) -> f64 {
    let mut row = vec![0.0; b.len()];
    for (i, x) in a.iter().enumerate() {
        // `diag` is C(i−1, j−1) before row[j] is overwritten with C(i, j).
        let mut diag = f64::INFINITY;
        for (j, y) in b.iter().enumerate() {
            let d = euclidean(x, y);
            let up = if i > 0 { row[j] } else { f64::INFINITY };
            let left = if j > 0 { row[j - 1] } else { f64::INFINITY };
            let best = up.min(left).min(diag);
            diag = up;
            row[j] = if i == 0 && j == 0 {
                d
            } else {
                combine(d, best)
            };
        }
    }
    row[b.len() - 1]
}

/// The dynamic-time-warping distance (docs/path_metrics.md §1): the minimum over monotone
/// alignments `W = ((i_k, j_k))_k` from `(0, 0)` to `(|a|−1, |b|−1)` with steps `(1, 0)`,
/// `(0, 1)`, `(1, 1)` of `Σ_k ‖a_{i_k} − b_{j_k}‖₂` — the sum, not normalised, by
/// `D(i, j) = ‖a_i − b_j‖ + min{D(i−1, j), D(i, j−1), D(i−1, j−1)}`.
///
/// # Errors
/// [`Error::Invalid`] for an empty path, points of different dimensions, or a non-finite
/// coordinate.
pub fn dtw(a: &[&[f64]], b: &[&[f64]]) -> Result<f64> {
    check_pair(a, b)?;
    Ok(monotone_alignment(a, b, |d, best| d + best))
}

/// The discrete Fréchet distance (docs/path_metrics.md §2): the minimum over the same
/// monotone alignments as [`dtw`] of `max_k ‖a_{i_k} − b_{j_k}‖₂`, by
/// `F(i, j) = max{‖a_i − b_j‖, min{F(i−1, j), F(i, j−1), F(i−1, j−1)}}`
/// (Eiter & Mannila's coupling distance).
///
/// # Errors
/// As [`dtw`].
pub fn frechet(a: &[&[f64]], b: &[&[f64]]) -> Result<f64> {
    check_pair(a, b)?;
    Ok(monotone_alignment(a, b, f64::max))
}

/// The area of the quadrilateral `(p, q, r, s)` (vertices in that order) by the absolute
/// value of the shoelace formula, `½ |Σ_k (x_k y_{k+1} − x_{k+1} y_k)|`
/// (docs/path_metrics.md §3).
fn quadrilateral_area(p: &[f64], q: &[f64], r: &[f64], s: &[f64]) -> f64 {
    let v = [p, q, r, s];
    let twice: f64 = (0..4)
        .map(|k| {
            let (u, w) = (v[k], v[(k + 1) % 4]);
            u[0] * w[1] - w[0] * u[1]
        })
        .sum();
    0.5 * twice.abs()
}

/// The swept error area (docs/path_metrics.md §3; Khansari-Zadeh & Billard's time-aligned
/// definition) of two planar paths of the same length `T+1`:
/// `Σ_{t=0}^{T−1} |A(a_t, a_{t+1}, b_{t+1}, b_t)|`, `A` the shoelace area of the
/// quadrilateral. Zero for a single point.
///
/// # Errors
/// [`Error::Invalid`] as [`dtw`], and for paths of different lengths or points that are
/// not 2-D.
pub fn swept_area(a: &[&[f64]], b: &[&[f64]]) -> Result<f64> {
    check_pair(a, b)?;
    if a[0].len() != 2 {
        return Err(Error::Invalid {
            what: "path a".into(),
            step: None,
            message: format!(
                "the swept area is defined for planar paths, found points of dimension {}",
                a[0].len()
            ),
        });
    }
    if a.len() != b.len() {
        return Err(Error::Invalid {
            what: "path b".into(),
            step: None,
            message: format!(
                "has {} points, path a {}; the swept area pairs the points step by step",
                b.len(),
                a.len()
            ),
        });
    }
    Ok((0..a.len() - 1)
        .map(|t| quadrilateral_area(a[t], a[t + 1], b[t + 1], b[t]))
        .sum())
}

#[cfg(test)]
mod tests {
    use super::{dtw, frechet, swept_area};

    #[test]
    fn a_unit_square_between_two_parallel_segments() {
        // a from (0,0) to (1,0), b from (0,1) to (1,1): one quadrilateral, the unit square.
        let a: [&[f64]; 2] = [&[0.0, 0.0], &[1.0, 0.0]];
        let b: [&[f64]; 2] = [&[0.0, 1.0], &[1.0, 1.0]];
        assert_eq!(swept_area(&a, &b).unwrap(), 1.0);
        // Aligned pairwise: 1 + 1.
        assert_eq!(dtw(&a, &b).unwrap(), 2.0);
        assert_eq!(frechet(&a, &b).unwrap(), 1.0);
    }

    #[test]
    fn bad_paths_are_errors_naming_the_path_and_point() {
        let good: [&[f64]; 1] = [&[0.0, 0.0]];
        let e = dtw(&[], &good).unwrap_err().to_string();
        assert!(e.contains("path a") && e.contains("no points"), "{e}");
        let e = frechet(&good, &[&[0.0, 0.0], &[1.0]])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("path b at step 1") && e.contains("dimension 1"),
            "{e}"
        );
        let e = dtw(&good, &[&[0.0, f64::NAN]]).unwrap_err().to_string();
        assert!(
            e.contains("path b at step 0") && e.contains("not finite"),
            "{e}"
        );
        let e = swept_area(&[&[0.0, 0.0, 0.0]], &[&[0.0, 0.0, 0.0]])
            .unwrap_err()
            .to_string();
        assert!(e.contains("planar"), "{e}");
        let e = swept_area(&good, &[&[0.0, 0.0], &[0.0, 0.0]])
            .unwrap_err()
            .to_string();
        assert!(e.contains("has 2 points, path a 1"), "{e}");
        let e = dtw(&[&[]], &[&[]]).unwrap_err().to_string();
        assert!(e.contains("no coordinates"), "{e}");
    }
}
