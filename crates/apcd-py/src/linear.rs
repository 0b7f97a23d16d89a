//! Linear-Gaussian models, their APCDs, policies, simulation and the tracking teacher.

use std::path::PathBuf;
use std::sync::Arc;

use apcd::linear::{
    self, ActionMode, Emission, InitialState, LinearGaussianParams, MixturePolicy, NaturalSolution,
    Noise, PerColumn, Prior, Quadratic, Transition, ValueFunctions, VanillaSolution,
};
use apcd::lqr::{self as lqr_mod, TrackingController, TrackingProblem};
use apcd::{Demonstrations, Policy, Steps};
use apcd_formats::linear::{LoadedPolicy, PolicyFile};
use nalgebra::{DMatrix, DVector};
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::types::{PyAny, PyDict};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::arrays::{
    floats, matrix_arg, matrix_steps, push_rows, push_view, shape_error, to_numpy,
    unmasked_demonstrations, vector_arg, vector_steps, without_bom, Floats,
};
use crate::discrete;
use crate::errors::{model_error, type_name, LibResult, Place};
use crate::interrupt::{compute, compute_cancellable, gaussian_cost, Cancel};
use crate::nonlinear;

/// A linear-Gaussian model (see docs/derivation.md §3):
///
///     x_0     ~ N(initial_mean, initial_cov)
///     x_{t+1} = F_t [x_t; u_t] + f_t + w_t,   w_t ~ N(0, Q_t),   t = 0..T-1
///     u_t     = K_t x_t + k_t + e_t,         e_t ~ N(0, S_t),   t = 0..T   (prior)
///     z_t     = G_t [x_t; u_t] + g_t + v_t,   v_t ~ N(0, R_t),   t = 0..T   (features)
///
/// Each parameter is one array (the same at every step) or `apcd.per_step(array)` with a
/// leading step axis (`T` entries for F, f, Q; `T+1` for K, k, S, G, g, R). f, k, g and K
/// default to zeros. `Q` and `initial_cov` may be singular; `S`, `R` must be positive
/// definite. Invalid input raises `apcd.ModelError` naming the field and the step.
#[pyclass(module = "apcd", name = "LinearGaussianModel", frozen)]
pub struct PyLinearGaussianModel {
    pub(crate) inner: Arc<linear::LinearGaussianModel>,
}

/// `obj` unless it is absent or `None`.
pub(crate) fn opt<'a, 'py>(obj: Option<&'a Bound<'py, PyAny>>) -> Option<&'a Bound<'py, PyAny>> {
    obj.filter(|o| !o.is_none())
}

/// The number of rows of the first entry of a matrix parameter.
fn rows(s: &Steps<DMatrix<f64>>) -> usize {
    match s {
        Steps::Constant(m) => m.nrows(),
        Steps::PerStep(v) => v.first().map_or(0, DMatrix::nrows),
    }
}

#[pymethods]
impl PyLinearGaussianModel {
    #[new]
    #[pyo3(signature = (*, horizon, initial_mean, initial_cov, F, Q, S, G, R, f=None, K=None, k=None, g=None))]
    #[allow(non_snake_case, clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        horizon: usize,
        initial_mean: &Bound<'_, PyAny>,
        initial_cov: &Bound<'_, PyAny>,
        F: &Bound<'_, PyAny>,
        Q: &Bound<'_, PyAny>,
        S: &Bound<'_, PyAny>,
        G: &Bound<'_, PyAny>,
        R: &Bound<'_, PyAny>,
        f: Option<&Bound<'_, PyAny>>,
        K: Option<&Bound<'_, PyAny>>,
        k: Option<&Bound<'_, PyAny>>,
        g: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let mean = vector_arg(initial_mean, "initial.mean")?;
        let n = mean.len();
        let cov = matrix_arg(initial_cov, "initial.cov")?;
        let matrix = matrix_steps(F, "transition.F")?;
        let q = matrix_steps(Q, "transition.Q")?;
        let s = matrix_steps(S, "prior.S")?;
        let gm = matrix_steps(G, "emission.G")?;
        let r = matrix_steps(R, "emission.R")?;
        let m = rows(&s);
        let p = rows(&r);
        let f = match opt(f) {
            Some(o) => vector_steps(o, "transition.f")?,
            None => Steps::Constant(DVector::zeros(n)),
        };
        let kk = match opt(K) {
            Some(o) => matrix_steps(o, "prior.K")?,
            None => Steps::Constant(DMatrix::zeros(m, n)),
        };
        let k = match opt(k) {
            Some(o) => vector_steps(o, "prior.k")?,
            None => Steps::Constant(DVector::zeros(m)),
        };
        let g = match opt(g) {
            Some(o) => vector_steps(o, "emission.g")?,
            None => Steps::Constant(DVector::zeros(p)),
        };
        let params = LinearGaussianParams {
            horizon,
            state_dim: n,
            action_dim: m,
            feature_dim: p,
            initial: InitialState { mean, cov },
            transition: Transition {
                matrix,
                offset: f,
                cov: q,
            },
            prior: Prior {
                gain: kk,
                offset: k,
                cov: s,
            },
            emission: Emission {
                matrix: gm,
                offset: g,
                cov: r,
            },
        };
        let model = py
            .detach(|| linear::LinearGaussianModel::new(params))
            .py()?;
        Ok(Self {
            inner: Arc::new(model),
        })
    }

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

    /// `"linear_gaussian"`.
    #[getter]
    fn kind(&self) -> &'static str {
        "linear_gaussian"
    }

    /// The model as the JSON model file `apcd learn` reads.
    fn to_json(&self) -> String {
        apcd_formats::linear::encode_model(self.inner.params(), None)
    }

    /// Writes the model file (JSON, atomically).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let params = self.inner.params().clone();
        py.detach(|| apcd_formats::linear::write_model(&path, &params, None))
            .py()
    }

    fn __repr__(&self) -> String {
        format!(
            "apcd.LinearGaussianModel(horizon={}, state_dim={}, action_dim={}, feature_dim={})",
            self.inner.horizon(),
            self.inner.state_dim(),
            self.inner.action_dim(),
            self.inner.feature_dim()
        )
    }
}

/// A path given as `str` or `os.PathLike`, if `obj` is one.
pub(crate) fn as_path(obj: &Bound<'_, PyAny>) -> Option<PathBuf> {
    if obj.is_instance_of::<pyo3::types::PyString>() || obj.hasattr("__fspath__").unwrap_or(false) {
        obj.extract::<PathBuf>().ok()
    } else {
        None
    }
}

/// Demonstrations for `model` ([`demonstrations_for`] its feature width and horizon).
pub(crate) fn demonstrations(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    model: &linear::LinearGaussianModel,
) -> PyResult<Demonstrations> {
    demonstrations_for(py, obj, model.feature_dim(), model.horizon())
}

