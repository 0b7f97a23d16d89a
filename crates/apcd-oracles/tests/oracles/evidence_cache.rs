//! The prior evidence with one covariance pass shared by the demonstrations of one
//! observation pattern, and the evidence cache that tunes many subsets of the same
//! demonstrations: the same values, bit for bit, as one filter per demonstration and as
//! `tune` on the selected demonstrations; and the values are the joint density's.

use crate::common;

use apcd::evaluation::{
    closed_loop_log_likelihood, log_evidence, prior_policy, tune, EvidenceCache, TuneParam,
    TuneSettings,
};
use apcd::linear::vanilla_component;
use apcd::Demonstrations;
use common::*;
use rand::RngExt;

/// `sequences` demonstrations of `steps` steps: every feature observed, except that with
/// `whole_missing` the steps `t ≡ 2 (mod 3)` are missing entirely in every sequence (one
/// pattern, all features or none at each step), and with `partial` the first feature of
/// sequence 1 is missing at step 1 (a pattern of its own that observes part of a step).
fn demos(
    r: &mut rand_chacha::ChaCha8Rng,
    sequences: usize,
    steps: usize,
    p: usize,
    whole_missing: bool,
    partial: bool,
) -> Demonstrations {
    let seqs = (0..sequences)
        .map(|s| {
            (0..steps)
                .map(|t| {
                    (0..p)
                        .map(|i| {
                            let v = 1.5 * normal(r);
                            let gone = (whole_missing && t % 3 == 2)
                                || (partial && s == 1 && t == 1 && i == 0);
                            (!gone).then_some(v)
                        })
                        .collect()
                })
                .collect()
        })
        .collect();
    Demonstrations::new(p, seqs).unwrap()
}

fn options(n: usize, m: usize, p: usize, horizon: usize, time_varying: bool) -> ModelOptions {
    ModelOptions {
        n,
        m,
        p,
        horizon,
        time_varying,
        q_rank: n,
        p0_rank: n,
    }
}

#[test]
fn shared_covariance_pass_gives_the_filters_values_bit_for_bit() {
    // (4, 2, 2) is the paper's size and (2, 1, 1) another entry of the size table (fixed-size
    // path); (3, 2, 2) and (2, 2, 3) are outside it (`Dyn` path).
    let sizes = [(4, 2, 2), (2, 1, 1), (3, 2, 2), (2, 2, 3)];
    let mut checked = 0;
    for (k, &(n, m, p)) in sizes.iter().enumerate() {
        for (case, (whole, partial)) in [(false, false), (true, false), (true, true)]
            .into_iter()
            .enumerate()
        {
            for tv in [false, true] {
                let seed = 4000 + 100 * k as u64 + 10 * case as u64 + tv as u64;
                let mut r = rng(seed);
                let model = random_model(&mut r, options(n, m, p, 12, tv));
                let d = demos(&mut r, 4, 13, p, whole, partial);
                let prior = prior_policy(&model);
                let shared = log_evidence(&model, &d).unwrap();
                for (s, &v) in shared.iter().enumerate() {
                    let one = closed_loop_log_likelihood(&model, &prior, &d, s).unwrap();
                    assert_eq!(
                        v.to_bits(),
                        one.to_bits(),
                        "seed {seed} ({n}, {m}, {p}) seq {s}: {v} vs {one}"
                    );
                    // And it is the evidence: the V-APCD's backward pass computes it
                    // independently.
                    let c = vanilla_component(&model, &d, s).unwrap().log_likelihood;
                    assert!(
                        (v - c).abs() <= 1e-8 * (1.0 + c.abs()),
                        "seed {seed}: {v} vs {c}"
                    );
                    checked += 1;
                }
            }
        }
    }
    assert_eq!(checked, 4 * 3 * 2 * 4);
}

#[test]
fn larger_fixed_size_agrees_to_rounding() {
    // (6, 3, 3) is in the size table, but nalgebra multiplies dynamic matrices of more
    // than 5 rows and columns by another kernel, so only agreement to rounding holds.
    let mut r = rng(4900);
    let model = random_model(&mut r, options(6, 3, 3, 10, true));
    let d = demos(&mut r, 3, 11, 3, true, false);
    let prior = prior_policy(&model);
    for (s, v) in log_evidence(&model, &d).unwrap().into_iter().enumerate() {
        let one = closed_loop_log_likelihood(&model, &prior, &d, s).unwrap();
        assert!((v - one).abs() <= 1e-12 * (1.0 + one.abs()), "{v} vs {one}");
    }
}

#[test]
fn cached_tuning_is_tune_on_the_selected_demonstrations() {
    let mut r = rng(4700);
    let model = random_model(&mut r, options(4, 2, 2, 30, false));
    let pool = demos(&mut r, 8, 31, 2, false, false);
    let settings = TuneSettings {
        grid_step: 0.5,
        tolerance: 1e-3,
        sweeps: 1,
        ranges: vec![(TuneParam::Sigma2, -3.0, 3.0)],
    };
    let cache = EvidenceCache::new(&model, &pool, &[TuneParam::Sigma2]).unwrap();
    // Half of the grid computed ahead, as the sweep does, from two threads.
    let grid = cache.grid_points(&settings);
    assert_eq!(grid.len(), 1 + 13);
    let all: Vec<usize> = (0..pool.len()).collect();
    std::thread::scope(|s| {
        for half in grid.chunks(7) {
            let (cache, all) = (&cache, &all);
            s.spawn(move || {
                for x in half {
                    cache.prefetch(x, all);
                }
            });
        }
    });
    // Random subsets, overlapping and repeated, tuned from two threads.
    let subsets: Vec<Vec<usize>> = (0..12)
        .map(|k| {
            let size = 1 + k % 4;
            let mut s: Vec<usize> = (0..size).map(|_| r.random_range(0..pool.len())).collect();
            s.sort_unstable();
            s.dedup();
            s
        })
        .collect();
    let cached: Vec<_> = std::thread::scope(|sc| {
        let handles: Vec<_> = subsets
            .chunks(6)
            .map(|chunk| {
                let (cache, settings) = (&cache, &settings);
                sc.spawn(move || {
                    chunk
                        .iter()
                        .map(|s| cache.tune(s, settings).unwrap())
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap())
            .collect()
    });
    for (s, c) in subsets.iter().zip(&cached) {
        let direct = tune(
            &model,
            &pool.select(s).unwrap(),
            &[TuneParam::Sigma2],
            &settings,
        )
        .unwrap();
        assert_eq!(c.values, direct.values, "subset {s:?}");
        assert_eq!(c.log_evidence.to_bits(), direct.log_evidence.to_bits());
        assert_eq!(c.evaluations, direct.evaluations);
        assert_eq!(c.at_bound, direct.at_bound);
        // The value is a maximiser of the evidence computed sequence by sequence.
        let ev = |l: f64| -> f64 {
            let m = apcd::evaluation::apply_params(
                model.params(),
                &[(TuneParam::Sigma2, 10f64.powf(l))],
            )
            .unwrap();
            s.iter()
                .map(|&k| vanilla_component(&m, &pool, k).unwrap().log_likelihood)
                .sum()
        };
        let best = c.values[0].1.log10();
        for near in [best - 0.02, best + 0.02] {
            if (-3.0..=3.0).contains(&near) {
                assert!(ev(best) >= ev(near), "{s:?}: σ² = 10^{best}");
            }
        }
    }
    assert!(cache.tune(&[], &settings).is_err());
}
