//! Compile-time dimensions for the hot loops.
//!
//! The recursions are written once, generic over nalgebra dimension types. At the entry
//! points, common small `(n, m, p)` are dispatched to fixed-size (`Const`) matrices,
//! which live on the stack and whose products are unrolled; every other size runs the
//! same code with `Dyn` dimensions. Measured on the paper's `n = 4, m = 2, p = 2`, the
//! fixed-size path is several times faster (BENCHMARKS.md).

use nalgebra::allocator::Allocator;
use nalgebra::{DMatrix, DVector, DefaultAllocator, Dim, OMatrix, OVector, U1};

/// Every allocator the recursions need for state (`N`), action (`M`), joint (`D = N+M`)
/// and feature (`P`) dimensions.
pub(crate) trait Alloc<N: Dim, M: Dim, D: Dim, P: Dim>:
    Allocator<N, N>
    + Allocator<N, M>
    + Allocator<N, D>
    + Allocator<N, P>
    + Allocator<M, N>
    + Allocator<M, M>
    + Allocator<M, D>
    + Allocator<M, P>
    + Allocator<D, N>
    + Allocator<D, M>
    + Allocator<D, D>
    + Allocator<D, P>
    + Allocator<P, N>
    + Allocator<P, M>
    + Allocator<P, D>
    + Allocator<P, P>
    + Allocator<N>
    + Allocator<M>
    + Allocator<D>
    + Allocator<P>
    + Allocator<U1, N>
    + Allocator<U1, M>
    + Allocator<U1, D>
    + Allocator<U1, P>
{
}

impl<N: Dim, M: Dim, D: Dim, P: Dim> Alloc<N, M, D, P> for DefaultAllocator where
    DefaultAllocator: Allocator<N, N>
        + Allocator<N, M>
        + Allocator<N, D>
        + Allocator<N, P>
        + Allocator<M, N>
        + Allocator<M, M>
        + Allocator<M, D>
        + Allocator<M, P>
        + Allocator<D, N>
        + Allocator<D, M>
        + Allocator<D, D>
        + Allocator<D, P>
        + Allocator<P, N>
        + Allocator<P, M>
        + Allocator<P, D>
        + Allocator<P, P>
        + Allocator<N>
        + Allocator<M>
        + Allocator<D>
        + Allocator<P>
        + Allocator<U1, N>
        + Allocator<U1, M>
        + Allocator<U1, D>
        + Allocator<U1, P>
{
}

/// The four dimensions of a linear-Gaussian model, as dimension values.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Dims<N, M, D, P> {
    pub n: N,
    pub m: M,
    pub d: D,
    pub p: P,
}

/// Copies a `DMatrix` of matching shape into a matrix of dimension types `R × C`.
#[inline]
pub(crate) fn typed<R: Dim, C: Dim>(a: &DMatrix<f64>, r: R, c: C) -> OMatrix<f64, R, C>
where
    DefaultAllocator: Allocator<R, C>,
{
    OMatrix::from_column_slice_generic(r, c, a.as_slice())
}

/// Copies a `DVector` of matching length into a vector of dimension type `R`.
#[inline]
pub(crate) fn typed_v<R: Dim>(v: &DVector<f64>, r: R) -> OVector<f64, R>
where
    DefaultAllocator: Allocator<R>,
{
    OVector::from_column_slice_generic(r, U1, v.as_slice())
}

/// Calls `$f(dims, args…)` with fixed-size dimensions for common `(n, m, p)` and `Dyn`
/// dimensions otherwise.
macro_rules! dispatch {
    ($n:expr, $m:expr, $p:expr, $f:ident($($arg:expr),* $(,)?)) => {{
        use nalgebra::{Const, Dyn};
        use $crate::linear::dims::Dims;
        macro_rules! fixed {
            ($nn:literal, $mm:literal, $pp:literal) => {
                $f(Dims { n: Const::<$nn>, m: Const::<$mm>, d: Const::<{ $nn + $mm }>, p: Const::<$pp> }, $($arg),*)
            };
        }
        match ($n, $m, $p) {
            (1, 1, 1) => fixed!(1, 1, 1),
            (2, 1, 1) => fixed!(2, 1, 1),
            (2, 1, 2) => fixed!(2, 1, 2),
            (2, 2, 2) => fixed!(2, 2, 2),
            (3, 1, 1) => fixed!(3, 1, 1),
            (4, 2, 2) => fixed!(4, 2, 2),
            (4, 2, 4) => fixed!(4, 2, 4),
            (6, 3, 3) => fixed!(6, 3, 3),
            (n, m, p) => $f(Dims { n: Dyn(n), m: Dyn(m), d: Dyn(n + m), p: Dyn(p) }, $($arg),*),
        }
    }};
}
pub(crate) use dispatch;