/// Demonstrations of `p` features over `T + 1` steps: a float array `(N, T+1, p)` with
/// NaN for missing entries, or the path of a demonstration file (`.json`, `.npy`, `.csv`).
pub(crate) fn demonstrations_for(
    py: Python<'_>,
    obj: &Bound<'_, PyAny>,
    p: usize,
    horizon: usize,
) -> PyResult<Demonstrations> {
    if let Some(path) = as_path(obj) {
        return py
            .detach(|| apcd_formats::linear::read_demonstrations_for(&path, p, horizon))
            .py();
    }
    // A masked entry is a missing one.
    let obj = &unmasked_demonstrations(obj, "float64", f64::NAN)?;
    // A C-contiguous float64 array is read in place (no copy before the library's own); any
    // other layout is put in C order by `floats`.
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        let ro = a.readonly();
        if let (Ok(data), true, 3) = (ro.as_slice(), ro.is_c_contiguous(), ro.ndim()) {
            let shape = ro.shape().to_vec();
            let demos = py
                .detach(|| Demonstrations::from_nan_array(shape[0], shape[1], shape[2], data))
                .py()?;
            demos.check_fits(p, horizon).py()?;
            return Ok(demos);
        }
    }
    let Floats { shape, data } = floats(obj, "demonstrations")?;
    if shape.len() != 3 {
        return Err(model_error(
            &format!(
                "demonstrations: expected an array of shape (N, T+1, p) = (N, {}, {p}), found {}-D",
                horizon + 1,
                shape.len()
            ),
            Place::field("demonstrations"),
        ));
    }
    let demos = py
        .detach(|| Demonstrations::from_nan_vec(shape[0], shape[1], shape[2], data))
        .py()?;
    demos.check_fits(p, horizon).py()?;
    Ok(demos)
}

/// The linear-Gaussian model behind `obj`, or `None` if it is another kind.
pub(crate) fn linear_model(obj: &Bound<'_, PyAny>) -> Option<Arc<linear::LinearGaussianModel>> {
    obj.cast::<PyLinearGaussianModel>()
        .ok()
        .map(|m| m.get().inner.clone())
}

pub(crate) fn not_a_model(obj: &Bound<'_, PyAny>) -> PyErr {
    let ty = type_name(obj);
    PyTypeError::new_err(format!(
        "model: expected apcd.LinearGaussianModel, apcd.DiscreteModel, apcd.PlanarArm or apcd.Pendulum, found {ty}"
    ))
}

/// The natural APCD (N-APCD, I-projection) from N >= 1 demonstrations
/// (docs/derivation.md §2, §3.1-3.3):
///
///     Q•_t(ξ) = (1/N) Σ_n l(z^n_t|ξ) + E_{τ_t(x'|ξ)}[V•_{t+1}(x')]
///     V•_t(x) = -log E_{ρ_t(u|x)}[exp(-Q•_t(x,u))]
///     π•_t(u|x) = ρ_t(u|x) exp(V•_t(x) - Q•_t(x,u)) = N(u; K*_t x + k*_t, Σ*_t)
///
/// `demos`: a float array (N, T+1, p) with NaN for missing entries, or a demonstration
/// file; for a DiscreteModel an integer array (N, T+1) with -1 for missing. Returns a
/// NaturalPolicy (gain, offset, cov, value_hessian, value_gradient as arrays).
///
/// For a PlanarArm or Pendulum (docs/nonlinear.md §9.4) the iLQR-like iteration of
/// `apcd learn`, stopped at a relative change of the cost below `tolerance` or after
/// `max_iterations` linearised solves (defaults those of the command line); returns a
/// NonlinearNaturalPolicy (also nominal_state, nominal_action, iterations, converged).
/// A run that does not converge warns (apcd.ConvergenceWarning), or raises ModelError
/// with `require_convergence=True`.
#[pyfunction]
#[pyo3(signature = (model, demos, *, tolerance=None, max_iterations=None, require_convergence=false))]
pub fn natural(
    py: Python<'_>,
    model: &Bound<'_, PyAny>,
    demos: &Bound<'_, PyAny>,
    tolerance: Option<f64>,
    max_iterations: Option<usize>,
    require_convergence: bool,
) -> PyResult<Py<PyAny>> {
    let iteration = nonlinear::Iterate {
        tolerance,
        max_iterations,
        require_convergence,
    };
    if let Some(m) = nonlinear::nonlinear_model(model) {
        return nonlinear::natural(py, &m, demos, &iteration);
    }
    iteration.check_exact(model)?;
    if let Some(m) = linear_model(model) {
        let d = demonstrations(py, demos, &m)?;
        let cost = gaussian_cost(1, d.steps(), width(&m));
        let sol = compute(py, cost, move || linear::natural(&m, &d))?.py()?;
        return Ok(Py::new(py, NaturalPolicy::from(sol))?.into_any());
    }
    if let Some(m) = discrete::discrete_model(model) {
        return discrete::natural(py, &m, demos);
    }
    Err(not_a_model(model))
}

/// The vanilla APCD (V-APCD, M-projection, docs/derivation.md §2, §3.2-3.5): per
/// demonstration π*^n_t(u|x) = p(u_t | x_t, z_t..z_T) = N(u; K*_n,t x + k*_n,t, Σ*_n,t), and
/// for N of them the mixture
///
///     π*_t(u|x) = Σ_n w_{n,t}(x) π*^n_t(u|x),   w_{n,t}(x) ∝ p(x_t = x | Z^n)
///
/// with the smoothing marginals p(x_t | Z^n) = N(μ_t, C_t) and log p(Z^n) of the prior
/// closed loop. `demos` as for `natural`. Returns a VanillaPolicy whose `components`
/// hold the per-demonstration arrays.
///
/// For a PlanarArm or Pendulum (docs/nonlinear.md §9.3) each component comes from the
/// Gauss–Newton/Levenberg–Marquardt iterated smoother of `apcd learn` (options as for
/// `natural`, per demonstration); returns a NonlinearVanillaPolicy whose components also
/// hold nominal_state, nominal_action, iterations and converged.
#[pyfunction]
#[pyo3(signature = (model, demos, *, tolerance=None, max_iterations=None, require_convergence=false))]
pub fn vanilla(
    py: Python<'_>,
    model: &Bound<'_, PyAny>,
    demos: &Bound<'_, PyAny>,
    tolerance: Option<f64>,
    max_iterations: Option<usize>,
    require_convergence: bool,
) -> PyResult<Py<PyAny>> {
    let iteration = nonlinear::Iterate {
        tolerance,
        max_iterations,
        require_convergence,
    };
    if let Some(m) = nonlinear::nonlinear_model(model) {
        return nonlinear::vanilla(py, &m, demos, &iteration);
    }
    iteration.check_exact(model)?;
    if let Some(m) = linear_model(model) {
        let d = demonstrations(py, demos, &m)?;
        let cost = gaussian_cost(d.len(), d.steps(), width(&m));
        // linear::vanilla one component at a time, stopping when interrupted.
        let sol = compute_cancellable(py, cost, move |cancel| {
            each_sequence(d.len(), cancel, |n| linear::vanilla_component(&m, &d, n)).map(
                |components| {
                    components.map(|c| VanillaSolution {
                        policy: MixturePolicy::new(c),
                    })
                },
            )
        })?
        .py()?;
        return Ok(Py::new(py, VanillaPolicy::from(sol))?.into_any());
    }
    if let Some(m) = discrete::discrete_model(model) {
        return discrete::vanilla(py, &m, demos);
    }
    Err(not_a_model(model))
}

/// log p(Z^n) of every demonstration under the prior closed loop (u ~ ρ), shape (N,): the
/// sum of the forward filter's prediction-error terms (docs/derivation.md §3.5).
#[pyfunction]
pub fn log_evidence<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    demos: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    if let Some(m) = linear_model(model) {
        let d = demonstrations(py, demos, &m)?;
        let cost = gaussian_cost(d.len(), d.steps(), width(&m));
        let ll = compute_cancellable(py, cost, move |cancel| {
            each_sequence(d.len(), cancel, |n| {
                linear::vanilla_component(&m, &d, n).map(|c| c.log_likelihood)
            })
        })?
        .py()?;
        let len = ll.len();
        return Ok(to_numpy(py, &[len], ll));
    }
    if let Some(m) = discrete::discrete_model(model) {
        return discrete::log_evidence(py, &m, demos);
    }
    if nonlinear::nonlinear_model(model).is_some() {
        return Err(PyTypeError::new_err(format!(
            "log_evidence: the evidence of a {} is not exact; vanilla(model, demos).log_likelihood is its Laplace approximation at each demonstration's MAP trajectory",
            type_name(model)
        )));
    }
    Err(not_a_model(model))
}

