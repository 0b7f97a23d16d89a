//! Long computations that Ctrl-C interrupts.
//!
//! Python delivers `KeyboardInterrupt` only when the main thread runs Python code (its
//! signal handlers run there, between bytecodes). A call into Rust that runs for seconds
//! would hold the interrupt back until it returns. [`compute`] therefore runs a long
//! computation on a thread of its own, without the GIL, while the calling thread waits for
//! its result in slices of [`POLL`] and checks for signals between them: Ctrl-C raises
//! `KeyboardInterrupt` within one slice, whatever the computation is doing.
//!
//! The computation owns everything it reads (`'static`), so an interrupted one can go on
//! without touching anything the caller holds; its result is dropped. A computation of
//! many steps (the components of a vanilla APCD, the tasks of a sweep) runs under
//! [`compute_cancellable`] and stops at the next step; one of a single step (a natural
//! APCD) finishes in the background. Short computations (an estimated cost under [`THRESHOLD`]) run on the calling
//! thread as before: starting a thread costs about 0.2 ms on a slow machine, more than a
//! small natural APCD takes.

use std::panic::{self, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::sync::Arc;
use std::time::Duration;

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

/// How long the calling thread waits for the result between two checks for signals.
pub const POLL: Duration = Duration::from_millis(20);

/// The estimated cost (in multiply-adds, see the callers' estimates) from which a
/// computation runs on its own thread: about 10 ms of work, so that the 0.2 ms of a new
/// thread are under 2 % of it.
pub const THRESHOLD: f64 = 1e7;

/// The stack of a computation's thread: that of a main thread on Linux.
const STACK_BYTES: usize = 8 << 20;

/// Runs `work` without the GIL and returns its result; if `cost` (an estimate in
/// multiply-adds) reaches [`THRESHOLD`], on a thread of its own while this one checks for
/// signals every [`POLL`], so that Ctrl-C (or any signal handler that raises) interrupts
/// the wait with its exception. A panic in `work` is resumed here (PyO3 turns it into
/// `PanicException`).
pub fn compute<T, F>(py: Python<'_>, cost: f64, work: F) -> PyResult<T>
where
    T: Send + 'static,
    F: FnOnce() -> T + Send + 'static,
{
    compute_cancellable(py, cost, move |_| Some(work()))
}

/// Whether the caller of [`compute_cancellable`] has stopped waiting (it raised an
/// interrupt): a computation checks it between its steps and stops early.
#[derive(Clone, Default)]
pub struct Cancel(Arc<AtomicBool>);

impl Cancel {
    /// True once the caller has been interrupted: the result will be dropped.
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    fn request(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// [`compute`] for a computation of many steps: `work` checks `cancel.requested()`
/// between them and returns `None` once it is set (after an interrupt, when nobody waits
/// for the result any more), so that an interrupted computation stops within a step
/// instead of running to its end in the background.
pub fn compute_cancellable<T, F>(py: Python<'_>, cost: f64, work: F) -> PyResult<T>
where
    T: Send + 'static,
    F: FnOnce(&Cancel) -> Option<T> + Send + 'static,
{
    let cancel = Cancel::default();
    let unfinished = || PyRuntimeError::new_err("the computation stopped without a result");
    if cost < THRESHOLD {
        return py
            .detach(|| work(&Cancel::default()))
            .ok_or_else(unfinished);
    }
    let (sender, receiver) = mpsc::sync_channel(1);
    let theirs = cancel.clone();
    std::thread::Builder::new()
        .name("apcd-compute".into())
        .stack_size(STACK_BYTES)
        .spawn(move || {
            // The receiver is gone after an interrupt: the result is dropped.
            let _ = sender.send(panic::catch_unwind(AssertUnwindSafe(|| work(&theirs))));
        })
        .map_err(|e| {
            PyRuntimeError::new_err(format!("cannot start a thread for the computation: {e}"))
        })?;
    let mut receiver = receiver;
    loop {
        // The receiver moves into the detached closure and back (it is Send, not Sync).
        let (received, back) = py.detach(move || (receiver.recv_timeout(POLL), receiver));
        receiver = back;
        match received {
            Ok(Ok(value)) => return value.ok_or_else(unfinished),
            Ok(Err(payload)) => panic::resume_unwind(payload),
            Err(RecvTimeoutError::Timeout) => {
                if let Err(interrupt) = py.check_signals() {
                    cancel.request();
                    return Err(interrupt);
                }
            }
            Err(RecvTimeoutError::Disconnected) => return Err(unfinished()),
        }
    }
}

/// The cost estimate of `sequences` Kalman-type passes over `steps` steps of a model with
/// `width` = state + action + feature dimensions: `sequences · steps · width³`.
pub fn gaussian_cost(sequences: usize, steps: usize, width: usize) -> f64 {
    sequences as f64 * steps as f64 * (width as f64).powi(3)
}
