//! Small dense linear-algebra helpers with typed errors.

use nalgebra::allocator::Allocator;
use nalgebra::{Cholesky, DMatrix, DVector, DefaultAllocator, Dim, Dyn, OMatrix, SymmetricEigen};

use crate::error::{Error, Result, Step};

/// `ln(2π)`.
pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Relative tolerance for symmetry checks of user-supplied covariances.
const SYMMETRY_RTOL: f64 = 1e-9;

pub(crate) fn check_shape(
    what: &str,
    step: Step,
    rows: usize,
    cols: usize,
    expected_rows: usize,
    expected_cols: usize,
) -> Result<()> {
    if rows != expected_rows || cols != expected_cols {
        return Err(Error::Shape {
            what: what.to_string(),
            step,
            expected_rows,
            expected_cols,
            rows,
            cols,
        });
    }
    Ok(())
}

pub(crate) fn check_matrix(
    what: &str,
    step: Step,
    a: &DMatrix<f64>,
    rows: usize,
    cols: usize,
) -> Result<()> {
    check_shape(what, step, a.nrows(), a.ncols(), rows, cols)?;
    check_finite(what, step, a.as_slice())
}

pub(crate) fn check_vector(what: &str, step: Step, v: &DVector<f64>, len: usize) -> Result<()> {
    check_shape(what, step, v.nrows(), 1, len, 1)?;
    check_finite(what, step, v.as_slice())
}

pub(crate) fn check_finite(what: &str, step: Step, xs: &[f64]) -> Result<()> {
    if xs.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(Error::NotFinite {
            what: what.to_string(),
            step,
        })
    }
}

pub(crate) fn check_symmetric(what: &str, step: Step, a: &DMatrix<f64>) -> Result<()> {
    let scale = a.amax().max(1.0);
    let mut asym: f64 = 0.0;
    for i in 0..a.nrows() {
        for j in 0..i {
            asym = asym.max((a[(i, j)] - a[(j, i)]).abs());
        }
    }
    if asym > SYMMETRY_RTOL * scale {
        return Err(Error::NotSymmetric {
            what: what.to_string(),
            step,
            asymmetry: asym,
        });
    }
    Ok(())
}

/// Cholesky factor of a matrix that must be symmetric positive definite.
pub(crate) fn cholesky(what: &str, step: Step, a: DMatrix<f64>) -> Result<Cholesky<f64, Dyn>> {
    Cholesky::new(a).ok_or_else(|| Error::not_pd(what, step))
}

/// Validates a symmetric positive definite covariance and returns its Cholesky factor.
pub(crate) fn check_pd(what: &str, step: Step, a: &DMatrix<f64>) -> Result<Cholesky<f64, Dyn>> {
    check_symmetric(what, step, a)?;
    cholesky(what, step, symmetrized(a))
}

/// Validates a symmetric positive *semi*definite covariance `A` and returns a factor `L`
/// (`n × r`, `r = rank A`) with `A = L Lᵀ`, from the eigendecomposition.
///
/// Eigenvalues below `100·n·ε·max|λ|` in magnitude count as zero; a more negative one is
/// an error.
pub(crate) fn check_psd(what: &str, step: Step, a: &DMatrix<f64>) -> Result<DMatrix<f64>> {
    check_symmetric(what, step, a)?;
    let n = a.nrows();
    let eig = SymmetricEigen::new(symmetrized(a));
    let scale = eig.eigenvalues.amax();
    let tol = psd_tolerance(n, scale);
    let min = eig.eigenvalues.min();
    if min < -tol {
        return Err(Error::NotPositiveSemidefinite {
            what: what.to_string(),
            step,
            min_eigenvalue: min,
        });
    }
    let keep: Vec<usize> = (0..n).filter(|&i| eig.eigenvalues[i] > tol).collect();
    let mut l = DMatrix::zeros(n, keep.len());
    for (c, &i) in keep.iter().enumerate() {
        let s = eig.eigenvalues[i].sqrt();
        for r in 0..n {
            l[(r, c)] = eig.eigenvectors[(r, i)] * s;
        }
    }
    Ok(l)
}

/// Eigenvalues of an `n × n` symmetric positive semidefinite matrix whose largest
/// eigenvalue is `scale` count as zero below `100·n·ε·scale` in magnitude: the one PSD
/// tolerance of the library.
pub(crate) fn psd_tolerance(n: usize, scale: f64) -> f64 {
    100.0 * n as f64 * f64::EPSILON * scale
}

/// `(A + Aᵀ)/2`.
pub(crate) fn symmetrized(a: &DMatrix<f64>) -> DMatrix<f64> {
    let mut s = a.clone();
    symmetrize(&mut s);
    s
}

/// Replaces `A` by `(A + Aᵀ)/2` in place: the one symmetrisation of the library, for
/// dynamic and fixed-size matrices alike.
#[inline]
pub(crate) fn symmetrize<R: Dim>(a: &mut OMatrix<f64, R, R>)
where
    DefaultAllocator: Allocator<R, R>,
{
    let n = a.nrows();
    for j in 0..n {
        for i in j + 1..n {
            let v = 0.5 * (a[(i, j)] + a[(j, i)]);
            a[(i, j)] = v;
            a[(j, i)] = v;
        }
    }
}
