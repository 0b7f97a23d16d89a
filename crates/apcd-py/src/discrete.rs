//! Discrete (tabular) models, their APCDs and policies.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use apcd::discrete::{self, DiscreteParams, SymbolDemonstrations, TabularPolicy};
use apcd::Policy;
use apcd_formats::discrete::PolicyFile as DiscretePolicyFile;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyAny, PyDict};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::arrays::{floats, integers, table_steps, to_numpy, to_numpy_i64};
use crate::errors::{model_error, LibResult, Place};
use crate::interrupt::compute;
use crate::linear::{as_path, check_step, seed_or_random};

/// A discrete (tabular) model over finite states X, actions U and feature symbols Z
/// (docs/derivation.md §2 with every space finite):
///
///     initial     (X,)        p(x_0)
///     transition  (X, U, X)   τ_t(x'|x,u),  t = 0..T-1  (per_step: (T, X, U, X))
///     prior       (X, U)      ρ_t(u|x),     t = 0..T    (per_step: (T+1, X, U))
///     emission    (X, U, Z)   ε_t(z|x,u),   t = 0..T    (per_step: (T+1, X, U, Z))
///
/// Every row must be a probability distribution (sum 1 within 1e-9).
#[pyclass(module = "apcd", name = "DiscreteModel", frozen)]
pub struct PyDiscreteModel {
    pub(crate) inner: Arc<discrete::DiscreteModel>,
}

/// The shape of one step of a table parameter (without the step axis of `per_step`).
fn step_shape(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<usize>> {
    match obj.cast::<crate::arrays::PerStep>() {
        Ok(p) => {
            let f = floats(p.get().array.bind(obj.py()), what)?;
            Ok(f.shape.get(1..).map(<[usize]>::to_vec).unwrap_or_default())
        }
        Err(_) => Ok(floats(obj, what)?.shape),
    }
}

#[pymethods]
impl PyDiscreteModel {
    #[new]
    #[pyo3(signature = (*, horizon, initial, transition, prior, emission))]
    fn new(
        py: Python<'_>,
        horizon: usize,
        initial: &Bound<'_, PyAny>,
        transition: &Bound<'_, PyAny>,
        prior: &Bound<'_, PyAny>,
        emission: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let init = floats(initial, "initial")?;
        if init.shape.len() != 1 {
            return Err(crate::arrays::shape_error(
                "initial",
                None,
                format!("expected shape (X,), found {:?}", init.shape),
            ));
        }
        let x = init.data.len();
        let eshape = step_shape(emission, "emission")?;
        if eshape.len() != 3 {
            return Err(crate::arrays::shape_error(
                "emission",
                None,
                format!("expected shape (X, U, Z), found {eshape:?}"),
            ));
        }
        let (u, z) = (eshape[1], eshape[2]);
        let params = DiscreteParams {
            horizon,
            state_dim: x,
            action_dim: u,
            feature_dim: z,
            initial: init.data,
            transition: table_steps(transition, "transition", &[x, u, x])?,
            prior: table_steps(prior, "prior", &[x, u])?,
            emission: table_steps(emission, "emission", &[x, u, z])?,
        };
        let model = py.detach(|| discrete::DiscreteModel::new(params)).py()?;
        Ok(Self {
            inner: Arc::new(model),
        })
    }

    /// `T`.
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.horizon()
    }
    /// `|X|`.
    #[getter]
    fn states(&self) -> usize {
        self.inner.state_dim()
    }
    /// `|U|`.
    #[getter]
    fn actions(&self) -> usize {
        self.inner.action_dim()
    }
    /// `|Z|`.
    #[getter]
    fn features(&self) -> usize {
        self.inner.feature_dim()
    }
    /// `"discrete"`.
    #[getter]
    fn kind(&self) -> &'static str {
        "discrete"
    }
    /// The model as the JSON model file `apcd learn` reads.
    fn to_json(&self) -> String {
        apcd_formats::discrete::encode_model(self.inner.params(), None)
    }
    /// save(path): writes the model file of the command line (JSON, atomically), which
    /// `load_model` reads back to the same model.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let model = self.inner.clone();
        py.detach(|| apcd_formats::discrete::write_model(&path, model.params(), None))
            .py()
    }
    fn __repr__(&self) -> String {
        format!(
            "apcd.DiscreteModel(horizon={}, states={}, actions={}, features={})",
            self.inner.horizon(),
            self.inner.state_dim(),
            self.inner.action_dim(),
            self.inner.feature_dim()
        )
    }
}

