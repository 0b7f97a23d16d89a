//! Small dense factorisations and triangular solves written out over generic dimensions,
//! in place and without allocation, so that fixed-size instances unroll (nalgebra's
//! triangular solves and LU do not, and dominated the profile of the recursions at
//! `n = 4`) and `Dyn` instances reuse their buffers from step to step.
//!
//! Products are left to nalgebra's in-place `gemm`/`gemv` family, which unrolls for
//! fixed sizes and calls `matrixmultiply` for large dynamic ones.

use nalgebra::allocator::Allocator;
use nalgebra::{DefaultAllocator, Dim, OMatrix, OVector};

/// Replaces the lower triangle of the symmetric `a` (only the lower triangle is read) by
/// its Cholesky factor `L`, `a = L Lᵀ`, and zeroes the strict upper triangle. Returns
/// `false` (leaving `a` partly overwritten) if `a` is not numerically positive definite:
/// a pivot that is not positive and finite.
///
/// The factor is backward stable whenever it completes: `L Lᵀ = a + Δ`,
/// `|Δ| ≤ γ_{n+1} |L| |Lᵀ|`, and `Σ_k L_ik² ≤ a_ii / (1 − γ)` bounds `L` by the diagonal of
/// `a`, even when `a` is singular up to rounding (a tiny positive pivot).
#[inline]
pub(crate) fn cholesky_in_place<R: Dim>(a: &mut OMatrix<f64, R, R>) -> bool
where
    DefaultAllocator: Allocator<R, R>,
{
    let n = a.nrows();
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        let inv = 1.0 / d;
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
    true
}

/// `log det A = 2 Σ log L_ii` from the Cholesky factor `L` of `A`.
#[inline]
pub(crate) fn log_det<R: Dim>(l: &OMatrix<f64, R, R>) -> f64
where
    DefaultAllocator: Allocator<R, R>,
{
    2.0 * (0..l.nrows()).map(|i| l[(i, i)].ln()).sum::<f64>()
}

/// Solves `L Y = B` in place (forward substitution) for a lower triangular `L`.
#[inline]
pub(crate) fn lower_solve<R: Dim, C: Dim>(l: &OMatrix<f64, R, R>, b: &mut OMatrix<f64, R, C>)
where
    DefaultAllocator: Allocator<R, R> + Allocator<R, C>,
{
    let (n, cols) = b.shape();
    for c in 0..cols {
        for i in 0..n {
            let mut s = b[(i, c)];
            for k in 0..i {
                s -= l[(i, k)] * b[(k, c)];
            }
            b[(i, c)] = s / l[(i, i)];
        }
    }
}

/// Solves `Lᵀ X = B` in place (back substitution) for a lower triangular `L`.
#[inline]
pub(crate) fn lower_tr_solve<R: Dim, C: Dim>(l: &OMatrix<f64, R, R>, b: &mut OMatrix<f64, R, C>)
where
    DefaultAllocator: Allocator<R, R> + Allocator<R, C>,
{
    let (n, cols) = b.shape();
    for c in 0..cols {
        for i in (0..n).rev() {
            let mut s = b[(i, c)];
            for k in i + 1..n {
                s -= l[(k, i)] * b[(k, c)];
            }
            b[(i, c)] = s / l[(i, i)];
        }
    }
}

/// `L⁻¹` of a lower triangular `L` into `out` (lower triangular).
#[inline]
pub(crate) fn lower_inverse<R: Dim>(l: &OMatrix<f64, R, R>, out: &mut OMatrix<f64, R, R>)
where
    DefaultAllocator: Allocator<R, R>,
{
    out.fill_with_identity();
    let n = l.nrows();
    for c in 0..n {
        for i in c..n {
            let mut s = out[(i, c)];
            for k in c..i {
                s -= l[(i, k)] * out[(k, c)];
            }
            out[(i, c)] = s / l[(i, i)];
        }
    }
}

/// `C ← C − Wᵀ W` for a symmetric `C`: the lower triangle computed and mirrored, so
/// the result is exactly symmetric.
#[inline]
pub(crate) fn sub_gram<K: Dim, R: Dim>(c: &mut OMatrix<f64, R, R>, w: &OMatrix<f64, K, R>)
where
    DefaultAllocator: Allocator<R, R> + Allocator<K, R>,
{
    let (k, n) = w.shape();
    for j in 0..n {
        for i in j..n {
            let mut s = 0.0;
            for r in 0..k {
                s += w[(r, i)] * w[(r, j)];
            }
            let v = c[(i, j)] - s;
            c[(i, j)] = v;
            c[(j, i)] = v;
        }
    }
}

