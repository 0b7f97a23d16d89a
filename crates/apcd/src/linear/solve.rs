//! Small dense solves written out over generic dimensions, so that fixed-size instances
//! unroll (nalgebra's triangular solves and LU do not, and dominated the profile of the
//! recursions at `n = 4`).

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector};

/// `A = L Lᵀ` for a symmetric positive definite `A`.
pub(crate) struct Chol<R: Dim>
where
    DefaultAllocator: Allocator<R, R>,
{
    l: OMatrix<f64, R, R>,
}

impl<R: Dim> Chol<R>
where
    DefaultAllocator: Allocator<R, R>,
{
    /// Factorises `a` (its lower triangle is read); `None` if it is not numerically
    /// positive definite.
    #[inline]
    pub fn new(mut a: OMatrix<f64, R, R>) -> Option<Self> {
        let n = a.nrows();
        for j in 0..n {
            let mut d = a[(j, j)];
            for k in 0..j {
                d -= a[(j, k)] * a[(j, k)];
            }
            if !(d > 0.0 && d.is_finite()) {
                return None;
            }
            let d = d.sqrt();
            a[(j, j)] = d;
            for i in j + 1..n {
                let mut s = a[(i, j)];
                for k in 0..j {
                    s -= a[(i, k)] * a[(j, k)];
                }
                a[(i, j)] = s / d;
            }
            for i in 0..j {
                a[(i, j)] = 0.0;
            }
        }
        Some(Self { l: a })
    }

    /// The lower factor `L`.
    #[inline]
    pub fn l(&self) -> &OMatrix<f64, R, R> {
        &self.l
    }

    /// `log det A = 2 Σ log L_ii`.
    #[inline]
    pub fn log_det(&self) -> f64 {
        2.0 * (0..self.l.nrows())
            .map(|i| self.l[(i, i)].ln())
            .sum::<f64>()
    }

    /// Solves `L Y = B` in place.
    #[inline]
    pub fn lower_solve_mut<C: Dim>(&self, b: &mut OMatrix<f64, R, C>)
    where
        DefaultAllocator: Allocator<R, C>,
    {
        let (n, cols) = b.shape();
        for c in 0..cols {
            for i in 0..n {
                let mut s = b[(i, c)];
                for k in 0..i {
                    s -= self.l[(i, k)] * b[(k, c)];
                }
                b[(i, c)] = s / self.l[(i, i)];
            }
        }
    }

    /// Solves `A X = B` (`L Lᵀ X = B`).
    #[inline]
    pub fn solve<C: Dim>(&self, mut b: OMatrix<f64, R, C>) -> OMatrix<f64, R, C>
    where
        DefaultAllocator: Allocator<R, C>,
    {
        self.lower_solve_mut(&mut b);
        let (n, cols) = b.shape();
        for c in 0..cols {
            for i in (0..n).rev() {
                let mut s = b[(i, c)];
                for k in i + 1..n {
                    s -= self.l[(k, i)] * b[(k, c)];
                }
                b[(i, c)] = s / self.l[(i, i)];
            }
        }
        b
    }

    /// `A⁻¹`, symmetrised.
    #[inline]
    pub fn inverse(&self) -> OMatrix<f64, R, R> {
        let r = self.l.shape_generic().0;
        let mut inv = self.solve(OMatrix::identity_generic(r, r));
        crate::linalg::symmetrize(&mut inv);
        inv
    }
}

/// Solves `A X = B` and `A y = b` in place by Gaussian elimination with partial pivoting
/// (`A` is overwritten). Returns `false` if `A` is singular. Written out rather than
/// through `nalgebra::LU` so that fixed-size instances unroll.
pub(crate) fn solve_two<N: Dim>(
    a: &mut OMatrix<f64, N, N>,
    b: &mut OMatrix<f64, N, N>,
    v: &mut OVector<f64, N>,
) -> bool
where
    DefaultAllocator: nalgebra::allocator::Allocator<N, N> + nalgebra::allocator::Allocator<N>,
{
    let n = a.nrows();
    for k in 0..n {
        let mut piv = k;
        for i in k + 1..n {
            if a[(i, k)].abs() > a[(piv, k)].abs() {
                piv = i;
            }
        }
        let d = a[(piv, k)];
        if d == 0.0 || !d.is_finite() {
            return false;
        }
        if piv != k {
            a.swap_rows(k, piv);
            b.swap_rows(k, piv);
            v.swap_rows(k, piv);
        }
        for i in k + 1..n {
            let f = a[(i, k)] / d;
            for j in k + 1..n {
                a[(i, j)] -= f * a[(k, j)];
            }
            for j in 0..n {
                b[(i, j)] -= f * b[(k, j)];
            }
            v[i] -= f * v[k];
        }
    }
    for i in (0..n).rev() {
        let d = a[(i, i)];
        for k in i + 1..n {
            let f = a[(i, k)];
            for j in 0..n {
                b[(i, j)] -= f * b[(k, j)];
            }
            v[i] -= f * v[k];
        }
        for j in 0..n {
            b[(i, j)] /= d;
        }
        v[i] /= d;
    }
    true
}
