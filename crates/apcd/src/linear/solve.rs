//! Small dense factorisations and triangular solves written out over generic dimensions,
//! so that fixed-size instances unroll (nalgebra's triangular solves and LU do not, and
//! dominated the profile of the recursions at `n = 4`). They take and return matrices by
//! value: for fixed sizes the values stay in registers, where in-place updates of
//! buffers through references measured slower.

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector};

/// `A = L Lᵀ` for a symmetric positive definite `A`, with the reciprocals of `L`'s
/// diagonal, so that the triangular solves multiply instead of divide (a division costs
/// several multiplications' time and they dominated the recursions' profile).
pub(crate) struct Chol<R: Dim>
where
    DefaultAllocator: Allocator<R, R> + Allocator<R>,
{
    l: OMatrix<f64, R, R>,
    inv_diag: OVector<f64, R>,
}

impl<R: Dim> Chol<R>
where
    DefaultAllocator: Allocator<R, R> + Allocator<R>,
{
    /// Factorises `a` (only its lower triangle is read); `None` if it is not numerically
    /// positive definite: a pivot that is not positive and finite.
    ///
    /// The factor is backward stable whenever it completes: `L Lᵀ = a + Δ`,
    /// `|Δ| ≤ γ_{n+1} |L| |Lᵀ|`, and `Σ_k L_ik² ≤ a_ii / (1 − γ)` bounds `L` by the diagonal
    /// of `a`, even when `a` is singular up to rounding (a tiny positive pivot).
    #[inline(always)]
    pub fn new(mut a: OMatrix<f64, R, R>) -> Option<Self> {
        let r = a.shape_generic().0;
        let mut inv_diag = OVector::zeros_generic(r, nalgebra::U1);
        let n = a.nrows();
        for j in 0..n {
            let mut d = a[(j, j)];
            for k in 0..j {
                d -= a[(j, k)] * a[(j, k)];
            }
            if !(d > 0.0 && d.is_finite()) {
                return None;
            }
            // `1/√d` as `√d · (1/d)`: the square root and the division run in parallel
            // rather than one after the other on the factorisation's critical path.
            let (root, recip) = (d.sqrt(), 1.0 / d);
            let inv = root * recip;
            a[(j, j)] = root;
            inv_diag[j] = inv;
            for i in j + 1..n {
                let mut s = a[(i, j)];
                for k in 0..j {
                    s -= a[(i, k)] * a[(j, k)];
                }
                a[(i, j)] = s * inv;
            }
            for i in 0..j {
                a[(i, j)] = 0.0;
            }
        }
        Some(Self { l: a, inv_diag })
    }

    /// The lower factor `L` (zero above the diagonal).
    #[inline(always)]
    pub fn into_l(self) -> OMatrix<f64, R, R> {
        self.l
    }

    /// `log det A = 2 Σ log L_ii`.
    #[inline]
    pub fn log_det(&self) -> f64 {
        2.0 * (0..self.l.nrows())
            .map(|i| self.l[(i, i)].ln())
            .sum::<f64>()
    }

    /// `L⁻¹ B` (forward substitution).
    #[inline(always)]
    pub fn lower_solve<C: Dim>(&self, mut b: OMatrix<f64, R, C>) -> OMatrix<f64, R, C>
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
                b[(i, c)] = s * self.inv_diag[i];
            }
        }
        b
    }

    /// `L⁻ᵀ B` (back substitution).
    #[inline(always)]
    pub fn upper_solve<C: Dim>(&self, mut b: OMatrix<f64, R, C>) -> OMatrix<f64, R, C>
    where
        DefaultAllocator: Allocator<R, C>,
    {
        let (n, cols) = b.shape();
        for c in 0..cols {
            for i in (0..n).rev() {
                let mut s = b[(i, c)];
                for k in i + 1..n {
                    s -= self.l[(k, i)] * b[(k, c)];
                }
                b[(i, c)] = s * self.inv_diag[i];
            }
        }
        b
    }

    /// `L⁻¹` (lower triangular).
    #[inline(always)]
    pub fn lower_inverse(&self) -> OMatrix<f64, R, R> {
        let r = self.l.shape_generic().0;
        let mut out = OMatrix::identity_generic(r, r);
        let n = self.l.nrows();
        for c in 0..n {
            for i in c..n {
                let mut s = out[(i, c)];
                for k in c..i {
                    s -= self.l[(i, k)] * out[(k, c)];
                }
                out[(i, c)] = s * self.inv_diag[i];
            }
        }
        out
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, Matrix4};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn randn(rng: &mut ChaCha8Rng, r: usize, c: usize) -> DMatrix<f64> {
        DMatrix::from_fn(r, c, |_, _| StandardNormal.sample(rng))
    }

    fn close(a: &DMatrix<f64>, b: &DMatrix<f64>, tol: f64) {
        let scale = 1.0 + b.amax();
        assert!((a - b).amax() <= tol * scale, "{a} vs {b}");
    }

    #[test]
    fn kernels_match_their_definitions() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for n in 1..=7 {
            let g = randn(&mut rng, n, n);
            let a = &g * g.transpose() + DMatrix::identity(n, n);
            let chol = Chol::new(a.clone()).unwrap();
            let want = a.determinant().ln();
            assert!((chol.log_det() - want).abs() <= 1e-12 * (1.0 + want.abs()));
            let b = randn(&mut rng, n, 3);
            let (y, x, inv) = (
                chol.lower_solve(b.clone()),
                chol.upper_solve(b.clone()),
                chol.lower_inverse(),
            );
            let l = chol.into_l();
            close(&(&l * l.transpose()), &a, 1e-13);
            assert!((0..n).all(|i| (i + 1..n).all(|j| l[(i, j)] == 0.0)));
            close(&(&l * y), &b, 1e-12);
            close(&(l.transpose() * x), &b, 1e-12);
            close(&(&l * inv), &DMatrix::identity(n, n), 1e-12);
        }
    }

    #[test]
    fn cholesky_rejects_indefinite_and_singular_matrices() {
        let mut a = Matrix4::<f64>::identity();
        a[(2, 2)] = -1e-300;
        assert!(Chol::new(a).is_none());
        let v = nalgebra::Vector4::new(1.0, 2.0, 0.5, 1.0);
        // Rank one with an exact zero second pivot: 4 − 2·2 = 0.
        assert!(Chol::new(v * v.transpose()).is_none());
        let mut nan = Matrix4::<f64>::identity();
        nan[(1, 1)] = f64::NAN;
        assert!(Chol::new(nan).is_none());
    }
}
