//! Nonlinear models (`planar_arm`, `pendulum`), both APCDs by iterated linearisation,
//! their policies and closed-loop simulation (docs/nonlinear.md §9).
//!
//! The learned policies are the linear-Gaussian ones about the final linearisation, so
//! the Python classes extend `NaturalPolicy`, `VanillaPolicy` and `VanillaComponent`
//! (every array and batch method is theirs) with the nominal trajectory and how the
//! iteration went; `save` writes the policy file of `apcd learn` for these models.

use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use apcd::linear::{InitialState, NaturalSolution, Noise, Prior, RunShape, VanillaSolution};
use apcd::nonlinear::{
    self as nl, IterationOptions, NonlinearModel, NonlinearParams, Outcome, Pendulum, PlanarArm,
};
use apcd::Steps;
use apcd_formats::nonlinear::{Nonlinear, NonlinearKind, KIND_PLANAR_ARM, KIND_SERIAL_ARM};
use apcd_formats::Model;
use nalgebra::{DMatrix, DVector};
use numpy::IntoPyArray;
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyAny, PyDict};
use serde_json::Value;

use crate::arrays::{matrix_arg, matrix_steps, shape_error, to_numpy, vector_arg, vector_steps};
use crate::errors::{model_error, type_name, ConvergenceWarning, LibResult, Place};
use crate::interrupt::{compute, compute_cancellable, gaussian_cost};
use crate::linear::{
    self as lin, stack_vectors, NaturalPolicy, Solution, VanillaComponent, VanillaPolicy,
};

/// The Python class of a nonlinear kind.
fn class_name(kind: &NonlinearKind) -> &'static str {
    match kind {
        NonlinearKind::PlanarArm(_) => "PlanarArm",
        NonlinearKind::Pendulum(_) => "Pendulum",
        NonlinearKind::SerialArm(_) => "SerialArm",
        _ => "NonlinearModel",
    }
}

/// A nonlinear model (docs/nonlinear.md §9.1), the base class of PlanarArm and Pendulum:
///
///     x_0     ~ N(initial_mean, initial_cov)
///     x_{t+1} = f_t(x_t, u_t) + w_t,   w_t ~ N(0, Q_t),   t = 0..T-1   (process_cov)
///     u_t     = K_t x_t + k_t + e_t,   e_t ~ N(0, S_t),   t = 0..T     (prior)
///     z_t     = h_t(x_t, u_t) + v_t,   v_t ~ N(0, R_t),   t = 0..T     (feature_cov)
///
/// `transition(t, x, u)` and `feature(t, x, u)` evaluate f_t and h_t.
#[pyclass(module = "apcd", name = "NonlinearModel", frozen, subclass)]
pub struct PyNonlinearModel {
    pub(crate) inner: Arc<NonlinearModel>,
    kind: NonlinearKind,
}

/// A 1-D argument of length `len`, naming `what` in errors.
fn vector_of(obj: &Bound<'_, PyAny>, what: &str, len: usize) -> PyResult<DVector<f64>> {
    let v = vector_arg(obj, what)?;
    if v.len() != len {
        return Err(shape_error(
            what,
            None,
            format!("expected {len} numbers, found {}", v.len()),
        ));
    }
    Ok(v)
}

#[pymethods]
impl PyNonlinearModel {
    /// `T`, the number of transitions (steps `t = 0..T`).
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.horizon()
    }
    /// `n`.
    #[getter]
    fn state_dim(&self) -> usize {
        self.inner.state_dim()
    }
    /// `m`.
    #[getter]
    fn action_dim(&self) -> usize {
        self.inner.action_dim()
    }
    /// `p`.
    #[getter]
    fn feature_dim(&self) -> usize {
        self.inner.feature_dim()
    }
    /// `"planar_arm"` or `"pendulum"`, as in the model file.
    #[getter]
    fn kind(&self) -> &'static str {
        self.kind.name()
    }
    /// The model as the JSON model file `apcd learn` reads (numbers written so that they
    /// read back exactly).
    fn to_json(&self) -> String {
        apcd_formats::encode_model(
            &Model::Nonlinear(Nonlinear {
                kind: self.kind.clone(),
                model: (*self.inner).clone(),
            }),
            None,
        )
    }
    /// Writes the model file (JSON, atomically).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let text = self.to_json();
        py.detach(|| apcd_formats::write_atomic(&path, text.as_bytes()))
            .py()
    }
    /// transition(t, x, u): the mean next state f_t(x, u), shape (n,), t = 0..T-1.
    fn transition<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        if t >= self.inner.horizon() {
            return Err(model_error(
                &format!(
                    "t: the transitions are t = 0..{}, found {t}",
                    self.inner.horizon().saturating_sub(1)
                ),
                Place::field("t"),
            ));
        }
        let xi = self.point(x, u)?;
        let mut out = vec![0.0; self.inner.state_dim()];
        self.inner.transition(t, &xi, &mut out).py()?;
        Ok(to_numpy(py, &[out.len()], out))
    }
    /// feature(t, x, u): the mean features h_t(x, u), shape (p,), t = 0..T.
    fn feature<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        lin::check_step(t, self.inner.horizon())?;
        let xi = self.point(x, u)?;
        let mut out = vec![0.0; self.inner.feature_dim()];
        self.inner.feature(t, &xi, &mut out).py()?;
        Ok(to_numpy(py, &[out.len()], out))
    }
    fn __repr__(&self) -> String {
        format!(
            "apcd.{}(horizon={}, state_dim={}, action_dim={}, feature_dim={})",
            class_name(&self.kind),
            self.inner.horizon(),
            self.inner.state_dim(),
            self.inner.action_dim(),
            self.inner.feature_dim()
        )
    }
}

