"""The baselines of benchmarks/real_data.py and the point-mass student they are executed
in (docs/real_data.md): behaviour cloning, ProMP (EM over its weights, missing points
marginalised), GMR (the `gmr` package, time-conditioned), DMP (`movement-primitives`) and
the mean of the observed points, each plan tracked by the same finite-horizon LQR.

Every fitted baseline offers
  path(x0, push)   the executed noise-free closed loop in the student (positions, T+1 x 2);
  marginals()      its predictive per-step mean and standard deviation of the features
                   (T+1 x 2 each), or None (DMP: deterministic);
  log_likelihood(z)  log-density per step of a held-out demonstration, or None.
"""

import numpy as np

import promp_em

DT = 0.1


# ---------------------------------------------------------------- student and tracking

def dynamics():
    i2, z2 = np.eye(2), np.zeros((2, 2))
    a = np.block([[i2, DT * i2], [z2, i2]])
    b = np.vstack([0.5 * DT * DT * i2, DT * i2])
    return a, b


class Linear:
    """u = K_t x + k_t (the mean action)."""

    def __init__(self, gains, offsets):
        self.gains, self.offsets = gains, offsets

    def action(self, t, x):
        return self.gains[t] @ x + self.offsets[t]


def closed_loop(policy, x0, horizon, push=None):
    """Noise-free closed loop; `push` = (t, dp) adds dp to the position at step t."""
    a, b = dynamics()
    x = np.array(x0, dtype=float)
    path = []
    for t in range(horizon + 1):
        if push is not None and t == push[0]:
            x = x.copy()
            x[:2] += push[1]
        path.append(x[:2].copy())
        u = policy.action(t, x)
        x = a @ x + b @ u
    return np.array(path)


def lqr_tracker(ref, wx=(100.0, 100.0, 1.0, 1.0), wu=1.0):
    """The finite-horizon LQR tracking the reference states `ref` (T+1, 4)."""
    a, b = dynamics()
    wx = np.diag(wx)
    wu = wu * np.eye(2)
    horizon = len(ref) - 1
    p = wx.copy()
    s = wx @ ref[-1]
    gains = [np.zeros((2, 4))] * (horizon + 1)
    offs = [np.zeros(2)] * (horizon + 1)
    for t in range(horizon - 1, -1, -1):
        h = wu + b.T @ p @ b
        lt = -np.linalg.solve(h, b.T @ p @ a)
        ot = np.linalg.solve(h, b.T @ s)
        gains[t], offs[t] = lt, ot
        acl = a + b @ lt
        p = wx + a.T @ p @ acl
        s = wx @ ref[t] + acl.T @ s
    return Linear(np.array(gains), np.array(offs))


def plan_states(mean):
    """Reference states (position, velocity by central differences) of a planned path."""
    v = np.gradient(mean, DT, axis=0)
    return np.hstack([mean, v])


def gaussian_log_density(z, mean, var):
    """Σ over the observed entries of log N(z; mean, var), entry by entry, per step."""
    ok = ~np.isnan(z)
    d = z[ok] - mean[ok]
    v = var[ok]
    return float(np.sum(-0.5 * (np.log(2 * np.pi * v) + d * d / v))) / z.shape[0]


class Tracked:
    """A planned feature path (from the start, or not) tracked by the LQR."""

    def __init__(self, plan_from, mean=None, var=None, density=None):
        self.plan_from = plan_from
        self.mean, self.var = mean, var
        self.density = density

    def path(self, x0, push=None):
        ref = self.plan_from(np.asarray(x0[:2]))
        return closed_loop(lqr_tracker(plan_states(ref)), x0, len(ref) - 1, push)

    def marginals(self):
        if self.mean is None:
            return None
        return self.mean, np.sqrt(self.var)

    def log_likelihood(self, z):
        if self.density is not None:
            return self.density(z)
        if self.mean is None:
            return None
        return gaussian_log_density(z, self.mean, self.var)


# ---------------------------------------------------------------- filling missing points

