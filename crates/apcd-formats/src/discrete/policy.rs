//! Discrete policy files, as written by `apcd learn` (see [`PolicyFile`]).

use std::path::Path;

use serde::{Deserialize, Serialize};

use apcd::discrete::{DiscreteModel, NaturalSolution, TabularPolicy, VanillaSolution};

use crate::atomic::write_atomic;
use crate::error::{FormatError, Location, Result};
use crate::policy_kind::{self, Context, Reader};

// Policies

/// The `"kind"` of a discrete policy file: always `"discrete"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Kind {
    /// `"discrete"`.
    #[serde(rename = "discrete")]
    Discrete,
}

/// A policy file of the discrete kind, as written by `apcd learn`:
///
/// ```text
/// {"method": "natural", "kind": "discrete",
///  "steps": [{"probabilities": [X][U], "value": [X]}, … T+1]}
///
/// {"method": "vanilla", "kind": "discrete",
///  "steps": [{"probabilities": [X][U], "value": [X]}, … T+1],          the mixture
///  "components": [{"log_likelihood": x,
///                  "steps": [{"probabilities": [X][U], "state_posterior": [X],
///                             "value": [X]}, … T+1]}, … N]}
/// ```
///
/// `probabilities[x][u] = π_t(u|x)`; `value[x] = V_t(x)`, `null` where it is infinite (the
/// demonstration is impossible from `x`; the policy there is the prior). For the
/// natural APCD `V_t = V•_t`; for the vanilla mixture `V̄_t(x) = −log((1/N) Σ_n
/// exp(−V*^n_t(x)))`, for a component `V*^n_t`. `state_posterior[x] = p(x_t = x | Z^n)`
/// and `log_likelihood = log p(Z^n)`, under the prior closed loop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "lowercase")]
pub enum PolicyFile {
    /// The N-APCD.
    Natural(NaturalFile),
    /// The V-APCD: the mixture and its components.
    Vanilla(VanillaFile),
}

/// The N-APCD policy `π•_t(u|x)` and its value `V•_t(x)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NaturalFile {
    /// `"discrete"`.
    pub kind: Kind,
    /// Steps `t = 0..=T`.
    pub steps: Vec<Step>,
}

/// The V-APCD: the mixture policy, then one component per demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VanillaFile {
    /// `"discrete"`.
    pub kind: Kind,
    /// The mixture `π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x)`, `t = 0..=T`.
    pub steps: Vec<Step>,
    /// The components, in the order of the demonstrations.
    pub components: Vec<ComponentFile>,
}

/// One step of a discrete policy: `π_t(u|x)` and `V_t(x)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Step {
    /// `probabilities[x][u] = π_t(u|x)`.
    pub probabilities: Vec<Vec<f64>>,
    /// `V_t(x)`, `None` (`null`) where infinite.
    pub value: Vec<Option<f64>>,
}

/// One V-APCD component: the policy conditioned on one demonstration `Z^n`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComponentFile {
    /// `log p(Z^n)` under the prior closed loop.
    pub log_likelihood: f64,
    /// Steps `t = 0..=T`.
    pub steps: Vec<ComponentStep>,
}

/// One step of a V-APCD component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ComponentStep {
    /// `probabilities[x][u] = π*^n_t(u|x)`.
    pub probabilities: Vec<Vec<f64>>,
    /// `p(x_t = x | Z^n)`.
    pub state_posterior: Vec<f64>,
    /// `V*^n_t(x)`, `None` (`null`) where infinite.
    pub value: Vec<Option<f64>>,
}

fn probability_rows(p: &TabularPolicy, t: usize) -> Vec<Vec<f64>> {
    (0..p.state_dim()).map(|x| p.probabilities(t, x)).collect()
}

/// Values with `null` for `+∞`; a NaN is an error.
fn values(v: &[f64], component: Option<usize>, step: usize) -> Result<Vec<Option<f64>>> {
    v.iter()
        .map(|&x| {
            if x.is_nan() {
                Err(FormatError::NonFinitePolicy {
                    field: "value",
                    component,
                    step,
                })
            } else {
                Ok(x.is_finite().then_some(x))
            }
        })
        .collect()
}