impl PyNonlinearModel {
    /// The kind and its parameters.
    pub(crate) fn nonlinear_kind(&self) -> &NonlinearKind {
        &self.kind
    }

    /// `ξ = (x, u)` from a state and an action.
    fn point(&self, x: &Bound<'_, PyAny>, u: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
        let x = vector_of(x, "x", self.inner.state_dim())?;
        let u = vector_of(u, "u", self.inner.action_dim())?;
        Ok(x.iter().chain(u.iter()).copied().collect())
    }
}

/// Builds the model from its functions and the Gaussian parts, named as in the model
/// files (`initial.mean`, `initial.cov`, `process_cov`, `prior.K`, `prior.k`, `prior.S`,
/// `feature_cov`); `K` and `k` default to zeros.
#[allow(clippy::too_many_arguments)]
pub(crate) fn build(
    py: Python<'_>,
    horizon: usize,
    kind: NonlinearKind,
    initial_mean: &Bound<'_, PyAny>,
    initial_cov: &Bound<'_, PyAny>,
    process_cov: &Bound<'_, PyAny>,
    prior_gain: Option<&Bound<'_, PyAny>>,
    prior_offset: Option<&Bound<'_, PyAny>>,
    prior_cov: &Bound<'_, PyAny>,
    feature_cov: &Bound<'_, PyAny>,
) -> PyResult<PyNonlinearModel> {
    let shared = kind.functions();
    let (n, m) = (shared.state_dim(), shared.action_dim());
    let initial = InitialState {
        mean: vector_arg(initial_mean, "initial.mean")?,
        cov: matrix_arg(initial_cov, "initial.cov")?,
    };
    let prior = Prior {
        gain: match lin::opt(prior_gain) {
            Some(o) => matrix_steps(o, "prior.K")?,
            None => Steps::Constant(DMatrix::zeros(m, n)),
        },
        offset: match lin::opt(prior_offset) {
            Some(o) => vector_steps(o, "prior.k")?,
            None => Steps::Constant(DVector::zeros(m)),
        },
        cov: matrix_steps(prior_cov, "prior.S")?,
    };
    let params = NonlinearParams {
        horizon,
        functions: shared,
        initial,
        process_cov: matrix_steps(process_cov, "process_cov")?,
        prior,
        feature_cov: matrix_steps(feature_cov, "feature_cov")?,
    };
    let model = py.detach(|| NonlinearModel::new(params)).py()?;
    Ok(PyNonlinearModel {
        inner: Arc::new(model),
        kind,
    })
}

/// A planar arm of 2 or 3 links (`"kind": "planar_arm"`, docs/nonlinear.md §9.5): state
/// x = (q, q̇) (n = 2L), action u = q̈ (m = L), features the hand position (p = 2):
///
///     q_{t+1} = q_t + dt q̇_t + ½ dt² u_t,   q̇_{t+1} = q̇_t + dt u_t
///     h(x) = base + (Σ_i l_i cos(q_1+…+q_i), Σ_i l_i sin(q_1+…+q_i))
///
/// The Gaussian parts as in the model file: each matrix one array, or `apcd.per_step`
/// (T entries for process_cov, T+1 for prior_K, prior_k, prior_S, feature_cov);
/// prior_K, prior_k default to zeros. Invalid input raises ModelError naming the field
/// (and step) as the command line does.
#[pyclass(module = "apcd", name = "PlanarArm", frozen, extends = PyNonlinearModel)]
pub struct PyPlanarArm {}

