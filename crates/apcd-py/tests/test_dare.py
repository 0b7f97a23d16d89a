"""Long-horizon limits against scipy.linalg.solve_discrete_are (docs/derivation.md §3.6,
fact 5, and §4): the N-APCD's value Hessian at t = 0 and the LQR teacher's P_0 converge
to the stabilising solution of the discrete algebraic Riccati equation."""

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

import apcd


def system(seed, n=3, m=2, p=2):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.3 * rng.normal(size=(n, n)) / np.sqrt(n)
    B = rng.normal(size=(n, m))
    C = rng.normal(size=(p, n))
    a = rng.normal(size=(m, m))
    Rc = a @ a.T + np.eye(m)
    return rng, A, B, C, Rc


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("noisy", [False, True])
def test_natural_value_hessian_converges_to_dare(seed, noisy):
    rng, A, B, C, Rc = system(seed)
    n, m = B.shape
    p = C.shape[0]
    T = 400
    q = rng.normal(size=(n, n))
    model = apcd.LinearGaussianModel(
        horizon=T,
        initial_mean=np.zeros(n),
        initial_cov=np.eye(n),
        F=np.hstack([A, B]),
        Q=0.1 * q @ q.T if noisy else np.zeros((n, n)),
        S=np.linalg.inv(Rc),
        G=np.hstack([C, np.zeros((p, m))]),
        R=np.eye(p),
    )
    nat = apcd.natural(model, np.zeros((1, T + 1, p)))
    X = solve_discrete_are(A, B, C.T @ C, Rc)
    np.testing.assert_allclose(nat.value_hessian[0], X, rtol=1e-8, atol=1e-8 * np.abs(X).max())


@pytest.mark.parametrize("seed", [0, 3])
def test_lqr_teacher_converges_to_dare(seed):
    rng, A, B, C, Rc = system(seed)
    n, m = B.shape
    T = 400
    Wx = C.T @ C + 0.1 * np.eye(n)
    ctrl = apcd.lqr(A, B, np.zeros((n, n)), Wx, Rc, np.zeros((T + 1, n)))
    P = solve_discrete_are(A, B, Wx, Rc)
    np.testing.assert_allclose(ctrl.value_hessian[0], P, rtol=1e-8, atol=1e-8 * np.abs(P).max())
    L = -np.linalg.solve(Rc + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(ctrl.gain[0], L, rtol=1e-7, atol=1e-9)
    assert ctrl.gain.shape == (T + 1, m, n)
    np.testing.assert_array_equal(ctrl.gain[T], 0)
    x = rng.normal(size=(4, n))
    np.testing.assert_allclose(ctrl.mean_action(0, x), x @ ctrl.gain[0].T + ctrl.offset[0], rtol=1e-12, atol=1e-12)
    # A small risk parameter changes the gains, λ = 0 reproduces the LQR.
    np.testing.assert_array_equal(apcd.lqer(A, B, np.zeros((n, n)), Wx, Rc, np.zeros((T + 1, n)), 0.0).gain, ctrl.gain)
