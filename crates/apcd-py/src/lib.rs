//! # apcd-py — the Python package `apcd`
//!
//! PyO3 bindings of the `apcd` library: models built from NumPy arrays or read from the
//! files of `apcd learn` (through `apcd-formats`, so results equal the command line's bit
//! for bit), the natural and vanilla APCDs with their results as NumPy arrays, policies as
//! objects, the nonlinear planar arm and pendulum with both APCDs by iterated
//! linearisation, closed-loop simulation with the common random numbers of `apcd rollout`, the
//! LQR/LQER tracking teacher and the paper's experiment (`apcd-experiment`), including a
//! sweep split into small picklable tasks for any `concurrent.futures` executor.
//!
//! The Rust code runs with the GIL released (`Python::detach`), so Python threads can
//! learn in parallel. Every bad input is a Python exception (`apcd.ModelError`, a
//! `ValueError` with `field` and `step`, or a `TypeError` for an unusable dtype), never a
//! crash.
#![warn(missing_docs)]

mod arrays;
mod discrete;
mod errors;
mod experiment;
mod interrupt;
mod linear;
mod nonlinear;
mod path_metrics;
mod serial_arm;

use pyo3::prelude::*;

/// The extension module `apcd._apcd` (re-exported by the pure-Python package `apcd`).
#[pymodule]
fn _apcd(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("ModelError", py.get_type::<errors::ModelError>())?;
    m.add(
        "ConvergenceWarning",
        py.get_type::<errors::ConvergenceWarning>(),
    )?;
    m.add_class::<arrays::PerStep>()?;
    m.add_function(wrap_pyfunction!(arrays::per_step, m)?)?;
    linear::register(m)?;
    discrete::register(m)?;
    nonlinear::register(m)?;
    experiment::register(m)?;
    path_metrics::register(m)?;
    Ok(())
}