impl PolicyFile {
    /// The file of a discrete N-APCD solution.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] if a value is NaN.
    pub fn natural(sol: &NaturalSolution) -> Result<Self> {
        let steps = (0..=sol.policy.horizon())
            .map(|t| {
                Ok(Step {
                    probabilities: probability_rows(&sol.policy, t),
                    value: values(sol.value.v(t), None, t)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(PolicyFile::Natural(NaturalFile {
            kind: Kind::Discrete,
            steps,
        }))
    }

    /// The file of a discrete V-APCD solution: the mixture, then per component its
    /// policy, smoothing marginals, value and `log p(Z^n)`.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] if a value is NaN or a log-likelihood is not
    /// finite.
    pub fn vanilla(sol: &VanillaSolution) -> Result<Self> {
        let steps = (0..=sol.policy.horizon())
            .map(|t| {
                Ok(Step {
                    probabilities: probability_rows(&sol.policy, t),
                    value: values(sol.value(t), None, t)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let components = sol
            .components()
            .iter()
            .enumerate()
            .map(|(n, c)| {
                if !c.log_likelihood.is_finite() {
                    return Err(FormatError::NonFinitePolicy {
                        field: "log_likelihood",
                        component: Some(n),
                        step: 0,
                    });
                }
                let steps = (0..=c.policy.horizon())
                    .map(|t| {
                        Ok(ComponentStep {
                            probabilities: probability_rows(&c.policy, t),
                            state_posterior: c.marginals.probabilities(t),
                            value: values(c.value.v(t), Some(n), t)?,
                        })
                    })
                    .collect::<Result<Vec<_>>>()?;
                Ok(ComponentFile {
                    log_likelihood: c.log_likelihood,
                    steps,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(PolicyFile::Vanilla(VanillaFile {
            kind: Kind::Discrete,
            steps,
            components,
        }))
    }

    /// `"natural"` or `"vanilla"`.
    pub fn method(&self) -> &'static str {
        match self {
            PolicyFile::Natural(_) => "natural",
            PolicyFile::Vanilla(_) => "vanilla",
        }
    }

    /// The steps of the policy that acts (the mixture for the V-APCD).
    pub fn steps(&self) -> &[Step] {
        match self {
            PolicyFile::Natural(p) => &p.steps,
            PolicyFile::Vanilla(p) => &p.steps,
        }
    }

    /// The policy that acts (the mixture for the V-APCD) as a [`TabularPolicy`], e.g. to
    /// simulate a learned policy read back from its file.
    ///
    /// # Errors
    /// Steps of different shapes or rows that are not distributions ([`apcd::Error`]).
    pub fn policy(&self) -> apcd::Result<TabularPolicy> {
        let steps = self.steps();
        let states = steps.first().map_or(0, |s| s.probabilities.len());
        let actions = steps
            .first()
            .and_then(|s| s.probabilities.first())
            .map_or(0, Vec::len);
        let mut probs = Vec::with_capacity(steps.len() * states * actions);
        for (t, s) in steps.iter().enumerate() {
            if s.probabilities.len() != states || s.probabilities.iter().any(|r| r.len() != actions)
            {
                return Err(apcd::Error::Invalid {
                    what: "policy".into(),
                    step: Some(t),
                    message: format!("expected {states}×{actions} probabilities"),
                });
            }
            probs.extend(s.probabilities.iter().flatten());
        }
        TabularPolicy::from_probabilities(states, actions, probs)
    }

    /// The policy as compact JSON on one line, ending with a newline (numbers as the
    /// shortest decimals that read back exactly).
    pub fn to_json(&self) -> String {
        crate::io::json_line(self)
    }
}

/// Parses a discrete policy file (its structure and types; shapes are not checked).
///
/// # Errors
/// [`FormatError::Json`] with the parser's line and column.
pub fn parse_policy(bytes: &[u8], path: &Path) -> Result<PolicyFile> {
    parse_policy_in(bytes, path, Context::File)
}

/// [`parse_policy`]; a file of another kind (linear-Gaussian, a nonlinear model's) or
/// whose method disagrees with its layout is refused saying so, in `context`.
fn parse_policy_in(bytes: &[u8], path: &Path, context: Context) -> Result<PolicyFile> {
    crate::io::from_json(bytes, path)
        .map_err(|e| policy_kind::diagnose(bytes, path, Reader::Discrete, context).unwrap_or(e))
}

/// Reads a discrete policy file (see [`parse_policy`]).
///
/// # Errors
/// [`FormatError::Read`], [`FormatError::Json`], [`FormatError::Invalid`] for a policy
/// file of another kind, named as such.
pub fn read_policy(path: &Path) -> Result<PolicyFile> {
    read_policy_in(path, Context::File)
}

/// [`read_policy`], with messages in `context`.
fn read_policy_in(path: &Path, context: Context) -> Result<PolicyFile> {
    let bytes = crate::io::read_file(path)?;
    parse_policy_in(&bytes, path, context)
}

/// Reads a discrete policy file and converts the policy that acts (the mixture for the
/// V-APCD) for `model`, e.g. to simulate it (`apcd rollout`).
///
/// # Errors
/// [`FormatError::Read`], [`FormatError::Json`] (an unknown field is one); a `.npz` path
/// (discrete policies are JSON); [`FormatError::Invalid`] naming the field and the step if
/// the policy has another number of steps, states or actions than the model, or a row
/// that is not a distribution.
pub fn read_policy_for(path: &Path, model: &DiscreteModel) -> Result<TabularPolicy> {
    if crate::linear::is_npz(path) {
        return Err(FormatError::invalid(
            path,
            Location::File,
            "discrete policies are JSON files (.npz is for linear-Gaussian policies)",
        ));
    }
    let file = read_policy_in(path, Context::Model)?;
    let steps = file.steps();
    if steps.len() != model.horizon() + 1 {
        return Err(FormatError::invalid(
            path,
            Location::field("steps"),
            format!(
                "expected {} steps (the model's horizon {} + 1), found {}",
                model.horizon() + 1,
                model.horizon(),
                steps.len()
            ),
        ));
    }
    for (t, s) in steps.iter().enumerate() {
        let at = |m: String| {
            FormatError::invalid(path, crate::fields::at("probabilities", Some(t), None), m)
        };
        if s.probabilities.len() != model.state_dim() {
            return Err(at(format!(
                "expected {} rows (the model's states), found {}",
                model.state_dim(),
                s.probabilities.len()
            )));
        }
        if let Some(r) = s
            .probabilities
            .iter()
            .find(|r| r.len() != model.action_dim())
        {
            return Err(at(format!(
                "expected {} entries per row (the model's actions), found {}",
                model.action_dim(),
                r.len()
            )));
        }
    }
    file.policy()
        .map_err(|e| FormatError::invalid(path, Location::File, e.to_string()))
}

/// Writes a discrete policy file atomically (compact JSON, see
/// [`PolicyFile::to_json`]).
///
/// # Errors
/// [`FormatError::Write`]; [`FormatError::Invalid`] for a path ending in `.npz`.
pub fn write_policy(path: &Path, policy: &PolicyFile) -> Result<()> {
    if crate::linear::is_npz(path) {
        return Err(FormatError::invalid(
            path,
            Location::File,
            "discrete policies are written as JSON (.npz is for linear-Gaussian policies)",
        ));
    }
    write_atomic(path, policy.to_json().as_bytes())
}

#[cfg(test)]
#[cfg(test)]
mod tests {
    use super::super::fixtures::{parse, text};
    use super::*;
    use apcd::discrete::SymbolDemonstrations;

    #[test]
    fn policy_files_have_the_documented_layout() {
        let m = parse(&text()).unwrap();
        let d = SymbolDemonstrations::new(2, vec![vec![Some(0), Some(1), Some(1)]]).unwrap();
        let nat = apcd::discrete::natural(&m, &d).unwrap();
        let file = PolicyFile::natural(&nat).unwrap();
        let json = file.to_json();
        assert!(json.starts_with(
            "{\"method\":\"natural\",\"kind\":\"discrete\",\"steps\":[{\"probabilities\":[["
        ));
        let back = parse_policy(json.as_bytes(), Path::new("p.json")).unwrap();
        assert_eq!(back, file);
        assert_eq!(back.policy().unwrap().horizon(), 2);
        let van = apcd::discrete::vanilla(&m, &d).unwrap();
        let file = PolicyFile::vanilla(&van).unwrap();
        let v: serde_json::Value = serde_json::from_str(&file.to_json()).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys.len(), 4);
        for k in ["method", "kind", "steps", "components"] {
            assert!(keys.contains(&k));
        }
        let c = &v["components"][0];
        assert!(c["log_likelihood"].as_f64().unwrap() < 0.0);
        assert_eq!(
            c["steps"][0]["state_posterior"],
            serde_json::json!([1.0, 0.0])
        );
        assert!(parse_policy(
            b"{\"method\":\"natural\",\"kind\":\"linear\",\"steps\":[]}",
            Path::new("p.json")
        )
        .is_err());
    }

    #[test]
    fn infinite_values_are_null() {
        // Deterministic emission z = x: a state that cannot emit z_t has V_t = ∞.
        let s = text()
            .replace(
                "\"emission\": [[[0.9, 0.1], [0.9, 0.1]], [[0.2, 0.8], [0.2, 0.8]]]",
                "\"emission\": [[[1, 0], [1, 0]], [[0, 1], [0, 1]]]",
            )
            .replace("[0.25, 0.75]", "[0, 1]");
        let m = parse(&s).unwrap();
        let d = SymbolDemonstrations::new(2, vec![vec![Some(0), Some(1), Some(1)]]).unwrap();
        let file = PolicyFile::natural(&apcd::discrete::natural(&m, &d).unwrap()).unwrap();
        let v: serde_json::Value = serde_json::from_str(&file.to_json()).unwrap();
        assert_eq!(v["steps"][0]["value"][1], serde_json::Value::Null);
        assert!(v["steps"][0]["value"][0].is_f64());
        assert_eq!(
            v["steps"][0]["probabilities"][1],
            serde_json::json!([0.5, 0.5])
        );
    }

    #[test]
    fn unknown_fields_are_refused_and_policies_are_checked_against_the_model() {
        let m = parse(&text()).unwrap();
        let demos =
            SymbolDemonstrations::new(m.feature_dim(), vec![vec![Some(0); m.horizon() + 1]]);
        let sol = apcd::discrete::natural(&m, &demos.unwrap()).unwrap();
        let good = PolicyFile::natural(&sol).unwrap().to_json();
        let path = Path::new("p.json");
        assert!(parse_policy(good.as_bytes(), path).is_ok());
        type Edit = fn(&mut serde_json::Value);
        let cases: [(Edit, &str); 3] = [
            (|v| v["horizon"] = 3.into(), "unknown field `horizon`"),
            (|v| v["steps"][0]["prob"] = 1.into(), "unknown field `prob`"),
            (
                |v| v["method"] = "natural_".into(),
                "unknown variant `natural_`",
            ),
        ];
        for (edit, fragment) in cases {
            let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
            edit(&mut v);
            let e = parse_policy(v.to_string().as_bytes(), path)
                .unwrap_err()
                .to_string();
            assert!(e.contains(fragment), "{e}");
        }
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("p.json");
        std::fs::write(&p, &good).unwrap();
        let policy = read_policy_for(&p, &m).unwrap();
        assert_eq!(policy.horizon(), m.horizon());
        let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
        v["steps"].as_array_mut().unwrap().pop();
        std::fs::write(&p, v.to_string()).unwrap();
        let e = read_policy_for(&p, &m).unwrap_err().to_string();
        assert!(e.contains("steps: expected"), "{e}");
        let npz = dir.path().join("p.npz");
        let e = read_policy_for(&npz, &m).unwrap_err().to_string();
        assert!(e.contains("discrete policies are JSON files"), "{e}");
    }
}
