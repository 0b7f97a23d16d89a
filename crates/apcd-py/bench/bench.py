"""Benchmark of the Python package at the paper's size (T = 1000, n = 4, m = 2, p = 2,
N = 50): `apcd.natural` / `apcd.vanilla` called from Python (array conversion included)
against the same Rust functions timed inside Rust on the same inputs, and against a
plain NumPy implementation of the same N-APCD pass (docs/derivation.md §3.1-3.3).

    python crates/apcd-py/bench/bench.py [--repeats 30]

Prints the fastest of the interleaved repeats (the least disturbed by other load on a
shared machine) and the medians; the NumPy pass is checked against apcd's result first.
"""

import argparse
import statistics
import time

import numpy as np

import apcd
from apcd import _apcd


def paper_model(sigma2=1e4, T=1000):
    """The student model of the paper's experiment (docs/derivation.md §5)."""
    dt = 2e-3
    I2 = np.eye(2)
    A = np.block([[I2, dt * I2], [np.zeros((2, 2)), I2]])
    B = np.vstack([0.5 * dt * dt * I2, dt * I2])
    D = np.diag([1.0, np.sqrt(10.0)])
    Sw = D @ np.array([[1.0, 0.5], [0.5, 1.0]]) @ D
    W = np.block([[dt**3 / 3 * Sw, dt**2 / 2 * Sw], [dt**2 / 2 * Sw, dt * Sw]])
    return apcd.LinearGaussianModel(
        horizon=T,
        initial_mean=np.zeros(4),
        initial_cov=0.1 * np.eye(4),
        F=np.hstack([A, B]),
        Q=W,
        S=sigma2 * I2,
        G=np.hstack([I2, np.zeros((2, 4))]),
        R=0.1 * np.array([[1.0, -0.3], [-0.3, 1.0]]),
    ), (A, B, W, sigma2 * I2, np.hstack([I2, np.zeros((2, 4))]), 0.1 * np.array([[1.0, -0.3], [-0.3, 1.0]]))


def numpy_natural(F, Q, S, G, R, demos):
    """The N-APCD backward pass in NumPy (K = 0, k = 0, f = 0, g = 0, no missing entries):
    r2 = Gᵀ R⁻¹ G, r1 = -Gᵀ R⁻¹ mean_n z^n_t; Q2 = r2 + Fᵀ V2 F, Q1 = r1 + Fᵀ V1;
    Σ* = (S⁻¹ + Quu)⁻¹, K* = -Σ* Qux, k* = -Σ* Qu, V2 = Qxx - K*ᵀ Σ*⁻¹ K*,
    V1 = Qx - K*ᵀ Σ*⁻¹ k*."""
    n = F.shape[0]
    T = demos.shape[1] - 1
    Ri = np.linalg.inv(R)
    r2 = G.T @ Ri @ G
    zbar = demos.mean(axis=0)
    Si = np.linalg.inv(S)
    gains, offsets, covs = [], [], []
    V2 = np.zeros((n, n))
    V1 = np.zeros(n)
    for t in range(T, -1, -1):
        r1 = -G.T @ Ri @ zbar[t]
        if t == T:
            Q2, Q1 = r2, r1
        else:
            Q2 = r2 + F.T @ V2 @ F
            Q1 = r1 + F.T @ V1
        Qxx, Qxu, Quu = Q2[:n, :n], Q2[:n, n:], Q2[n:, n:]
        Qx, Qu = Q1[:n], Q1[n:]
        P = Si + Quu
        cov = np.linalg.inv(P)
        K = -cov @ Qxu.T
        k = -cov @ Qu
        V2 = Qxx - K.T @ P @ K
        V2 = 0.5 * (V2 + V2.T)
        V1 = Qx - K.T @ P @ k
        gains.append(K)
        offsets.append(k)
        covs.append(cov)
    return np.array(gains[::-1]), np.array(offsets[::-1]), np.array(covs[::-1])


