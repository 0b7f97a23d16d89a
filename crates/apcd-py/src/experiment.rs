//! The paper's experiment: `reproduce` (the sweep of `apcd reproduce`) and the same sweep
//! cut into small tasks for any executor (docs/derivation.md §5).
//!
//! A task is a plain dictionary `{method, sigma2, n, subset, demos, seed, experiments}`:
//! picklable, a few hundred bytes. Running it rebuilds (once per process, cached) the
//! deterministic set-up of the seed — teacher, experiments' noise, demonstrations — and
//! scores one learned policy exactly as `apcd_experiment::sweep::run` does (the same
//! library calls in the same order), so the rows are bit-for-bit those of the in-process
//! sweep and of `apcd reproduce`, whatever runs the tasks.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use apcd::linear::{
    natural, tracking_costs, vanilla_component, ActionMode, BatchPolicy, LinearGaussianModel,
    MixturePolicy, Noise, PerColumn, Rollout, Simulator, VanillaComponent,
};
use apcd::lqr::lqer;
use apcd::{Demonstrations, Steps};
use apcd_experiment::report::{certainty_equivalent, mean, Row};
use apcd_experiment::setup::PaperSetup;
use apcd_experiment::subsets::{draw_subsets, subset_count};
use apcd_experiment::sweep::{self, SweepConfig};
use nalgebra::DVector;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::interrupt::{compute, compute_cancellable};
use pyo3::types::{PyDict, PyList};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// The random stream of the subset draws for `N` (`apcd_experiment::sweep` draws the
/// subsets of `N` from stream `1000 + N` of the seed; the experiments' noise uses stream 0).
const SUBSET_STREAM: u64 = 1000;

fn config_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// The worker threads asked for, checked as `apcd reproduce --threads` checks them
/// (`apcd_formats::limits::check_threads`: at least 1, at most 4 per core and 256); a count
/// above the cores warns with a `RuntimeWarning`.
fn check_threads(threads: Option<usize>) -> PyResult<()> {
    let Some(t) = threads else {
        return Ok(());
    };
    match apcd_formats::limits::check_threads("threads", t as i128) {
        Ok(None) => Ok(()),
        Ok(Some(warning)) => Python::attach(|py| {
            let text = std::ffi::CString::new(warning).expect("no NUL in the warning");
            PyErr::warn(
                py,
                &py.get_type::<pyo3::exceptions::PyRuntimeWarning>(),
                &text,
                1,
            )
        }),
        Err(e) => Err(config_error(e.to_string())),
    }
}

fn experiment_error(e: apcd_experiment::sweep::ExperimentError) -> PyErr {
    match e {
        apcd_experiment::sweep::ExperimentError::Library { context, source } => {
            let place = crate::errors::library_place(&source);
            crate::errors::model_error(&format!("{context}: {source}"), place)
        }
        other => config_error(other.to_string()),
    }
}

/// The set-up for `experiments` (the first half provide the demonstrations).
fn paper_setup(experiments: usize) -> PyResult<PaperSetup> {
    let mut setup = PaperSetup::default();
    if experiments != setup.experiments {
        if experiments < 2 {
            return Err(config_error(
                "experiments: must be at least 2 (half of them provide demonstrations)",
            ));
        }
        setup.experiments = experiments;
        setup.demo_pool = experiments / 2;
    }
    Ok(setup)
}

/// A row of `results.json` as a dictionary, with the same keys: an evidence-tuned row has
/// `"sigma2": "auto"`, the per-subset `sigma2_tuned` and their `sigma2_tuned_geomean`.
fn row_dict<'py>(py: Python<'py>, r: &Row) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("method", &r.method)?;
    match &r.sigma2_tuned {
        Some(tuned) => {
            d.set_item("sigma2", "auto")?;
            d.set_item("sigma2_tuned", tuned)?;
            d.set_item("sigma2_tuned_geomean", r.sigma2)?;
        }
        None => d.set_item("sigma2", r.sigma2)?,
    }
    d.set_item("n", r.n)?;
    d.set_item("subsets", r.subsets)?;
    d.set_item("ratio_mean", r.ratio_mean)?;
    d.set_item("ratio_std", r.ratio_std)?;
    d.set_item("ratio_min", r.ratio_min)?;
    d.set_item("ratio_max", r.ratio_max)?;
    d.set_item("ce_ratio_mean", r.ce_ratio_mean)?;
    Ok(d)
}

