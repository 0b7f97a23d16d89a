//! Policy files (SPEC §6), as written by `apcd learn`.

use std::path::Path;

use nalgebra::{DMatrixView, DVectorView};
use serde::{Deserialize, Serialize};

use apcd::linear::{NaturalSolution, VanillaSolution};

use crate::atomic::write_atomic;
use crate::error::{FormatError, Location, Result};

/// A policy file: `{"method": "natural", …}` or `{"method": "vanilla", …}` (SPEC §6).
///
/// Serializing gives exactly the layout of SPEC §6, keys in that order:
///
/// ```text
/// {"method": "natural", "horizon": T, "state_dim": n, "action_dim": m,
///  "steps": [{"gain", "offset", "cov", "value_hessian", "value_gradient"}, … T+1]}
/// {"method": "vanilla", "horizon": T, "state_dim": n, "action_dim": m,
///  "components": [{"log_likelihood": x,
///                  "steps": [{"gain", "offset", "cov", "state_mean", "state_cov",
///                             "value_hessian", "value_gradient"}, … T+1]}, … N]}
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "lowercase")]
pub enum PolicyFile {
    /// The N-APCD.
    Natural(NaturalPolicyFile),
    /// The V-APCD, one component per demonstration.
    Vanilla(VanillaPolicyFile),
}

/// The N-APCD policy `π•_t(u|x) = N(u; K*_t x + k*_t, Σ*_t)` and its value `V•_t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NaturalPolicyFile {
    /// `T`.
    pub horizon: usize,
    /// `n`.
    pub state_dim: usize,
    /// `m`.
    pub action_dim: usize,
    /// Steps `t = 0..=T`.
    pub steps: Vec<NaturalStep>,
}

/// One step of an N-APCD policy file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NaturalStep {
    /// `K*_t` (`m × n`, rows).
    pub gain: Vec<Vec<f64>>,
    /// `k*_t` (length `m`).
    pub offset: Vec<f64>,
    /// `Σ*_t` (`m × m`).
    pub cov: Vec<Vec<f64>>,
    /// `V2` at step `t` (`n × n`).
    pub value_hessian: Vec<Vec<f64>>,
    /// `V1` at step `t` (length `n`).
    pub value_gradient: Vec<f64>,
}

/// The V-APCD mixture: one component per demonstration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VanillaPolicyFile {
    /// `T`.
    pub horizon: usize,
    /// `n`.
    pub state_dim: usize,
    /// `m`.
    pub action_dim: usize,
    /// Components `n = 0..N-1`, in the order of the demonstrations.
    pub components: Vec<VanillaComponentFile>,
}

/// One V-APCD component: the policy conditioned on one demonstration `Z^n`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VanillaComponentFile {
    /// `log p(Z^n)` under the prior closed loop.
    pub log_likelihood: f64,
    /// Steps `t = 0..=T`.
    pub steps: Vec<VanillaStep>,
}

/// One step of a V-APCD component.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VanillaStep {
    /// `K*_t` (`m × n`).
    pub gain: Vec<Vec<f64>>,
    /// `k*_t` (length `m`).
    pub offset: Vec<f64>,
    /// `Σ*_t` (`m × m`).
    pub cov: Vec<Vec<f64>>,
    /// `μ_t`, the mean of the smoothing marginal `p(x_t | Z^n)` (length `n`).
    pub state_mean: Vec<f64>,
    /// `C_t`, its covariance (`n × n`).
    pub state_cov: Vec<Vec<f64>>,
    /// `V2` at step `t` (`n × n`).
    pub value_hessian: Vec<Vec<f64>>,
    /// `V1` at step `t` (length `n`).
    pub value_gradient: Vec<f64>,
}

/// Converts matrices and vectors, refusing non-finite numbers.
struct Conv {
    component: Option<usize>,
    step: usize,
}

impl Conv {
    fn err(&self, field: &'static str) -> FormatError {
        FormatError::NonFinitePolicy {
            field,
            component: self.component,
            step: self.step,
        }
    }

    fn m(&self, field: &'static str, a: DMatrixView<'_, f64>) -> Result<Vec<Vec<f64>>> {
        if !a.iter().all(|x| x.is_finite()) {
            return Err(self.err(field));
        }
        Ok(a.row_iter().map(|r| r.iter().copied().collect()).collect())
    }

    fn v(&self, field: &'static str, v: DVectorView<'_, f64>) -> Result<Vec<f64>> {
        if !v.iter().all(|x| x.is_finite()) {
            return Err(self.err(field));
        }
        Ok(v.iter().copied().collect())
    }
}

