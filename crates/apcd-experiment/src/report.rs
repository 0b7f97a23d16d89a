//! What the sweep reports (docs/derivation.md §5): cost ratios against the teacher and risk-sensitive
//! certainty equivalents, per `(method, σ², N)`.

use serde::{Deserialize, Serialize};

use apcd::lqr::TrackingController;

use crate::setup::PaperSetup;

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

/// A number for a message or a context string: the shortest text that reads back as the
/// same `f64`, as a plain decimal when `10⁻⁴ ≤ |x| < 10⁶` (`0.5`, `100`, `12345.6`) and in
/// scientific notation otherwise (`1e-320`, `-1e-12`, `2.5e7`), so that no value prints as
/// hundreds of digits. `0`, `NaN`, `inf` and `-inf` print as such.
///
/// ```
/// use apcd_experiment::report::fmt_number;
/// assert_eq!(fmt_number(1e2), "100");
/// assert_eq!(fmt_number(1e-320), "1e-320");
/// assert_eq!(fmt_number(-1e-12), "-1e-12");
/// assert_eq!(fmt_number(2.5e7), "2.5e7");
/// assert_eq!(fmt_number(0.001), "0.001");
/// ```
pub fn fmt_number(x: f64) -> String {
    if x == 0.0 || !x.is_finite() || (1e-4..1e6).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// A number in scientific notation with at most `digits` significant digits and no
/// trailing zeros: `1e4`, `2.5e3`, `1.235e-5` (`digits = 4`); `0`, `NaN`, `inf` as such.
///
/// ```
/// use apcd_experiment::report::fmt_scientific;
/// assert_eq!(fmt_scientific(1e4, 4), "1e4");
/// assert_eq!(fmt_scientific(2500.0, 4), "2.5e3");
/// assert_eq!(fmt_scientific(1.23456e-5, 4), "1.235e-5");
/// ```
pub fn fmt_scientific(x: f64, digits: usize) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let s = format!("{x:.*e}", digits.max(1) - 1);
    let (mantissa, exponent) = s.split_once('e').expect("LowerExp writes an exponent");
    let mantissa = if mantissa.contains('.') {
        mantissa.trim_end_matches('0').trim_end_matches('.')
    } else {
        mantissa
    };
    format!("{mantissa}e{exponent}")
}

/// A cell of a fixed-width table: `decimals` digits after the point when
/// `10⁻³ ≤ |x| < 10⁵` (or `x = 0`), otherwise scientific notation with `decimals` digits
/// after the mantissa's point, so that a cell is at most `decimals + 8` characters wide
/// for any finite `x` (`1.0517`, `1.2346e7`, `3.0000e-5`).
///
/// ```
/// use apcd_experiment::report::fmt_cell;
/// assert_eq!(fmt_cell(1.05174, 4), "1.0517");
/// assert_eq!(fmt_cell(12345678.9, 4), "1.2346e7");
/// assert_eq!(fmt_cell(0.0, 4), "0.0000");
/// ```
pub fn fmt_cell(x: f64, decimals: usize) -> String {
    if x == 0.0 || !x.is_finite() || (1e-3..1e5).contains(&x.abs()) {
        format!("{x:.decimals$}")
    } else {
        format!("{x:.decimals$e}")
    }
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

    /// A fixed-width summary table for the terminal: one line per row, `σ²` in scientific
    /// notation (`auto` for the evidence-tuned rows), the ratios by [`fmt_cell`] (so that
    /// the columns stay aligned for any value). [`legend`] explains the columns.
    pub fn table(&self) -> String {
        let mut s = format!(
            "teacher: mean cost {}, certainty equivalent {}\n\n{:<8} {:>8} {:>4} {:>4} {:>11} {:>11} {:>11} {:>11} {:>11}\n",
            fmt_scientific(self.teacher.mean_cost, 7),
            fmt_scientific(self.teacher.certainty_equivalent, 7),
            "method", "sigma2", "N", "P", "ratio", "std", "min", "max", "CE ratio"
        );
        for r in &self.rows {
            let sigma2 = if r.is_auto() {
                "auto".to_string()
            } else {
                fmt_scientific(r.sigma2, 4)
            };
            s.push_str(&format!(
                "{:<8} {:>8} {:>4} {:>4} {:>11} {:>11} {:>11} {:>11} {:>11}\n",
                r.method,
                sigma2,
                r.n,
                r.subsets,
                fmt_cell(r.ratio_mean, 4),
                fmt_cell(r.ratio_std, 4),
                fmt_cell(r.ratio_min, 4),
                fmt_cell(r.ratio_max, 4),
                fmt_cell(r.ce_ratio_mean, 4)
            ));
        }
        s
    }
}