#[pymethods]
impl PyPlanarArm {
    #[new]
    #[pyo3(signature = (*, horizon, dt, links, base, initial_mean, initial_cov, process_cov, prior_S, feature_cov, prior_K=None, prior_k=None))]
    #[allow(non_snake_case, clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        horizon: usize,
        dt: f64,
        links: &Bound<'_, PyAny>,
        base: &Bound<'_, PyAny>,
        initial_mean: &Bound<'_, PyAny>,
        initial_cov: &Bound<'_, PyAny>,
        process_cov: &Bound<'_, PyAny>,
        prior_S: &Bound<'_, PyAny>,
        feature_cov: &Bound<'_, PyAny>,
        prior_K: Option<&Bound<'_, PyAny>>,
        prior_k: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let links = vector_arg(links, "links")?;
        let base = vector_of(base, "base", 2)?;
        let arm = PlanarArm::new(links.as_slice().to_vec(), [base[0], base[1]], dt).py()?;
        let model = build(
            py,
            horizon,
            NonlinearKind::PlanarArm(arm),
            initial_mean,
            initial_cov,
            process_cov,
            prior_K,
            prior_k,
            prior_S,
            feature_cov,
        )?;
        Ok(PyClassInitializer::from(model).add_subclass(Self {}))
    }
    /// The link lengths l_i, shape (L,).
    #[getter]
    fn links<'py>(slf: &Bound<'py, Self>) -> Bound<'py, PyAny> {
        let links = arm(slf).links().to_vec();
        to_numpy(slf.py(), &[links.len()], links)
    }
    /// The base position, shape (2,).
    #[getter]
    fn base<'py>(slf: &Bound<'py, Self>) -> Bound<'py, PyAny> {
        to_numpy(slf.py(), &[2], arm(slf).base().to_vec())
    }
    /// The time step Δt.
    #[getter]
    fn dt(slf: &Bound<'_, Self>) -> f64 {
        arm(slf).dt()
    }
}

/// The arm of a PlanarArm.
fn arm<'a>(slf: &'a Bound<'_, PyPlanarArm>) -> &'a PlanarArm {
    match &slf.as_super().get().kind {
        NonlinearKind::PlanarArm(a) => a,
        _ => unreachable!("a PlanarArm is built with an arm"),
    }
}

/// The pendulum of a Pendulum.
fn pendulum<'a>(slf: &'a Bound<'_, PyPendulum>) -> &'a Pendulum {
    match &slf.as_super().get().kind {
        NonlinearKind::Pendulum(p) => p,
        _ => unreachable!("a Pendulum is built with a pendulum"),
    }
}

/// A torque-driven damped pendulum (`"kind": "pendulum"`, docs/nonlinear.md §9.5): state
/// x = (θ, θ̇), action the torque u, features the tip position (l sin θ, -l cos θ),
/// semi-implicit Euler:
///
///     θ̇_{t+1} = θ̇_t + dt (-(g/l) sin θ_t - b θ̇_t / (m l²) + u_t / (m l²))
///     θ_{t+1} = θ_t + dt θ̇_{t+1}
///
/// (l = length, m = mass, g = gravity, b = damping). The Gaussian parts as for PlanarArm.
#[pyclass(module = "apcd", name = "Pendulum", frozen, extends = PyNonlinearModel)]
pub struct PyPendulum {}

#[pymethods]
impl PyPendulum {
    #[new]
    #[pyo3(signature = (*, horizon, dt, length, mass, gravity, damping, initial_mean, initial_cov, process_cov, prior_S, feature_cov, prior_K=None, prior_k=None))]
    #[allow(non_snake_case, clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        horizon: usize,
        dt: f64,
        length: f64,
        mass: f64,
        gravity: f64,
        damping: f64,
        initial_mean: &Bound<'_, PyAny>,
        initial_cov: &Bound<'_, PyAny>,
        process_cov: &Bound<'_, PyAny>,
        prior_S: &Bound<'_, PyAny>,
        feature_cov: &Bound<'_, PyAny>,
        prior_K: Option<&Bound<'_, PyAny>>,
        prior_k: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<PyClassInitializer<Self>> {
        let pendulum = Pendulum::new(dt, length, mass, gravity, damping).py()?;
        let model = build(
            py,
            horizon,
            NonlinearKind::Pendulum(pendulum),
            initial_mean,
            initial_cov,
            process_cov,
            prior_K,
            prior_k,
            prior_S,
            feature_cov,
        )?;
        Ok(PyClassInitializer::from(model).add_subclass(Self {}))
    }
    /// Δt.
    #[getter]
    fn dt(slf: &Bound<'_, Self>) -> f64 {
        pendulum(slf).dt
    }
    /// l.
    #[getter]
    fn length(slf: &Bound<'_, Self>) -> f64 {
        pendulum(slf).length
    }
    /// m.
    #[getter]
    fn mass(slf: &Bound<'_, Self>) -> f64 {
        pendulum(slf).mass
    }
    /// g.
    #[getter]
    fn gravity(slf: &Bound<'_, Self>) -> f64 {
        pendulum(slf).gravity
    }
    /// b.
    #[getter]
    fn damping(slf: &Bound<'_, Self>) -> f64 {
        pendulum(slf).damping
    }
}

/// The nonlinear model behind `obj` (a PlanarArm or a Pendulum), or `None`.
pub(crate) fn nonlinear_model(obj: &Bound<'_, PyAny>) -> Option<Arc<NonlinearModel>> {
    obj.cast::<PyNonlinearModel>()
        .ok()
        .map(|m| m.get().inner.clone())
}