def interpolate(y):
    """Linear interpolation of each coordinate's missing points (constant beyond the ends);
    a coordinate a demonstration never observes is filled with the per-step mean of the
    demonstrations that observe it (interpolated in time where none does)."""
    out = y.copy()
    steps = y.shape[1]
    t = np.arange(steps)
    for i in range(y.shape[2]):
        seen = ~np.isnan(y[:, :, i])
        mean = np.full(steps, np.nan)
        cols = seen.any(axis=0)
        with np.errstate(invalid="ignore"):
            mean[cols] = np.nansum(np.where(seen, y[:, :, i], 0.0), axis=0)[cols] / seen.sum(axis=0)[cols]
        if cols.any():
            mean = np.interp(t, t[cols], mean[cols])
        for n in range(y.shape[0]):
            ok = seen[n]
            if ok.any():
                out[n, :, i] = np.interp(t, t[ok], y[n, ok, i])
            else:
                out[n, :, i] = mean
    return out


# ---------------------------------------------------------------- behaviour cloning

def bc_policy(train, window=2, ridge=1e-6):
    """Behaviour cloning: v, a by finite differences, u_t = K_t x_t + k_t by least squares
    over the training demonstrations and steps t-window..t+window (ridge-regularised);
    returns the policy and its per-step residual covariances."""
    horizon = train.shape[1] - 1
    v = np.diff(train, axis=1) / DT
    v = np.concatenate([v, v[:, -1:]], axis=1)
    acc = np.diff(v, axis=1) / DT
    acc = np.concatenate([acc, np.zeros_like(acc[:, -1:])], axis=1)
    x = np.concatenate([train, v], axis=2)
    gains, offsets, covs = [], [], []
    for t in range(horizon + 1):
        s = slice(max(0, t - window), min(horizon + 1, t + window + 1))
        X = x[:, s].reshape(-1, 4)
        U = acc[:, s].reshape(-1, 2)
        Xa = np.hstack([X, np.ones((len(X), 1))])
        scale = np.mean(Xa ** 2, axis=0) + 1e-12
        theta = np.linalg.solve(Xa.T @ Xa + ridge * len(X) * np.diag(scale), Xa.T @ U)
        res = U - Xa @ theta
        cov = res.T @ res / max(len(X) - 5, 1) + 1e-6 * np.eye(2) * (np.mean(U ** 2) + 1e-9)
        gains.append(theta[:4].T)
        offsets.append(theta[4])
        covs.append(cov)
    return Linear(np.array(gains), np.array(offsets)), covs


# ---------------------------------------------------------------- ProMP

RIDGE = 1e-2


class ProMP:
    """movement-primitives' ProMP with (μ, Σ, σ²) from the EM of promp_em (missing points
    marginalised); `conditioned` on the held-out start or not."""

    def __init__(self, train, conditioned, noise_floor, n_weights=15, ridge=RIDGE):
        from movement_primitives.promp import ProMP as Package
        steps = train.shape[1]
        self.T = np.linspace(0.0, 1.0, steps)
        self.pm = Package(n_dims=2, n_weights_per_dim=n_weights)
        mu, cov, noise = promp_em.fit(promp_em.basis(self.pm, steps), train, ridge=ridge,
                                      start=interpolate(train), noise_floor=noise_floor)
        self.pm.from_weight_distribution(mu, cov)
        self.noise = noise
        self.conditioned = conditioned

    def _pm(self, z0):
        if not self.conditioned:
            return self.pm
        return self.pm.condition_position(z0, y_cov=self.noise * np.eye(2), t=0.0, t_max=1.0)

    def tracked(self, z0):
        pm = self._pm(z0)
        mean = pm.mean_trajectory(self.T)
        var = pm.var_trajectory(self.T) + self.noise

        def density(z):
            m = pm.mean_trajectory(self.T).T.ravel()
            c = pm.cov_trajectory(self.T) + self.noise * np.eye(len(m))
            flat = z.T.ravel()
            ok = ~np.isnan(flat)
            d = flat[ok] - m[ok]
            sign, logdet = np.linalg.slogdet(c[np.ix_(ok, ok)])
            ll = -0.5 * (ok.sum() * np.log(2 * np.pi) + logdet + d @ np.linalg.solve(c[np.ix_(ok, ok)], d))
            return float(ll) / z.shape[0]

        return Tracked(lambda _start: mean, mean, var, density)


# ---------------------------------------------------------------- GMR

GMR_COMPONENTS = (3, 6, 10)
GMM_STRIDE = 2
GMM_ITERATIONS = 40


