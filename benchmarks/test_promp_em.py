"""The ProMP EM with missing points (benchmarks/promp_em.py) against brute force: the
E-step against conditioning the joint Gaussian of weights and observed entries, the
marginal log-likelihood against scipy's density of the observed entries of the full
trajectory Gaussian, the EM's ascent, its fixed point against the closed-form
generalised-least-squares mean, and recovery of a known ProMP from data with 40 % of the
entries missing."""

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import multivariate_normal

sys.path.insert(0, str(Path(__file__).resolve().parent))
import promp_em  # noqa: E402

from movement_primitives.promp import ProMP  # noqa: E402


def setup(seed, n=6, steps=30, k=6, missing=0.4):
    rng = np.random.default_rng(seed)
    phi_t = promp_em.basis(ProMP(n_dims=2, n_weights_per_dim=k), steps)
    nw = phi_t.shape[1]
    mu = rng.normal(size=nw)
    l = rng.normal(size=(nw, nw)) * 0.3
    cov = l @ l.T + 0.05 * np.eye(nw)
    noise = 0.01
    ys = []
    for _ in range(n):
        w = rng.multivariate_normal(mu, cov)
        flat = phi_t @ w + np.sqrt(noise) * rng.normal(size=phi_t.shape[0])
        flat[rng.random(flat.size) < missing] = np.nan
        ys.append(flat.reshape(2, steps).T)
    return phi_t, np.array(ys), mu, cov, noise


def test_the_e_step_is_conditioning_of_the_joint_gaussian():
    phi_t, ys, mu, cov, noise = setup(1)
    flat, o = promp_em.observed_rows(ys[0])
    a = phi_t[o]
    m, p = promp_em.posterior(a, flat[o], mu, cov, noise)
    # Joint of (w, y_o): cross-covariance Σ Aᵀ, marginal A Σ Aᵀ + σ² I.
    cross = cov @ a.T
    c = a @ cov @ a.T + noise * np.eye(len(o))
    gain = np.linalg.solve(c, cross.T).T
    np.testing.assert_allclose(m, mu + gain @ (flat[o] - a @ mu), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(p, cov - gain @ cross.T, rtol=1e-8, atol=1e-10)


def test_the_marginal_log_likelihood_is_the_density_of_the_observed_entries():
    phi_t, ys, mu, cov, noise = setup(2)
    full_mean = phi_t @ mu
    full_cov = phi_t @ cov @ phi_t.T + noise * np.eye(phi_t.shape[0])
    expected = 0.0
    for y in ys:
        flat = y.T.ravel()
        keep = [i for i in range(flat.size) if not np.isnan(flat[i])]
        expected += multivariate_normal(full_mean[keep], full_cov[np.ix_(keep, keep)]).logpdf(flat[keep])
    got = promp_em.marginal_log_likelihood(phi_t, ys, mu, cov, noise)
    assert got == pytest.approx(expected, rel=1e-10)


def test_em_ascends_and_its_fixed_point_is_the_gls_mean():
    # More demonstrations than weights: the maximiser is interior (with fewer, Σ tends to a
    # singular matrix and EM only creeps towards it).
    phi_t, ys, *_ = setup(3, n=40, k=3, missing=0.2)
    history = []
    mu, cov, noise = promp_em.fit(phi_t, ys, iterations=3000, tol=1e-13, ridge=0.0, history=history)
    steps = np.diff(history)
    assert np.all(steps >= -1e-9 * abs(history[-1])), steps.min()
    assert history[-1] > history[0]
    # At a fixed point Σ_n A_nᵀ C_n⁻¹ (y_n − A_n μ) = 0: μ is the GLS solution.
    lhs = np.zeros((len(mu), len(mu)))
    rhs = np.zeros(len(mu))
    for y in ys:
        flat, o = promp_em.observed_rows(y)
        a = phi_t[o]
        ci = np.linalg.inv(a @ cov @ a.T + noise * np.eye(len(o)))
        lhs += a.T @ ci @ a
        rhs += a.T @ ci @ flat[o]
    gls = np.linalg.solve(lhs, rhs)
    np.testing.assert_allclose(phi_t @ mu, phi_t @ gls, rtol=0, atol=1e-8 * np.abs(phi_t @ gls).max())


def test_a_known_promp_is_recovered_from_demonstrations_with_missing_entries():
    phi_t, ys, mu, cov, noise = setup(4, n=300, missing=0.4)
    est_mu, est_cov, est_noise = promp_em.fit(phi_t, ys)
    truth = phi_t @ mu
    spread = np.sqrt(np.diag(phi_t @ cov @ phi_t.T))
    # The mean trajectory within 5 standard errors of the 300-demonstration mean.
    assert np.max(np.abs(phi_t @ est_mu - truth) / (spread / np.sqrt(300))) < 5
    assert est_noise == pytest.approx(noise, rel=0.2)
