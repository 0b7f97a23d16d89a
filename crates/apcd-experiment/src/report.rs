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
///
/// In `results.json` an evidence-tuned row (see [`Row::auto`]) has `"sigma2": "auto"`,
/// `"sigma2_tuned"` (the per-subset values) and `"sigma2_tuned_geomean"`; the other rows
/// have a number and neither of the two fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(into = "RowRepr", try_from = "RowRepr")]
pub struct Row {
    /// `"natural"` or `"vanilla"`.
    pub method: String,
    /// The prior variance `σ²`; for an evidence-tuned row the geometric mean of the
    /// per-subset tuned values.
    pub sigma2: f64,
    /// For an evidence-tuned row (`"sigma2": "auto"`), the `σ²` tuned on each subset's
    /// demonstrations (in subset order); `None` for a fixed `σ²`.
    pub sigma2_tuned: Option<Vec<f64>>,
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
            sigma2_tuned: None,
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

impl Row {
    /// The row of a cell whose `σ²` was tuned per subset by maximising the evidence of
    /// that subset's demonstrations (docs/derivation.md §8.3): `tuned[i]` is subset `i`'s
    /// value; [`Row::sigma2`] becomes their geometric mean.
    pub fn auto(method: &str, tuned: &[f64], n: usize, ratios: &[f64], ce_ratios: &[f64]) -> Self {
        let mut r = Row::new(method, geometric_mean(tuned), n, ratios, ce_ratios);
        r.sigma2_tuned = Some(tuned.to_vec());
        r
    }

    /// Whether `σ²` was tuned per subset (`"sigma2": "auto"`).
    pub fn is_auto(&self) -> bool {
        self.sigma2_tuned.is_some()
    }
}

/// The geometric mean `exp(mean log x)`.
pub fn geometric_mean(xs: &[f64]) -> f64 {
    (xs.iter().map(|x| x.ln()).sum::<f64>() / xs.len() as f64).exp()
}

/// `σ²` in `results.json`: a number, or `"auto"`.
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum Sigma2Repr {
    Value(f64),
    Name(String),
}

/// The serialised form of [`Row`].
#[derive(Serialize, Deserialize)]
struct RowRepr {
    method: String,
    sigma2: Sigma2Repr,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sigma2_tuned: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    sigma2_tuned_geomean: Option<f64>,
    n: usize,
    subsets: usize,
    ratio_mean: f64,
    ratio_std: f64,
    ratio_min: f64,
    ratio_max: f64,
    ce_ratio_mean: f64,
}

impl From<Row> for RowRepr {
    fn from(r: Row) -> Self {
        let auto = r.is_auto();
        Self {
            method: r.method,
            sigma2: if auto {
                Sigma2Repr::Name("auto".into())
            } else {
                Sigma2Repr::Value(r.sigma2)
            },
            sigma2_tuned_geomean: auto.then_some(r.sigma2),
            sigma2_tuned: r.sigma2_tuned,
            n: r.n,
            subsets: r.subsets,
            ratio_mean: r.ratio_mean,
            ratio_std: r.ratio_std,
            ratio_min: r.ratio_min,
            ratio_max: r.ratio_max,
            ce_ratio_mean: r.ce_ratio_mean,
        }
    }
}

impl TryFrom<RowRepr> for Row {
    type Error = String;
    fn try_from(r: RowRepr) -> Result<Self, String> {
        let sigma2 = match (&r.sigma2, &r.sigma2_tuned) {
            (Sigma2Repr::Value(v), None) => *v,
            (Sigma2Repr::Name(s), Some(t)) if s == "auto" => {
                r.sigma2_tuned_geomean.unwrap_or_else(|| geometric_mean(t))
            }
            (Sigma2Repr::Name(s), None) if s == "auto" => {
                return Err("a row with \"sigma2\": \"auto\" needs \"sigma2_tuned\"".into())
            }
            (Sigma2Repr::Name(s), _) => {
                return Err(format!("sigma2 must be a number or \"auto\", found {s:?}"))
            }
            (Sigma2Repr::Value(_), Some(_)) => {
                return Err("\"sigma2_tuned\" belongs to rows with \"sigma2\": \"auto\"".into())
            }
        };
        Ok(Row {
            method: r.method,
            sigma2,
            sigma2_tuned: r.sigma2_tuned,
            n: r.n,
            subsets: r.subsets,
            ratio_mean: r.ratio_mean,
            ratio_std: r.ratio_std,
            ratio_min: r.ratio_min,
            ratio_max: r.ratio_max,
            ce_ratio_mean: r.ce_ratio_mean,
        })
    }
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// The teacher's cost and certainty equivalent.
    pub teacher: TeacherSummary,
    /// One row per `(method, σ², N)`, natural first, then by `σ²` and `N`, each method's
    /// evidence-tuned rows (`"sigma2": "auto"`) after its fixed-`σ²` rows.
    pub rows: Vec<Row>,
}

impl Results {
    /// The rows as CSV with a header line (the columns of `results.json`; an
    /// evidence-tuned row has `auto` in `sigma2` and the geometric mean of its tuned values
    /// in the last column, `sigma2_tuned_geomean`, empty in the other rows).
    pub fn to_csv(&self) -> String {
        let mut s = String::from(
            "method,sigma2,n,subsets,ratio_mean,ratio_std,ratio_min,ratio_max,ce_ratio_mean,sigma2_tuned_geomean\n",
        );
        for r in &self.rows {
            let (sigma2, geomean) = if r.is_auto() {
                ("auto".to_string(), r.sigma2.to_string())
            } else {
                (r.sigma2.to_string(), String::new())
            };
            s.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{}\n",
                r.method,
                sigma2,
                r.n,
                r.subsets,
                r.ratio_mean,
                r.ratio_std,
                r.ratio_min,
                r.ratio_max,
                r.ce_ratio_mean,
                geomean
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
            let sigma2 = if r.is_auto() {
                "auto".to_string()
            } else {
                format!("{:.0e}", r.sigma2)
            };
            s.push_str(&format!(
                "{:<8} {:>8} {:>4} {:>4} {:>11.4} {:>10.4} {:>10.4} {:>10.4} {:>10.4}\n",
                r.method,
                sigma2,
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

    #[test]
    fn auto_rows_serialise_as_auto_and_fixed_rows_as_before() {
        let fixed = Row::new("natural", 1e4, 3, &[1.0, 2.0], &[1.0, 1.0]);
        let j = serde_json::to_value(&fixed).unwrap();
        assert_eq!(j["sigma2"], serde_json::json!(1e4));
        assert!(j.get("sigma2_tuned").is_none() && j.get("sigma2_tuned_geomean").is_none());
        let auto = Row::auto("vanilla", &[1e3, 1e5], 2, &[1.0, 2.0], &[1.0, 1.0]);
        assert!((auto.sigma2 - 1e4).abs() < 1e-8);
        let j = serde_json::to_value(&auto).unwrap();
        assert_eq!(j["sigma2"], "auto");
        assert_eq!(j["sigma2_tuned"], serde_json::json!([1e3, 1e5]));
        assert_eq!(j["sigma2_tuned_geomean"].as_f64(), Some(auto.sigma2));
        for r in [fixed, auto] {
            let back: Row = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
            assert_eq!(back, r);
        }
        let bad = r#"{"method":"natural","sigma2":"auto","n":1,"subsets":1,"ratio_mean":1,"ratio_std":0,"ratio_min":1,"ratio_max":1,"ce_ratio_mean":1}"#;
        assert!(serde_json::from_str::<Row>(bad).is_err());
    }
}