/// `apcd reproduce` without files: `(teacher summary, rows)` as dictionaries; `auto`
/// adds the evidence-tuned rows, as the command does unless given `--no-auto`.
#[pyfunction]
#[pyo3(signature = (quick=false, seed=1, sigma2=None, n=None, max_subsets=None, experiments=None, threads=None, auto=true))]
#[allow(clippy::too_many_arguments)]
fn _reproduce<'py>(
    py: Python<'py>,
    quick: bool,
    seed: u64,
    sigma2: Option<Vec<f64>>,
    n: Option<Vec<usize>>,
    max_subsets: Option<usize>,
    experiments: Option<usize>,
    threads: Option<usize>,
    auto: bool,
) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyList>)> {
    let mut cfg = if quick {
        SweepConfig::quick(seed)
    } else {
        SweepConfig::full(seed)
    };
    cfg.auto = auto;
    if let Some(s) = sigma2 {
        cfg.sigma2 = s;
    }
    if let Some(n) = n {
        cfg.n = n;
    }
    if let Some(k) = max_subsets {
        cfg.max_subsets = Some(k);
    }
    check_threads(threads)?;
    let setup = paper_setup(experiments.unwrap_or(PaperSetup::default().experiments))?;
    // A sweep takes seconds to minutes: Ctrl-C interrupts it (crate::interrupt).
    let out = compute(py, f64::INFINITY, move || {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.unwrap_or(0))
            .build()
            .map_err(|e| {
                apcd_experiment::sweep::ExperimentError::Config(format!(
                    "cannot start the worker threads: {e}"
                ))
            })?;
        pool.install(|| sweep::run(&setup, &cfg, &|_, _| {}))
    })?
    .map_err(experiment_error)?;
    let teacher = PyDict::new(py);
    teacher.set_item("mean_cost", out.results.teacher.mean_cost)?;
    teacher.set_item(
        "certainty_equivalent",
        out.results.teacher.certainty_equivalent,
    )?;
    let rows = PyList::empty(py);
    for r in &out.results.rows {
        rows.append(row_dict(py, r)?)?;
    }
    Ok((teacher, rows))
}

/// One task of the sweep: score one learned policy.
#[derive(Debug, Clone, PartialEq)]
struct Task {
    method: String,
    sigma2: f64,
    n: usize,
    subset: usize,
    demos: Vec<usize>,
    seed: u64,
    experiments: usize,
}

impl Task {
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("method", &self.method)?;
        d.set_item("sigma2", self.sigma2)?;
        d.set_item("n", self.n)?;
        d.set_item("subset", self.subset)?;
        d.set_item("demos", &self.demos)?;
        d.set_item("seed", self.seed)?;
        d.set_item("experiments", self.experiments)?;
        Ok(d)
    }

    fn from_dict(d: &Bound<'_, PyDict>) -> PyResult<Self> {
        let get = |k: &str| -> PyResult<Bound<'_, PyAny>> {
            d.get_item(k)?
                .ok_or_else(|| config_error(format!("sweep task: missing key {k:?}")))
        };
        Ok(Task {
            method: get("method")?.extract()?,
            sigma2: get("sigma2")?.extract()?,
            n: get("n")?.extract()?,
            subset: get("subset")?.extract()?,
            demos: get("demos")?.extract()?,
            seed: get("seed")?.extract()?,
            experiments: get("experiments")?.extract()?,
        })
    }
}

