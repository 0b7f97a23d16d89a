//! The small dense kernels shared by the policies, the simulation and the recursions:
//! column-major matrix–vector products with literal dimensions for the fixed sizes, the
//! quadratic form, the vectorisable exponential of relative log-weights and the weight
//! normalisers (see docs/derivation.md §3.5 for the mixture weights).

use nalgebra::DMatrix;

/// Whether the hot loops of the simulation and the mixture policy run their AVX2 build
/// (docs/derivation.md §3.5 for the mixture; BENCHMARKS.md for the speed): on x86-64
/// processors that have AVX2, unless the environment variable `APCD_SIMD` is `portable`
/// (read once). The AVX2 build performs the same operations in the same order, without
/// fused multiply–adds (Rust never contracts `a * b + c`), on four lanes per instruction
/// instead of SSE2's two, so both builds give the same numbers bit for bit.
// Only the x86-64 builds call it (through `avx2_or_portable!`).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) fn avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVX2.get_or_init(|| {
            std::env::var_os("APCD_SIMD").is_none_or(|v| v != "portable")
                && std::arch::is_x86_feature_detected!("avx2")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Defines a function whose body is compiled twice, for AVX2 and portably, and which runs
/// the AVX2 build where [`avx2`] says so (the same numbers bit for bit, see there):
///
/// ```text
/// avx2_or_portable! {
///     /// Docs.
///     fn name[const N: usize](x: &[f64], out: &mut [f64]) { body }
/// }
/// ```
///
/// The generic parameters (const parameters only) go in brackets, empty for none.
macro_rules! avx2_or_portable {
    (
        $(#[$attr:meta])*
        $vis:vis fn $name:ident [$(const $g:ident: $gt:ty),*]
            ($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block
    ) => {
        $(#[$attr])*
        $vis fn $name<$(const $g: $gt),*>($($arg: $ty),*) $(-> $ret)? {
            #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
            #[inline(always)]
            fn body<$(const $g: $gt),*>($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            #[allow(clippy::too_many_arguments)]
            #[target_feature(enable = "avx2")]
            fn body_avx2<$(const $g: $gt),*>($($arg: $ty),*) $(-> $ret)? {
                body::<$($g),*>($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            if $crate::linear::kernels::avx2() {
                // SAFETY: `avx2()` has checked that the processor has AVX2.
                return unsafe { body_avx2::<$($g),*>($($arg),*) };
            }
            body::<$($g),*>($($arg),*)
        }
    };
}
pub(crate) use avx2_or_portable;

avx2_or_portable! {
    /// Whether every entry is finite: without early exit, so that the common all-finite
    /// case is one vectorised pass (the AVX2 build where [`avx2`] says so).
    pub(crate) fn all_finite[](block: &[f64]) -> bool {
        block.iter().fold(true, |ok, v| ok & v.is_finite())
    }
}

/// Step `t`'s block of `len` entries of per-step data stored contiguously.
#[inline]
pub(crate) fn block(data: &[f64], t: usize, len: usize) -> &[f64] {
    &data[t * len..(t + 1) * len]
}

/// Rows up to which the kernels accumulate in a local array (registers after unrolling)
/// rather than through memory.
const LOCAL: usize = 8;

/// `acc[..rows] += A v` for a column-major `rows × cols` matrix `A`.
#[inline(always)]
fn accumulate(a: &[f64], rows: usize, cols: usize, v: &[f64], acc: &mut [f64]) {
    let acc = &mut acc[..rows];
    for (k, &vk) in v[..cols].iter().enumerate() {
        let col = &a[k * rows..(k + 1) * rows];
        for (o, &c) in acc.iter_mut().zip(col) {
            *o += c * vk;
        }
    }
}

/// `out += A v` for a column-major `rows × cols` matrix `A`: `out_i += Σ_k A_ik v_k`, the
/// terms added in the order `k = 0, 1, …`.
#[inline(always)]
pub(crate) fn matvec_acc(a: &[f64], rows: usize, cols: usize, v: &[f64], out: &mut [f64]) {
    if rows <= LOCAL {
        let mut acc = [0.0f64; LOCAL];
        acc[..rows].copy_from_slice(&out[..rows]);
        accumulate(a, rows, cols, v, &mut acc);
        out[..rows].copy_from_slice(&acc[..rows]);
    } else {
        accumulate(a, rows, cols, v, out);
    }
}

/// `out = A v + b` for a column-major `rows × cols` matrix `A`: starting from `b_i`, the
/// terms `A_ik v_k` added in the order `k = 0, 1, …`.
#[inline(always)]
pub(crate) fn affine(a: &[f64], rows: usize, cols: usize, v: &[f64], b: &[f64], out: &mut [f64]) {
    affine_noise(a, rows, cols, v, b, None, out);
}

/// `out = A v + b (+ L e)`: [`affine`] followed by the terms of `L e` (`L` square).
#[inline(always)]
pub(crate) fn affine_noise(
    a: &[f64],
    rows: usize,
    cols: usize,
    v: &[f64],
    b: &[f64],
    noise: Option<(&[f64], &[f64])>,
    out: &mut [f64],
) {
    if rows <= LOCAL {
        let mut acc = [0.0f64; LOCAL];
        acc[..rows].copy_from_slice(&b[..rows]);
        accumulate(a, rows, cols, v, &mut acc);
        if let Some((l, e)) = noise {
            accumulate(l, rows, rows, e, &mut acc);
        }
        out[..rows].copy_from_slice(&acc[..rows]);
    } else {
        out[..rows].copy_from_slice(&b[..rows]);
        accumulate(a, rows, cols, v, out);
        if let Some((l, e)) = noise {
            accumulate(l, rows, rows, e, out);
        }
    }
}

/// `vᵀ A v` for a column-major square `A`.
#[inline]
pub(crate) fn quad_form(a: &[f64], v: &[f64]) -> f64 {
    let n = v.len();
    let mut s = 0.0;
    for (c, &vc) in v.iter().enumerate() {
        let col = &a[c * n..(c + 1) * n];
        let mut d = 0.0;
        for i in 0..n {
            d += col[i] * v[i];
        }
        s += d * vc;
    }
    s
}

/// Resizes `out` to `rows × cols` unless it has that shape.
pub(crate) fn resize(out: &mut DMatrix<f64>, rows: usize, cols: usize) {
    if out.shape() != (rows, cols) {
        *out = DMatrix::zeros(rows, cols);
    }
}

/// `out[:, r] = A xs[:, r] + b` for every column, with literal dimensions for the gains
/// (`m × n`) of the table of fixed sizes (the kernels unroll).
pub(crate) fn block_affine(
    a: &[f64],
    rows: usize,
    cols: usize,
    xs: &[f64],
    b: &[f64],
    out: &mut [f64],
) {
    #[inline(always)]
    fn run(a: &[f64], rows: usize, cols: usize, xs: &[f64], b: &[f64], out: &mut [f64]) {
        for (u, x) in out.chunks_exact_mut(rows).zip(xs.chunks_exact(cols)) {
            affine(a, rows, cols, x, b, u);
        }
    }
    // `rows × cols` is `m × n` (a gain): the `(n, m)` of the table of fixed sizes.
    macro_rules! fixed {
        ($nn:literal, $mm:literal) => {
            run(a, $mm, $nn, xs, b, out)
        };
    }
    macro_rules! dynamic {
        ($nv:expr, $mv:expr) => {
            run(a, $mv, $nv, xs, b, out)
        };
    }
    super::dims::size_table!((cols, rows) fixed dynamic)
}

/// `dst[i·cols + c] = src[c·rows + i]`: a column-major `rows × cols` block as rows.
pub(crate) fn transpose_into(src: &[f64], rows: usize, cols: usize, dst: &mut Vec<f64>) {
    dst.clear();
    dst.resize(rows * cols, 0.0);
    for (c, col) in src.chunks_exact(rows).enumerate() {
        for (i, &v) in col.iter().enumerate() {
            dst[i * cols + c] = v;
        }
    }
}

/// Turns `R` sets of `N` unnormalised log-weights stored as rows (`lw[c·R + r]` is
/// component `c` of set `r`) into weights, in place: per set
/// `w_c = exp(lw_c − max) / Σ_k exp(lw_k − max)` (one [`exp_weight`] per component, none
/// for those below the largest by more than 72); uniform if all are `−∞`.
pub(crate) fn weights_from_log_rows(lw: &mut [f64], nc: usize, runs: usize) {
    let mut max = vec![f64::NEG_INFINITY; runs];
    for row in lw.chunks_exact(runs) {
        for (m, &v) in max.iter_mut().zip(row) {
            *m = m.max(v);
        }
    }
    let mut sum = vec![0.0; runs];
    for row in lw.chunks_exact_mut(runs) {
        for ((w, &m), s) in row.iter_mut().zip(&max).zip(sum.iter_mut()) {
            let d = *w - m;
            *w = if d < NEGLIGIBLE_LOG_WEIGHT {
                0.0
            } else {
                exp_weight(d)
            };
            *s += *w;
        }
    }
    let inv: Vec<f64> = sum.iter().map(|s| 1.0 / s).collect();
    let uniform = 1.0 / nc as f64;
    for row in lw.chunks_exact_mut(runs) {
        for ((w, &i), &m) in row.iter_mut().zip(&inv).zip(&max) {
            *w = if m == f64::NEG_INFINITY {
                uniform
            } else {
                *w * i
            };
        }
    }
}

/// Log-weights below the largest by more than this are given weight zero:
/// `e^{−72} ≈ 5·10⁻³²`, far below the rounding of the sum they would be added to.
pub(crate) const NEGLIGIBLE_LOG_WEIGHT: f64 = -72.0;

/// `e^d` for `d ∈ [−72, 0]` (a relative log-weight), within a few ulp of `f64::exp`,
/// written so that loops over it vectorise: `d = k ln 2 + r` with `k = round(d / ln 2)`
/// (by the `1.5·2⁵²` rounding trick), `|r| ≤ ln 2 / 2`, `e^r` by its Taylor series to
/// `r¹³` (truncation below `5·10⁻¹⁸`; Estrin's scheme), times `2^k` built from the
/// exponent bits. Outside the domain the result is meaningless (callers give such weights
/// 0 first).
#[inline(always)]
pub(crate) fn exp_weight(d: f64) -> f64 {
    // 1.5·2⁵²: adding and subtracting it rounds to an integer.
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    // ln 2 split as in fdlibm: `k·LN2_HI` is exact for |k| < 2¹¹.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // a_j = 1/j!, j = 0..13, evaluated by Estrin's scheme (short dependency chains, so
    // that the vectorised loop is not latency bound).
    const A: [f64; 14] = [
        1.0,
        1.0,
        0.5,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
        1.0 / 40_320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];
    let t = d * std::f64::consts::LOG2_E + MAGIC;
    let k = t - MAGIC;
    let r = (d - k * LN2_HI) - k * LN2_LO;
    let (r2, r4) = (r * r, r * r * (r * r));
    let r8 = r4 * r4;
    let q = |j: usize| A[j] + A[j + 1] * r;
    let low = (q(0) + q(2) * r2) + (q(4) + q(6) * r2) * r4;
    let high = (q(8) + q(10) * r2) + q(12) * r4;
    let p = low + high * r8;
    let ki = t.to_bits() as i64 - MAGIC.to_bits() as i64;
    p * f64::from_bits(((ki + 1023) as u64) << 52)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_weight_matches_exp_on_its_domain() {
        let mut worst: f64 = 0.0;
        let count = 200_000;
        for i in 0..=count {
            let d = NEGLIGIBLE_LOG_WEIGHT * i as f64 / count as f64;
            let (got, want) = (exp_weight(d), d.exp());
            worst = worst.max((got - want).abs() / want);
        }
        for d in [
            0.0,
            -1e-300,
            -0.5 * std::f64::consts::LN_2,
            -1.0,
            -71.999999,
        ] {
            let (got, want) = (exp_weight(d), d.exp());
            worst = worst.max((got - want).abs() / want);
        }
        assert!(worst <= 2.0 * f64::EPSILON, "relative error {worst:e}");
        assert_eq!(exp_weight(0.0), 1.0);
    }
}
