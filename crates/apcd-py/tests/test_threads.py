"""The GIL is released while the Rust code runs: Python threads learn in parallel and get
the same results as one after the other."""

import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

import apcd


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
