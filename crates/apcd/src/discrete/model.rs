//! The finite-space model and its validation.

use crate::error::{Error, Result, Step};
use crate::steps::Steps;

/// The tolerance of the "sums to 1" checks: every distribution of a model (and of a
/// policy built from probabilities) must satisfy `|Σ p − 1| ≤ SUM_TOLERANCE`.
pub const SUM_TOLERANCE: f64 = 1e-9;

/// The parameters of a finite-space model, as plain data (all tensors row-major, the
/// layout of a C-order NumPy array).
///
/// | field | distribution | layout (flat index) | steps |
/// |---|---|---|---|
/// | `initial` | `p(x_0)` | `[x]` | — |
/// | `transition` | `τ_t(x' \| x, u)` | `[(x·U + u)·X + x']` | `t = 0..T−1` |
/// | `prior` | `ρ_t(u \| x)` | `[x·U + u]` | `t = 0..T` |
/// | `emission` | `ε_t(z \| x, u)` | `[(x·U + u)·Z + z]` | `t = 0..T` |
///
/// with `X = states`, `U = actions`, `Z = features` (the number of feature symbols). Build
/// a validated [`DiscreteModel`] with [`DiscreteModel::new`].
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteParams {
    /// `T`, the number of transitions; the model has steps `t = 0..T`.
    pub horizon: usize,
    /// `|X|`, the number of states.
    pub state_dim: usize,
    /// `|U|`, the number of actions.
    pub action_dim: usize,
    /// `|Z|`, the number of feature symbols.
    pub feature_dim: usize,
    /// `p(x_0)`, `X` entries.
    pub initial: Vec<f64>,
    /// `τ_t(x'|x,u)`, `X·U·X` entries per step, `T` steps.
    pub transition: Steps<Vec<f64>>,
    /// `ρ_t(u|x)`, `X·U` entries per step, `T + 1` steps.
    pub prior: Steps<Vec<f64>>,
    /// `ε_t(z|x,u)`, `X·U·Z` entries per step, `T + 1` steps.
    pub emission: Steps<Vec<f64>>,
}

/// A validated finite-space model: `p(x_0)`, `τ_t(x'|ξ)`, `ρ_t(u|x)`, `ε_t(z|ξ)` over `|X|`
/// states, `|U|` actions and `|Z|` feature symbols (docs/derivation.md §1–2 with every space finite).
///
/// Every distribution is checked once, by [`DiscreteModel::new`]: non-negative, finite and
/// summing to 1 within [`SUM_TOLERANCE`]; zero probabilities are allowed (impossible
/// transitions, forbidden actions, features a state cannot emit). The model also keeps
/// the logarithms the recursions need (`log 0 = −∞`).
///
/// ```
/// use apcd::discrete::{DiscreteModel, DiscreteParams};
/// use apcd::Steps;
///
/// // Two states, two actions ("stay", "switch"), deterministic dynamics; the feature is
/// // the state, read correctly with probability 0.9.
/// let model = DiscreteModel::new(DiscreteParams {
///     horizon: 3, state_dim: 2, action_dim: 2, feature_dim: 2,
///     initial: vec![1.0, 0.0],
///     transition: Steps::Constant(vec![
///         1.0, 0.0,   0.0, 1.0,   // from x = 0: stay → 0, switch → 1
///         0.0, 1.0,   1.0, 0.0,   // from x = 1: stay → 1, switch → 0
///     ]),
///     prior: Steps::Constant(vec![0.5; 4]),
///     emission: Steps::Constant(vec![
///         0.9, 0.1,   0.9, 0.1,
///         0.1, 0.9,   0.1, 0.9,
///     ]),
/// })?;
/// assert_eq!((model.state_dim(), model.action_dim(), model.feature_dim()), (2, 2, 2));
/// assert!(model.is_deterministic());
///
/// let mut bad = model.params().clone();
/// bad.initial = vec![0.5, 0.6];
/// assert_eq!(
///     DiscreteModel::new(bad).unwrap_err().to_string(),
///     "initial: sums to 1.1, not 1 (tolerance 1e-9)"
/// );
/// # Ok::<(), apcd::Error>(())
/// ```
#[derive(Debug, Clone)]
pub struct DiscreteModel {
    params: DiscreteParams,
    /// `log p(x_0)`.
    log_initial: Vec<f64>,
    /// `log ρ_t(u|x)`, `[x·U + u]`.
    log_prior: Steps<Vec<f64>>,
    /// `log ε_t(z|x,u)` transposed: `[z·(X·U) + x·U + u]`, so that the column of one
    /// symbol is contiguous.
    log_emission_by_symbol: Steps<Vec<f64>>,
    /// Whether every `τ_t(·|x,u)` puts all its mass on one state.
    deterministic: bool,
}

