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
    let mut cfg = SweepConfig::quick(7);
    assert!(!cfg.auto, "the evidence-tuned rows are asked for");
    cfg.auto = true;
    let one = sweep(1, &cfg);
    let two = sweep(2, &cfg);
    // Bit-for-bit identical results for 1 and 2 threads, the auto rows included.
    assert_eq!(
        serde_json::to_string(&one.results).unwrap(),
        serde_json::to_string(&two.results).unwrap()
    );
    // Without the auto rows, the other rows are bit-for-bit the same.
    let mut no_auto = cfg.clone();
    no_auto.auto = false;
    let three = sweep(2, &no_auto);
    let fixed: Vec<_> = one.results.rows.iter().filter(|r| !r.is_auto()).collect();
    assert_eq!(fixed, three.results.rows.iter().collect::<Vec<_>>());
    assert_eq!(
        serde_json::to_string(&fixed).unwrap(),
        serde_json::to_string(&three.results.rows).unwrap()
    );
    let r = &one.results;
    assert!(r.teacher.mean_cost.is_finite() && r.teacher.mean_cost > 0.0);
    assert!(r.teacher.certainty_equivalent >= r.teacher.mean_cost);
    // 2 methods × (2 σ² + auto) × 3 N, each method's auto rows after its other rows.
    assert_eq!(r.rows.len(), 2 * 3 * 3);
    let kinds: Vec<(&str, bool)> = r
        .rows
        .iter()
        .map(|x| (x.method.as_str(), x.is_auto()))
        .collect();
    let block = |m, a| std::iter::repeat_n((m, a), if a { 3 } else { 6 });
    let expected: Vec<(&str, bool)> = block("natural", false)
        .chain(block("natural", true))
        .chain(block("vanilla", false))
        .chain(block("vanilla", true))
        .collect();
    assert_eq!(kinds, expected);
    for (n, ss) in &one.subsets {
        let autos: Vec<_> = r.rows.iter().filter(|x| x.is_auto() && x.n == *n).collect();
        assert_eq!(autos.len(), 2);
        // Tuned once per subset, shared by both methods; σ² is the geometric mean.
        let t = autos[0].sigma2_tuned.as_ref().unwrap();
        assert_eq!(Some(t), autos[1].sigma2_tuned.as_ref());
        assert_eq!(t.len(), ss.len());
        let gm = (t.iter().map(|v| v.ln()).sum::<f64>() / t.len() as f64).exp();
        assert!((autos[0].sigma2 / gm - 1.0).abs() < 1e-12);
    }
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
        .find(|x| x.method == "natural" && !x.is_auto() && x.sigma2 == 1e4 && x.n == 10)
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

/// The exact evidence `Σ_n log p(Z^n)` of the demonstrations `demos` at `σ²`, computed by
/// an independent code path from the tuner's (the V-APCD's backward pass per sequence,
/// not the closed-loop filter of `apcd::evaluation`).
fn evidence(setup: &PaperSetup, demos: &apcd::Demonstrations, sigma2: f64) -> f64 {
    let model = setup.student_model(sigma2).unwrap();
    (0..demos.len())
        .map(|k| {
            apcd::linear::vanilla_component(&model, demos, k)
                .unwrap()
                .log_likelihood
        })
        .sum()
}

#[test]
fn tuned_sigma2_maximises_the_evidence_near_the_papers_value() {
    let setup = PaperSetup::default();
    let mut cfg = SweepConfig::quick(1);
    cfg.auto = true;
    cfg.sigma2 = vec![1e4];
    cfg.n = vec![1, 3, 10];
    cfg.max_subsets = Some(2);
    let out = sweep(2, &cfg);
    let pool: Vec<usize> = (0..setup.demo_pool).collect();
    let all = out.teacher_rollout.feature_demonstrations(&pool).unwrap();
    let mut checked = 0;
    for (n, ss) in &out.subsets {
        let row = out
            .results
            .rows
            .iter()
            .find(|r| r.is_auto() && r.n == *n)
            .unwrap();
        let tuned = row.sigma2_tuned.as_ref().unwrap();
        for (s, &t) in ss.iter().zip(tuned) {
            // The paper's experiment: the evidence of these demonstrations peaks near
            // σ² ≈ 10⁴, between 3·10³ and 3·10⁴.
            assert!((3e3..=3e4).contains(&t), "N = {n}, subset {s:?}: σ² = {t}");
            // A maximiser of the independently computed evidence.
            let d = all.select(s).unwrap();
            let at = evidence(&setup, &d, t);
            for f in [10f64.powf(-0.05), 10f64.powf(0.05)] {
                let near = evidence(&setup, &d, t * f);
                assert!(
                    at >= near,
                    "N = {n}: evidence {at} at {t} < {near} at {}",
                    t * f
                );
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 2 + 2 + 2);
}