/// The tasks of a grid, in the order of the rows: per method, per `σ²`, per `N`, per
/// subset (the subsets of `apcd_experiment::sweep` for the seed).
fn grid_tasks(
    methods: &[String],
    sigma2: &[f64],
    ns: &[usize],
    max_subsets: Option<usize>,
    seed: u64,
    experiments: usize,
) -> PyResult<Vec<Task>> {
    let setup = paper_setup(experiments)?;
    if sigma2.is_empty() || ns.is_empty() || methods.is_empty() {
        return Err(config_error("sweep: no method, σ² or N to sweep"));
    }
    if let Some(m) = methods.iter().find(|m| *m != "natural" && *m != "vanilla") {
        return Err(config_error(format!(
            "sweep: method {m:?} is not \"natural\" or \"vanilla\""
        )));
    }
    // The sweep's one validation, that of `apcd reproduce` (N, σ² and their repeats, the
    // subsets, the experiments' memory), for tasks run one at a time per process.
    let config = SweepConfig {
        sigma2: sigma2.to_vec(),
        n: ns.to_vec(),
        max_subsets,
        ..SweepConfig::full(seed)
    };
    config
        .check_for_threads(&setup, 1)
        .map_err(|e| config_error(format!("sweep: {e}")))?;
    let subsets: Vec<(usize, Vec<Vec<usize>>)> = ns
        .iter()
        .map(|&n| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(SUBSET_STREAM + n as u64);
            let mut s = draw_subsets(
                setup.demo_pool,
                n,
                subset_count(setup.demo_pool, n, 0.01),
                &mut rng,
            );
            if let Some(k) = max_subsets {
                s.truncate(k);
            }
            (n, s)
        })
        .collect();
    let mut tasks = Vec::new();
    for method in methods {
        for &s2 in sigma2 {
            for (n, ss) in &subsets {
                for (i, s) in ss.iter().enumerate() {
                    tasks.push(Task {
                        method: method.clone(),
                        sigma2: s2,
                        n: *n,
                        subset: i,
                        demos: s.clone(),
                        seed,
                        experiments,
                    });
                }
            }
        }
    }
    Ok(tasks)
}

/// The shared, deterministic part of the sweep for one seed and number of experiments:
/// as `apcd_experiment::sweep::run` builds it.
struct Context {
    setup: PaperSetup,
    sim: Simulator,
    noise: Noise,
    reference: Steps<DVector<f64>>,
    teacher_mean: f64,
    teacher_ce: f64,
    demos: Demonstrations,
    models: Mutex<HashMap<u64, Arc<LinearGaussianModel>>>,
    /// V-APCD components of the most recent `σ²` (by its bits), by sequence.
    components: Mutex<(u64, HashMap<usize, Arc<VanillaComponent>>)>,
}

type Key = (u64, usize);

static CONTEXTS: Mutex<Option<HashMap<Key, Arc<Context>>>> = Mutex::new(None);

fn lib<T>(what: &str, r: apcd::Result<T>) -> Result<T, String> {
    r.map_err(|e| format!("{what}: {e}"))
}

impl Context {
    fn build(seed: u64, experiments: usize) -> Result<Self, String> {
        let setup = paper_setup(experiments).map_err(|e| e.to_string())?;
        let teacher = lib("LQER teacher", lqer(&setup.teacher_problem()))?;
        let base = lib("student model", setup.student_model(1.0))?;
        let sim = Simulator::new(&base);
        let noise = Noise::for_model(&base, setup.experiments, seed);
        let reference = Steps::PerStep(setup.reference());
        let mut rollout = Rollout::new();
        lib(
            "teacher rollout",
            sim.run_into(&PerColumn(&teacher), &noise, ActionMode::Mean, &mut rollout),
        )?;
        let costs = lib(
            "teacher cost",
            tracking_costs(
                &rollout,
                &setup.state_weight,
                &setup.action_weight,
                &reference,
            ),
        )?;
        let pool: Vec<usize> = (0..setup.demo_pool).collect();
        let demos = lib("demonstrations", rollout.feature_demonstrations(&pool))?;
        Ok(Context {
            teacher_mean: mean(&costs),
            teacher_ce: certainty_equivalent(&costs, setup.risk),
            setup,
            sim,
            noise,
            reference,
            demos,
            models: Mutex::new(HashMap::new()),
            components: Mutex::new((0, HashMap::new())),
        })
    }

