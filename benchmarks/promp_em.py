"""ProMP from demonstrations with missing entries: an EM over the weight distribution that
marginalises the missing points (docs/real_data.md, "ProMP with missing points").

The model of movement-primitives' ProMP: for demonstration n, the stacked positions
y_n = Φᵀ w_n + ε (dimension-major, y = Y.T.ravel()), w_n ~ N(μ, Σ), ε ~ N(0, σ² I), with
Φ = ProMP._rbfs_nd_sequence(T). Demonstration n observes the entries o_n of y_n; the
others are integrated out, so only A_n = Φᵀ[o_n] enters:

    E-step   P_n = (Σ⁻¹ + A_nᵀ A_n / σ²)⁻¹,   m_n = P_n (Σ⁻¹ μ + A_nᵀ y_{n,o} / σ²)
    M-step   μ = mean_n m_n,
             Σ = mean_n [(m_n − μ)(m_n − μ)ᵀ + P_n] + ε I,
             σ² = Σ_n [‖y_{n,o} − A_n m_n‖² + tr(A_n P_n A_nᵀ)] / Σ_n |o_n|,

each iteration not decreasing the marginal log-likelihood
Σ_n log N(y_{n,o}; A_n μ, A_n Σ A_nᵀ + σ² I) (up to the ridge ε, a fixed fraction of
Σ's mean eigenvalue that keeps Σ invertible when there are fewer demonstrations than
weights). The package's own `ProMP.imitate` needs complete demonstrations.
"""

import numpy as np


def basis(promp, steps):
    """Φᵀ of a movement_primitives ProMP on `steps` equally spaced times in [0, 1]:
    shape (n_dims·steps, n_weights), rows dimension-major."""
    return promp._rbfs_nd_sequence(np.linspace(0.0, 1.0, steps)).T


def observed_rows(y):
    """The dimension-major flattened demonstration and its observed positions."""
    flat = np.asarray(y, dtype=float).T.ravel()
    return flat, np.flatnonzero(~np.isnan(flat))


def posterior(a, yo, mu, cov, noise):
    """E-step for one demonstration: the posterior N(m, P) of its weights given the
    observed entries yo = A w + ε."""
    prec = np.linalg.inv(cov)
    p = np.linalg.inv(prec + a.T @ a / noise)
    p = 0.5 * (p + p.T)
    m = p @ (prec @ mu + a.T @ yo / noise)
    return m, p


def marginal_log_likelihood(phi_t, ys, mu, cov, noise):
    """Σ_n log N(y_{n,o}; A_n μ, A_n Σ A_nᵀ + σ² I)."""
    total = 0.0
    for y in ys:
        flat, o = observed_rows(y)
        if len(o) == 0:
            continue
        a = phi_t[o]
        c = a @ cov @ a.T + noise * np.eye(len(o))
        d = flat[o] - a @ mu
        sign, logdet = np.linalg.slogdet(c)
        total += -0.5 * (len(o) * np.log(2 * np.pi) + logdet + d @ np.linalg.solve(c, d))
    return float(total)


def fit(phi_t, ys, iterations=200, tol=1e-6, ridge=1e-6, history=None, start=None,
        noise_floor=0.0):
    """EM for (μ, Σ, σ²) of a ProMP from demonstrations `ys` (N, steps, dims) with NaN
    for missing entries; Φᵀ = `phi_t` (basis). Stops when no entry of the mean trajectory
    Φᵀμ moves by more than `tol` times its largest absolute value and σ² changes by less
    than `tol` (relative), or after `iterations`. `history`, if a list, receives the
    marginal log-likelihood before each iteration and at the end. `start`: complete
    demonstrations (e.g. `ys` linearly interpolated) whose ridge fits start the iteration
    (default: the fits of the observed entries alone, which put weights that no entry
    constrains at zero); `noise_floor`: a lower bound on σ²."""
    nw = phi_t.shape[1]
    data = []
    for y in ys:
        flat, o = observed_rows(y)
        data.append((phi_t[o], flat[o]))
    # Start: per-demonstration ridge fits of the observed entries.
    fits = []
    first = data if start is None else [(phi_t, np.asarray(y, float).T.ravel()) for y in start]
    for a, yo in first:
        g = a.T @ a + 1e-6 * (np.trace(a.T @ a) / nw + 1e-12) * np.eye(nw)
        fits.append(np.linalg.solve(g, a.T @ yo))
    fits = np.array(fits)
    mu = fits.mean(axis=0)
    cov = np.cov(fits.T, bias=True) if len(fits) > 1 else np.zeros((nw, nw))
    scale = max(np.trace(cov) / nw, float(np.mean(fits ** 2)) * 1e-3, 1e-12)
    cov = cov + scale * 1e-2 * np.eye(nw)
    res = np.concatenate([yo - a @ w for (a, yo), w in zip(data, fits)])
    noise = max(float(np.mean(res ** 2)), 1e-12 * scale, noise_floor)
    for _ in range(iterations):
        if history is not None:
            history.append(marginal_log_likelihood(phi_t, ys, mu, cov, noise))
        post = [posterior(a, yo, mu, cov, noise) for a, yo in data]
        ms = np.array([m for m, _ in post])
        new_mu = ms.mean(axis=0)
        d = ms - new_mu
        cov = (d.T @ d + sum(p for _, p in post)) / len(post)
        cov = 0.5 * (cov + cov.T)
        cov = cov + ridge * np.trace(cov) / nw * np.eye(nw)
        sq = sum(float(np.sum((yo - a @ m) ** 2) + np.trace(a @ p @ a.T))
                 for (a, yo), (m, p) in zip(data, post))
        new_noise = max(sq / sum(len(yo) for _, yo in data), 1e-12 * scale, noise_floor)
        moved = np.max(np.abs(phi_t @ (new_mu - mu))) / max(np.max(np.abs(phi_t @ new_mu)), 1e-300)
        changed = abs(new_noise - noise) / noise
        mu, noise = new_mu, new_noise
        if moved <= tol and changed <= tol:
            break
    if history is not None:
        history.append(marginal_log_likelihood(phi_t, ys, mu, cov, noise))
    return mu, cov, noise