def median_time(f, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    model, (A, B, W, S, G, R) = paper_model()
    rng = np.random.default_rng(0)
    demos = rng.normal(size=(50, 1001, 2)) * 0.1

    # The NumPy pass computes the same policy.
    F = np.hstack([A, B])
    nat = apcd.natural(model, demos)
    K, k, C = numpy_natural(F, W, S, G, R, demos)
    np.testing.assert_allclose(nat.gain, K, rtol=1e-6, atol=1e-8 * np.abs(K).max())
    np.testing.assert_allclose(nat.cov, C, rtol=1e-9)

    r = args.repeats
    for method in ("natural", "vanilla"):
        f = getattr(apcd, method)
        # Interleave the two measurements so that both see the same machine load.
        py_t, rust_t, conv_t = [], [], []
        for _ in range(r):
            t0 = time.perf_counter()
            f(model, demos)
            py_t.append(time.perf_counter() - t0)
            rust_t += _apcd._time_rust(method, model, demos, 1, False)
            conv_t += _apcd._time_rust(method, model, demos, 1, True)
        py_m, rust_m, conv_m = (min(x) for x in (py_t, rust_t, conv_t))
        print(f"{method:8s} (medians: Python {statistics.median(py_t) * 1e3:.3f}, Rust {statistics.median(rust_t) * 1e3:.3f}, Rust from the array {statistics.median(conv_t) * 1e3:.3f} ms)")
        print(
            f"{method:8s} N=50: Python {py_m * 1e3:8.3f} ms | Rust, demonstrations built: {rust_m * 1e3:8.3f} ms "
            f"({100 * (py_m / rust_m - 1):+.1f} %) | Rust from the dense array: {conv_m * 1e3:8.3f} ms ({100 * (py_m / conv_m - 1):+.1f} %)"
        )
    # Python including reading the arrays back (one copy of the contiguous storage).
    t = median_time(lambda: (lambda p: (p.gain, p.offset, p.cov, p.value_hessian, p.value_gradient))(apcd.natural(model, demos)), r)
    print(f"natural + all five arrays: {t * 1e3:8.3f} ms")
    t = median_time(lambda: numpy_natural(F, W, S, G, R, demos), max(3, r // 10))
    print(f"NumPy N-APCD pass:         {t * 1e3:8.3f} ms")
    nonlinear(r)


def nonlinear(repeats):
    """The arm example (examples/arm: planar_arm, T = 200, N = 5): both nonlinear APCDs
    from Python against the same Rust calls with the same options (vanilla with
    --max-iterations 300, as the example's README), interleaved."""
    import pathlib

    d = pathlib.Path(__file__).resolve().parents[3] / "examples" / "arm"
    model = apcd.load_model(d / "model.json")
    import json

    seqs = json.loads((d / "demos.json").read_text())["sequences"]
    demos = np.array([[[np.nan if z is None else z for z in step] for step in s] for s in seqs], dtype=float)
    for method, its in (("natural", None), ("vanilla", 300)):
        f = getattr(apcd, method)
        kw = {} if its is None else {"max_iterations": its}
        pol = f(model, demos, **kw)
        iters = pol.iterations if method == "natural" else pol.iterations.tolist()
        py_t, rust_t, conv_t = [], [], []
        for _ in range(repeats if method == "natural" else max(3, repeats // 10)):
            t0 = time.perf_counter()
            f(model, demos, **kw)
            py_t.append(time.perf_counter() - t0)
            rust_t += _apcd._time_rust(method, model, demos, 1, False, its)
            conv_t += _apcd._time_rust(method, model, demos, 1, True, its)
        py_m, rust_m, conv_m = min(py_t), min(rust_t), min(conv_t)
        print(
            f"arm {method:8s} (iterations {iters}, converged {np.all(pol.converged)}): Python {py_m * 1e3:8.3f} ms | "
            f"Rust {rust_m * 1e3:8.3f} ms ({100 * (py_m / rust_m - 1):+.1f} %) | Rust from the array "
            f"{conv_m * 1e3:8.3f} ms ({100 * (py_m / conv_m - 1):+.1f} %); medians "
            f"{statistics.median(py_t) * 1e3:.3f} / {statistics.median(rust_t) * 1e3:.3f} / "
            f"{statistics.median(conv_t) * 1e3:.3f} ms"
        )


if __name__ == "__main__":
    main()