    fn get(seed: u64, experiments: usize) -> Result<Arc<Context>, String> {
        let mut guard = CONTEXTS.lock().unwrap_or_else(|e| e.into_inner());
        let map = guard.get_or_insert_with(HashMap::new);
        if let Some(c) = map.get(&(seed, experiments)) {
            return Ok(c.clone());
        }
        let c = Arc::new(Context::build(seed, experiments)?);
        map.insert((seed, experiments), c.clone());
        Ok(c)
    }

    fn model(&self, sigma2: f64) -> Result<Arc<LinearGaussianModel>, String> {
        let mut models = self.models.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(m) = models.get(&sigma2.to_bits()) {
            return Ok(m.clone());
        }
        let m = Arc::new(lib(
            &format!("student model, σ² = {sigma2}"),
            self.setup.student_model(sigma2),
        )?);
        models.insert(sigma2.to_bits(), m.clone());
        Ok(m)
    }

    fn component(
        &self,
        model: &LinearGaussianModel,
        sigma2: f64,
        seq: usize,
    ) -> Result<Arc<VanillaComponent>, String> {
        {
            let cache = self.components.lock().unwrap_or_else(|e| e.into_inner());
            if cache.0 == sigma2.to_bits() {
                if let Some(c) = cache.1.get(&seq) {
                    return Ok(c.clone());
                }
            }
        }
        let c = Arc::new(lib(
            &format!("V-APCD component {seq}, σ² = {sigma2}"),
            vanilla_component(model, &self.demos, seq),
        )?);
        let mut cache = self.components.lock().unwrap_or_else(|e| e.into_inner());
        if cache.0 != sigma2.to_bits() {
            *cache = (sigma2.to_bits(), HashMap::new());
        }
        cache.1.insert(seq, c.clone());
        Ok(c)
    }

    /// `(mean_J / mean_J(teacher), CE / CE(teacher))` of a policy acting by its mean.
    fn score<P: BatchPolicy + ?Sized>(&self, policy: &P) -> apcd::Result<(f64, f64)> {
        let mut rollout = Rollout::new();
        self.sim
            .run_into(policy, &self.noise, ActionMode::Mean, &mut rollout)?;
        let costs = tracking_costs(
            &rollout,
            &self.setup.state_weight,
            &self.setup.action_weight,
            &self.reference,
        )?;
        Ok((
            mean(&costs) / self.teacher_mean,
            certainty_equivalent(&costs, self.setup.risk) / self.teacher_ce,
        ))
    }
}

/// Runs one task: the same calls as `apcd_experiment::sweep::run` for that policy.
fn run_task(task: &Task) -> Result<(f64, f64), String> {
    let ctx = Context::get(task.seed, task.experiments)?;
    if let Some(&bad) = task.demos.iter().find(|&&s| s >= ctx.setup.demo_pool) {
        return Err(format!(
            "sweep task: demonstration {bad} is not in the pool"
        ));
    }
    let model = ctx.model(task.sigma2)?;
    let what = format!(
        "{}, σ² = {}, N = {}, subset {}",
        if task.method == "natural" {
            "N-APCD"
        } else {
            "V-APCD"
        },
        task.sigma2,
        task.n,
        task.subset
    );
    match task.method.as_str() {
        "natural" => {
            let d = lib(&what, ctx.demos.select(&task.demos))?;
            let sol = lib(&what, natural(&model, &d))?;
            lib(&what, ctx.score(&sol.policy))
        }
        "vanilla" => {
            let comps = task
                .demos
                .iter()
                .map(|&s| ctx.component(&model, task.sigma2, s).map(|c| (*c).clone()))
                .collect::<Result<Vec<_>, _>>()?;
            let mixture = MixturePolicy::new(comps);
            lib(&what, ctx.score(&mixture))
        }
        m => Err(format!("sweep task: unknown method {m:?}")),
    }
}

