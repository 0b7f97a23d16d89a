//! The coverage fields of `apcd evaluate` and `apcd cv` reports (docs/derivation.md §8.7).

use apcd::evaluation::{summarize_coverage, Coverage};

/// `null` for a share that is not a number (a demonstration with nothing observed).
fn share(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

/// One demonstration's `coverage_1sigma`, `coverage_2sigma`, added to `extra`.
pub fn insert_demo(extra: &mut serde_json::Map<String, serde_json::Value>, c: &Coverage) {
    extra.insert("coverage_1sigma".into(), share(c.within_1sigma));
    extra.insert("coverage_2sigma".into(), share(c.within_2sigma));
}

/// The summary's pooled `coverage_1sigma`, `coverage_2sigma` and the ideal shares
/// `coverage_ideal_1sigma`, `coverage_ideal_2sigma` (chi-square), added to `report`.
pub fn insert_summary(report: &mut serde_json::Value, all: &[Coverage]) {
    let s = summarize_coverage(all);
    let o = report.as_object_mut().expect("a report is an object");
    let get = |f: fn(&Coverage) -> f64| s.as_ref().map_or(serde_json::Value::Null, |c| share(f(c)));
    o.insert("coverage_1sigma".into(), get(|c| c.within_1sigma));
    o.insert("coverage_2sigma".into(), get(|c| c.within_2sigma));
    o.insert("coverage_ideal_1sigma".into(), get(|c| c.ideal_1sigma));
    o.insert("coverage_ideal_2sigma".into(), get(|c| c.ideal_2sigma));
}

/// `, coverage 1σ 38.2 % / 2σ 85.0 % (ideal 39.3 % / 86.5 %)` for the summary line.
pub fn text(all: &[Coverage]) -> String {
    match summarize_coverage(all) {
        Some(c) => format!(
            ", coverage 1σ {:.1} % / 2σ {:.1} % (ideal {:.1} % / {:.1} %)",
            100.0 * c.within_1sigma,
            100.0 * c.within_2sigma,
            100.0 * c.ideal_1sigma,
            100.0 * c.ideal_2sigma
        ),
        None => String::new(),
    }
}
