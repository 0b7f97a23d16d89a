//! Which subsets of the demonstrations the learner is given (docs/derivation.md §5).
//!
//! For each `N` the learner draws `P` distinct `N`-subsets of the `pool` demonstration
//! experiments, `P` the least number such that the chance that some given experiment is in
//! none of them stays below a threshold (1 %):
//!
//! `Π_{i=0}^{P−1} (A − i)/(B − i) ≤ 0.01`,  `B = C(pool, N)`,  `A = C(pool − 1, N)`,
//!
//! the probability that `P` distinct subsets drawn uniformly all avoid the experiment. If
//! that needs more subsets than exist, all `B` subsets are used.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The random stream of the subset draws for `N` is `SUBSET_STREAM + N` (the experiments'
/// noise uses stream 0).
const SUBSET_STREAM: u64 = 1000;

/// `C(n, k)` as a float (exact for the sizes used here, up to `C(50, 25) ≈ 1.3·10¹⁴`).
pub fn binomial(n: usize, k: usize) -> f64 {
    if k > n {
        return 0.0;
    }
    let k = k.min(n - k);
    (0..k)
        .fold(1.0, |acc, i| acc * (n - i) as f64 / (i + 1) as f64)
        .round()
}

/// The least `P` with `Π_{i<P} (A−i)/(B−i) ≤ threshold` (capped at `B`, all subsets).
///
/// ```
/// use apcd_experiment::subsets::subset_count;
/// let p: Vec<usize> = [1, 2, 3, 5, 10, 20, 50].iter().map(|&n| subset_count(50, n, 0.01)).collect();
/// assert_eq!(p, [50, 108, 75, 44, 21, 10, 1]);
/// ```
pub fn subset_count(pool: usize, n: usize, threshold: f64) -> usize {
    assert!(n >= 1 && n <= pool, "subset size must be in 1..=pool");
    let b = binomial(pool, n);
    let a = binomial(pool - 1, n);
    let mut prob = 1.0;
    let mut p = 0usize;
    while (p as f64) < b {
        prob *= (a - p as f64) / (b - p as f64);
        p += 1;
        if prob <= threshold {
            return p;
        }
    }
    b as usize
}

/// `count` distinct `n`-subsets of `0..pool`, each sorted, in the order drawn: every
/// subset is a uniform draw (partial Fisher–Yates) and duplicates are drawn again. When
/// `count` equals `C(pool, n)` (all subsets), they are listed in lexicographic order
/// instead of drawn.
pub fn draw_subsets(pool: usize, n: usize, count: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<usize>> {
    let total = binomial(pool, n);
    assert!(
        count as f64 <= total,
        "cannot draw {count} distinct subsets of {total}"
    );
    if count as f64 == total {
        return all_subsets(pool, n);
    }
    let mut seen = std::collections::BTreeSet::new();
    let mut out = Vec::with_capacity(count);
    let mut idx: Vec<usize> = (0..pool).collect();
    while out.len() < count {
        for i in 0..n {
            let j = i + rng.random_range(0..pool - i);
            idx.swap(i, j);
        }
        let mut s = idx[..n].to_vec();
        s.sort_unstable();
        if seen.insert(s.clone()) {
            out.push(s);
        }
    }
    out
}

/// All `n`-subsets of `0..pool` in lexicographic order.
pub fn all_subsets(pool: usize, n: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut s: Vec<usize> = (0..n).collect();
    loop {
        out.push(s.clone());
        // Advance to the next combination.
        let mut i = n;
        loop {
            if i == 0 {
                return out;
            }
            i -= 1;
            if s[i] < pool - n + i {
                break;
            }
            if i == 0 {
                return out;
            }
        }
        s[i] += 1;
        for j in i + 1..n {
            s[j] = s[j - 1] + 1;
        }
    }
}

/// One set of subsets per `N` of `ns`, drawn from `pool` demonstrations with stream
/// `SUBSET_STREAM + N` of `seed` (so each `N`'s subsets do not depend on the other `N`s),
/// [`subset_count`] of them at the 1 % threshold, at most `max_subsets` if given; reused
/// for every `σ²` and both methods.
pub fn draw_all_subsets(
    pool: usize,
    ns: &[usize],
    seed: u64,
    max_subsets: Option<usize>,
) -> Vec<(usize, Vec<Vec<usize>>)> {
    ns.iter()
        .map(|&n| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(SUBSET_STREAM + n as u64);
            let mut s = draw_subsets(pool, n, subset_count(pool, n, 0.01), &mut rng);
            if let Some(k) = max_subsets {
                s.truncate(k);
            }
            (n, s)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn counts_match_the_paper() {
        let p: Vec<usize> = [1, 2, 3, 5, 10, 20, 50]
            .iter()
            .map(|&n| subset_count(50, n, 0.01))
            .collect();
        assert_eq!(p, [50, 108, 75, 44, 21, 10, 1]);
    }

    #[test]
    fn the_rule_is_the_least_count() {
        // One subset fewer leaves the miss probability above 1 %.
        for n in [2usize, 3, 5, 10, 20] {
            let p = subset_count(50, n, 0.01);
            let (a, b) = (binomial(49, n), binomial(50, n));
            let miss = |k: usize| (0..k).fold(1.0, |acc, i| acc * (a - i as f64) / (b - i as f64));
            assert!(miss(p) <= 0.01 && miss(p - 1) > 0.01, "n = {n}");
        }
    }

    #[test]
    fn draws_are_distinct_sorted_and_in_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for (n, count) in [(1, 50), (2, 108), (3, 75), (10, 21), (50, 1)] {
            let subs = draw_subsets(50, n, count, &mut rng);
            assert_eq!(subs.len(), count);
            let set: std::collections::BTreeSet<_> = subs.iter().cloned().collect();
            assert_eq!(set.len(), count);
            for s in &subs {
                assert_eq!(s.len(), n);
                assert!(s.windows(2).all(|w| w[0] < w[1]) && s.iter().all(|&i| i < 50));
            }
        }
        assert_eq!(
            all_subsets(4, 2),
            vec![
                vec![0, 1],
                vec![0, 2],
                vec![0, 3],
                vec![1, 2],
                vec![1, 3],
                vec![2, 3]
            ]
        );
        assert_eq!(all_subsets(3, 3), vec![vec![0, 1, 2]]);
    }

    #[test]
    fn draws_are_reproducible() {
        let a = draw_subsets(50, 3, 75, &mut ChaCha8Rng::seed_from_u64(9));
        let b = draw_subsets(50, 3, 75, &mut ChaCha8Rng::seed_from_u64(9));
        assert_eq!(a, b);
    }
}