/// The Python object of a nonlinear model read by `apcd_formats::read_model`: a
/// PlanarArm or a Pendulum.
pub(crate) fn wrap_model(py: Python<'_>, model: Nonlinear, path: &Path) -> PyResult<Py<PyAny>> {
    let Nonlinear { mut kind, model } = model;
    if let NonlinearKind::SerialArm(a) = &mut kind {
        // Absolute, so that the model written by `save` works from any directory.
        if let Ok(p) = std::fs::canonicalize(path.parent().unwrap_or(Path::new("")).join(&a.urdf)) {
            a.urdf = p.to_string_lossy().into_owned();
        }
    }
    let name = kind.name();
    let base = PyClassInitializer::from(PyNonlinearModel {
        inner: Arc::new(model),
        kind,
    });
    Ok(match name {
        KIND_PLANAR_ARM => Py::new(py, base.add_subclass(PyPlanarArm {}))?.into_any(),
        KIND_SERIAL_ARM => {
            Py::new(py, base.add_subclass(crate::serial_arm::PySerialArm {}))?.into_any()
        }
        _ => Py::new(py, base.add_subclass(PyPendulum {}))?.into_any(),
    })
}

/// The iteration options of `natural` / `vanilla` as given from Python.
pub(crate) struct Iterate {
    /// The relative change of the objective at which to stop (default: the library's).
    pub tolerance: Option<f64>,
    /// The most linearised solves (default: the library's).
    pub max_iterations: Option<usize>,
    /// Raise instead of warning when the iteration does not converge.
    pub require_convergence: bool,
}

impl Iterate {
    /// The library's options with the given tolerance and iteration limit (the defaults
    /// of `apcd learn` otherwise).
    fn options(&self) -> IterationOptions {
        let d = IterationOptions::default();
        IterationOptions {
            tolerance: self.tolerance.unwrap_or(d.tolerance),
            max_iterations: self.max_iterations.unwrap_or(d.max_iterations),
            ..d
        }
    }

    /// Refuses iteration options for a model whose APCDs are exact (not iterated).
    pub(crate) fn check_exact(&self, model: &Bound<'_, PyAny>) -> PyResult<()> {
        if self.tolerance.is_none() && self.max_iterations.is_none() && !self.require_convergence {
            return Ok(());
        }
        let ty = type_name(model);
        Err(PyTypeError::new_err(format!(
            "tolerance, max_iterations, require_convergence: only for nonlinear models (PlanarArm, Pendulum); the APCDs of a {ty} are exact"
        )))
    }

    /// Reports the components (or, for natural, the iteration: `[0]`) that stopped at the
    /// iteration limit with the command line's message: an `apcd.ConvergenceWarning`, or
    /// ModelError with `require_convergence`. A run that stalled at the floor of rounding
    /// is not reported (as `apcd learn`, which prints a note: no iteration could improve
    /// it); its `outcome` says "stalled".
    fn report(&self, py: Python<'_>, method: &str, at_limit: &[usize]) -> PyResult<()> {
        if at_limit.is_empty() {
            return Ok(());
        }
        let options = self.options();
        let which = if method == "natural" {
            "the iteration".to_string()
        } else {
            format!("sequence(s) {at_limit:?}")
        };
        let message = format!(
            "{method} APCD: {which} did not converge: stopped at the iteration limit of {} iterations (tolerance {:e})",
            options.max_iterations, options.tolerance
        );
        if self.require_convergence {
            return Err(model_error(
                &message,
                Place {
                    sequence: (method == "vanilla").then_some(at_limit[0]),
                    ..Place::default()
                },
            ));
        }
        let text = CString::new(message).expect("the message has no NUL byte");
        PyErr::warn(py, py.get_type::<ConvergenceWarning>().as_any(), &text, 1)
    }
}

/// How a nonlinear APCD's iteration went, and the trajectory it linearised about last.
struct Iteration {
    /// `x̄_t` (natural: the nominal states; vanilla: the smoothed means), `t = 0..=T`.
    nominal_state: Vec<DVector<f64>>,
    /// `ū_t`, `t = 0..=T`.
    nominal_action: Vec<DVector<f64>>,
    /// The linearised solves run.
    iterations: usize,
    /// Whether the relative change of the objective fell below the tolerance.
    converged: bool,
    /// How the iteration ended (docs/nonlinear.md §9.4, "How an iteration ends").
    outcome: Outcome,
    /// The objective at the result and its trace; `None` for a policy read from a file
    /// (the file does not record them).
    objective: Option<(f64, Vec<f64>)>,
}

impl Iteration {
    /// A library solution's iteration (its objective known), run with `max_iterations`.
    fn from_run(it: nl::Iteration, max_iterations: usize) -> Self {
        Self {
            outcome: it.outcome(max_iterations),
            nominal_state: it.nominal_state,
            nominal_action: it.nominal_action,
            iterations: it.iterations,
            converged: it.converged,
            objective: Some((it.objective, it.objective_trace)),
        }
    }

    /// The iteration limit that gives this iteration's outcome to
    /// [`nl::Iteration::outcome`], for the file encoders of `apcd learn` (which write the
    /// outcome of a run that did not converge): its own count when it stopped there,
    /// beyond any count otherwise.
    fn limit_for_outcome(&self) -> usize {
        match self.outcome {
            Outcome::IterationLimit => self.iterations,
            Outcome::Converged | Outcome::Stalled => usize::MAX,
        }
    }
}