pub(crate) fn discrete_model(obj: &Bound<'_, PyAny>) -> Option<Arc<discrete::DiscreteModel>> {
    obj.cast::<PyDiscreteModel>()
        .ok()
        .map(|m| m.get().inner.clone())
}

pub(crate) fn wrap_model(py: Python<'_>, m: discrete::DiscreteModel) -> PyResult<Py<PyAny>> {
    Ok(Py::new(py, PyDiscreteModel { inner: Arc::new(m) })?.into_any())
}

/// Symbol demonstrations: an integer array (N, T+1) with -1 for missing, or a file.
fn demonstrations(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    model: &discrete::DiscreteModel,
) -> PyResult<SymbolDemonstrations> {
    let (z, horizon) = (model.feature_dim(), model.horizon());
    if let Some(path) = as_path(obj) {
        return py
            .detach(|| apcd_formats::discrete::read_demonstrations_for(&path, z, horizon))
            .py();
    }
    // A masked entry is a missing one.
    let obj = &crate::arrays::unmasked_demonstrations(obj, "int64", -1i64)?;
    let (shape, data) = integers(obj, "demonstrations")?;
    if shape.len() != 2 {
        return Err(model_error(
            &format!(
                "demonstrations: expected an integer array of shape (N, T+1) = (N, {}), found {}-D",
                horizon + 1,
                shape.len()
            ),
            Place::field("demonstrations"),
        ));
    }
    let steps = shape[1];
    let mut seqs = Vec::with_capacity(shape[0]);
    for (n, row) in data.chunks(steps.max(1)).enumerate().take(shape[0]) {
        let mut seq = Vec::with_capacity(steps);
        for (t, &v) in row.iter().enumerate() {
            seq.push(match v {
                -1 => None,
                v if v >= 0 => Some(v as usize),
                v => {
                    return Err(model_error(
                        &format!(
                        "demonstrations: sequence {n} at step {t}: symbol {v} (use -1 for missing)"
                    ),
                        Place {
                            field: Some("demonstrations".into()),
                            step: Some(t),
                            sequence: Some(n),
                        },
                    ))
                }
            });
        }
        seqs.push(seq);
    }
    let demos = SymbolDemonstrations::new(z, seqs).py()?;
    demos.check_fits(z, horizon).py()?;
    Ok(demos)
}

/// A discrete APCD policy (natural or vanilla), as in the policy file of `apcd learn`.
///
/// Arrays: `probabilities` (T+1, X, U) = π_t(u|x), `value` (T+1, X) = V_t(x) (inf where
/// the demonstrations are impossible from x); a vanilla policy has `components`, each with
/// `probabilities`, `state_posterior` (T+1, X) = p(x_t = x | Z^n), `value` and
/// `log_likelihood`.
#[pyclass(module = "apcd", name = "DiscretePolicy", frozen)]
pub struct DiscretePolicy {
    file: Arc<DiscretePolicyFile>,
    policy: Arc<TabularPolicy>,
}

fn value_array(rows: impl Iterator<Item = Vec<Option<f64>>>) -> (usize, Vec<f64>) {
    let mut steps = 0;
    let mut v = Vec::new();
    for r in rows {
        steps += 1;
        v.extend(r.into_iter().map(|x| x.unwrap_or(f64::INFINITY)));
    }
    (steps, v)
}

fn prob_array<'py>(py: Python<'py>, steps: &[&Vec<Vec<f64>>]) -> Bound<'py, PyAny> {
    let x = steps.first().map_or(0, |s| s.len());
    let u = steps.first().and_then(|s| s.first()).map_or(0, Vec::len);
    let v: Vec<f64> = steps
        .iter()
        .flat_map(|s| s.iter().flatten().copied())
        .collect();
    to_numpy(py, &[steps.len(), x, u], v)
}

/// One component of a discrete V-APCD.
#[pyclass(module = "apcd", name = "DiscreteComponent", frozen)]
pub struct DiscreteComponent {
    file: Arc<DiscretePolicyFile>,
    index: usize,
}