/// A batch of states: `(B, n)` (or one state `(n,)`), as the `n × B` matrix whose columns
/// are the states, and whether a single state was given.
pub(crate) fn states(
    obj: &Bound<'_, PyAny>,
    n: usize,
    what: &str,
) -> PyResult<(DMatrix<f64>, bool)> {
    let f = floats(obj, what)?;
    let single = f.shape.len() == 1;
    let ok = match f.shape.len() {
        1 => f.shape[0] == n,
        2 => f.shape[1] == n,
        _ => false,
    };
    if !ok {
        return Err(model_error(
            &format!(
                "{what}: expected shape (B, {n}) or ({n},), found {:?}",
                f.shape
            ),
            Place::field(what),
        ));
    }
    let b = if single { 1 } else { f.shape[0] };
    Ok((DMatrix::from_column_slice(n, b, &f.data), single))
}

pub(crate) fn check_step(t: usize, horizon: usize) -> PyResult<()> {
    if t > horizon {
        return Err(model_error(
            &format!("t: step {t} is beyond the horizon {horizon}"),
            Place::field("t"),
        ));
    }
    Ok(())
}

/// The `m × B` block `out` as a NumPy array `(B, m)` (or `(m,)` for a single state).
fn actions_out<'py>(py: Python<'py>, out: &DMatrix<f64>, single: bool) -> Bound<'py, PyAny> {
    let (m, b) = out.shape();
    if single {
        to_numpy(py, &[m], out.as_slice().to_vec())
    } else {
        to_numpy(py, &[b, m], out.as_slice().to_vec())
    }
}

/// A seed from Python's `secrets` module when none is given.
pub(crate) fn seed_or_random(py: Python<'_>, seed: Option<u64>) -> PyResult<u64> {
    match seed {
        Some(s) => Ok(s),
        None => py
            .import("secrets")?
            .call_method1("randbits", (64,))?
            .extract(),
    }
}

/// Arrays of a linear-Gaussian policy and its value, copied once from the Rust storage.
fn policy_array<'py>(
    py: Python<'py>,
    p: &linear::LinearGaussianPolicy,
    which: &str,
) -> Bound<'py, PyAny> {
    let (steps, n, m) = (p.horizon() + 1, p.state_dim(), p.action_dim());
    match which {
        "gain" => {
            let mut v = Vec::with_capacity(steps * m * n);
            for t in 0..steps {
                push_view(&mut v, p.gain(t));
            }
            to_numpy(py, &[steps, m, n], v)
        }
        "offset" => {
            let mut v = Vec::with_capacity(steps * m);
            for t in 0..steps {
                v.extend_from_slice(p.offset(t).as_slice());
            }
            to_numpy(py, &[steps, m], v)
        }
        _ => {
            let mut v = Vec::with_capacity(steps * m * m);
            for t in 0..steps {
                push_view(&mut v, p.cov(t));
            }
            to_numpy(py, &[steps, m, m], v)
        }
    }
}

fn value_array<'py>(py: Python<'py>, v: &ValueFunctions, hessian: bool) -> Bound<'py, PyAny> {
    let steps = v.len();
    let n = v.gradient(0).len();
    if hessian {
        let mut out = Vec::with_capacity(steps * n * n);
        for t in 0..steps {
            push_view(&mut out, v.hessian(t));
        }
        to_numpy(py, &[steps, n, n], out)
    } else {
        let mut out = Vec::with_capacity(steps * n);
        for t in 0..steps {
            out.extend_from_slice(v.gradient(t).as_slice());
        }
        to_numpy(py, &[steps, n], out)
    }
}

/// Shared methods of Gaussian and mixture policies on batches of states.
fn batch_mean<'py, P: linear::BatchPolicy + Sync>(
    py: Python<'py>,
    policy: &P,
    n: usize,
    m: usize,
    t: usize,
    x: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    check_step(t, policy.horizon())?;
    let (xs, single) = states(x, n, "X")?;
    let mut out = DMatrix::zeros(m, xs.ncols());
    py.detach(|| policy.mean_actions(t, &xs, &mut out));
    Ok(actions_out(py, &out, single))
}

fn batch_log_prob<'py, P: Policy<State = DVector<f64>, Action = DVector<f64>> + Sync>(
    py: Python<'py>,
    policy: &P,
    n: usize,
    m: usize,
    t: usize,
    x: &Bound<'py, PyAny>,
    u: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyAny>> {
    check_step(t, policy.horizon())?;
    let (xs, single) = states(x, n, "X")?;
    let (us, _) = states(u, m, "U")?;
    if us.ncols() != xs.ncols() {
        return Err(model_error(
            &format!("U: {} actions for {} states", us.ncols(), xs.ncols()),
            Place::field("U"),
        ));
    }
    let lp: Vec<f64> = py.detach(|| {
        (0..xs.ncols())
            .map(|r| policy.log_density(t, &xs.column(r).into_owned(), &us.column(r).into_owned()))
            .collect()
    });
    Ok(if single {
        pyo3::types::PyFloat::new(py, lp[0]).into_any()
    } else {
        let len = lp.len();
        to_numpy(py, &[len], lp)
    })
}

fn batch_sample<'py, P: Policy<State = DVector<f64>, Action = DVector<f64>> + Sync>(
    py: Python<'py>,
    policy: &P,
    n: usize,
    m: usize,
    t: usize,
    x: &Bound<'py, PyAny>,
    seed: Option<u64>,
) -> PyResult<Bound<'py, PyAny>> {
    check_step(t, policy.horizon())?;
    let (xs, single) = states(x, n, "X")?;
    let seed = seed_or_random(py, seed)?;
    let out = py.detach(|| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut out = DMatrix::zeros(m, xs.ncols());
        for r in 0..xs.ncols() {
            let u = policy.sample(t, &xs.column(r).into_owned(), &mut rng);
            out.column_mut(r).copy_from(&u);
        }
        out
    });
    Ok(actions_out(py, &out, single))
}

/// An N-APCD policy π•_t(u|x) = N(u; K*_t x + k*_t, Σ*_t), t = 0..T, with its value
/// V•_t(x) = ½ xᵀ V2_t x + V1_tᵀ x (+ const).
///
/// Arrays (copied from the Rust storage on each access): `gain` (T+1, m, n) = K*_t,
/// `offset` (T+1, m) = k*_t, `cov` (T+1, m, m) = Σ*_t, `value_hessian` (T+1, n, n) = V2_t,
/// `value_gradient` (T+1, n) = V1_t.
#[pyclass(module = "apcd", name = "NaturalPolicy", frozen, subclass)]
pub struct NaturalPolicy {
    pub(crate) sol: Arc<NaturalSolution>,
}

impl From<NaturalSolution> for NaturalPolicy {
    fn from(sol: NaturalSolution) -> Self {
        Self { sol: Arc::new(sol) }
    }
}