impl Iteration {
    fn nominal_state<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        stack_vectors(py, &self.nominal_state)
    }
    fn nominal_action<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        stack_vectors(py, &self.nominal_action)
    }
    fn objective(&self) -> Option<f64> {
        self.objective.as_ref().map(|o| o.0)
    }
    fn objective_trace<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
        self.objective
            .as_ref()
            .map(|(_, trace)| to_numpy(py, &[trace.len()], trace.clone()))
    }
    /// The iteration of the library's solutions (objective NaN and trace empty when
    /// unknown; the policy files do not contain them).
    fn to_library(&self) -> nl::Iteration {
        let (objective, objective_trace) = self.objective.clone().unwrap_or((f64::NAN, Vec::new()));
        nl::Iteration {
            nominal_state: self.nominal_state.clone(),
            nominal_action: self.nominal_action.clone(),
            iterations: self.iterations,
            converged: self.converged,
            objective,
            objective_trace,
        }
    }
}

/// The getters of the iteration shared by `NonlinearNaturalPolicy` and
/// `NonlinearVanillaComponent`, with the class's other methods, as one `#[pymethods]`
/// block (`$it` is the method that gives the class's `Iteration`).
macro_rules! iteration_methods {
    ($class:ty, $it:ident, { $($rest:tt)* }) => {
        #[pymethods]
        impl $class {
            /// The nominal states x̄_t, shape (T+1, n): natural: the nominal trajectory
            /// (x̄_0 = m_0, x̄_{t+1} = f_t(x̄_t, ū_t)); vanilla: the smoothed means of x_t
            /// (the MAP trajectory at convergence).
            #[getter]
            fn nominal_state<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
                self.$it().nominal_state(py)
            }
            /// The nominal actions ū_t, shape (T+1, m).
            #[getter]
            fn nominal_action<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
                self.$it().nominal_action(py)
            }
            /// The number of linearised solves (the final one about the result included).
            #[getter]
            fn iterations(&self) -> usize {
                self.$it().iterations
            }
            /// Whether the relative change of the objective fell below the tolerance.
            #[getter]
            fn converged(&self) -> bool {
                self.$it().converged
            }
            /// How the iteration ended: "converged", "stalled" (no step lowers the
            /// objective beyond its rounding: the tolerance is finer than float64
            /// resolves, the result as good as it gets) or "iteration_limit".
            #[getter]
            fn outcome(&self) -> &'static str {
                self.$it().outcome.name()
            }
            /// The objective at the result (natural: the deterministic cost; vanilla: the
            /// negative log-posterior up to its constant); None if read from a file.
            #[getter]
            fn objective(&self) -> Option<f64> {
                self.$it().objective()
            }
            /// The objective at the start and after every accepted step (non-increasing);
            /// None if read from a file.
            #[getter]
            fn objective_trace<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyAny>> {
                self.$it().objective_trace(py)
            }
            $($rest)*
        }
    };
}

/// The JSON policy file of a nonlinear APCD written atomically, as `apcd learn --out`
/// does (which refuses `.npz` for these policies).
fn save_json(py: Python<'_>, path: PathBuf, text: String) -> PyResult<()> {
    if apcd_formats::linear::is_npz(&path) {
        return Err(model_error(
            &format!(
                "{}: nonlinear policies are written as JSON (.npz is not supported for them yet)",
                path.display()
            ),
            Place::default(),
        ));
    }
    py.detach(|| apcd_formats::write_atomic(&path, text.as_bytes()))
        .py()
}

/// The N-APCD of a PlanarArm or Pendulum (docs/nonlinear.md §9.4): a NaturalPolicy (the
/// exact linear-Gaussian N-APCD of the model linearised about the final nominal) with
/// the nominal trajectory and how the iteration went.
///
/// Arrays: those of NaturalPolicy, `nominal_state` (T+1, n), `nominal_action` (T+1, m),
/// `objective_trace`; `iterations`, `converged`, `objective`.
#[pyclass(module = "apcd", name = "NonlinearNaturalPolicy", frozen, extends = NaturalPolicy)]
pub struct NonlinearNaturalPolicy {
    it: Arc<Iteration>,
}

impl NonlinearNaturalPolicy {
    fn it(&self) -> &Iteration {
        &self.it
    }

    /// The library's solution, for the policy file.
    fn solution(slf: &Bound<'_, Self>) -> nl::NonlinearNaturalSolution {
        let sol = &slf.as_super().get().sol;
        nl::NonlinearNaturalSolution {
            policy: sol.policy.clone(),
            value: sol.value.clone(),
            iteration: slf.get().it.to_library(),
        }
    }
}

