//! The quick sweep end to end: shapes, sanity of the numbers, the subset rule, and
//! bit-for-bit determinism across thread counts.

use apcd_experiment::setup::PaperSetup;
use apcd_experiment::subsets::subset_count;
use apcd_experiment::sweep::{run, SweepConfig, SweepOutput};

fn sweep(threads: usize, cfg: &SweepConfig) -> SweepOutput {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| run(&PaperSetup::default(), cfg, &|_, _| {}))
        .unwrap()
}

#[test]
fn quick_sweep_is_sane_and_deterministic() {
    let cfg = SweepConfig::quick(7);
    let one = sweep(1, &cfg);
    let two = sweep(2, &cfg);
    // Bit-for-bit identical results for 1 and 2 threads.
    assert_eq!(
        serde_json::to_string(&one.results).unwrap(),
        serde_json::to_string(&two.results).unwrap()
    );
    let r = &one.results;
    assert!(r.teacher.mean_cost.is_finite() && r.teacher.mean_cost > 0.0);
    assert!(r.teacher.certainty_equivalent >= r.teacher.mean_cost);
    assert_eq!(r.rows.len(), 2 * 2 * 3);
    for row in &r.rows {
        let p = subset_count(50, row.n, 0.01).min(4);
        assert_eq!(row.subsets, p, "{row:?}");
        for v in [
            row.ratio_mean,
            row.ratio_std,
            row.ratio_min,
            row.ratio_max,
            row.ce_ratio_mean,
        ] {
            assert!(v.is_finite(), "{row:?}");
        }
        assert!(
            row.ratio_min > 0.0
                && row.ratio_min <= row.ratio_mean
                && row.ratio_mean <= row.ratio_max
        );
        // The teacher is optimal for the risk-sensitive objective it was designed for, not for
        // the mean cost, but no learned policy should be wildly better than it.
        assert!(row.ratio_min > 0.5, "{row:?}");
    }
    // The N-APCD with enough data and a broad prior is close to the teacher (the paper's
    // finding); anything far off would mean a broken pipeline.
    let best = r
        .rows
        .iter()
        .find(|x| x.method == "natural" && x.sigma2 == 1e4 && x.n == 10)
        .unwrap();
    assert!(best.ratio_mean < 1.5, "{best:?}");
    // Figure 3's highlighted policies: both methods at σ² = 10⁴, N = 3.
    assert_eq!(one.highlight.len(), 2);
    for h in &one.highlight {
        assert_eq!(
            (
                h.sigma2,
                h.demos.len(),
                h.paths.len(),
                h.student_costs.len()
            ),
            (1e4, 3, 100, 100)
        );
    }
}

#[test]
fn same_seed_same_results_other_seed_other_noise() {
    let mut cfg = SweepConfig::quick(3);
    cfg.sigma2 = vec![1e4];
    cfg.n = vec![3];
    cfg.max_subsets = Some(2);
    let a = sweep(2, &cfg);
    let b = sweep(2, &cfg);
    assert_eq!(a.results, b.results);
    cfg.seed = 4;
    let c = sweep(2, &cfg);
    assert_ne!(a.results.teacher, c.results.teacher);
}

#[test]
fn bad_configurations_are_errors() {
    let setup = PaperSetup::default();
    let mut cfg = SweepConfig::quick(1);
    cfg.n = vec![0];
    assert!(run(&setup, &cfg, &|_, _| {})
        .unwrap_err()
        .to_string()
        .contains("N = 0"));
    let mut cfg = SweepConfig::quick(1);
    cfg.sigma2 = vec![-1.0];
    assert!(run(&setup, &cfg, &|_, _| {})
        .unwrap_err()
        .to_string()
        .contains("σ²"));
}