#[pymethods]
impl NaturalPolicy {
    /// `"natural"`.
    #[getter]
    fn method(&self) -> &'static str {
        "natural"
    }
    /// `T`.
    #[getter]
    fn horizon(&self) -> usize {
        self.sol.policy.horizon()
    }
    /// `n`.
    #[getter]
    fn state_dim(&self) -> usize {
        self.sol.policy.state_dim()
    }
    /// `m`.
    #[getter]
    fn action_dim(&self) -> usize {
        self.sol.policy.action_dim()
    }
    /// K*_t, shape (T+1, m, n).
    #[getter]
    fn gain<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        policy_array(py, &self.sol.policy, "gain")
    }
    /// k*_t, shape (T+1, m).
    #[getter]
    fn offset<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        policy_array(py, &self.sol.policy, "offset")
    }
    /// Σ*_t, shape (T+1, m, m).
    #[getter]
    fn cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        policy_array(py, &self.sol.policy, "cov")
    }
    /// V2_t, shape (T+1, n, n).
    #[getter]
    fn value_hessian<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        value_array(py, &self.sol.value, true)
    }
    /// V1_t, shape (T+1, n).
    #[getter]
    fn value_gradient<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        value_array(py, &self.sol.value, false)
    }
    /// mean_action(t, X): K*_t x + k*_t for each row x of X (B, n) -> (B, m); X (n,) -> (m,).
    #[pyo3(text_signature = "(self, t, X)")]
    fn mean_action<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = &self.sol.policy;
        batch_mean(py, p, p.state_dim(), p.action_dim(), t, x)
    }
    /// log_prob(t, X, U): log N(u; K*_t x + k*_t, Σ*_t) per row, shape (B,).
    #[pyo3(text_signature = "(self, t, X, U)")]
    fn log_prob<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = &self.sol.policy;
        batch_log_prob(py, p, p.state_dim(), p.action_dim(), t, x, u)
    }
    /// sample(t, X, seed=None): u = K*_t x + k*_t + chol(Σ*_t) e, e ~ N(0, I), per row
    /// (ChaCha8 stream from `seed`), shape (B, m).
    #[pyo3(signature = (t, X, seed=None))]
    #[allow(non_snake_case)]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        X: &Bound<'py, PyAny>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = &self.sol.policy;
        batch_sample(py, p, p.state_dim(), p.action_dim(), t, X, seed)
    }
    /// The policy file of `apcd learn` (JSON text).
    fn to_json(&self) -> PyResult<String> {
        Ok(PolicyFile::natural(&self.sol).py()?.to_json())
    }
    /// save(path): writes the policy file of `apcd learn`, atomically: a `.npz` archive if
    /// `path` ends in `.npz`, JSON otherwise.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let arrays = apcd_formats::linear::PolicyArrays::natural(&self.sol).py()?;
        py.detach(|| apcd_formats::linear::write_policy(&path, &arrays))
            .py()
    }
    fn __repr__(&self) -> String {
        format!(
            "apcd.NaturalPolicy(horizon={}, state_dim={}, action_dim={})",
            self.horizon(),
            self.state_dim(),
            self.action_dim()
        )
    }
}

/// A V-APCD policy: the mixture π*_t(u|x) = Σ_n w_{n,t}(x) N(u; K*_n,t x + k*_n,t, Σ*_n,t)
/// with w_{n,t}(x) ∝ p(x_t = x | Z^n) = N(x; μ_n,t, C_n,t), evaluated in log space.
///
/// `components` lists one VanillaComponent per demonstration (its arrays and
/// `log_likelihood` = log p(Z^n)); `log_likelihood` gathers them, shape (N,).
#[pyclass(module = "apcd", name = "VanillaPolicy", frozen, subclass)]
pub struct VanillaPolicy {
    pub(crate) sol: Arc<VanillaSolution>,
}

impl From<VanillaSolution> for VanillaPolicy {
    fn from(sol: VanillaSolution) -> Self {
        Self { sol: Arc::new(sol) }
    }
}

impl VanillaPolicy {
    fn dims(&self) -> (usize, usize) {
        let c = &self.sol.components()[0].policy;
        (c.state_dim(), c.action_dim())
    }
}

#[pymethods]
impl VanillaPolicy {
    /// `"vanilla"`.
    #[getter]
    fn method(&self) -> &'static str {
        "vanilla"
    }
    /// `T`.
    #[getter]
    fn horizon(&self) -> usize {
        self.sol.policy.horizon()
    }
    /// `n`.
    #[getter]
    fn state_dim(&self) -> usize {
        self.dims().0
    }
    /// `m`.
    #[getter]
    fn action_dim(&self) -> usize {
        self.dims().1
    }
    /// The components, one per demonstration.
    #[getter]
    fn components(&self) -> Vec<VanillaComponent> {
        (0..self.sol.components().len())
            .map(|index| VanillaComponent {
                sol: self.sol.clone(),
                index,
            })
            .collect()
    }
    /// log p(Z^n) of every component, shape (N,).
    #[getter]
    fn log_likelihood<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let v: Vec<f64> = self
            .sol
            .components()
            .iter()
            .map(|c| c.log_likelihood)
            .collect();
        let len = v.len();
        to_numpy(py, &[len], v)
    }
    fn __len__(&self) -> usize {
        self.sol.components().len()
    }
    /// weights(t, X): the mixture weights w_{n,t}(x) for each row x of X (B, n), shape
    /// (B, N) (normalised by log-sum-exp; uniform off every component's support).
    #[pyo3(text_signature = "(self, t, X)")]
    fn weights<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        check_step(t, self.horizon())?;
        let (xs, single) = states(x, self.dims().0, "X")?;
        let k = self.sol.components().len();
        let mix: &MixturePolicy = &self.sol.policy;
        let w: Vec<f64> = py.detach(|| {
            (0..xs.ncols())
                .flat_map(|r| {
                    mix.log_weights(t, &xs.column(r).into_owned())
                        .into_iter()
                        .map(f64::exp)
                })
                .collect()
        });
        Ok(if single {
            to_numpy(py, &[k], w)
        } else {
            to_numpy(py, &[xs.ncols(), k], w)
        })
    }
    /// mean_action(t, X): the mixture mean Σ_n w_{n,t}(x)(K*_n,t x + k*_n,t) per row, (B, m).
    #[pyo3(text_signature = "(self, t, X)")]
    fn mean_action<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (n, m) = self.dims();
        batch_mean(py, &self.sol.policy, n, m, t, x)
    }
    /// log_prob(t, X, U): log Σ_n w_{n,t}(x) N(u; K*_n,t x + k*_n,t, Σ*_n,t) per row, (B,).
    #[pyo3(text_signature = "(self, t, X, U)")]
    fn log_prob<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (n, m) = self.dims();
        batch_log_prob(py, &self.sol.policy, n, m, t, x, u)
    }
    /// sample(t, X, seed=None): a component by the weights, then a Gaussian draw, per row.
    #[pyo3(signature = (t, X, seed=None))]
    #[allow(non_snake_case)]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        X: &Bound<'py, PyAny>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (n, m) = self.dims();
        batch_sample(py, &self.sol.policy, n, m, t, X, seed)
    }
    /// The policy file of `apcd learn` (JSON text).
    fn to_json(&self) -> PyResult<String> {
        Ok(PolicyFile::vanilla(&self.sol).py()?.to_json())
    }
    /// save(path): writes the policy file of `apcd learn`, atomically: a `.npz` archive if
    /// `path` ends in `.npz`, JSON otherwise.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let arrays = apcd_formats::linear::PolicyArrays::vanilla(&self.sol).py()?;
        py.detach(|| apcd_formats::linear::write_policy(&path, &arrays))
            .py()
    }
    fn __repr__(&self) -> String {
        format!(
            "apcd.VanillaPolicy(horizon={}, state_dim={}, action_dim={}, components={})",
            self.horizon(),
            self.state_dim(),
            self.action_dim(),
            self.sol.components().len()
        )
    }
}

