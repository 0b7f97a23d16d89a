"""The V-APCD's smoothing marginals p(x_t | Z) and log p(Z) against an established Kalman
smoother (pykalman): with features of the state only (G = [C 0]) the prior closed loop is
the ordinary linear-Gaussian state-space model

    x_{t+1} = (F_x + F_u K) x_t + (F_u k + f) + w'_t,   w'_t ~ N(0, F_u S F_uᵀ + Q)
    z_t     = C x_t + g + v_t,                          v_t ~ N(0, R).
"""

import numpy as np
import pytest

import apcd

pykalman = pytest.importorskip("pykalman")


def spd(rng, k, scale=1.0):
    a = rng.normal(size=(k, k))
    return scale * (a @ a.T / k + 0.5 * np.eye(k))


def random_case(seed, n=3, m=2, p=2, T=25, N=3):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.2 * rng.normal(size=(n, n)) / np.sqrt(n)
    Bu = rng.normal(size=(n, m)) * 0.5
    C = rng.normal(size=(p, n))
    model_kw = dict(
        horizon=T,
        initial_mean=rng.normal(size=n),
        initial_cov=spd(rng, n, 0.5),
        F=np.hstack([A, Bu]),
        f=rng.normal(size=n) * 0.1,
        Q=spd(rng, n, 0.05),
        K=rng.normal(size=(m, n)) * 0.2,
        k=rng.normal(size=m) * 0.1,
        S=spd(rng, m, 0.3),
        G=np.hstack([C, np.zeros((p, m))]),
        g=rng.normal(size=p) * 0.1,
        R=spd(rng, p, 0.2),
    )
    demos = rng.normal(size=(N, T + 1, p))
    return model_kw, demos, A, Bu, C


def kalman(kw, A, Bu, C):
    return pykalman.KalmanFilter(
        transition_matrices=A + Bu @ kw["K"],
        transition_offsets=Bu @ kw["k"] + kw["f"],
        transition_covariance=Bu @ kw["S"] @ Bu.T + kw["Q"],
        observation_matrices=C,
        observation_offsets=kw["g"],
        observation_covariance=kw["R"],
        initial_state_mean=kw["initial_mean"],
        initial_state_covariance=kw["initial_cov"],
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_smoothing_marginals_and_evidence_match_pykalman(seed):
    kw, demos, A, Bu, C = random_case(seed)
    model = apcd.LinearGaussianModel(**kw)
    van = apcd.vanilla(model, demos)
    kf = kalman(kw, A, Bu, C)
    for z, comp in zip(demos, van.components):
        means, covs = kf.smooth(z)
        np.testing.assert_allclose(comp.state_mean, means, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(comp.state_cov, covs, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(comp.log_likelihood, kf.loglikelihood(z), rtol=1e-10)
    np.testing.assert_allclose(
        apcd.log_evidence(model, demos), [kf.loglikelihood(z) for z in demos], rtol=1e-10
    )


def test_missing_steps_match_pykalman_masked_observations():
    kw, demos, A, Bu, C = random_case(7)
    demos[0, 5] = np.nan
    demos[0, 11:14] = np.nan
    demos[1, 0] = np.nan
    model = apcd.LinearGaussianModel(**kw)
    van = apcd.vanilla(model, demos)
    kf = kalman(kw, A, Bu, C)
    for z, comp in zip(demos, van.components):
        masked = np.ma.masked_invalid(z)
        means, covs = kf.smooth(masked)
        np.testing.assert_allclose(comp.state_mean, means, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(comp.state_cov, covs, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(comp.log_likelihood, kf.loglikelihood(masked), rtol=1e-10)