impl PolicyFile {
    /// The file of an N-APCD solution.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] if the solution holds a NaN or an infinity.
    pub fn natural(sol: &NaturalSolution) -> Result<Self> {
        let (p, val) = (&sol.policy, &sol.value);
        let steps = (0..=p.horizon())
            .map(|t| {
                let c = Conv {
                    component: None,
                    step: t,
                };
                Ok(NaturalStep {
                    gain: c.m("gain", p.gain(t))?,
                    offset: c.v("offset", p.offset(t))?,
                    cov: c.m("cov", p.cov(t))?,
                    value_hessian: c.m("value_hessian", val.hessian(t))?,
                    value_gradient: c.v("value_gradient", val.gradient(t))?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(PolicyFile::Natural(NaturalPolicyFile {
            horizon: steps.len() - 1,
            state_dim: p.state_dim(),
            action_dim: p.action_dim(),
            steps,
        }))
    }

    /// The file of a V-APCD solution: per component the policy, the smoothing marginals
    /// (`state_mean`, `state_cov`), the value and `log_likelihood`.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] if the solution holds a NaN or an infinity.
    pub fn vanilla(sol: &VanillaSolution) -> Result<Self> {
        let comps = sol.components();
        let first = &comps[0].policy;
        let components = comps
            .iter()
            .enumerate()
            .map(|(n, comp)| {
                let (p, val, g) = (&comp.policy, &comp.value, &comp.marginals);
                let steps = (0..=p.horizon())
                    .map(|t| {
                        let c = Conv {
                            component: Some(n),
                            step: t,
                        };
                        Ok(VanillaStep {
                            gain: c.m("gain", p.gain(t))?,
                            offset: c.v("offset", p.offset(t))?,
                            cov: c.m("cov", p.cov(t))?,
                            state_mean: c.v("state_mean", g.mean(t))?,
                            state_cov: c.m("state_cov", g.cov(t))?,
                            value_hessian: c.m("value_hessian", val.hessian(t))?,
                            value_gradient: c.v("value_gradient", val.gradient(t))?,
                        })
                    })
                    .collect::<Result<Vec<_>>>()?;
                if !comp.log_likelihood.is_finite() {
                    return Err(FormatError::NonFinitePolicy {
                        field: "log_likelihood",
                        component: Some(n),
                        step: 0,
                    });
                }
                Ok(VanillaComponentFile {
                    log_likelihood: comp.log_likelihood,
                    steps,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(PolicyFile::Vanilla(VanillaPolicyFile {
            horizon: comp_horizon(&components),
            state_dim: first.state_dim(),
            action_dim: first.action_dim(),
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

    /// `T`.
    pub fn horizon(&self) -> usize {
        match self {
            PolicyFile::Natural(p) => p.horizon,
            PolicyFile::Vanilla(p) => p.horizon,
        }
    }

    /// The policy as compact JSON on one line, ending with a newline. Numbers are written
    /// as the shortest decimals that read back exactly.
    pub fn to_json(&self) -> String {
        let mut s = serde_json::to_string(self).expect("a policy serializes");
        s.push('\n');
        s
    }
}

fn comp_horizon(components: &[VanillaComponentFile]) -> usize {
    components
        .first()
        .map_or(0, |c| c.steps.len().saturating_sub(1))
}

/// Parses a policy file (its structure and types; matrix shapes are not checked).
///
/// # Errors
/// [`FormatError::Json`] with the parser's line and column.
pub fn parse_policy(bytes: &[u8], path: &Path) -> Result<PolicyFile> {
    serde_json::from_slice(bytes).map_err(|e| FormatError::Json {
        path: path.to_path_buf(),
        location: Location::File,
        message: e.to_string(),
    })
}

/// Reads a policy file (see [`parse_policy`]).
///
/// # Errors
/// [`FormatError::Read`], [`FormatError::Json`].
pub fn read_policy(path: &Path) -> Result<PolicyFile> {
    let bytes = std::fs::read(path).map_err(|source| FormatError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    parse_policy(&bytes, path)
}

/// Writes a policy file atomically (see [`PolicyFile::to_json`] and [`write_atomic`]).
///
/// # Errors
/// [`FormatError::Write`].
pub fn write_policy(path: &Path, policy: &PolicyFile) -> Result<()> {
    write_atomic(path, policy.to_json().as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use apcd::linear::{
        natural, vanilla, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior,
        Transition,
    };
    use apcd::{Demonstrations, Steps};
    use nalgebra::{dmatrix, dvector};

    fn model() -> LinearGaussianModel {
        LinearGaussianModel::new(LinearGaussianParams {
            horizon: 3,
            state_dim: 2,
            action_dim: 1,
            feature_dim: 1,
            initial: InitialState {
                mean: dvector![0.0, 0.0],
                cov: dmatrix![0.1, 0.0; 0.0, 0.1],
            },
            transition: Transition {
                matrix: Steps::Constant(dmatrix![1.0, 0.1, 0.0; 0.0, 1.0, 0.1]),
                offset: Steps::Constant(dvector![0.0, 0.0]),
                cov: Steps::Constant(dmatrix![1e-3, 0.0; 0.0, 1e-3]),
            },
            prior: Prior {
                gain: Steps::Constant(dmatrix![0.0, 0.0]),
                offset: Steps::Constant(dvector![0.0]),
                cov: Steps::Constant(dmatrix![10.0]),
            },
            emission: Emission {
                matrix: Steps::Constant(dmatrix![1.0, 0.0, 0.0]),
                offset: Steps::Constant(dvector![0.0]),
                cov: Steps::Constant(dmatrix![0.01]),
            },
        })
        .unwrap()
    }

    fn demos() -> Demonstrations {
        Demonstrations::new(
            1,
            vec![
                vec![
                    vec![Some(0.0)],
                    vec![Some(0.1)],
                    vec![None],
                    vec![Some(0.3)],
                ],
                vec![
                    vec![Some(0.0)],
                    vec![Some(-0.1)],
                    vec![Some(-0.2)],
                    vec![None],
                ],
            ],
        )
        .unwrap()
    }

    #[test]
    fn natural_layout_matches_the_spec() {
        let sol = natural(&model(), &demos()).unwrap();
        let file = PolicyFile::natural(&sol).unwrap();
        let text = file.to_json();
        assert!(text.ends_with('\n') && text.lines().count() == 1);
        assert!(text.starts_with(
            "{\"method\":\"natural\",\"horizon\":3,\"state_dim\":2,\"action_dim\":1,\"steps\":[{\"gain\":[["
        ), "{text}");
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        let steps = v["steps"].as_array().unwrap();
        assert_eq!(steps.len(), 4);
        let mut keys: Vec<&str> = steps[0]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        keys.sort();
        let mut want = vec!["gain", "offset", "cov", "value_hessian", "value_gradient"];
        want.sort();
        assert_eq!(keys, want);
        assert_eq!(steps[2]["gain"][0].as_array().unwrap().len(), 2);
        assert_eq!(
            steps[2]["gain"][0][1].as_f64().unwrap(),
            sol.policy.step(2).gain()[(0, 1)]
        );
        assert_eq!(parse_policy(text.as_bytes(), Path::new("p")).unwrap(), file);
    }

    #[test]
    fn vanilla_layout_matches_the_spec() {
        let sol = vanilla(&model(), &demos()).unwrap();
        let file = PolicyFile::vanilla(&sol).unwrap();
        assert_eq!(file.method(), "vanilla");
        assert_eq!(file.horizon(), 3);
        let text = file.to_json();
        assert!(text.starts_with(
            "{\"method\":\"vanilla\",\"horizon\":3,\"state_dim\":2,\"action_dim\":1,\"components\":[{\"log_likelihood\":"
        ), "{text}");
        let PolicyFile::Vanilla(v) = &file else {
            panic!()
        };
        assert_eq!(v.components.len(), 2);
        let c = &sol.components()[1];
        assert_eq!(v.components[1].log_likelihood, c.log_likelihood);
        let s = &v.components[1].steps[2];
        assert_eq!(s.state_mean[1], c.marginals.mean(2)[1]);
        assert_eq!(s.state_cov[0][1], c.marginals.cov(2)[(0, 1)]);
        assert_eq!(s.value_gradient[0], c.value.gradient(2)[0]);
        assert_eq!(parse_policy(text.as_bytes(), Path::new("p")).unwrap(), file);
        let e = parse_policy(b"{\"method\": \"other\"}", Path::new("p")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("p: invalid JSON: unknown variant"),
            "{e}"
        );
    }

    #[test]
    fn non_finite_numbers_are_refused() {
        let c = Conv {
            component: Some(1),
            step: 4,
        };
        let e = c.m("cov", dmatrix![f64::NAN].as_view()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "learned policy: cov at step 4 of component 1: not a finite number"
        );
    }
}