/// One V-APCD component, π*^n_t(u|x) = p(u_t | x_t, z^n_t..z^n_T) = N(u; K*_t x + k*_t, Σ*_t),
/// with V*_t, the smoothing marginals p(x_t | Z^n) = N(μ_t, C_t) and log p(Z^n).
///
/// Arrays: `gain` (T+1, m, n), `offset` (T+1, m), `cov` (T+1, m, m), `value_hessian`
/// (T+1, n, n), `value_gradient` (T+1, n), `state_mean` (T+1, n) = μ_t, `state_cov`
/// (T+1, n, n) = C_t; `log_likelihood` a float.
#[pyclass(module = "apcd", name = "VanillaComponent", frozen, subclass)]
pub struct VanillaComponent {
    pub(crate) sol: Arc<VanillaSolution>,
    pub(crate) index: usize,
}

impl VanillaComponent {
    fn comp(&self) -> &linear::VanillaComponent {
        &self.sol.components()[self.index]
    }
}

#[pymethods]
impl VanillaComponent {
    /// log p(Z^n) under the prior closed loop.
    #[getter]
    fn log_likelihood(&self) -> f64 {
        self.comp().log_likelihood
    }
    /// K*_t, shape (T+1, m, n).
    #[getter]
    fn gain<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        policy_array(py, &self.comp().policy, "gain")
    }
    /// k*_t, shape (T+1, m).
    #[getter]
    fn offset<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        policy_array(py, &self.comp().policy, "offset")
    }
    /// Σ*_t, shape (T+1, m, m).
    #[getter]
    fn cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        policy_array(py, &self.comp().policy, "cov")
    }
    /// V2_t, shape (T+1, n, n).
    #[getter]
    fn value_hessian<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        value_array(py, &self.comp().value, true)
    }
    /// V1_t, shape (T+1, n).
    #[getter]
    fn value_gradient<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        value_array(py, &self.comp().value, false)
    }
    /// μ_t, the smoothing mean of x_t given Z^n, shape (T+1, n).
    #[getter]
    fn state_mean<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let mg = &self.comp().marginals;
        let steps = mg.len();
        let n = mg.mean(0).len();
        let mut v = Vec::with_capacity(steps * n);
        for t in 0..steps {
            v.extend_from_slice(mg.mean(t).as_slice());
        }
        to_numpy(py, &[steps, n], v)
    }
    /// C_t, the smoothing covariance of x_t given Z^n, shape (T+1, n, n).
    #[getter]
    fn state_cov<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let mg = &self.comp().marginals;
        let steps = mg.len();
        let n = mg.mean(0).len();
        let mut v = Vec::with_capacity(steps * n * n);
        for t in 0..steps {
            push_view(&mut v, mg.cov(t));
        }
        to_numpy(py, &[steps, n, n], v)
    }
    /// mean_action(t, X): K*_t x + k*_t per row, (B, m).
    #[pyo3(text_signature = "(self, t, X)")]
    fn mean_action<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = &self.comp().policy;
        batch_mean(py, p, p.state_dim(), p.action_dim(), t, x)
    }
    /// log_prob(t, X, U): log N(u; K*_t x + k*_t, Σ*_t) per row, (B,).
    #[pyo3(text_signature = "(self, t, X, U)")]
    fn log_prob<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
        u: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = &self.comp().policy;
        batch_log_prob(py, p, p.state_dim(), p.action_dim(), t, x, u)
    }
    /// sample(t, X, seed=None): Gaussian draws per row, (B, m).
    #[pyo3(signature = (t, X, seed=None))]
    #[allow(non_snake_case)]
    fn sample<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        X: &Bound<'py, PyAny>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let p = &self.comp().policy;
        batch_sample(py, p, p.state_dim(), p.action_dim(), t, X, seed)
    }
    fn __repr__(&self) -> String {
        format!(
            "apcd.VanillaComponent(index={}, log_likelihood={})",
            self.index,
            self.comp().log_likelihood
        )
    }
}

/// The most a model of a policy file's own sizes may take ([`shape_model`]): a quarter of
/// the limit of what is held in memory (`apcd_formats::limits::MAX_IN_MEMORY_BYTES`).
const SHAPE_MODEL_BYTES: u128 = (apcd_formats::limits::MAX_IN_MEMORY_BYTES / 4) as u128;

/// A model with the given horizon and dimensions, only for checking a policy file against
/// them (`PolicyFile::to_policy` compares the policy with a model).
///
/// # Errors
/// Dimensions whose model would take more than [`SHAPE_MODEL_BYTES`] (its matrices are
/// about `8 (4n² + 3nm + m²)` bytes), refused before anything is allocated, naming
/// `state_dim` and `action_dim` (a file that declares a huge size must not abort the
/// interpreter); what the library rejects.
fn shape_model(horizon: usize, n: usize, m: usize) -> apcd::Result<linear::LinearGaussianModel> {
    let (nn, mm) = (n as u128, m as u128);
    let bytes = 8 * (4 * nn * nn + 3 * nn * mm + mm * mm + 4 * (nn + mm) + 8);
    if bytes > SHAPE_MODEL_BYTES {
        return Err(apcd::Error::Invalid {
            what: "state_dim".into(),
            step: None,
            message: format!(
                "state_dim = {n} with action_dim = {m}: matrices of these sizes would take {:.1} GiB; at most {} GiB are read into memory",
                bytes as f64 / (1u64 << 30) as f64,
                SHAPE_MODEL_BYTES >> 30
            ),
        });
    }
    linear::LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: n,
        action_dim: m,
        feature_dim: 1,
        initial: InitialState {
            mean: DVector::zeros(n),
            cov: DMatrix::zeros(n, n),
        },
        transition: Transition {
            matrix: Steps::Constant(DMatrix::zeros(n, n + m)),
            offset: Steps::Constant(DVector::zeros(n)),
            cov: Steps::Constant(DMatrix::zeros(n, n)),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(m, n)),
            offset: Steps::Constant(DVector::zeros(m)),
            cov: Steps::Constant(DMatrix::identity(m, m)),
        },
        emission: Emission {
            matrix: Steps::Constant(DMatrix::zeros(1, n + m)),
            offset: Steps::Constant(DVector::zeros(1)),
            cov: Steps::Constant(DMatrix::identity(1, 1)),
        },
    })
}

/// A linear-Gaussian policy read from a file.
pub(crate) enum Solution {
    /// An N-APCD.
    Natural(NaturalSolution),
    /// A V-APCD.
    Vanilla(VanillaSolution),
}