impl DiscreteComponent {
    fn comp(&self) -> &apcd_formats::discrete::ComponentFile {
        match &*self.file {
            DiscretePolicyFile::Vanilla(v) => &v.components[self.index],
            DiscretePolicyFile::Natural(_) => unreachable!("components of a vanilla policy"),
        }
    }
}

#[pymethods]
impl DiscreteComponent {
    /// log p(Z^n) under the prior closed loop.
    #[getter]
    fn log_likelihood(&self) -> f64 {
        self.comp().log_likelihood
    }
    /// π*^n_t(u|x), shape (T+1, X, U).
    #[getter]
    fn probabilities<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let s: Vec<&Vec<Vec<f64>>> = self.comp().steps.iter().map(|s| &s.probabilities).collect();
        prob_array(py, &s)
    }
    /// p(x_t = x | Z^n), shape (T+1, X).
    #[getter]
    fn state_posterior<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let c = self.comp();
        let x = c.steps.first().map_or(0, |s| s.state_posterior.len());
        let v: Vec<f64> = c
            .steps
            .iter()
            .flat_map(|s| s.state_posterior.clone())
            .collect();
        to_numpy(py, &[c.steps.len(), x], v)
    }
    /// V*^n_t(x), shape (T+1, X); inf where impossible.
    #[getter]
    fn value<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let c = self.comp();
        let x = c.steps.first().map_or(0, |s| s.value.len());
        let (steps, v) = value_array(c.steps.iter().map(|s| s.value.clone()));
        to_numpy(py, &[steps, x], v)
    }
}

#[pymethods]
impl DiscretePolicy {
    /// `"natural"` or `"vanilla"`.
    #[getter]
    fn method(&self) -> &'static str {
        self.file.method()
    }
    /// `T`.
    #[getter]
    fn horizon(&self) -> usize {
        self.policy.horizon()
    }
    /// π_t(u|x), shape (T+1, X, U).
    #[getter]
    fn probabilities<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let s: Vec<&Vec<Vec<f64>>> = self.file.steps().iter().map(|s| &s.probabilities).collect();
        prob_array(py, &s)
    }
    /// V_t(x), shape (T+1, X); inf where impossible.
    #[getter]
    fn value<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let x = self.policy.state_dim();
        let (steps, v) = value_array(self.file.steps().iter().map(|s| s.value.clone()));
        to_numpy(py, &[steps, x], v)
    }
    /// The components of a vanilla policy (empty for a natural one).
    #[getter]
    fn components(&self) -> Vec<DiscreteComponent> {
        let k = match &*self.file {
            DiscretePolicyFile::Vanilla(v) => v.components.len(),
            DiscretePolicyFile::Natural(_) => 0,
        };
        (0..k)
            .map(|index| DiscreteComponent {
                file: self.file.clone(),
                index,
            })
            .collect()
    }
    /// mean_action(t, X): the most likely action argmax_u π_t(u|x) per state, (B,).
    #[pyo3(text_signature = "(self, t, X)")]
    fn mean_action<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        check_step(t, self.horizon())?;
        let xs = self.states(x, "X")?;
        let out: Vec<i64> = xs
            .iter()
            .map(|&s| self.policy.action(t, &s) as i64)
            .collect();
        let len = out.len();
        Ok(to_numpy_i64(py, &[len], out))
    }
    /// log_prob(t, X, U): log π_t(u|x) per pair, (B,).
    #[pyo3(text_signature = "(self, t, X, U)")]
    fn log_prob<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        check_step(t, self.horizon())?;
        let xs = self.states(x, "X")?;
        let us = symbols(u, "U", "action", self.policy.action_dim())?;
        if us.len() != xs.len() {
            return Err(model_error(
                &format!("U: {} actions for {} states", us.len(), xs.len()),
                Place::field("U"),
            ));
        }
        let out: Vec<f64> = xs
            .iter()
            .zip(&us)
            .map(|(&s, &a)| self.policy.log_density(t, &s, &a))
            .collect();
        let len = out.len();
        Ok(to_numpy(py, &[len], out))
    }
    /// sample(t, X, seed=None): u ~ π_t(·|x) per state (ChaCha8 stream from `seed`), (B,).
    #[pyo3(signature = (t, X, seed=None))]
    #[allow(non_snake_case)]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        X: &Bound<'py, PyAny>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        check_step(t, self.horizon())?;
        let xs = self.states(X, "X")?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed_or_random(py, seed)?);
        let out: Vec<i64> = xs
            .iter()
            .map(|&s| self.policy.sample(t, &s, &mut rng) as i64)
            .collect();
        let len = out.len();
        Ok(to_numpy_i64(py, &[len], out))
    }
    /// The policy file of `apcd learn` (JSON text).
    fn to_json(&self) -> String {
        self.file.to_json()
    }
    /// save(path): writes the policy file of `apcd learn` (JSON, atomically).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let file = self.file.clone();
        py.detach(|| apcd_formats::discrete::write_policy(&path, &file))
            .py()
    }
    fn __repr__(&self) -> String {
        format!(
            "apcd.DiscretePolicy(method={:?}, horizon={}, states={}, actions={})",
            self.method(),
            self.horizon(),
            self.policy.state_dim(),
            self.policy.action_dim()
        )
    }
}

