//! `apcd.dtw`, `apcd.frechet`, `apcd.swept_area`: the library's path metrics
//! (docs/path_metrics.md) on NumPy arrays of any layout, so that benchmarks score paths
//! with the same code as `apcd evaluate`.

use apcd::evaluation;
use pyo3::prelude::*;

use crate::arrays::{floats, shape_error, Floats};
use crate::errors::LibResult;

/// A library path metric of two paths given as their points.
type Metric = fn(&[&[f64]], &[&[f64]]) -> apcd::Result<f64>;

/// A path `(T, p)` (or `(T,)`, points of dimension 1) as its points in C order.
fn path(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Floats> {
    let mut f = floats(obj, what)?;
    match f.shape.len() {
        2 => Ok(f),
        1 => {
            f.shape.push(1);
            Ok(f)
        }
        d => Err(shape_error(
            what,
            None,
            format!("expected a path of shape (T, p) or (T,), found a {d}-D array"),
        )),
    }
}

/// The points of a path as slices (an empty path when `p = 0`, which the library names).
fn points(f: &Floats) -> Vec<&[f64]> {
    let p = f.shape[1];
    if p == 0 {
        return vec![&[][..]; f.shape[0]];
    }
    f.data.chunks(p).collect()
}

/// Runs `metric` on two paths without the GIL.
fn metric(
    py: Python<'_>,
    a: &Bound<'_, PyAny>,
    b: &Bound<'_, PyAny>,
    metric: Metric,
) -> PyResult<f64> {
    let (fa, fb) = (path(a, "a")?, path(b, "b")?);
    py.detach(|| metric(&points(&fa), &points(&fb))).py()
}

/// dtw(a, b) -> float: the dynamic-time-warping distance of two paths (T_a, p), (T_b, p),
/// the minimum over monotone alignments with steps (1,0), (0,1), (1,1) of the sum of the
/// Euclidean distances of the aligned points (not normalised; docs/path_metrics.md §1):
/// D(i, j) = |a_i - b_j| + min(D(i-1, j), D(i, j-1), D(i-1, j-1)).
/// The same as similaritymeasures.dtw(a, b)[0] and
/// dtaidistance.dtw_ndim.distance(a, b, inner_dist="euclidean").
#[pyfunction]
pub fn dtw(py: Python<'_>, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    metric(py, a, b, evaluation::dtw)
}

/// frechet(a, b) -> float: the discrete Fréchet distance of two paths (T_a, p), (T_b, p),
/// the minimum over the same monotone alignments as dtw of the largest Euclidean distance
/// of aligned points (docs/path_metrics.md §2); similaritymeasures.frechet_dist(a, b).
#[pyfunction]
pub fn frechet(py: Python<'_>, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    metric(py, a, b, evaluation::frechet)
}

/// swept_area(a, b) -> float: the swept error area of two planar paths of the same length
/// (T+1, 2), sum over t of the area of the quadrilateral (a_t, a_{t+1}, b_{t+1}, b_t) by the
/// absolute value of the shoelace formula (docs/path_metrics.md §3).
#[pyfunction]
pub fn swept_area(py: Python<'_>, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    metric(py, a, b, evaluation::swept_area)
}

/// Adds the three functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(dtw, m)?)?;
    m.add_function(wrap_pyfunction!(frechet, m)?)?;
    m.add_function(wrap_pyfunction!(swept_area, m)?)?;
    Ok(())
}