iteration_methods!(NonlinearNaturalPolicy, it, {
    /// The policy file of `apcd learn` for this model (JSON text).
    fn to_json(slf: &Bound<'_, Self>) -> String {
        let limit = slf.get().it.limit_for_outcome();
        apcd_formats::nonlinear::encode_nonlinear_natural_with_outcome(&Self::solution(slf), limit)
    }
    /// save(path): writes the policy file of `apcd learn` (JSON), atomically.
    fn save(slf: &Bound<'_, Self>, path: PathBuf) -> PyResult<()> {
        save_json(slf.py(), path, Self::to_json(slf))
    }
    fn __repr__(slf: &Bound<'_, Self>) -> String {
        let p = &slf.as_super().get().sol.policy;
        let it = slf.get().it();
        format!(
            "apcd.NonlinearNaturalPolicy(horizon={}, state_dim={}, action_dim={}, iterations={}, converged={})",
            p.horizon(),
            p.state_dim(),
            p.action_dim(),
            it.iterations,
            if it.converged { "True" } else { "False" }
        )
    }
});

/// The V-APCD of a PlanarArm or Pendulum (docs/nonlinear.md §9.3): a VanillaPolicy (the
/// mixture of the exact linear-Gaussian components about each demonstration's final
/// linearisation) whose `components` are NonlinearVanillaComponents; `iterations` (N,)
/// and `converged` (N,) gather theirs.
#[pyclass(module = "apcd", name = "NonlinearVanillaPolicy", frozen, extends = VanillaPolicy)]
pub struct NonlinearVanillaPolicy {
    its: Arc<Vec<Iteration>>,
}

#[pymethods]
impl NonlinearVanillaPolicy {
    /// The components, one per demonstration.
    #[getter]
    fn components(slf: &Bound<'_, Self>) -> PyResult<Vec<Py<NonlinearVanillaComponent>>> {
        let sol = &slf.as_super().get().sol;
        let its = &slf.get().its;
        (0..its.len())
            .map(|index| {
                let base = VanillaComponent {
                    sol: sol.clone(),
                    index,
                };
                let init = PyClassInitializer::from(base).add_subclass(NonlinearVanillaComponent {
                    its: its.clone(),
                    index,
                });
                Py::new(slf.py(), init)
            })
            .collect()
    }
    /// The linearised solves of every component, shape (N,).
    #[getter]
    fn iterations<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let v: Vec<i64> = self.its.iter().map(|i| i.iterations as i64).collect();
        let len = v.len();
        crate::arrays::to_numpy_i64(py, &[len], v)
    }
    /// Whether each component converged, shape (N,) (bool).
    #[getter]
    fn converged<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let v: Vec<bool> = self.its.iter().map(|i| i.converged).collect();
        v.into_pyarray(py).into_any()
    }
    /// The policy file of `apcd learn` for this model (JSON text).
    fn to_json(slf: &Bound<'_, Self>) -> String {
        let sol = &slf.as_super().get().sol;
        let its = &slf.get().its;
        let components: Vec<nl::NonlinearVanillaComponent> = sol
            .components()
            .iter()
            .zip(its.iter())
            .map(|(c, it)| nl::NonlinearVanillaComponent {
                component: apcd::linear::VanillaComponent::clone(c),
                iteration: it.to_library(),
            })
            .collect();
        // One limit for all components: each one's outcome from its own count.
        let limit = its
            .iter()
            .filter(|it| it.outcome == Outcome::IterationLimit)
            .map(|it| it.iterations)
            .min()
            .unwrap_or(usize::MAX);
        apcd_formats::nonlinear::encode_nonlinear_vanilla_with_outcome(&components, limit)
    }
    /// save(path): writes the policy file of `apcd learn` (JSON), atomically.
    fn save(slf: &Bound<'_, Self>, path: PathBuf) -> PyResult<()> {
        save_json(slf.py(), path, Self::to_json(slf))
    }
    fn __repr__(slf: &Bound<'_, Self>) -> String {
        let sol = &slf.as_super().get().sol;
        let p = &sol.components()[0].policy;
        let its = &slf.get().its;
        format!(
            "apcd.NonlinearVanillaPolicy(horizon={}, state_dim={}, action_dim={}, components={}, converged={})",
            p.horizon(),
            p.state_dim(),
            p.action_dim(),
            its.len(),
            if its.iter().all(|i| i.converged) { "True" } else { "False" }
        )
    }
}

/// One V-APCD component of a nonlinear model: a VanillaComponent (policy, value,
/// smoothing marginals `state_mean`, `state_cov` and the Laplace `log_likelihood`, all
/// of the model linearised about the demonstration's MAP trajectory) with that
/// trajectory (`nominal_state`, `nominal_action`) and how the iteration went.
#[pyclass(module = "apcd", name = "NonlinearVanillaComponent", frozen, extends = VanillaComponent)]
pub struct NonlinearVanillaComponent {
    its: Arc<Vec<Iteration>>,
    index: usize,
}

impl NonlinearVanillaComponent {
    fn it(&self) -> &Iteration {
        &self.its[self.index]
    }
}

iteration_methods!(NonlinearVanillaComponent, it, {
    fn __repr__(&self) -> String {
        let it = self.it();
        format!(
            "apcd.NonlinearVanillaComponent(index={}, iterations={}, converged={})",
            self.index,
            it.iterations,
            if it.converged { "True" } else { "False" }
        )
    }
});