def gmm_fit(train, k, seed, floor):
    """gmr's GMM (k components, k-means++ start, at most GMM_ITERATIONS steps of its EM) on
    the samples (t, x, y) of the training demonstrations, t in [0, 1]; `floor` (the features' noise variance) is added
    to each component's position variances and 1e-6 to its time variance, so that a
    component collapsed onto a few coinciding points (the demonstrations' common end)
    keeps an invertible covariance."""
    from gmr import GMM
    steps = train.shape[1]
    t = np.linspace(0.0, 1.0, steps)
    # Every other step: half the EM's cost, the same paths at this sampling.
    x = np.concatenate([np.column_stack([t, d])[::GMM_STRIDE] for d in train])
    gmm = GMM(n_components=k, random_state=seed)
    gmm = gmm.from_samples(x, init_params="kmeans++", n_iter=GMM_ITERATIONS)
    gmm.covariances = gmm.covariances + np.diag([1e-6, floor, floor])[None]
    return gmm


def gmm_condition_on_time(gmm, t):
    """The conditional mixture p(z | t) of a GMM over (t, z) at each time of `t`:
    weights (len(t), K), means (len(t), K, p), covariances (K, p, p) — the Gaussian
    conditioning of each component, weights ∝ π_k N(t; μ_k,t, Σ_k,tt)."""
    pri, mu, cov = gmm.priors, gmm.means, gmm.covariances
    stt = cov[:, 0, 0]
    szt = cov[:, 1:, 0]
    szz = cov[:, 1:, 1:]
    gain = szt / stt[:, None]                                   # (K, p)
    means = mu[None, :, 1:] + (t[:, None, None] - mu[None, :, :1]) * gain[None]
    covs = szz - np.einsum("ki,kj->kij", gain, szt)
    logw = np.log(pri)[None] - 0.5 * (np.log(2 * np.pi * stt)[None]
                                      + (t[:, None] - mu[None, :, 0]) ** 2 / stt[None])
    logw -= logw.max(axis=1, keepdims=True)
    w = np.exp(logw)
    w /= w.sum(axis=1, keepdims=True)
    return w, means, covs


def gmr_log_density(gmm, z):
    """Σ_t log p(z_t | t) of a demonstration under the GMR conditionals (observed entries
    only, each step's mixture marginalised over the missing ones), per step."""
    steps, p = z.shape
    w, means, covs = gmm_condition_on_time(gmm, np.linspace(0.0, 1.0, steps))
    logw = np.log(np.maximum(w, 1e-300))
    total = 0.0
    full = ~np.isnan(z).any(axis=1)
    if full.any():
        # Steps with every entry observed, all at once: (steps, K) component densities.
        inv = np.linalg.inv(covs)
        logdet = np.linalg.slogdet(covs)[1]
        d = z[full][:, None, :] - means[full]                       # (s, K, p)
        maha = np.einsum("ski,kij,skj->sk", d, inv, d)
        terms = logw[full] - 0.5 * (p * np.log(2 * np.pi) + logdet[None] + maha)
        m = terms.max(axis=1, keepdims=True)
        total += float(np.sum(m[:, 0] + np.log(np.exp(terms - m).sum(axis=1))))
    for s in np.flatnonzero(~full):
        ok = ~np.isnan(z[s])
        if not ok.any():
            continue
        terms = []
        for k in range(len(covs)):
            c = covs[k][np.ix_(ok, ok)]
            d = z[s, ok] - means[s, k, ok]
            logdet = np.linalg.slogdet(c)[1]
            terms.append(logw[s, k] - 0.5 * (ok.sum() * np.log(2 * np.pi) + logdet + d @ np.linalg.solve(c, d)))
        m = max(terms)
        total += m + np.log(np.sum(np.exp(np.array(terms) - m)))
    return float(total) / steps


def gmr_choose_components(train, seed, floor, grid=GMR_COMPONENTS, folds=2):
    """The number of components by inner cross-validation on the training demonstrations
    (demonstration i in fold i mod folds): the largest total held-out log-density."""
    scores = []
    for k in grid:
        s = 0.0
        for f in range(folds):
            held = [i for i in range(len(train)) if i % folds == f]
            rest = [i for i in range(len(train)) if i % folds != f]
            gmm = gmm_fit(train[rest], k, seed, floor)
            s += sum(gmr_log_density(gmm, train[i]) for i in held)
        scores.append(s)
    return grid[int(np.argmax(scores))]