/// Reads the linear-Gaussian policy of a policy file (checked against `model`, the
/// linear-Gaussian model or a nonlinear model's Gaussian parts, if given).
pub(crate) fn read_solution(
    py: Python<'_>,
    path: &std::path::Path,
    model: Option<&linear::LinearGaussianModel>,
    nonlinear_file: bool,
) -> PyResult<Solution> {
    let loaded = py.detach(
        || -> apcd_formats::Result<(LoadedPolicy, Option<ValueFunctions>)> {
            // A model of the file's own sizes, when none is given. Dimensions of zero fail
            // here, as the file's own fields.
            let own = |h: usize, n: usize, m: usize| {
                shape_model(h, n, m).map_err(|source| apcd_formats::FormatError::Model {
                    path: path.to_path_buf(),
                    source,
                })
            };
            if !nonlinear_file {
                // Read in one pass into the policy's arrays (issue 23 item 7).
                let parts = match model {
                    Some(m) => apcd_formats::linear::read_policy_parts_for(path, m)?,
                    None => {
                        let sizes = |h, n, m| own(h, n, m).map(|_| ());
                        apcd_formats::linear::read_policy_parts(path, &sizes, &own)?
                    }
                };
                return Ok((parts.policy, parts.value));
            }
            let file = if nonlinear_file {
                apcd_formats::nonlinear::read_nonlinear_policy_file(path)?
            } else {
                apcd_formats::linear::read_policy(path)?
            };
            let own_model;
            let model = match model {
                Some(m) => m,
                None => {
                    let (h, n, m) = match &file {
                        PolicyFile::Natural(p) => (p.horizon, p.state_dim, p.action_dim),
                        PolicyFile::Vanilla(p) => (p.horizon, p.state_dim, p.action_dim),
                    };
                    own_model = own(h, n, m)?;
                    &own_model
                }
            };
            let loaded = file.to_policy(model, path)?;
            let value = match &file {
                PolicyFile::Natural(f) => {
                    let quads: Vec<Quadratic> = f
                        .steps
                        .iter()
                        .map(|s| Quadratic {
                            hessian: DMatrix::from_fn(
                                s.value_hessian.len(),
                                s.value_hessian.len(),
                                |i, j| s.value_hessian[i][j],
                            ),
                            gradient: DVector::from_vec(s.value_gradient.clone()),
                        })
                        .collect();
                    Some(ValueFunctions::from_quadratics(&quads))
                }
                PolicyFile::Vanilla(_) => None,
            };
            Ok((loaded, value))
        },
    );
    let (loaded, value) = loaded.py()?;
    Ok(match loaded {
        LoadedPolicy::Natural(policy) => Solution::Natural(NaturalSolution {
            policy,
            value: value.expect("a natural policy's value functions"),
        }),
        LoadedPolicy::Vanilla(policy) => Solution::Vanilla(VanillaSolution { policy }),
    })
}

/// A policy that can drive a simulation (of a linear-Gaussian or a nonlinear model).
pub(crate) enum Driver {
    Natural(Arc<NaturalSolution>),
    Vanilla(Arc<VanillaSolution>),
    Component(Arc<VanillaSolution>, usize),
    Teacher(Arc<TrackingController>),
}

impl Driver {
    /// Calls `f` with the policy as a batch policy.
    pub(crate) fn with<R>(&self, f: impl FnOnce(&dyn linear::BatchPolicy) -> R) -> R {
        match self {
            Driver::Natural(s) => f(&s.policy),
            Driver::Vanilla(s) => f(&s.policy),
            Driver::Component(s, i) => f(&s.components()[*i].policy),
            Driver::Teacher(c) => f(&PerColumn(&**c)),
        }
    }

    /// The number of Gaussian components the policy mixes (1 but for a vanilla policy).
    pub(crate) fn components(&self) -> usize {
        match self {
            Driver::Vanilla(s) => s.components().len(),
            _ => 1,
        }
    }
}

/// The policy behind `obj` (any learned Gaussian policy, or a tracking controller).
pub(crate) fn driver(obj: &Bound<'_, PyAny>) -> PyResult<Driver> {
    if let Ok(p) = obj.cast::<NaturalPolicy>() {
        return Ok(Driver::Natural(p.get().sol.clone()));
    }
    if let Ok(p) = obj.cast::<VanillaPolicy>() {
        return Ok(Driver::Vanilla(p.get().sol.clone()));
    }
    if let Ok(p) = obj.cast::<VanillaComponent>() {
        return Ok(Driver::Component(p.get().sol.clone(), p.get().index));
    }
    if let Ok(p) = obj.cast::<Teacher>() {
        return Ok(Driver::Teacher(p.get().inner.clone()));
    }
    let ty = type_name(obj);
    Err(PyTypeError::new_err(format!(
        "policy: expected a NaturalPolicy, VanillaPolicy, VanillaComponent or TrackingController, found {ty}"
    )))
}

/// R closed-loop runs of `policy` in `model` with the common random numbers of
/// `apcd rollout` (same seed, same numbers):
///
///     x_0 = m_0 + L_0 e0;  u_t = mean action (or a draw if mean_actions=False)
///     z_t = G [x_t; u_t] + g + chol(R) v_t;  x_{t+1} = F [x_t; u_t] + f + L_t w_t
///
/// Returns {"states": (R, T+1, n), "actions": (R, T+1, m), "features": (R, T+1, p)}
/// (for a DiscreteModel: integer arrays (R, T+1)). The defaults are those of `apcd
/// rollout`: Gaussian policies act by their mean action, discrete ones draw theirs (a table
/// has no mean action). `sample=True` (as `apcd rollout --sample`) or `mean_actions=False`
/// draws the actions of any policy; `mean_actions=True` on a discrete model takes each
/// step's most likely action instead (no command-line equivalent).
///
/// For a PlanarArm or Pendulum the same draws drive the nonlinear model (docs/nonlinear.md
/// §9): z_t = h_t(x_t, u_t) + chol(R_t) v_t, x_{t+1} = f_t(x_t, u_t) + L_t w_t, exactly as
/// `apcd rollout`; a run that diverges raises ModelError naming the run and the step.
#[pyfunction]
#[pyo3(signature = (model, policy, runs=1, seed=0, mean_actions=None, sample=false))]
pub fn simulate<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    policy: &Bound<'py, PyAny>,
    runs: usize,
    seed: u64,
    mean_actions: Option<bool>,
    sample: bool,
) -> PyResult<Bound<'py, PyDict>> {
    if let Some(m) = discrete::discrete_model(model) {
        let most_likely = mean_actions.unwrap_or(false) && !sample;
        return discrete::simulate(py, &m, policy, runs, seed, most_likely);
    }
    let mean_actions = mean_actions.unwrap_or(true) && !sample;
    if let Some(m) = nonlinear::nonlinear_model(model) {
        return nonlinear::simulate(py, &m, policy, runs, seed, mean_actions);
    }
    let Some(m) = linear_model(model) else {
        return Err(not_a_model(model));
    };
    // States, actions, features, and their draws (initial, process, action, feature,
    // selection) per step.
    let (n, mm, p) = (m.state_dim(), m.action_dim(), m.feature_dim());
    check_runs(runs, m.horizon() + 1, 3 * n + 2 * mm + 2 * p + 1)?;
    let d = driver(policy)?;
    let mode = action_mode(mean_actions);
    let cost = simulation_cost(runs, m.horizon() + 1, n + mm + p, d.components());
    let rollout = compute(py, cost, move || {
        let noise = Noise::for_model(&m, runs, seed);
        d.with(|p| linear::simulate(&m, p, &noise, mode))
    })?
    .py()?;
    rollout_dict(py, &rollout)
}

/// `per_sequence(n)` for n = 0..count in order, stopping at the first error, or with
/// `None` (inside `Ok`) as soon as `cancel` is requested: the loop of the library's vanilla
/// APCD, one component at a time.
pub(crate) fn each_sequence<T>(
    count: usize,
    cancel: &Cancel,
    mut per_sequence: impl FnMut(usize) -> apcd::Result<T>,
) -> Option<apcd::Result<Vec<T>>> {
    let mut out = Vec::with_capacity(count);
    for n in 0..count {
        if cancel.requested() {
            return None;
        }
        match per_sequence(n) {
            Ok(v) => out.push(v),
            Err(e) => return Some(Err(e)),
        }
    }
    Some(Ok(out))
}

/// The width `n + m + p` of a linear-Gaussian model, for cost estimates.
fn width(m: &linear::LinearGaussianModel) -> usize {
    m.state_dim() + m.action_dim() + m.feature_dim()
}