/// Whether the population certainty equivalent `(2/λ) log E[exp(λJ/2)]` is infinite for
/// every policy: the teacher's `V_0(x) = xᵀ P_0 x − 2 s_0ᵀ x + q_0` is the least
/// conditional certainty equivalent given `x_0 = x` (docs/derivation.md §4), and its
/// expectation `E[exp(λ V_0(x_0) / 2)]` over `x_0 ~ N(0, σ_0² I)` diverges iff
/// `λ σ_0² λ_max(P_0) ≥ 1`.
pub fn population_ce_is_infinite(setup: &PaperSetup, teacher: &TrackingController) -> bool {
    let p0 = &teacher.value_hessians[0];
    let top = p0.clone().symmetric_eigen().eigenvalues.max();
    setup.risk * setup.initial_variance * top >= 1.0
}

/// What the columns of [`Results::table`] mean, for the lines under the table (the README
/// carries the same text for the paper's set-up): `P`, the ratios, why a ratio can be
/// below 1, and why the certainty-equivalent ratio follows the worst experiment.
/// `population_infinite` ([`population_ce_is_infinite`]) adds that the population value
/// is infinite.
pub fn legend(setup: &PaperSetup, population_infinite: bool) -> String {
    let m = setup.experiments;
    let risk = fmt_scientific(setup.risk, 4);
    let spread = fmt_scientific(2.0 / setup.risk * (m as f64).ln(), 2);
    let mut s = format!(
        "\
P         the number of random N-subsets of the {pool} demonstration experiments learned from
          (one policy each; the least number that uses every demonstration with 99 %
          probability, capped by --max-subsets); the other columns summarise these P policies.
ratio     a policy's mean cost over the teacher's on the same {m} experiments,
          mean_J(student) / mean_J(teacher), averaged over the P policies; std (sample
          standard deviation), min and max are over the P policies.
CE ratio  the same for the certainty equivalent CE = (2/λ) log mean_i exp(λ J_i / 2) over
          the {m} experiments (λ = {risk}), averaged over the P policies.
A ratio below 1 is possible: the teacher is risk-sensitive (it minimises E[exp(λJ/2)], not
the mean cost), and the ratios are of mean costs over these {m} experiments.
At λ = {risk} the sample CE is dominated by the worst of the {m} experiments: it lies between
the largest cost minus (2/λ) ln {m} ≈ {spread} and the largest cost, so the CE ratio is
close to a ratio of worst cases.",
        pool = setup.demo_pool,
    );
    if population_infinite {
        s.push_str(&format!(
            " Its population value is infinite for every policy when\nx_0 ~ N(0, {} I), so the CE column describes these {m} experiments only.",
            fmt_number(setup.initial_variance)
        ));
    }
    s.push('\n');
    s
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
    fn numbers_read_back_and_stay_short() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20_000 {
            // Any sign, exponent and mantissa, subnormals included.
            let x = f64::from_bits(rng.random::<u64>());
            if !x.is_finite() {
                continue;
            }
            let s = fmt_number(x);
            assert_eq!(s.parse::<f64>().unwrap(), x, "{s}");
            // Shortest round-trip digits (≤ 17) plus sign, point and exponent.
            assert!(s.len() <= 24, "{s}");
            let plain = !s.contains('e');
            assert_eq!(plain, x == 0.0 || (1e-4..1e6).contains(&x.abs()), "{s}");
            let c = fmt_cell(x, 4);
            assert!(c.len() <= 12, "{c}");
            let back: f64 = c.parse().unwrap();
            // Half a unit of the last digit: absolute for a plain cell, relative to the
            // mantissa in [1, 10) for a scientific one.
            let bound = if c.contains('e') {
                5e-5 * x.abs()
            } else {
                5e-5
            };
            assert!((back - x).abs() <= bound * (1.0 + 1e-9), "{x} -> {c}");
            let e = fmt_scientific(x, 4);
            let back: f64 = e.parse().unwrap();
            assert!((back - x).abs() <= 5e-4 * x.abs(), "{x} -> {e}");
        }
        assert_eq!(fmt_number(-1e-12), "-1e-12");
        assert_eq!(fmt_number(1e-320), "1e-320");
        assert_eq!(fmt_number(123456.5), "123456.5");
        assert_eq!(fmt_number(1e6), "1e6");
        assert_eq!(fmt_number(f64::NAN), "NaN");
        assert_eq!(fmt_scientific(9.99999e3, 4), "1e4");
        assert_eq!(fmt_cell(99999.0, 4), "99999.0000");
        assert_eq!(fmt_cell(100000.0, 4), "1.0000e5");
        assert_eq!(fmt_cell(0.0009, 4), "9.0000e-4");
    }

    #[test]
    fn the_table_stays_aligned_for_large_and_small_ratios() {
        let results = Results {
            teacher: TeacherSummary {
                mean_cost: 7.2625301e5,
                certainty_equivalent: 2.08e6,
            },
            rows: vec![
                Row::new("natural", 1e4, 3, &[1.05, 1.1], &[1.2, 1.3]),
                Row::new("vanilla", 1e-320, 10, &[1.5e7, 3.2e9], &[1e6, 2e12]),
                Row::new("vanilla", 2.5e3, 1, &[2e-7], &[1e-5]),
                Row::auto("natural", &[1e3, 1e5], 50, &[0.98, 1.0], &[1.0, 1.0]),
            ],
        };
        let t = results.table();
        let lines: Vec<&str> = t.lines().skip(2).collect();
        assert_eq!(lines.len(), 5);
        let width = lines[0].chars().count();
        for l in &lines {
            assert_eq!(l.chars().count(), width, "{t}");
        }
        // The header's column ends: a non-space followed by two spaces or the end of the
        // line ("CE ratio" has one space inside).
        let header: Vec<char> = lines[0].chars().collect();
        let header_ends: Vec<usize> = (1..=width)
            .filter(|&k| {
                header[k - 1] != ' '
                    && (k == width || (header[k] == ' ' && header.get(k + 1) == Some(&' ')))
            })
            .collect();
        assert_eq!(header_ends.len(), 9, "{header_ends:?}");
        // Every right-aligned cell (all but "method") ends where its header ends.
        for l in &lines[1..] {
            let chars: Vec<char> = l.chars().collect();
            for &end in &header_ends[1..] {
                assert!(chars[end - 1] != ' ', "{l:?} at {end}\n{t}");
            }
        }
        assert!(
            t.contains("1e-320") && t.contains("2.5e3") && t.contains("1.5000e7"),
            "{t}"
        );
        assert!(
            t.starts_with("teacher: mean cost 7.26253e5, certainty equivalent 2.08e6\n"),
            "{t}"
        );
    }

    #[test]
    fn the_legend_names_the_set_up() {
        let setup = PaperSetup::default();
        let l = legend(&setup, true);
        for needle in [
            "P ",
            "CE ratio",
            "50 demonstration",
            "100 experiments",
            "λ = 1e-4",
            "9.2e4",
            "x_0 ~ N(0, 0.1 I)",
        ] {
            assert!(l.contains(needle), "{needle}: {l}");
        }
        assert!(!legend(&setup, false).contains("infinite"));
        // The README quotes the legend of the paper's set-up word for word.
        let readme = include_str!("../../../README.md");
        assert!(readme.contains(&l), "README.md's legend differs from:\n{l}");
        // (2/λ) ln M for M = 100, λ = 1e-4 is 92103.4: the spread written is that number.
        assert!((2.0 / 1e-4 * 100f64.ln() - 9.2103e4).abs() < 1.0);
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