/// A NonlinearNaturalPolicy from the library's solution.
fn wrap_natural(py: Python<'_>, policy: NaturalSolution, it: Iteration) -> PyResult<Py<PyAny>> {
    let init = PyClassInitializer::from(NaturalPolicy::from(policy))
        .add_subclass(NonlinearNaturalPolicy { it: Arc::new(it) });
    Ok(Py::new(py, init)?.into_any())
}

/// A NonlinearVanillaPolicy from the mixture and one iteration per component.
fn wrap_vanilla(
    py: Python<'_>,
    policy: VanillaSolution,
    its: Vec<Iteration>,
) -> PyResult<Py<PyAny>> {
    let init = PyClassInitializer::from(VanillaPolicy::from(policy))
        .add_subclass(NonlinearVanillaPolicy { its: Arc::new(its) });
    Ok(Py::new(py, init)?.into_any())
}

/// `natural(model, demos, ...)` for a nonlinear model (see `apcd.natural`).
pub(crate) fn natural(
    py: Python<'_>,
    model: &Arc<NonlinearModel>,
    demos: &Bound<'_, PyAny>,
    iterate: &Iterate,
) -> PyResult<Py<PyAny>> {
    let d = lin::demonstrations_for(py, demos, model.feature_dim(), model.horizon())?;
    let options = iterate.options();
    let cost = iterated_cost(model, 1, d.steps(), &options);
    let m = model.clone();
    let sol = compute(py, cost, move || nl::natural(&m, &d, &options))?.py()?;
    let it = Iteration::from_run(sol.iteration, options.max_iterations);
    let at_limit = if it.outcome == Outcome::IterationLimit {
        vec![0]
    } else {
        vec![]
    };
    iterate.report(py, "natural", &at_limit)?;
    let policy = NaturalSolution {
        policy: sol.policy,
        value: sol.value,
    };
    wrap_natural(py, policy, it)
}

/// `vanilla(model, demos, ...)` for a nonlinear model (see `apcd.vanilla`).
pub(crate) fn vanilla(
    py: Python<'_>,
    model: &Arc<NonlinearModel>,
    demos: &Bound<'_, PyAny>,
    iterate: &Iterate,
) -> PyResult<Py<PyAny>> {
    let d = lin::demonstrations_for(py, demos, model.feature_dim(), model.horizon())?;
    let options = iterate.options();
    let cost = iterated_cost(model, d.len(), d.steps(), &options);
    let m = model.clone();
    // nl::vanilla one component at a time, stopping when interrupted.
    let sol = compute_cancellable(py, cost, move |cancel| {
        // (demonstrations_for has checked that the demonstrations fit the model.)
        lin::each_sequence(d.len(), cancel, |n| {
            nl::vanilla_component(&m, &d, n, &options)
        })
        .map(|c| c.map(nl::NonlinearVanillaSolution::new))
    })?
    .py()?;
    let (components, policy) = sol.into_parts();
    let its: Vec<Iteration> = components
        .into_iter()
        .map(|c| Iteration::from_run(c.iteration, options.max_iterations))
        .collect();
    let at_limit: Vec<usize> = (0..its.len())
        .filter(|&n| its[n].outcome == Outcome::IterationLimit)
        .collect();
    iterate.report(py, "vanilla", &at_limit)?;
    wrap_vanilla(py, VanillaSolution { policy }, its)
}

/// The iteration fields of a nonlinear policy file at `v` (the top level of a natural
/// file, or one component of a vanilla one; `prefix` names it in errors): `iterations`,
/// `converged` and per step `nominal_state` (n numbers), `nominal_action` (m numbers).
fn iteration_from_file(
    path: &Path,
    v: &Value,
    prefix: &str,
    n: usize,
    m: usize,
) -> PyResult<Iteration> {
    let bad = |key: &str, step: Option<usize>, message: String| {
        let field = format!("{prefix}{key}");
        let at = step.map(|t| format!(" at step {t}")).unwrap_or_default();
        model_error(
            &format!("{}: {field}{at}: {message}", path.display()),
            Place {
                field: Some(field),
                step,
                sequence: None,
            },
        )
    };
    let iterations = v
        .get("iterations")
        .and_then(Value::as_u64)
        .ok_or_else(|| bad("iterations", None, "expected a non-negative integer".into()))?;
    let converged = v
        .get("converged")
        .and_then(Value::as_bool)
        .ok_or_else(|| bad("converged", None, "expected true or false".into()))?;
    let steps = v
        .get("steps")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("steps", None, "expected an array".into()))?;
    let numbers = |step: &Value, t: usize, key: &str, len: usize| -> PyResult<DVector<f64>> {
        let xs: Option<Vec<f64>> = step
            .get(key)
            .and_then(Value::as_array)
            .and_then(|a| a.iter().map(Value::as_f64).collect());
        match xs {
            Some(xs) if xs.len() == len => Ok(DVector::from_vec(xs)),
            _ => Err(bad(key, Some(t), format!("expected {len} numbers"))),
        }
    };
    let mut nominal_state = Vec::with_capacity(steps.len());
    let mut nominal_action = Vec::with_capacity(steps.len());
    for (t, s) in steps.iter().enumerate() {
        nominal_state.push(numbers(s, t, "nominal_state", n)?);
        nominal_action.push(numbers(s, t, "nominal_action", m)?);
    }
    // A file of a run that did not converge names its outcome; one written before the
    // outcome was recorded reads as stopped at the limit.
    let outcome = match v.get("outcome") {
        None if converged => Outcome::Converged,
        None => Outcome::IterationLimit,
        Some(o) => o
            .as_str()
            .and_then(Outcome::parse)
            .filter(|o| (*o == Outcome::Converged) == converged)
            .ok_or_else(|| {
                bad(
                    "outcome",
                    None,
                    "expected \"stalled\" or \"iteration_limit\" (for a run that did not converge)"
                        .into(),
                )
            })?,
    };
    Ok(Iteration {
        nominal_state,
        nominal_action,
        iterations: iterations as usize,
        converged,
        outcome,
        objective: None,
    })
}

