//! The path metrics (docs/path_metrics.md) against independent computations: DTW and the
//! discrete Fréchet distance against the enumeration of every monotone alignment of short
//! random paths; the swept area against the diagonal form of a quadrilateral's area and,
//! for a path and its vertical offset, the trapezoid rule in closed form.

use crate::common::{normal, rng};

use apcd::evaluation::{dtw, frechet, swept_area};
use rand_chacha::ChaCha8Rng;

fn random_path(rng: &mut ChaCha8Rng, len: usize, dim: usize) -> Vec<Vec<f64>> {
    (0..len)
        .map(|_| (0..dim).map(|_| normal(rng)).collect())
        .collect()
}

fn views(p: &[Vec<f64>]) -> Vec<&[f64]> {
    p.iter().map(Vec::as_slice).collect()
}

fn dist(x: &[f64], y: &[f64]) -> f64 {
    x.iter()
        .zip(y)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// An alignment: the index pairs it visits.
type Alignment = Vec<(usize, usize)>;

/// Every monotone alignment of `n` and `m` points, from `(0, 0)` to `(n−1, m−1)` with steps
/// (1,0), (0,1), (1,1), extending `so_far` (which ends at the current cell).
fn alignments(n: usize, m: usize, so_far: &mut Alignment, out: &mut Vec<Alignment>) {
    let (i, j) = *so_far.last().expect("starts at (0, 0)");
    if i == n - 1 && j == m - 1 {
        out.push(so_far.clone());
        return;
    }
    for (di, dj) in [(1, 0), (0, 1), (1, 1)] {
        if i + di < n && j + dj < m {
            so_far.push((i + di, j + dj));
            alignments(n, m, so_far, out);
            so_far.pop();
        }
    }
}

/// (min over alignments of the sum, min over alignments of the max, the number of
/// alignments) by enumeration.
fn brute_force(a: &[Vec<f64>], b: &[Vec<f64>]) -> (f64, f64, usize) {
    let mut all = Vec::new();
    alignments(a.len(), b.len(), &mut vec![(0, 0)], &mut all);
    let (mut best_sum, mut best_max) = (f64::INFINITY, f64::INFINITY);
    for w in &all {
        let d: Vec<f64> = w.iter().map(|&(i, j)| dist(&a[i], &b[j])).collect();
        best_sum = best_sum.min(d.iter().sum());
        best_max = best_max.min(d.iter().copied().fold(0.0, f64::max));
    }
    (best_sum, best_max, all.len())
}

#[test]
fn dtw_and_frechet_equal_the_enumeration_of_alignments() {
    let mut r = rng(2201);
    for case in 0..60 {
        let (n, m, dim) = (1 + case % 5, 1 + (case / 5) % 5, 1 + case % 3);
        let a = random_path(&mut r, n, dim);
        let b = random_path(&mut r, m, dim);
        let (sum, max, count) = brute_force(&a, &b);
        assert!(count >= 1);
        let got = dtw(&views(&a), &views(&b)).unwrap();
        assert!(
            (got - sum).abs() <= 1e-12 * sum.max(1.0),
            "case {case} ({n}x{m}, p={dim}): dtw {got} vs {sum}"
        );
        let got = frechet(&views(&a), &views(&b)).unwrap();
        assert!(
            (got - max).abs() <= 1e-12 * max.max(1.0),
            "case {case}: frechet {got} vs {max}"
        );
    }
}

#[test]
fn the_number_of_alignments_is_the_delannoy_number() {
    // The enumeration itself is checked: D(2,2) = 13, D(3,4) = 129 (pairs of 3 and 5 points).
    let count = |n, m| brute_force(&vec![vec![0.0]; n], &vec![vec![0.0]; m]).2;
    assert_eq!(count(3, 3), 13);
    assert_eq!(count(4, 5), 129);
}

#[test]
fn the_swept_area_equals_half_the_cross_product_of_the_diagonals() {
    // For a quadrilateral (p, q, r, s) the shoelace sum equals (r − p) × (s − q).
    let mut r = rng(2202);
    for len in [1, 2, 3, 10, 40] {
        let a = random_path(&mut r, len, 2);
        let b = random_path(&mut r, len, 2);
        let expected: f64 = (0..len.saturating_sub(1))
            .map(|t| {
                let (p, q, rr, s) = (&a[t], &a[t + 1], &b[t + 1], &b[t]);
                let d1 = [rr[0] - p[0], rr[1] - p[1]];
                let d2 = [s[0] - q[0], s[1] - q[1]];
                0.5 * (d1[0] * d2[1] - d1[1] * d2[0]).abs()
            })
            .sum();
        let got = swept_area(&views(&a), &views(&b)).unwrap();
        assert!(
            (got - expected).abs() <= 1e-12 * expected.max(1.0),
            "len {len}: {got} vs {expected}"
        );
    }
}

#[test]
fn the_swept_area_between_a_path_and_its_lift_is_the_trapezoid_rule() {
    // a_t = (x_t, 0), b_t = (x_t, h_t), x increasing, h > 0: trapezoids of area
    // (x_{t+1} − x_t)(h_t + h_{t+1})/2.
    let mut r = rng(2203);
    let len = 25;
    let mut x = vec![0.0];
    for _ in 1..len {
        x.push(x.last().unwrap() + 0.1 + normal(&mut r).abs());
    }
    let h: Vec<f64> = (0..len).map(|_| 0.2 + normal(&mut r).abs()).collect();
    let a: Vec<Vec<f64>> = x.iter().map(|&x| vec![x, 0.0]).collect();
    let b: Vec<Vec<f64>> = x.iter().zip(&h).map(|(&x, &h)| vec![x, h]).collect();
    let expected: f64 = (0..len - 1)
        .map(|t| (x[t + 1] - x[t]) * (h[t] + h[t + 1]) / 2.0)
        .sum();
    let got = swept_area(&views(&a), &views(&b)).unwrap();
    assert!(
        (got - expected).abs() <= 1e-12 * expected,
        "{got} vs {expected}"
    );
    // Symmetric in its arguments.
    assert!((swept_area(&views(&b), &views(&a)).unwrap() - got).abs() <= 1e-12 * got);
}
