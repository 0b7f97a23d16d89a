//! Compile-time dimensions for the hot loops.
//!
//! The recursions are written once, generic over nalgebra dimension types. At the entry
//! points, common small `(n, m, p)` are dispatched to fixed-size (`Const`) matrices,
//! which live on the stack and whose products are unrolled; every other size runs the
//! same code with `Dyn` dimensions. Measured on the paper's `n = 4, m = 2, p = 2`, the
//! fixed-size path is several times faster (BENCHMARKS.md).

use nalgebra::allocator::Allocator;
use nalgebra::{DMatrix, DVector, DefaultAllocator, Dim, OMatrix, OVector, U1};

/// Declares `$name` as an alias of a list of allocator bounds on `DefaultAllocator` (the
/// trait and its blanket implementation from one list).
macro_rules! allocator_alias {
    ($(#[$doc:meta])* $name:ident<$($g:ident),+>: $($bound:path),+ $(,)?) => {
        $(#[$doc])*
        pub(crate) trait $name<$($g: Dim),+>: $($bound +)+ {}

        impl<$($g: Dim),+> $name<$($g),+> for DefaultAllocator where
            DefaultAllocator: $($bound +)+
        {
        }
    };
}

allocator_alias! {
    /// Every allocator the recursions need for state (`N`), action (`M`), joint (`D = N+M`)
    /// and feature (`P`) dimensions.
    Alloc<N, M, D, P>:
        Allocator<N, N>, Allocator<N, M>, Allocator<N, D>, Allocator<N, P>,
        Allocator<M, N>, Allocator<M, M>, Allocator<M, D>, Allocator<M, P>,
        Allocator<D, N>, Allocator<D, M>, Allocator<D, D>, Allocator<D, P>,
        Allocator<P, N>, Allocator<P, M>, Allocator<P, D>, Allocator<P, P>,
        Allocator<N>, Allocator<M>, Allocator<D>, Allocator<P>,
        Allocator<U1, N>, Allocator<U1, M>, Allocator<U1, D>, Allocator<U1, P>,
}

allocator_alias! {
    /// The allocators of an emission factor of joint (`D`) and feature (`P`) dimensions
    /// (`emission::EmissionFactor`).
    EmissionAlloc<D, P>:
        Allocator<P, D>, Allocator<P, P>, Allocator<D, P>, Allocator<D, D>, Allocator<P>,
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

/// **The table of fixed sizes** `(n, m, p)`: the one list every fixed-size dispatch of the
/// library is generated from. `size_table!((n, m, p) fixed dynamic)` is a `match` calling
/// `fixed!(N, M, P)` (literals) for the listed sizes and `dynamic!(n, m, p)` otherwise;
/// `size_table!((n, m) fixed dynamic)` matches the `(n, m)` of the entries (state and
/// action dimensions only), calling `fixed!(N, M)` or `dynamic!(n, m)`.
///
/// The entries are the point mass moving in one, two and three dimensions, observed
/// through its position: `(2, 1, 1)`, `(4, 2, 2)` — the paper's size and that of every
/// shipped example and recorded data set — and `(6, 3, 3)`. Each entry is compiled into
/// every recursion, the simulation and the mixture kernel, and costs the library's build
/// several seconds on two cores, and the same again in its unit-test build (BENCHMARKS.md,
/// "Build and test time of a fresh clone"); other sizes run the same code on `Dyn`
/// matrices, 2–10× slower for small models. To make a size fast, add it here:
/// `fixed_vs_dyn` checks every entry against the `Dyn` path.
macro_rules! size_table {
    ($($rest:tt)*) => {
        $crate::linear::dims::size_match!(
            { $($rest)* }
            (2, 1, 1) (4, 2, 2) (6, 3, 3)
        )
    };
}
pub(crate) use size_table;

/// The `match` of [`size_table`] over its entries.
macro_rules! size_match {
    ({ ($n:expr, $m:expr, $p:expr) $fixed:ident $dynamic:ident }
     $(($nn:literal, $mm:literal, $pp:literal))*) => {
        match ($n, $m, $p) {
            $(($nn, $mm, $pp) => $fixed!($nn, $mm, $pp),)*
            (n, m, p) => $dynamic!(n, m, p),
        }
    };
    ({ ($n:expr, $m:expr) $fixed:ident $dynamic:ident }
     $(($nn:literal, $mm:literal, $pp:literal))*) => {{
        // Entries that share `(n, m)` (none at present) would repeat a pattern.
        #[allow(unreachable_patterns, unused_variables)]
        let r = match ($n, $m) {
            $(($nn, $mm) => $fixed!($nn, $mm),)*
            (n, m) => $dynamic!(n, m),
        };
        r
    }};
}
pub(crate) use size_match;

/// Calls `$f(dims, args…)` with fixed-size dimensions for the sizes of [`size_table`] and
/// `Dyn` dimensions otherwise.
macro_rules! dispatch {
    ($n:expr, $m:expr, $p:expr, $f:ident($($arg:expr),* $(,)?)) => {{
        use nalgebra::{Const, Dyn};
        use $crate::linear::dims::Dims;
        macro_rules! fixed {
            ($nn:literal, $mm:literal, $pp:literal) => {
                $f(Dims { n: Const::<$nn>, m: Const::<$mm>, d: Const::<{ $nn + $mm }>, p: Const::<$pp> }, $($arg),*)
            };
        }
        macro_rules! dynamic {
            ($nv:expr, $mv:expr, $pv:expr) => {
                $f(Dims { n: Dyn($nv), m: Dyn($mv), d: Dyn($nv + $mv), p: Dyn($pv) }, $($arg),*)
            };
        }
        $crate::linear::dims::size_table!(($n, $m, $p) fixed dynamic)
    }};
}
pub(crate) use dispatch;

/// `Dims` of `Dyn` dimensions: the path every size outside [`size_table`] takes, forced
/// for any size by the tests that compare it with the fixed-size path.
#[cfg(test)]
pub(crate) fn dyn_dims(
    n: usize,
    m: usize,
    p: usize,
) -> Dims<nalgebra::Dyn, nalgebra::Dyn, nalgebra::Dyn, nalgebra::Dyn> {
    use nalgebra::Dyn;
    Dims {
        n: Dyn(n),
        m: Dyn(m),
        d: Dyn(n + m),
        p: Dyn(p),
    }
}
