//! The V-APCD on models of extreme scale (docs/derivation.md §3.7): near-exact features
//! (`R = 10⁻ᵏ R̃`, `k` = 8, 20, 50, 100, 290) and broad initial covariances (`P_0 = 10ᵏ I`,
//! `k` = 4, 8, 12, with `R = 10⁻⁴ R̃`), against brute-force conditioning of the joint
//! Gaussian in 900-digit arithmetic (`tests/data/extreme_oracle.py`, mpmath, from the exact
//! binary values of the model; docs/derivation.md §3.6 fact 1).
//!
//! Tolerance: each output (per step: gain, offset, covariance, `V2`, `V1`, state mean and
//! covariance) must be within `1000·κ·ε` of the reference in the normwise relative sense
//! (`max |a − b| ≤ tol · max |b|`), where `κ·ε` is the output's measured condition: the
//! largest normwise relative change of the exact output over three random perturbations
//! of the model of relative size `ε = 2⁻⁵³` (never below `ε`). The factor 1000 covers the
//! backward error of a stable algorithm (a few `ε` per operation over ~10 operations per
//! entry and `T + 1 = 4` steps) and random perturbations that underestimate the worst
//! case by up to the square root of the number of inputs (≈ 7).

use apcd::linear::{
    vanilla_component, vanilla_component_square_root, Emission, InitialState, LinearGaussianModel,
    LinearGaussianParams, Prior, Transition, VanillaComponent,
};
use apcd::{Demonstrations, Steps};
use nalgebra::{DMatrix, DVector};
use serde_json::Value;

const EPS: f64 = f64::EPSILON / 2.0;
const FACTOR: f64 = 1000.0;

fn from_bits(v: &Value) -> f64 {
    f64::from_bits(u64::from_str_radix(v.as_str().unwrap(), 16).unwrap())
}

fn vector(v: &Value) -> DVector<f64> {
    DVector::from_vec(v.as_array().unwrap().iter().map(from_bits).collect())
}

/// A row-major `r × c` matrix of bit patterns.
fn matrix(v: &Value, r: usize, c: usize) -> DMatrix<f64> {
    let xs: Vec<f64> = v.as_array().unwrap().iter().map(from_bits).collect();
    DMatrix::from_row_slice(r, c, &xs)
}

fn decimal(v: &Value) -> f64 {
    v.as_str().unwrap().parse().unwrap()
}

struct Case {
    name: String,
    seed: u64,
    model: LinearGaussianModel,
    demos: Demonstrations,
    raw: Value,
}

fn cases() -> Vec<Case> {
    let text = include_str!("../data/extreme_oracle.json");
    let all: Value = serde_json::from_str(text).unwrap();
    all["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let md = &c["model"];
            let dim = |k: &str| md[k].as_u64().unwrap() as usize;
            let (n, m, p, horizon) = (dim("n"), dim("m"), dim("p"), dim("T"));
            let params = LinearGaussianParams {
                horizon,
                state_dim: n,
                action_dim: m,
                feature_dim: p,
                initial: InitialState {
                    mean: vector(&md["m0"]),
                    cov: matrix(&md["P0"], n, n),
                },
                transition: Transition {
                    matrix: Steps::Constant(matrix(&md["F"], n, n + m)),
                    offset: Steps::Constant(vector(&md["f"])),
                    cov: Steps::Constant(matrix(&md["Q"], n, n)),
                },
                prior: Prior {
                    gain: Steps::Constant(matrix(&md["K"], m, n)),
                    offset: Steps::Constant(vector(&md["k"])),
                    cov: Steps::Constant(matrix(&md["S"], m, m)),
                },
                emission: Emission {
                    matrix: Steps::Constant(matrix(&md["G"], p, n + m)),
                    offset: Steps::Constant(vector(&md["g"])),
                    cov: Steps::Constant(matrix(&md["R"], p, p)),
                },
            };
            let demo: Vec<Vec<Option<f64>>> = c["demo"]
                .as_array()
                .unwrap()
                .iter()
                .map(|z| {
                    z.as_array()
                        .unwrap()
                        .iter()
                        .map(|v| (!v.is_null()).then(|| from_bits(v)))
                        .collect()
                })
                .collect();
            Case {
                name: c["name"].as_str().unwrap().to_string(),
                seed: c["seed"].as_u64().unwrap(),
                model: LinearGaussianModel::new(params).unwrap(),
                demos: Demonstrations::new(p, vec![demo]).unwrap(),
                raw: c.clone(),
            }
        })
        .collect()
}