#[pyfunction]
#[pyo3(signature = (methods, sigma2, n, max_subsets, seed, experiments))]
fn _sweep_tasks<'py>(
    py: Python<'py>,
    methods: Vec<String>,
    sigma2: Vec<f64>,
    n: Vec<usize>,
    max_subsets: Option<usize>,
    seed: u64,
    experiments: usize,
) -> PyResult<Bound<'py, PyList>> {
    let tasks = grid_tasks(&methods, &sigma2, &n, max_subsets, seed, experiments)?;
    let out = PyList::empty(py);
    for t in &tasks {
        out.append(t.to_dict(py)?)?;
    }
    Ok(out)
}

/// Runs one sweep task (a dict from `_sweep_tasks`): `(ratio, ce_ratio)`.
#[pyfunction]
fn _run_task(py: Python<'_>, task: &Bound<'_, PyDict>) -> PyResult<(f64, f64)> {
    let t = Task::from_dict(task)?;
    compute(py, f64::INFINITY, move || run_task(&t))?.map_err(config_error)
}

/// Runs all tasks in this process on Rust threads, in order.
#[pyfunction]
#[pyo3(signature = (tasks, threads=None))]
fn _run_tasks(
    py: Python<'_>,
    tasks: Vec<Bound<'_, PyDict>>,
    threads: Option<usize>,
) -> PyResult<Vec<(f64, f64)>> {
    let tasks = tasks
        .iter()
        .map(Task::from_dict)
        .collect::<PyResult<Vec<_>>>()?;
    check_threads(threads)?;
    // Tasks not started when Ctrl-C interrupts the wait are skipped (crate::interrupt).
    compute_cancellable(py, f64::INFINITY, move |cancel| {
        let run = || -> Result<Vec<_>, String> {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads.unwrap_or(0))
                .build()
                .map_err(|e| format!("cannot start the worker threads: {e}"))?;
            pool.install(|| {
                tasks
                    .par_iter()
                    .map(|t| match cancel.requested() {
                        true => Err("interrupted".to_string()),
                        false => run_task(t),
                    })
                    .collect()
            })
        };
        Some(run())
    })?
    .map_err(config_error)
}

/// The rows of the sweep from its tasks and their results (in task order).
#[pyfunction]
fn _sweep_rows<'py>(
    py: Python<'py>,
    tasks: Vec<Bound<'py, PyDict>>,
    results: Vec<(f64, f64)>,
) -> PyResult<Bound<'py, PyList>> {
    if tasks.len() != results.len() {
        return Err(config_error(format!(
            "sweep: {} results for {} tasks",
            results.len(),
            tasks.len()
        )));
    }
    let tasks = tasks
        .iter()
        .map(Task::from_dict)
        .collect::<PyResult<Vec<_>>>()?;
    let rows = PyList::empty(py);
    let mut i = 0;
    while i < tasks.len() {
        let key = |t: &Task| (t.method.clone(), t.sigma2.to_bits(), t.n);
        let k = key(&tasks[i]);
        let mut j = i;
        while j < tasks.len() && key(&tasks[j]) == k {
            j += 1;
        }
        let ratios: Vec<f64> = results[i..j].iter().map(|r| r.0).collect();
        let ce: Vec<f64> = results[i..j].iter().map(|r| r.1).collect();
        let row = Row::new(&tasks[i].method, tasks[i].sigma2, tasks[i].n, &ratios, &ce);
        rows.append(row_dict(py, &row)?)?;
        i = j;
    }
    Ok(rows)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    for f in [
        wrap_pyfunction!(_reproduce, m)?,
        wrap_pyfunction!(_sweep_tasks, m)?,
        wrap_pyfunction!(_run_task, m)?,
        wrap_pyfunction!(_run_tasks, m)?,
        wrap_pyfunction!(_sweep_rows, m)?,
        wrap_pyfunction!(_time_rust, m)?,
    ] {
        m.add_function(f)?;
    }
    Ok(())
}