impl DiscretePolicy {
    fn states(&self, x: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<usize>> {
        symbols(x, what, "state", self.policy.state_dim())
    }
}

/// The entries of an integer array-like as symbols in `0..count` (states or actions),
/// each checked: a value out of range is an error naming it, never a probability of 0.
fn symbols(x: &Bound<'_, PyAny>, what: &str, noun: &str, count: usize) -> PyResult<Vec<usize>> {
    let (_, xs) = integers(x, what)?;
    xs.iter()
        .map(|&s| match usize::try_from(s) {
            Ok(s) if s < count => Ok(s),
            _ => Err(model_error(
                &format!("{what}: {noun} {s} is not in 0..{count}"),
                Place::field(what),
            )),
        })
        .collect()
}

pub(crate) fn natural(
    py: Python<'_>,
    m: &Arc<discrete::DiscreteModel>,
    demos: &Bound<'_, PyAny>,
) -> PyResult<Py<PyAny>> {
    let d = demonstrations(py, demos, m)?;
    let cost = table_cost(m, 1);
    let m = m.clone();
    let (file, policy) = compute(py, cost, move || -> PyResult<_> {
        let sol = discrete::natural(&m, &d).py()?;
        let file = DiscretePolicyFile::natural(&sol).py()?;
        Ok((file, sol.policy))
    })??;
    Ok(Py::new(
        py,
        DiscretePolicy {
            file: Arc::new(file),
            policy: Arc::new(policy),
        },
    )?
    .into_any())
}

pub(crate) fn vanilla(
    py: Python<'_>,
    m: &Arc<discrete::DiscreteModel>,
    demos: &Bound<'_, PyAny>,
) -> PyResult<Py<PyAny>> {
    let d = demonstrations(py, demos, m)?;
    let cost = table_cost(m, d.len());
    let m = m.clone();
    let (file, policy) = compute(py, cost, move || -> PyResult<_> {
        let sol = discrete::vanilla(&m, &d).py()?;
        let file = DiscretePolicyFile::vanilla(&sol).py()?;
        Ok((file, sol.policy))
    })??;
    Ok(Py::new(
        py,
        DiscretePolicy {
            file: Arc::new(file),
            policy: Arc::new(policy),
        },
    )?
    .into_any())
}

pub(crate) fn log_evidence<'py>(
    py: Python<'py>,
    m: &Arc<discrete::DiscreteModel>,
    demos: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    let d = demonstrations(py, demos, m)?;
    let cost = table_cost(m, d.len());
    let m = m.clone();
    let ll = compute(py, cost, move || -> apcd::Result<Vec<f64>> {
        (0..d.len())
            .map(|n| discrete::vanilla_component(&m, &d, n).map(|c| c.log_likelihood))
            .collect()
    })?
    .py()?;
    let len = ll.len();
    Ok(to_numpy(py, &[len], ll))
}

/// The cost estimate of `sequences` forward-backward passes over the tables:
/// `sequences · (T+1) · X² · U`.
fn table_cost(m: &discrete::DiscreteModel, sequences: usize) -> f64 {
    let (x, u) = (m.state_dim() as f64, m.action_dim() as f64);
    sequences as f64 * (m.horizon() as f64 + 1.0) * x * x * u
}

