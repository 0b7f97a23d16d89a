//! What the sweep reports (docs/derivation.md §5): cost ratios against the teacher and risk-sensitive
//! certainty equivalents, per `(method, σ², N)`.

use serde::{Deserialize, Serialize};

/// The risk-sensitive certainty equivalent `(2/λ) · log mean_i exp(λ J_i / 2)`, computed
/// with log-sum-exp (the exponentials overflow otherwise); `λ = 0` gives the mean.
///
/// ```
/// use apcd_experiment::report::certainty_equivalent;
/// assert_eq!(certainty_equivalent(&[2.0, 4.0], 0.0), 3.0);
/// let ce = certainty_equivalent(&[1e7, 1e7 + 1.0], 1e-4);
/// assert!(ce.is_finite() && ce > 1e7 && ce < 1e7 + 1.0);
/// ```
pub fn certainty_equivalent(costs: &[f64], risk: f64) -> f64 {
    assert!(!costs.is_empty(), "no costs");
    let mean = costs.iter().sum::<f64>() / costs.len() as f64;
    if risk == 0.0 {
        return mean;
    }
    let a: Vec<f64> = costs.iter().map(|j| 0.5 * risk * j).collect();
    let lse = apcd::log_sum_exp(&a);
    (2.0 / risk) * (lse - (costs.len() as f64).ln())
}

/// The arithmetic mean.
pub fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

/// The sample standard deviation (`n − 1` in the denominator), 0 for one value.
pub fn sample_std(xs: &[f64]) -> f64 {
    if xs.len() < 2 {
        return 0.0;
    }
    let m = mean(xs);
    (xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (xs.len() - 1) as f64).sqrt()
}

/// The teacher's performance on the `M` experiments.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TeacherSummary {
    /// `mean_i J_i`.
    pub mean_cost: f64,
    /// `(2/λ) log mean_i exp(λ J_i / 2)`.
    pub certainty_equivalent: f64,
}

/// One `(method, σ², N)` cell of the sweep, over its `P` subsets.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// `"natural"` or `"vanilla"`.
    pub method: String,
    /// The prior variance `σ²`.
    pub sigma2: f64,
    /// The number of demonstrations `N`.
    pub n: usize,
    /// `P`, the number of subsets evaluated.
    pub subsets: usize,
    /// Mean over subsets of `mean_J(student) / mean_J(teacher)`.
    pub ratio_mean: f64,
    /// Sample standard deviation of that ratio over subsets (0 for one subset).
    pub ratio_std: f64,
    /// Smallest ratio.
    pub ratio_min: f64,
    /// Largest ratio.
    pub ratio_max: f64,
    /// Mean over subsets of `CE(student) / CE(teacher)`.
    pub ce_ratio_mean: f64,
}

impl Row {
    /// Summarises the per-subset ratios and certainty-equivalent ratios of one cell.
    pub fn new(method: &str, sigma2: f64, n: usize, ratios: &[f64], ce_ratios: &[f64]) -> Self {
        Self {
            method: method.to_string(),
            sigma2,
            n,
            subsets: ratios.len(),
            ratio_mean: mean(ratios),
            ratio_std: sample_std(ratios),
            ratio_min: ratios.iter().copied().fold(f64::INFINITY, f64::min),
            ratio_max: ratios.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ce_ratio_mean: mean(ce_ratios),
        }
    }
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// The teacher's cost and certainty equivalent.
    pub teacher: TeacherSummary,
    /// One row per `(method, σ², N)`, natural first, then by `σ²` and `N`.
    pub rows: Vec<Row>,
}

impl Results {
    /// The rows as CSV with a header line (the same columns as `results.json`).
    pub fn to_csv(&self) -> String {
        let mut s = String::from(
            "method,sigma2,n,subsets,ratio_mean,ratio_std,ratio_min,ratio_max,ce_ratio_mean\n",
        );
        for r in &self.rows {
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{}\n",
                r.method,
                r.sigma2,
                r.n,
                r.subsets,
                r.ratio_mean,
                r.ratio_std,
                r.ratio_min,
                r.ratio_max,
                r.ce_ratio_mean
            ));
        }
        s
    }

    /// A fixed-width summary table for the terminal.
    pub fn table(&self) -> String {
        let mut s = format!(
            "teacher: mean cost {:.6e}, certainty equivalent {:.6e}\n\n{:<8} {:>8} {:>4} {:>4} {:>11} {:>10} {:>10} {:>10} {:>10}\n",
            self.teacher.mean_cost, self.teacher.certainty_equivalent, "method", "sigma2", "N", "P", "ratio", "std", "min", "max", "CE ratio"
        );
        for r in &self.rows {
            s.push_str(&format!(
                "{:<8} {:>8.0e} {:>4} {:>4} {:>11.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4}\n",
                r.method,
                r.sigma2,
                r.n,
                r.subsets,
                r.ratio_mean,
                r.ratio_std,
                r.ratio_min,
                r.ratio_max,
                r.ce_ratio_mean
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn certainty_equivalent_is_stable_and_bounded() {
        let costs = [3.0e6, 3.1e6, 2.9e6, 5.0e6];
        let ce = certainty_equivalent(&costs, 1e-4);
        // Jensen: mean ≤ CE ≤ max.
        assert!(ce >= mean(&costs) && ce <= 5.0e6);
        // Costs where the naive exp(λJ/2) overflows: still finite and within [mean, max].
        let big = [1.5e7, 2.0e7, 1.8e7];
        assert!((0.5e-4 * 2.0e7f64).exp().is_infinite());
        let ce_big = certainty_equivalent(&big, 1e-4);
        assert!(
            ce_big.is_finite() && ce_big >= mean(&big) && ce_big <= 2.0e7,
            "{ce_big}"
        );
        // Small λ: CE ≈ mean + (λ/4)·Var(J) (second-order expansion of the log-mean-exp).
        let var = sample_std(&costs).powi(2) * 3.0 / 4.0; // population variance
        let ce_small = certainty_equivalent(&costs, 1e-12);
        assert!(
            (ce_small - mean(&costs) - 0.25e-12 * var).abs() < 1e-3,
            "{ce_small}"
        );
        // Equal costs: CE is that cost for any λ.
        assert!((certainty_equivalent(&[7.0; 5], 0.3) - 7.0).abs() < 1e-12);
    }

    #[test]
    fn rows_summarise() {
        let r = Row::new("natural", 1e4, 3, &[1.0, 2.0, 3.0], &[1.0, 1.0, 4.0]);
        assert_eq!(
            (
                r.subsets,
                r.ratio_mean,
                r.ratio_std,
                r.ratio_min,
                r.ratio_max,
                r.ce_ratio_mean
            ),
            (3, 2.0, 1.0, 1.0, 3.0, 2.0)
        );
        assert_eq!(Row::new("vanilla", 1.0, 50, &[1.5], &[1.2]).ratio_std, 0.0);
    }
}