class GMR:
    """Time-conditioned Gaussian mixture regression: the conditional mean E[z | t] is the
    plan; the mixture's moments are its marginals."""

    def __init__(self, train, seed, floor):
        self.components = gmr_choose_components(train, seed, floor)
        self.gmm = gmm_fit(train, self.components, seed, floor)
        steps = train.shape[1]
        w, means, covs = gmm_condition_on_time(self.gmm, np.linspace(0.0, 1.0, steps))
        self.mean = np.einsum("tk,tkp->tp", w, means)
        second = np.einsum("tk,kpp->tp", w, covs) + np.einsum("tk,tkp->tp", w, means ** 2)
        self.var = np.maximum(second - self.mean ** 2, 1e-300)

    def tracked(self):
        mean = self.mean
        return Tracked(lambda _start: mean, self.mean, self.var,
                       lambda z: gmr_log_density(self.gmm, z))


# ---------------------------------------------------------------- DMP

DMP_WEIGHTS = (5, 10, 20, 40)


def dmp_plan(train, k, start, goal):
    """movement-primitives' DMP with k weights per dimension, the weights imitated from
    each training demonstration and averaged, run open loop from `start` to `goal`,
    resampled to the demonstrations' steps."""
    from movement_primitives.dmp import DMP
    steps = train.shape[1]
    t = np.linspace(0.0, 1.0, steps)
    dmp = DMP(n_dims=2, execution_time=1.0, dt=1.0 / (steps - 1), n_weights_per_dim=k)
    weights = []
    for d in train:
        dmp.imitate(t, d)
        weights.append(dmp.get_weights().copy())
    dmp.set_weights(np.mean(weights, axis=0))
    dmp.configure(start_y=np.asarray(start, float), goal_y=np.asarray(goal, float))
    tt, yy = dmp.open_loop()
    return np.column_stack([np.interp(t, tt, yy[:, i]) for i in range(2)])


class DMPBaseline:
    """A DMP to the mean training goal from the held-out start; weights per dimension by
    inner 2-fold cross-validation (demonstration i in fold i mod 2) of the path RMSE on
    the training demonstrations."""

    def __init__(self, train, grid=DMP_WEIGHTS, folds=2):
        errors = []
        for k in grid:
            e = 0.0
            for f in range(folds):
                held = [i for i in range(len(train)) if i % folds == f]
                rest = train[[i for i in range(len(train)) if i % folds != f]]
                goal = rest[:, -1].mean(axis=0)
                for i in held:
                    plan = dmp_plan(rest, k, train[i, 0], goal)
                    e += np.sqrt(np.mean((plan - train[i]) ** 2))
            errors.append(e)
        self.weights = grid[int(np.argmin(errors))]
        self.train = train
        self.goal = train[:, -1].mean(axis=0)

    def tracked(self):
        return Tracked(lambda start: dmp_plan(self.train, self.weights, start, self.goal))


# ---------------------------------------------------------------- mean of the observed points

class MeanPath:
    """The per-step mean of the observed training points (interpolated in time where no
    demonstration observes a step), tracked by the LQR; marginals: the per-step mean and
    spread of the observed points (spread floored at `floor`)."""

    def __init__(self, train, floor):
        steps = train.shape[1]
        t = np.arange(steps)
        seen = ~np.isnan(train)
        count = seen.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(seen, train, 0.0).sum(axis=0) / count
            sq = np.where(seen, (train - mean) ** 2, 0.0).sum(axis=0) / np.maximum(count - 1, 1)
        var = np.where(count >= 2, sq, np.nan)
        for i in range(2):
            ok = count[:, i] > 0
            mean[:, i] = np.interp(t, t[ok], mean[ok, i])
            okv = ~np.isnan(var[:, i])
            var[:, i] = np.interp(t, t[okv], var[okv, i]) if okv.any() else floor
        self.mean = mean
        self.var = np.maximum(var, floor)

    def tracked(self):
        mean = self.mean
        return Tracked(lambda _start: mean, self.mean, self.var)
