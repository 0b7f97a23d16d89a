"""The baselines' own computations (benchmarks/baselines.py) against independent ones:
the time-conditioned mixture against gmr's GMM.condition, the GMR log-density against an
explicit loop of scipy densities, the LQR tracker against the dynamic programme written
out on the stacked trajectory, and the filling of missing points."""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import multivariate_normal

sys.path.insert(0, str(Path(__file__).resolve().parent))
import baselines as bl  # noqa: E402


def random_gmm(seed, k=4):
    from gmr import GMM
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(k, 3))
    covs = []
    for _ in range(k):
        a = rng.normal(size=(3, 3))
        covs.append(a @ a.T + 0.1 * np.eye(3))
    pri = rng.random(k) + 0.2
    return GMM(n_components=k, priors=pri / pri.sum(), means=means, covariances=np.array(covs))


def test_the_time_conditioned_mixture_is_gmrs_conditioning():
    gmm = random_gmm(1)
    ts = np.linspace(-1.0, 1.5, 7)
    w, means, covs = bl.gmm_condition_on_time(gmm, ts)
    for s, t in enumerate(ts):
        c = gmm.condition([0], np.array([t]))
        np.testing.assert_allclose(w[s], c.priors, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(means[s], c.means, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(covs, c.covariances, rtol=1e-10, atol=1e-12)


def test_the_gmr_log_density_is_the_mixture_density_entry_by_entry():
    gmm = random_gmm(2)
    rng = np.random.default_rng(3)
    z = rng.normal(size=(9, 2))
    z[2, 0] = np.nan
    z[5, 1] = np.nan
    z[7] = np.nan
    w, means, covs = bl.gmm_condition_on_time(gmm, np.linspace(0.0, 1.0, 9))
    expected = 0.0
    for s in range(9):
        ok = ~np.isnan(z[s])
        if not ok.any():
            continue
        expected += np.log(sum(w[s, k] * multivariate_normal(means[s, k, ok], covs[k][np.ix_(ok, ok)]).pdf(z[s, ok])
                               for k in range(len(covs))))
    assert bl.gmr_log_density(gmm, z) == pytest.approx(expected / 9, rel=1e-10)


def test_the_lqr_tracker_minimises_the_stacked_quadratic_cost():
    # The cost Σ_t (x_t − r_t)ᵀ Wx (x_t − r_t) + Σ_{t<T} u_tᵀ Wu u_t over the whole horizon
    # from x_0 is a least-squares problem in (u_0..u_{T−1}); its solution's first action
    # must be the tracker's.
    rng = np.random.default_rng(4)
    horizon = 12
    ref = rng.normal(size=(horizon + 1, 4))
    x0 = rng.normal(size=4)
    a, b = bl.dynamics()
    wx = np.diag([100.0, 100.0, 1.0, 1.0])
    # x_t = a^t x0 + Σ_{s<t} a^{t-1-s} b u_s.
    rows, rhs = [], []
    for t in range(1, horizon + 1):
        m = np.zeros((4, 2 * horizon))
        for s_ in range(t):
            m[:, 2 * s_:2 * s_ + 2] = np.linalg.matrix_power(a, t - 1 - s_) @ b
        free = np.linalg.matrix_power(a, t) @ x0
        l = np.linalg.cholesky(wx).T
        rows.append(l @ m)
        rhs.append(l @ (ref[t] - free))
    rows.append(np.eye(2 * horizon))
    rhs.append(np.zeros(2 * horizon))
    u = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    tracker = bl.lqr_tracker(ref)
    np.testing.assert_allclose(tracker.action(0, x0), u[:2], rtol=1e-8, atol=1e-9)


def test_filling_interpolates_and_borrows_a_coordinate_never_seen():
    y = np.array([[[0.0, 1.0], [np.nan, np.nan], [2.0, 3.0]],
                  [[np.nan, 5.0], [np.nan, 6.0], [np.nan, 7.0]]])
    f = bl.interpolate(y)
    np.testing.assert_array_equal(f[0], [[0.0, 1.0], [1.0, 2.0], [2.0, 3.0]])
    # Demonstration 1 never sees x: the per-step mean of those that do (demonstration 0,
    # interpolated over its missing step).
    np.testing.assert_array_equal(f[1, :, 0], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(f[1, :, 1], [5.0, 6.0, 7.0])