/// The cost estimate of `runs` closed-loop runs of `steps` steps, `width` numbers a step,
/// under a policy of `components` components: `runs · steps · width² · components`.
pub(crate) fn simulation_cost(runs: usize, steps: usize, width: usize, components: usize) -> f64 {
    runs as f64 * steps as f64 * (width as f64).powi(2) * components.max(1) as f64
}

/// `ActionMode::Mean` or `ActionMode::Sampled`.
pub(crate) fn action_mode(mean_actions: bool) -> ActionMode {
    if mean_actions {
        ActionMode::Mean
    } else {
        ActionMode::Sampled
    }
}

/// `runs` checked to be at least 1 and to fit in memory: `runs · steps · per_step`
/// numbers of 8 bytes (the arrays returned and the draws behind them) within the limit of
/// results held in memory that the command line applies too
/// (`apcd_formats::limits::check_in_memory`). Checked before anything is allocated, so that
/// a huge count is an error, not an abort of the interpreter (an allocation that fails
/// aborts).
pub(crate) fn check_runs(runs: usize, steps: usize, per_step: usize) -> PyResult<()> {
    let bytes_each = (steps as u64)
        .saturating_mul(per_step as u64)
        .saturating_mul(8);
    apcd_formats::limits::check_in_memory("runs", runs as i128, bytes_each, "runs")
        .map(|_| ())
        .map_err(|e| model_error(&e.to_string(), Place::field("runs")))
}

/// A rollout as {"states": (R, T+1, n), "actions": (R, T+1, m), "features": (R, T+1, p)}.
pub(crate) fn rollout_dict<'py>(
    py: Python<'py>,
    rollout: &linear::Rollout,
) -> PyResult<Bound<'py, PyDict>> {
    let shape = rollout.shape();
    let (runs, steps) = (shape.runs, shape.horizon + 1);
    let out = PyDict::new(py);
    out.set_item(
        "states",
        to_numpy(py, &[runs, steps, shape.state_dim], rollout.states_by_run()),
    )?;
    out.set_item(
        "actions",
        to_numpy(
            py,
            &[runs, steps, shape.action_dim],
            rollout.actions_by_run(),
        ),
    )?;
    out.set_item(
        "features",
        to_numpy(
            py,
            &[runs, steps, shape.feature_dim],
            rollout.features_by_run(),
        ),
    )?;
    Ok(out)
}

/// The LQR/LQER tracking controller u_t = L_t x_t + l_t, t = 0..T (L_T = 0, l_T = 0), with
/// its value V_t(x) = xᵀ P_t x - 2 s_tᵀ x + q_t (docs/derivation.md §4).
///
/// Arrays: `gain` (T+1, m, n) = L_t, `offset` (T+1, m) = l_t, `value_hessian` (T+1, n, n)
/// = P_t, `value_linear` (T+1, n) = s_t, `value_constant` (T+1,) = q_t.
#[pyclass(module = "apcd", name = "TrackingController", frozen)]
pub struct Teacher {
    inner: Arc<TrackingController>,
}

fn stack_matrices<'py>(py: Python<'py>, ms: &[DMatrix<f64>]) -> Bound<'py, PyAny> {
    let (r, c) = ms[0].shape();
    let mut v = Vec::with_capacity(ms.len() * r * c);
    for m in ms {
        push_rows(&mut v, m.as_slice(), r, c);
    }
    to_numpy(py, &[ms.len(), r, c], v)
}

pub(crate) fn stack_vectors<'py>(py: Python<'py>, vs: &[DVector<f64>]) -> Bound<'py, PyAny> {
    let k = vs[0].len();
    let mut v = Vec::with_capacity(vs.len() * k);
    for x in vs {
        v.extend_from_slice(x.as_slice());
    }
    to_numpy(py, &[vs.len(), k], v)
}

#[pymethods]
impl Teacher {
    /// `T`.
    #[getter]
    fn horizon(&self) -> usize {
        self.inner.gains.len() - 1
    }
    /// λ, the risk parameter (0: LQR).
    #[getter]
    fn risk(&self) -> f64 {
        self.inner.risk
    }
    /// L_t, shape (T+1, m, n).
    #[getter]
    fn gain<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        stack_matrices(py, &self.inner.gains)
    }
    /// l_t, shape (T+1, m).
    #[getter]
    fn offset<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        stack_vectors(py, &self.inner.offsets)
    }
    /// P_t, shape (T+1, n, n).
    #[getter]
    fn value_hessian<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        stack_matrices(py, &self.inner.value_hessians)
    }
    /// s_t, shape (T+1, n).
    #[getter]
    fn value_linear<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        stack_vectors(py, &self.inner.value_linear)
    }
    /// q_t, shape (T+1,).
    #[getter]
    fn value_constant<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        let v = self.inner.value_constants.clone();
        let len = v.len();
        to_numpy(py, &[len], v)
    }
    /// mean_action(t, X): L_t x + l_t per row, (B, m).
    #[pyo3(text_signature = "(self, t, X)")]
    fn mean_action<'py>(
        &self,
        py: Python<'py>,
        t: usize,
        x: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let c = &*self.inner;
        let (m, n) = c.gains[0].shape();
        batch_mean(py, &PerColumn(c), n, m, t, x)
    }
}

#[allow(clippy::too_many_arguments)]
fn tracking(
    py: Python<'_>,
    a: &Bound<'_, PyAny>,
    b: &Bound<'_, PyAny>,
    noise_cov: &Bound<'_, PyAny>,
    state_weight: &Bound<'_, PyAny>,
    action_weight: &Bound<'_, PyAny>,
    reference: &Bound<'_, PyAny>,
    risk: f64,
    lqr_only: bool,
) -> PyResult<Teacher> {
    let r = floats(reference, "reference")?;
    if r.shape.len() != 2 {
        return Err(shape_error(
            "reference",
            None,
            format!("expected shape (T+1, n), found {:?}", r.shape),
        ));
    }
    let k = r.shape[1];
    let problem = TrackingProblem {
        a: matrix_steps(a, "a")?,
        b: matrix_steps(b, "b")?,
        noise_cov: matrix_steps(noise_cov, "noise_cov")?,
        state_weight: matrix_arg(state_weight, "state_weight")?,
        action_weight: matrix_arg(action_weight, "action_weight")?,
        reference: r
            .data
            .chunks(k.max(1))
            .map(DVector::from_row_slice)
            .collect(),
        risk,
    };
    let c = py
        .detach(|| {
            if lqr_only {
                lqr_mod::lqr(&problem)
            } else {
                lqr_mod::lqer(&problem)
            }
        })
        .py()?;
    Ok(Teacher { inner: Arc::new(c) })
}

/// The LQER tracking teacher (Jacobson 1973; docs/derivation.md §4) for
/// x_{t+1} = A x_t + B u_t + w_t, w_t ~ N(0, W), cost c_t = (x_t - r_t)ᵀ Wx (x_t - r_t) +
/// u_tᵀ Wu u_t, t = 0..T, minimising E[exp(λ/2 Σ_t c_t)] (λ = risk; 0 gives the LQR).
/// A, B, W may be `apcd.per_step` (T entries); `reference` has shape (T+1, n).
/// Raises ModelError(field="risk") on a neurotic breakdown.
#[pyfunction]
#[pyo3(signature = (A, B, W, Wx, Wu, reference, risk))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn lqer(
    py: Python<'_>,
    A: &Bound<'_, PyAny>,
    B: &Bound<'_, PyAny>,
    W: &Bound<'_, PyAny>,
    Wx: &Bound<'_, PyAny>,
    Wu: &Bound<'_, PyAny>,
    reference: &Bound<'_, PyAny>,
    risk: f64,
) -> PyResult<Teacher> {
    tracking(py, A, B, W, Wx, Wu, reference, risk, false)
}