/// Whether the parsed policy file `v` is a nonlinear model's: it records `iterations`, at
/// the top level (natural) or in its components (vanilla).
pub(crate) fn is_nonlinear_policy_file(v: &Value) -> bool {
    v.get("iterations").is_some()
        || v.get("components")
            .and_then(|c| c.as_array())
            .and_then(|c| c.first())
            .is_some_and(|c| c.get("iterations").is_some())
}

/// A policy read from a file: a NonlinearNaturalPolicy / NonlinearVanillaPolicy if the
/// file (`json`, already parsed) is a nonlinear model's (it records `iterations`), else
/// the linear-Gaussian NaturalPolicy / VanillaPolicy.
pub(crate) fn wrap_loaded(
    py: Python<'_>,
    path: &Path,
    sol: Solution,
    json: Option<&Value>,
) -> PyResult<Py<PyAny>> {
    match sol {
        Solution::Natural(s) => match json.filter(|v| is_nonlinear_policy_file(v)) {
            Some(v) => {
                let (n, m) = (s.policy.state_dim(), s.policy.action_dim());
                let it = iteration_from_file(path, v, "", n, m)?;
                wrap_natural(py, s, it)
            }
            None => lin::wrap_solution(py, Solution::Natural(s)),
        },
        Solution::Vanilla(s) => {
            let comps = json
                .filter(|v| is_nonlinear_policy_file(v))
                .and_then(|v| v.get("components")?.as_array());
            match comps {
                Some(comps) => {
                    let first = &s.components()[0].policy;
                    let (n, m) = (first.state_dim(), first.action_dim());
                    let its = comps
                        .iter()
                        .enumerate()
                        .map(|(c, v)| {
                            iteration_from_file(path, v, &format!("components[{c}]."), n, m)
                        })
                        .collect::<PyResult<Vec<_>>>()?;
                    wrap_vanilla(py, s, its)
                }
                None => lin::wrap_solution(py, Solution::Vanilla(s)),
            }
        }
    }
}

/// `simulate(model, policy, ...)` for a nonlinear model: the policy's affine actions
/// through f_t, h_t with the draws of `apcd rollout` (`Noise::new` of the model's
/// horizon and dimensions and the seed).
pub(crate) fn simulate<'py>(
    py: Python<'py>,
    model: &Arc<NonlinearModel>,
    policy: &Bound<'py, PyAny>,
    runs: usize,
    seed: u64,
    mean_actions: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let (n, m, p) = (model.state_dim(), model.action_dim(), model.feature_dim());
    lin::check_runs(runs, model.horizon() + 1, 3 * n + 2 * m + 2 * p + 1)?;
    let d = lin::driver(policy)?;
    let mode = lin::action_mode(mean_actions);
    let cost = lin::simulation_cost(runs, model.horizon() + 1, n + m + p, d.components());
    let model = model.clone();
    let rollout = compute(py, cost, move || {
        let shape = RunShape::new(runs, model.horizon(), n, m, p);
        let noise = Noise::new(shape, seed);
        d.with(|policy| nl::simulate(&model, policy, &noise, mode))
    })?
    .py()?;
    lin::rollout_dict(py, &rollout)
}

/// The cost estimate of an iterated APCD: `max_iterations` linearised passes of
/// `sequences` sequences (see [`gaussian_cost`]).
fn iterated_cost(
    model: &NonlinearModel,
    sequences: usize,
    steps: usize,
    options: &IterationOptions,
) -> f64 {
    let width = model.state_dim() + model.action_dim() + model.feature_dim();
    options.max_iterations as f64 * gaussian_cost(sequences, steps, width)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyNonlinearModel>()?;
    m.add_class::<PyPlanarArm>()?;
    m.add_class::<PyPendulum>()?;
    m.add_class::<crate::serial_arm::PySerialArm>()?;
    m.add_class::<NonlinearNaturalPolicy>()?;
    m.add_class::<NonlinearVanillaPolicy>()?;
    m.add_class::<NonlinearVanillaComponent>()?;
    Ok(())
}
