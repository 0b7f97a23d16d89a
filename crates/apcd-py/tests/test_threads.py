"""The GIL is released while the Rust code runs: Python threads learn in parallel and get
the same results as one after the other; Ctrl-C interrupts a long call promptly and stops
its computation."""

import json
import os
import signal
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import apcd
from conftest import EXAMPLES


def long_model(T):
    dt = 0.01
    return apcd.LinearGaussianModel(
        horizon=T,
        initial_mean=np.zeros(2),
        initial_cov=0.01 * np.eye(2),
        F=np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt]]),
        Q=1e-4 * np.eye(2),
        S=np.eye(1),
        G=np.array([[1.0, 0.0, 0.0]]),
        R=np.eye(1),
    )


def test_threads_give_the_same_results():
    model = long_model(500)
    rng = np.random.default_rng(0)
    demos = [rng.normal(size=(3, 501, 1)) for _ in range(8)]
    serial = [apcd.vanilla(model, d).to_json() for d in demos]
    with ThreadPoolExecutor(max_workers=4) as ex:
        parallel = list(ex.map(lambda d: apcd.vanilla(model, d).to_json(), demos))
    assert parallel == serial


def test_the_gil_is_released_during_learning():
    """With a switch interval far longer than the call (no forced switches), a thread that
    kept the GIL while in Rust would let no other Python code run until it returned; the
    main thread's loop must run while the worker is inside `apcd.vanilla`."""
    T = 100_000
    model = long_model(T)
    demos = np.random.default_rng(1).normal(size=(2, T + 1, 1))
    span = {}
    started = threading.Event()

    def worker():
        started.set()
        span["start"] = time.perf_counter()
        apcd.vanilla(model, demos)
        span["end"] = time.perf_counter()

    old = sys.getswitchinterval()
    sys.setswitchinterval(30.0)
    try:
        th = threading.Thread(target=worker)
        th.start()
        started.wait()
        ticks = []
        while th.is_alive():
            ticks.append(time.perf_counter())
            time.sleep(0)  # lets the worker take the GIL back when it leaves Rust
        th.join()
    finally:
        sys.setswitchinterval(old)
    inside = [t for t in ticks if span["start"] < t < span["end"]]
    assert len(inside) > 0


def _interrupt_after(seconds):
    timer = threading.Timer(seconds, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    return timer


def _assert_interrupted_promptly(call, work_seconds):
    """`call()` (about `work_seconds` of work) interrupted by SIGINT after 0.3 s raises
    KeyboardInterrupt long before its work could end, and the computation stops with it: the
    process spends almost no CPU afterwards."""
    start = time.perf_counter()
    timer = _interrupt_after(0.3)
    try:
        with pytest.raises(KeyboardInterrupt):
            call()
    finally:
        timer.cancel()
    elapsed = time.perf_counter() - start
    assert elapsed < 0.3 + 0.25 * work_seconds, elapsed
    cpu = time.process_time()
    time.sleep(0.5)
    assert time.process_time() - cpu < 0.2


def _components_for(seconds, one_component):
    """How many components make `seconds` of work, from the time of one (the fastest of
    three calls: the first can carry one-time costs, and a loaded machine slows any one
    call, so that one timing alone can make far less than `seconds` of work)."""
    times = []
    for _ in range(3):
        start = time.perf_counter()
        one_component()
        times.append(time.perf_counter() - start)
    return max(2, int(seconds / min(times)) + 1)


def test_ctrl_c_interrupts_a_long_vanilla_apcd():
    """Ctrl-C during a long call raises KeyboardInterrupt within a fraction of a second
    (it waited for the call's end before: a 4 s vanilla interrupted at 0.3 s raised at 4.1 s)."""
    model = long_model(2000)
    rng = np.random.default_rng(0)
    n = _components_for(4.0, lambda: apcd.vanilla(model, rng.normal(size=(1, 2001, 1))))
    demos = rng.normal(size=(n, 2001, 1))
    _assert_interrupted_promptly(lambda: apcd.vanilla(model, demos), 4.0)
    _assert_interrupted_promptly(lambda: apcd.log_evidence(model, demos), 4.0)


def test_ctrl_c_interrupts_a_long_nonlinear_vanilla_apcd():
    arm = apcd.load_model(EXAMPLES / "arm" / "model.json")
    seqs = json.loads((EXAMPLES / "arm" / "demos.json").read_text())["sequences"]
    demos = np.array(seqs, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", apcd.ConvergenceWarning)
        n = _components_for(4.0, lambda: apcd.vanilla(arm, demos[:1]))
        many = np.repeat(demos[:1], n, axis=0)
        _assert_interrupted_promptly(lambda: apcd.vanilla(arm, many), 4.0)