/// `C ← β C + Aᵀ B` for the symmetric result `Aᵀ B` (e.g. `Fᵀ (V F)` with `V`
/// symmetric): the lower triangle computed and mirrored, so the result is exactly
/// symmetric. With `beta = 0`, `C` is not read.
#[inline]
pub(crate) fn sym_tr_mul<K: Dim, R: Dim>(
    c: &mut OMatrix<f64, R, R>,
    beta: f64,
    a: &OMatrix<f64, K, R>,
    b: &OMatrix<f64, K, R>,
) where
    DefaultAllocator: Allocator<R, R> + Allocator<K, R>,
{
    let (k, n) = a.shape();
    for j in 0..n {
        for i in j..n {
            let mut s = 0.0;
            for r in 0..k {
                s += a[(r, i)] * b[(r, j)];
            }
            let v = if beta == 0.0 { s } else { beta * c[(i, j)] + s };
            c[(i, j)] = v;
            c[(j, i)] = v;
        }
    }
}

/// `C ← β C + A Bᵀ` for the symmetric result `A Bᵀ` (e.g. `(F P) Fᵀ` with `P`
/// symmetric): the lower triangle computed and mirrored, so the result is exactly
/// symmetric. With `beta = 0`, `C` is not read.
#[inline]
pub(crate) fn sym_mul_tr<R: Dim, K: Dim>(
    c: &mut OMatrix<f64, R, R>,
    beta: f64,
    a: &OMatrix<f64, R, K>,
    b: &OMatrix<f64, R, K>,
) where
    DefaultAllocator: Allocator<R, R> + Allocator<R, K>,
{
    let (n, k) = a.shape();
    for j in 0..n {
        for i in j..n {
            let mut s = 0.0;
            for r in 0..k {
                s += a[(i, r)] * b[(j, r)];
            }
            let v = if beta == 0.0 { s } else { beta * c[(i, j)] + s };
            c[(i, j)] = v;
            c[(j, i)] = v;
        }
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
            let mut l = a.clone();
            assert!(cholesky_in_place(&mut l));
            close(&(&l * l.transpose()), &a, 1e-13);
            assert!((0..n).all(|i| (i + 1..n).all(|j| l[(i, j)] == 0.0)));
            let want = a.determinant().ln();
            assert!((log_det(&l) - want).abs() <= 1e-12 * (1.0 + want.abs()));

            let b = randn(&mut rng, n, 3);
            let mut y = b.clone();
            lower_solve(&l, &mut y);
            close(&(&l * &y), &b, 1e-12);
            let mut x = b.clone();
            lower_tr_solve(&l, &mut x);
            close(&(l.transpose() * &x), &b, 1e-12);
            let mut inv = DMatrix::zeros(n, n);
            lower_inverse(&l, &mut inv);
            close(&(&l * &inv), &DMatrix::identity(n, n), 1e-12);

            let w = randn(&mut rng, 3, n);
            let mut c = a.clone();
            sub_gram(&mut c, &w);
            close(&c, &(&a - w.transpose() * &w), 1e-13);
            assert_eq!(c, c.transpose());
            let f = randn(&mut rng, n, n + 2);
            let vf = &a * &f;
            let mut q = DMatrix::identity(n + 2, n + 2);
            sym_tr_mul(&mut q, 2.0, &f, &vf);
            close(
                &q,
                &(DMatrix::identity(n + 2, n + 2) * 2.0 + f.transpose() * &a * &f),
                1e-12,
            );
            assert_eq!(q, q.transpose());
            let g = randn(&mut rng, n + 2, n);
            let ga = &g * &a;
            let mut p = DMatrix::identity(n + 2, n + 2);
            sym_mul_tr(&mut p, 0.5, &ga, &g);
            close(
                &p,
                &(DMatrix::identity(n + 2, n + 2) * 0.5 + &g * &a * g.transpose()),
                1e-12,
            );
            assert_eq!(p, p.transpose());
        }
    }

    #[test]
    fn cholesky_rejects_indefinite_and_singular_matrices() {
        let mut a = Matrix4::<f64>::identity();
        a[(2, 2)] = -1e-300;
        assert!(!cholesky_in_place(&mut a));
        let v = nalgebra::Vector4::new(1.0, 2.0, 0.5, 1.0);
        let mut s = v * v.transpose();
        s[(0, 0)] = 1.0;
        // Rank one with an exact zero second pivot: 4 − 2·2 = 0.
        assert!(!cholesky_in_place(&mut s));
        let mut nan = Matrix4::<f64>::identity();
        nan[(1, 1)] = f64::NAN;
        assert!(!cholesky_in_place(&mut nan));
    }
}