pub(crate) fn load_policy(
    py: Python<'_>,
    path: &Path,
    bytes: &[u8],
    model: Option<Arc<discrete::DiscreteModel>>,
) -> PyResult<Py<PyAny>> {
    let file = apcd_formats::discrete::parse_policy(bytes, path).py()?;
    let policy = file.policy().py()?;
    if let Some(m) = model {
        if policy.horizon() != m.horizon()
            || policy.state_dim() != m.state_dim()
            || policy.action_dim() != m.action_dim()
        {
            return Err(model_error(
                &format!(
                    "{}: the policy (horizon {}, {} states, {} actions) does not fit the model (horizon {}, {} states, {} actions)",
                    path.display(),
                    policy.horizon(),
                    policy.state_dim(),
                    policy.action_dim(),
                    m.horizon(),
                    m.state_dim(),
                    m.action_dim()
                ),
                Place::field("horizon"),
            ));
        }
    }
    Ok(Py::new(
        py,
        DiscretePolicy {
            file: Arc::new(file),
            policy: Arc::new(policy),
        },
    )?
    .into_any())
}

/// Runs of the discrete closed loop, run `r` from the ChaCha8 stream `r` of `seed`.
pub(crate) fn simulate<'py>(
    py: Python<'py>,
    m: &Arc<discrete::DiscreteModel>,
    policy: &Bound<'py, PyAny>,
    runs: usize,
    seed: u64,
    most_likely: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let Ok(p) = policy.cast::<DiscretePolicy>() else {
        return Err(PyTypeError::new_err(
            "policy: a DiscreteModel is simulated with a DiscretePolicy",
        ));
    };
    // States, actions and features (int64), and the trajectories they are copied from.
    crate::linear::check_runs(runs, m.horizon() + 1, 6)?;
    let tab = p.get().policy.clone();
    if tab.horizon() != m.horizon()
        || tab.state_dim() != m.state_dim()
        || tab.action_dim() != m.action_dim()
    {
        return Err(model_error(
            "policy: its horizon or dimensions do not match the model's",
            Place::field("policy"),
        ));
    }
    let steps = m.horizon() + 1;
    let cost = runs as f64 * table_cost(m, 1) / m.state_dim().max(1) as f64;
    let m = m.clone();
    let (xs, us, zs) = compute(py, cost, move || -> apcd::Result<_> {
        let mut xs = Vec::with_capacity(runs * steps);
        let mut us = Vec::with_capacity(runs * steps);
        let mut zs = Vec::with_capacity(runs * steps);
        // The runs of `apcd rollout`: run r from stream r of the seed.
        let trajectories = if most_likely {
            discrete::simulate_runs(&m, &MostLikely(&tab), seed, 0, runs)
        } else {
            discrete::simulate_runs(&m, &*tab, seed, 0, runs)
        }?;
        for run in trajectories {
            xs.extend(run.states.iter().map(|&v| v as i64));
            us.extend(run.actions.iter().map(|&v| v as i64));
            zs.extend(run.features.iter().map(|&v| v as i64));
        }
        Ok((xs, us, zs))
    })?
    .py()?;
    let out = PyDict::new(py);
    out.set_item("states", to_numpy_i64(py, &[runs, steps], xs))?;
    out.set_item("actions", to_numpy_i64(py, &[runs, steps], us))?;
    out.set_item("features", to_numpy_i64(py, &[runs, steps], zs))?;
    Ok(out)
}

/// A tabular policy that always takes its most likely action.
struct MostLikely<'a>(&'a TabularPolicy);

impl Policy for MostLikely<'_> {
    type State = usize;
    type Action = usize;
    fn horizon(&self) -> usize {
        self.0.horizon()
    }
    fn action(&self, t: usize, x: &usize) -> usize {
        self.0.action(t, x)
    }
    fn log_density(&self, t: usize, x: &usize, u: &usize) -> f64 {
        if *u == self.0.action(t, x) {
            0.0
        } else {
            f64::NEG_INFINITY
        }
    }
    fn sample(&self, t: usize, x: &usize, _rng: &mut dyn rand::Rng) -> usize {
        self.0.action(t, x)
    }
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyDiscreteModel>()?;
    m.add_class::<DiscretePolicy>()?;
    m.add_class::<DiscreteComponent>()?;
    Ok(())
}