/// `(got, want)` within `1000·max(change, ε)` normwise; the error in units of that.
fn score(got: &[f64], want: &[f64], change: f64) -> f64 {
    let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let err = got
        .iter()
        .zip(want)
        .fold(0.0f64, |a, (g, w)| a.max((g - w).abs()));
    if err == 0.0 {
        return 0.0;
    }
    if !err.is_finite() {
        return f64::INFINITY;
    }
    err / (FACTOR * change.max(EPS) * scale)
}

fn row_major(a: &DMatrix<f64>) -> Vec<f64> {
    a.transpose().as_slice().to_vec()
}

/// The worst score of a component over every output and step, with what it was.
fn worst(case: &Case, c: &VanillaComponent) -> (f64, String) {
    let mut out = (0.0, String::new());
    let mut note = |s: f64, what: String| {
        if s > out.0 || s.is_nan() {
            out = (s, what);
        }
    };
    let ll = decimal(&case.raw["log_likelihood"]);
    let ll_change = decimal(&case.raw["log_likelihood_change"]);
    let err = (c.log_likelihood - ll).abs() / (FACTOR * ll_change.max(EPS) * ll.abs().max(1.0));
    note(err, format!("log p(Z) {} vs {ll}", c.log_likelihood));
    for (t, s) in case.raw["steps"].as_array().unwrap().iter().enumerate() {
        let st = c.policy.step(t);
        let got: [(&str, Vec<f64>); 7] = [
            ("gain", row_major(st.gain())),
            ("offset", st.offset().as_slice().to_vec()),
            ("cov", row_major(st.cov())),
            ("v2", row_major(&c.value.at(t).hessian)),
            ("v1", c.value.at(t).gradient.as_slice().to_vec()),
            ("state_mean", c.marginals.at(t).mean.as_slice().to_vec()),
            ("state_cov", row_major(&c.marginals.at(t).cov)),
        ];
        for (key, g) in got {
            let want: Vec<f64> = s[key]["value"]
                .as_array()
                .unwrap()
                .iter()
                .map(decimal)
                .collect();
            let change = decimal(&s[key]["change"]);
            note(
                score(&g, &want, change),
                format!("{key} at step {t}: {g:?} vs {want:?}"),
            );
        }
    }
    out
}

fn check_all(
    label: &str,
    run: impl Fn(&LinearGaussianModel, &Demonstrations) -> apcd::Result<VanillaComponent>,
) {
    let mut failures = vec![];
    for case in cases() {
        match run(&case.model, &case.demos) {
            Ok(c) => {
                let (s, what) = worst(&case, &c);
                if s > 1.0 || s.is_nan() {
                    failures.push(format!(
                        "{} (seed {}): {s:.3e} × the tolerance, {what}",
                        case.name, case.seed
                    ));
                }
            }
            Err(e) => failures.push(format!("{} (seed {}): {e}", case.name, case.seed)),
        }
    }
    assert!(
        failures.is_empty(),
        "{label}: {} of the cases fail:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// `vanilla_component` (the standard form, falling back to the square-root form where
/// the standard one loses precision) on every case.
#[test]
fn vanilla_component_matches_exact_conditioning_at_extreme_scales() {
    check_all("vanilla_component", |m, d| vanilla_component(m, d, 0));
}

/// The square-root form itself on every case.
#[test]
fn square_root_form_matches_exact_conditioning_at_extreme_scales() {
    check_all("square root", |m, d| vanilla_component_square_root(m, d, 0));
}