/// Names an index of a tensor entry: `state 1, action 0, next state 2`.
pub(crate) fn entry_name(names: &[&str], index: &[usize]) -> String {
    names
        .iter()
        .zip(index)
        .map(|(n, i)| format!("{n} {i}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn invalid(what: &str, step: Step, message: String) -> Error {
    Error::Invalid {
        what: what.to_string(),
        step,
        message,
    }
}

/// Checks a tensor of conditional distributions: `rows` rows of `width` entries, each
/// non-negative, finite and summing to 1. `names` names the indices (rows, then entry).
fn check_distributions(
    what: &str,
    step: Step,
    values: &[f64],
    shape: &[usize],
    names: &[&str],
) -> Result<()> {
    let expected: usize = shape.iter().product();
    if values.len() != expected {
        let dims = shape
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join(" × ");
        let factors = names
            .iter()
            .map(|n| match *n {
                "next state" => "states".to_string(),
                n => format!("{n}s"),
            })
            .collect::<Vec<_>>()
            .join(" × ");
        return Err(invalid(
            what,
            step,
            format!(
                "expected {expected} entries ({factors} = {dims}), found {}",
                values.len()
            ),
        ));
    }
    let width = *shape.last().expect("a non-empty shape");
    let row_shape = &shape[..shape.len() - 1];
    let unflatten = |mut flat: usize, dims: &[usize]| -> Vec<usize> {
        let mut idx = vec![0; dims.len()];
        for k in (0..dims.len()).rev() {
            idx[k] = flat % dims[k];
            flat /= dims[k];
        }
        idx
    };
    for (r, row) in values.chunks(width).enumerate() {
        for (i, &p) in row.iter().enumerate() {
            if !p.is_finite() || p < 0.0 {
                let idx = unflatten(r * width + i, shape);
                let problem = if p.is_finite() {
                    format!("negative probability {p}")
                } else {
                    format!("not a finite number ({p})")
                };
                return Err(invalid(
                    what,
                    step,
                    format!("{}: {problem}", entry_name(names, &idx)),
                ));
            }
        }
        let sum: f64 = row.iter().sum();
        if (sum - 1.0).abs() > SUM_TOLERANCE {
            let prefix = if row_shape.is_empty() {
                String::new()
            } else {
                format!("{}: ", entry_name(names, &unflatten(r, row_shape)))
            };
            return Err(invalid(
                what,
                step,
                format!("{prefix}sums to {sum}, not 1 (tolerance {SUM_TOLERANCE:e})"),
            ));
        }
    }
    Ok(())
}

fn check_steps(
    what: &str,
    steps: &Steps<Vec<f64>>,
    count: usize,
    shape: &[usize],
    names: &[&str],
) -> Result<()> {
    steps.check_len(what, count)?;
    for (step, v) in steps.entries() {
        check_distributions(what, step, v, shape, names)?;
    }
    Ok(())
}

fn ln_all(v: &[f64]) -> Vec<f64> {
    v.iter().map(|p| p.ln()).collect()
}

impl DiscreteModel {
    /// Validates the parameters and builds the model.
    ///
    /// # Errors
    /// A zero number of states, actions or feature symbols ([`Error::ZeroDimension`]; a
    /// horizon of 0 is allowed), a per-step tensor with the wrong number of steps
    /// ([`Error::StepCount`]: `T` for the transition, `T + 1` for prior and emission), and
    /// [`Error::Invalid`] naming the field, the step and the entry for a tensor of the
    /// wrong size, a negative, NaN or infinite probability, or a distribution that does
    /// not sum to 1 within [`SUM_TOLERANCE`], e.g.
    /// `transition at step 2: state 1, action 0: sums to 0.9, not 1 (tolerance 1e-9)`.
    pub fn new(params: DiscreteParams) -> Result<Self> {
        let (x, u, z, t_h) = (
            params.state_dim,
            params.action_dim,
            params.feature_dim,
            params.horizon,
        );
        for (what, v) in [("states", x), ("actions", u), ("features", z)] {
            if v == 0 {
                return Err(Error::ZeroDimension {
                    what: what.to_string(),
                });
            }
        }
        check_distributions("initial", None, &params.initial, &[x], &["state"])?;
        check_steps(
            "transition",
            &params.transition,
            t_h,
            &[x, u, x],
            &["state", "action", "next state"],
        )?;
        check_steps(
            "prior",
            &params.prior,
            t_h + 1,
            &[x, u],
            &["state", "action"],
        )?;
        check_steps(
            "emission",
            &params.emission,
            t_h + 1,
            &[x, u, z],
            &["state", "action", "symbol"],
        )?;
        let xu = x * u;
        let log_emission_by_symbol = params.emission.map(|e| {
            let mut out = vec![0.0; xu * z];
            for r in 0..xu {
                for s in 0..z {
                    out[s * xu + r] = e[r * z + s].ln();
                }
            }
            out
        });
        let deterministic = (0..t_h).all(|t| {
            params
                .transition
                .at(t)
                .chunks(x)
                .all(|row| row.iter().filter(|&&p| p > 0.0).count() == 1)
        });
        Ok(Self {
            log_initial: ln_all(&params.initial),
            log_prior: params.prior.map(|p| ln_all(p)),
            log_emission_by_symbol,
            deterministic,
            params,
        })
    }

    /// The parameters the model was built from.
    pub fn params(&self) -> &DiscreteParams {
        &self.params
    }

    /// `T`, the number of transitions.
    pub fn horizon(&self) -> usize {
        self.params.horizon
    }

    /// `|X|`.
    pub fn state_dim(&self) -> usize {
        self.params.state_dim
    }

    /// `|U|`.
    pub fn action_dim(&self) -> usize {
        self.params.action_dim
    }

    /// `|Z|`, the number of feature symbols.
    pub fn feature_dim(&self) -> usize {
        self.params.feature_dim
    }

    /// `p(x_0)`.
    pub fn initial(&self) -> &[f64] {
        &self.params.initial
    }

    /// `τ_t`, `X·U·X` entries `[(x·U + u)·X + x']`, `t < T`.
    pub fn transition(&self, t: usize) -> &[f64] {
        self.params.transition.at(t)
    }

    /// `τ_t(·|x, u)`, the `X` next-state probabilities.
    pub fn transition_row(&self, t: usize, x: usize, u: usize) -> &[f64] {
        let n = self.state_dim();
        let r = x * self.action_dim() + u;
        &self.transition(t)[r * n..(r + 1) * n]
    }

    /// `ρ_t`, `X·U` entries `[x·U + u]`.
    pub fn prior(&self, t: usize) -> &[f64] {
        self.params.prior.at(t)
    }

    /// `ρ_t(·|x)`, the `U` action probabilities.
    pub fn prior_row(&self, t: usize, x: usize) -> &[f64] {
        let m = self.action_dim();
        &self.prior(t)[x * m..(x + 1) * m]
    }

    /// `ε_t`, `X·U·Z` entries `[(x·U + u)·Z + z]`.
    pub fn emission(&self, t: usize) -> &[f64] {
        self.params.emission.at(t)
    }

    /// `ε_t(·|x, u)`, the `Z` symbol probabilities.
    pub fn emission_row(&self, t: usize, x: usize, u: usize) -> &[f64] {
        let z = self.feature_dim();
        let r = x * self.action_dim() + u;
        &self.emission(t)[r * z..(r + 1) * z]
    }

    /// `log p(x_0)`.
    pub(crate) fn log_initial(&self) -> &[f64] {
        &self.log_initial
    }

    /// `log ρ_t(u|x)`, `[x·U + u]`.
    pub(crate) fn log_prior(&self, t: usize) -> &[f64] {
        self.log_prior.at(t)
    }

    /// `log ε_t(z|x,u)` for one symbol, `[x·U + u]`.
    pub(crate) fn log_emission_of(&self, t: usize, z: usize) -> &[f64] {
        let xu = self.state_dim() * self.action_dim();
        &self.log_emission_by_symbol.at(t)[z * xu..(z + 1) * xu]
    }

    /// Whether every transition is deterministic: each `τ_t(·|x,u)` puts all its mass on
    /// one next state (then V-APCD ≡ N-APCD for one demonstration).
    pub fn is_deterministic(&self) -> bool {
        self.deterministic
    }

    /// The prior `ρ_t(u|x)` as a [`TabularPolicy`](super::TabularPolicy) (e.g. to
    /// simulate the prior closed loop).
    pub fn prior_policy(&self) -> super::TabularPolicy {
        let xu = self.state_dim() * self.action_dim();
        let mut log_probs = Vec::with_capacity((self.horizon() + 1) * xu);
        for t in 0..=self.horizon() {
            log_probs.extend_from_slice(self.log_prior(t));
        }
        super::TabularPolicy::from_parts(self.state_dim(), self.action_dim(), log_probs)
    }
}