/// The model `_time_rust` times.
enum Timed {
    Linear(Arc<apcd::linear::LinearGaussianModel>),
    /// A nonlinear model with the iteration options (the library's defaults, with
    /// `max_iterations` if given).
    Nonlinear(
        Arc<apcd::nonlinear::NonlinearModel>,
        apcd::nonlinear::IterationOptions,
    ),
}

impl Timed {
    /// One call of the library's `natural` or `vanilla`.
    fn run(&self, vanilla: bool, d: &Demonstrations) -> apcd::Result<()> {
        match (self, vanilla) {
            (Timed::Linear(m), false) => apcd::linear::natural(m, d).map(drop),
            (Timed::Linear(m), true) => apcd::linear::vanilla(m, d).map(drop),
            (Timed::Nonlinear(m, o), false) => apcd::nonlinear::natural(m, d, o).map(drop),
            (Timed::Nonlinear(m, o), true) => apcd::nonlinear::vanilla(m, d, o).map(drop),
        }
    }
}

/// Times the Rust functions alone, for the benchmark of the bindings' overhead
/// (`crates/apcd-py/bench/bench.py`): seconds per call of `natural` or `vanilla` on
/// demonstrations already built, or including `Demonstrations::from_nan_array` from the
/// dense array (`with_conversion`), over `repeats` calls (with the GIL released). For a
/// nonlinear model, the iteration with the default options (`max_iterations` if given).
#[pyfunction]
#[pyo3(signature = (method, model, demos, repeats, with_conversion, max_iterations=None))]
fn _time_rust(
    py: Python<'_>,
    method: &str,
    model: &Bound<'_, PyAny>,
    demos: &Bound<'_, PyAny>,
    repeats: usize,
    with_conversion: bool,
    max_iterations: Option<usize>,
) -> PyResult<Vec<f64>> {
    let (m, d) = if let Some(m) = crate::nonlinear::nonlinear_model(model) {
        let d = crate::linear::demonstrations_for(py, demos, m.feature_dim(), m.horizon())?;
        let d_opts = apcd::nonlinear::IterationOptions::default();
        let options = apcd::nonlinear::IterationOptions {
            max_iterations: max_iterations.unwrap_or(d_opts.max_iterations),
            ..d_opts
        };
        (Timed::Nonlinear(m, options), d)
    } else {
        let m = crate::linear::linear_model(model).ok_or_else(|| {
            config_error("_time_rust: a LinearGaussianModel, PlanarArm or Pendulum")
        })?;
        let d = crate::linear::demonstrations(py, demos, &m)?;
        (Timed::Linear(m), d)
    };
    // The dense array as a Rust caller holds it: (N, T+1, p) in C order, NaN = missing.
    let mut dense = Vec::with_capacity(d.len() * d.steps() * d.feature_dim());
    for n in 0..d.len() {
        for t in 0..d.steps() {
            for i in 0..d.feature_dim() {
                dense.push(d.get(n, t, i).unwrap_or(f64::NAN));
            }
        }
    }
    let (sequences, steps, p) = (d.len(), d.steps(), d.feature_dim());
    let vanilla = match method {
        "natural" => false,
        "vanilla" => true,
        _ => return Err(config_error("_time_rust: natural or vanilla")),
    };
    py.detach(|| {
        (0..repeats)
            .map(|_| {
                let start = std::time::Instant::now();
                let built;
                let d = if with_conversion {
                    built = Demonstrations::from_nan_array(sequences, steps, p, &dense)
                        .map_err(|e| e.to_string())?;
                    &built
                } else {
                    &d
                };
                std::hint::black_box(m.run(vanilla, d)).map_err(|e| e.to_string())?;
                Ok(start.elapsed().as_secs_f64())
            })
            .collect::<Result<Vec<f64>, String>>()
    })
    .map_err(config_error)
}