/// The finite-horizon LQR tracking controller (λ = 0 of `lqer`): the Riccati recursion
/// P_t = Wx + Aᵀ P (A + B L_t), L_t = -(Wu + Bᵀ P B)⁻¹ Bᵀ P A.
#[pyfunction]
#[pyo3(signature = (A, B, W, Wx, Wu, reference))]
#[allow(non_snake_case)]
pub fn lqr(
    py: Python<'_>,
    A: &Bound<'_, PyAny>,
    B: &Bound<'_, PyAny>,
    W: &Bound<'_, PyAny>,
    Wx: &Bound<'_, PyAny>,
    Wu: &Bound<'_, PyAny>,
    reference: &Bound<'_, PyAny>,
) -> PyResult<Teacher> {
    tracking(py, A, B, W, Wx, Wu, reference, 0.0, true)
}

/// Reads a JSON model file as `apcd learn` does: a LinearGaussianModel, a
/// DiscreteModel for `"kind": "discrete"`, a PlanarArm or a Pendulum for `"kind":
/// "planar_arm"` / `"pendulum"`. Errors: ModelError with the command line's message
/// (file, field, step).
#[pyfunction]
pub fn load_model(py: Python<'_>, path: PathBuf) -> PyResult<Py<PyAny>> {
    let model = py.detach(|| apcd_formats::read_model(&path)).py()?;
    match model {
        apcd_formats::Model::LinearGaussian(m) => {
            Ok(Py::new(py, PyLinearGaussianModel { inner: Arc::new(m) })?.into_any())
        }
        apcd_formats::Model::Discrete(m) => discrete::wrap_model(py, m),
        apcd_formats::Model::Nonlinear(m) => nonlinear::wrap_model(py, m, &path),
        other => Err(model_error(
            &format!(
                "{}: kind: \"{}\" models are not supported",
                path.display(),
                other.kind()
            ),
            Place::field("kind"),
        )),
    }
}

/// Reads a policy file written by `apcd learn` or `save` (natural or vanilla, of any
/// kind of model; a nonlinear model's file gives a NonlinearNaturalPolicy or
/// NonlinearVanillaPolicy). With `model`, the policy's horizon and dimensions are
/// checked against it.
#[pyfunction]
#[pyo3(signature = (path, model=None))]
pub fn load_policy(
    py: Python<'_>,
    path: PathBuf,
    model: Option<&Bound<'_, PyAny>>,
) -> PyResult<Py<PyAny>> {
    // A `.npz` policy is linear-Gaussian and has no extras; a JSON one is looked at
    // streamed (its "kind", its "iterations") and held whole only if it is a discrete or a
    // nonlinear model's: a linear-Gaussian policy is read only by the one-pass reader.
    let npz = apcd_formats::linear::is_npz(&path);
    let peek = (!npz)
        .then(|| apcd_formats::linear::peek_policy_file(&path))
        .flatten();
    let whole = peek
        .as_ref()
        .is_some_and(|p| p.nonlinear || p.kind.as_deref() == Some("discrete"));
    let bytes = if !whole && !npz {
        // Read only to name a read error as before (the file may have gone).
        std::fs::metadata(&path).map_err(|source| {
            crate::errors::format_error(apcd_formats::FormatError::Read {
                path: path.clone(),
                source,
            })
        })?;
        Vec::new()
    } else if npz {
        Vec::new()
    } else {
        std::fs::read(&path).map_err(|source| {
            crate::errors::format_error(apcd_formats::FormatError::Read {
                path: path.clone(),
                source,
            })
        })?
    };
    let json = whole
        .then(|| serde_json::from_slice::<serde_json::Value>(without_bom(&bytes)).ok())
        .flatten();
    let is_discrete = json
        .as_ref()
        .and_then(|v| v.get("kind").and_then(|k| k.as_str()))
        .is_some_and(|k| k == "discrete");
    let model = opt(model);
    if let Some(m) = model {
        check_policy_kind(&path, is_discrete, m)?;
    }
    if let Some(m) = model.and_then(nonlinear::nonlinear_model) {
        let sol = read_solution(py, &path, Some(m.gaussian_parts()), true)?;
        return nonlinear::wrap_loaded(py, &path, sol, json.as_ref());
    }
    if is_discrete {
        let dm = match model {
            Some(m) => Some(discrete::discrete_model(m).ok_or_else(|| not_a_model(m))?),
            None => None,
        };
        return discrete::load_policy(py, &path, &bytes, dm);
    }
    let lm = match model {
        Some(m) => Some(linear_model(m).ok_or_else(|| not_a_model(m))?),
        None => None,
    };
    // A nonlinear model's file (it records `iterations`, at the top or per component)
    // is read with its extras set aside; any other file as strictly as a linear one.
    let nonlinear_file = json
        .as_ref()
        .is_some_and(nonlinear::is_nonlinear_policy_file);
    let sol = read_solution(py, &path, lm.as_deref(), nonlinear_file)?;
    nonlinear::wrap_loaded(py, &path, sol, json.as_ref())
}

/// A discrete policy file goes with a discrete model, a Gaussian one (linear-Gaussian or
/// nonlinear) with any other: a mismatch is one line naming both kinds, before the file is
/// parsed against the wrong schema (whose message would name fields the user never wrote).
fn check_policy_kind(
    path: &std::path::Path,
    discrete_file: bool,
    model: &Bound<'_, PyAny>,
) -> PyResult<()> {
    let known = discrete::discrete_model(model).is_some()
        || linear_model(model).is_some()
        || nonlinear::nonlinear_model(model).is_some();
    if !known {
        return Err(not_a_model(model));
    }
    let kind: String = model.getattr("kind")?.extract()?;
    let model_kind = if kind == "linear_gaussian" {
        "linear-Gaussian"
    } else {
        kind.as_str()
    };
    let (file_kind, fits) = if discrete_file {
        ("a discrete policy file", model_kind == "discrete")
    } else {
        ("a linear-Gaussian policy file", model_kind != "discrete")
    };
    if fits {
        return Ok(());
    }
    Err(model_error(
        &format!(
            "{}: {file_kind}; the model is {model_kind} (a policy for another model?)",
            path.display()
        ),
        Place::field("model"),
    ))
}

/// A linear-Gaussian policy as a NaturalPolicy or VanillaPolicy.
pub(crate) fn wrap_solution(py: Python<'_>, sol: Solution) -> PyResult<Py<PyAny>> {
    Ok(match sol {
        Solution::Natural(s) => Py::new(py, NaturalPolicy::from(s))?.into_any(),
        Solution::Vanilla(s) => Py::new(py, VanillaPolicy::from(s))?.into_any(),
    })
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyLinearGaussianModel>()?;
    m.add_class::<NaturalPolicy>()?;
    m.add_class::<VanillaPolicy>()?;
    m.add_class::<VanillaComponent>()?;
    m.add_class::<Teacher>()?;
    for f in [
        wrap_pyfunction!(natural, m)?,
        wrap_pyfunction!(vanilla, m)?,
        wrap_pyfunction!(log_evidence, m)?,
        wrap_pyfunction!(simulate, m)?,
        wrap_pyfunction!(lqer, m)?,
        wrap_pyfunction!(lqr, m)?,
        wrap_pyfunction!(load_model, m)?,
        wrap_pyfunction!(load_policy, m)?,
    ] {
        m.add_function(f)?;
    }
    Ok(())
}
