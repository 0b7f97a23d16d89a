#!/usr/bin/env python3
"""Reference values for the V-APCD on models of extreme scale (docs/derivation.md §3.7).

Writes `extreme_oracle.json` beside this file: seeded random linear-Gaussian models with
near-exact features (`R = 10^-k R~`, k in 8, 20, 50, 100, 290) and broad initial
covariances (`P0 = 10^k I`, k in 4, 8, 12), and for each the V-APCD component's policy
(gain, offset, covariance), value (V2, V1), smoothing marginals and log p(Z), computed by
brute-force conditioning of the joint Gaussian of the whole horizon (docs/derivation.md
§3.6 fact 1) in 900-digit arithmetic (mpmath) from the exact binary values of the model.

It also measures each output's condition: the largest normwise relative change of the
output over three random perturbations of the model of relative size eps = 2^-53 (every
matrix `A` moved by `eps·max|A|` per entry with random signs; a covariance `C` moved to
`D C D`, `D = diag(1 ± eps)`, which keeps it positive semidefinite). The test allows
`1000·max(that change, eps)`.

Needs only Python 3 and mpmath (`python3 extreme_oracle.py`); shares no code with the
library. Takes about a minute.
"""

import json
import os
import random
import struct

import mpmath
from mpmath import mp, mpf

mp.dps = 900
EPS = 2.0**-53


def bits(x):
    return "%016x" % struct.unpack("<Q", struct.pack("<d", x))[0]


# ---- small dense linear algebra on lists of mpf (row-major lists of lists) ----


def zeros(r, c):
    return [[mpf(0)] * c for _ in range(r)]


def eye(n):
    z = zeros(n, n)
    for i in range(n):
        z[i][i] = mpf(1)
    return z


def mat(a):
    return [[mpf(v) for v in row] for row in a]


def mul(a, b):
    n, k, m = len(a), len(b), len(b[0]) if b else 0
    return [[mpmath.fsum(a[i][l] * b[l][j] for l in range(k)) for j in range(m)] for i in range(n)]


def tr(a):
    return [list(r) for r in zip(*a)] if a else []


def add(a, b):
    return [[x + y for x, y in zip(r, s)] for r, s in zip(a, b)]


def sub(a, b):
    return [[x - y for x, y in zip(r, s)] for r, s in zip(a, b)]


def solve(a, b):
    """a^-1 b by Gaussian elimination with partial pivoting."""
    n = len(a)
    m = len(b[0])
    a = [list(r) for r in a]
    b = [list(r) for r in b]
    for k in range(n):
        p = max(range(k, n), key=lambda i: abs(a[i][k]))
        a[k], a[p] = a[p], a[k]
        b[k], b[p] = b[p], b[k]
        for i in range(k + 1, n):
            f = a[i][k] / a[k][k]
            for j in range(k, n):
                a[i][j] -= f * a[k][j]
            for j in range(m):
                b[i][j] -= f * b[k][j]
    x = zeros(n, m)
    for i in reversed(range(n)):
        for j in range(m):
            s = b[i][j] - mpmath.fsum(a[i][l] * x[l][j] for l in range(i + 1, n))
            x[i][j] = s / a[i][i]
    return x


def logdet(a):
    n = len(a)
    a = [list(r) for r in a]
    s = mpf(0)
    for k in range(n):
        p = max(range(k, n), key=lambda i: abs(a[i][k]))
        a[k], a[p] = a[p], a[k]
        s += mpmath.log(abs(a[k][k]))
        for i in range(k + 1, n):
            f = a[i][k] / a[k][k]
            for j in range(k, n):
                a[i][j] -= f * a[k][j]
    return s


def col(v):
    return [[x] for x in v]


def flat(a):
    return [x for r in a for x in r]


# ---- the joint Gaussian of the closed loop, unrolled ----


def unroll(md, t0, m, p):
    """Every variable as (mean, coef) over the stacked independent noises."""
    n, mm, pp, horizon = md["n"], md["m"], md["p"], md["T"]
    covs = [p]
    x = (list(m), [[mpf(1) if i == j else mpf(0) for j in range(n)] for i in range(n)])
    us, zs, xs = [], [], [x]
    total = n

    def pad(c, width):
        return [r + [mpf(0)] * (width - len(r)) for r in c]

    for t in range(t0, horizon + 1):
        K, k, S = md["K"], md["k"], md["S"]
        # u = K x + k + e
        total += mm
        covs.append(S)
        xc = pad(x[1], total)
        uc = mul(K, xc)
        for i in range(mm):
            uc[i][total - mm + i] += 1
        um = [a + b for a, b in zip(flat(mul(K, col(x[0]))), k)]
        u = (um, uc)
        us.append(u)
        xi_m = x[0] + um
        xi_c = pad(x[1], total) + uc
        # z = G xi + g + r
        total += pp
        covs.append(md["R"])
        xi_c = pad(xi_c, total)
        zc = mul(md["G"], xi_c)
        for i in range(pp):
            zc[i][total - pp + i] += 1
        zm = [a + b for a, b in zip(flat(mul(md["G"], col(xi_m))), md["g"])]
        zs.append((zm, zc))
        if t < horizon:
            total += n
            covs.append(md["Q"])
            xi_c = pad(xi_c, total)
            xc = mul(md["F"], xi_c)
            for i in range(n):
                xc[i][total - n + i] += 1
            xm = [a + b for a, b in zip(flat(mul(md["F"], col(xi_m))), md["f"])]
            x = (xm, xc)
            xs.append(x)
    noise = zeros(total, total)
    o = 0
    for c in covs:
        for i in range(len(c)):
            for j in range(len(c)):
                noise[o + i][o + j] = c[i][j]
        o += len(c)

    def full(v):
        return (v[0], pad(v[1], total))

    return [full(v) for v in xs], [full(v) for v in us], [full(v) for v in zs], noise


def observed(zs, seq, t0):
    mean, coef, val = [], [], []
    for t, (zm, zc) in enumerate(zs):
        for i, v in enumerate(seq[t0 + t]):
            if v is not None:
                mean.append(zm[i])
                coef.append(zc[i])
                val.append(mpf(v))
    return mean, coef, val


def condition(target, obs, noise):
    am, ac = target
    bm, bc, val = obs
    s_tt = mul(mul(ac, noise), tr(ac))
    if not bm:
        return am, s_tt, mpf(0)
    s_to = mul(mul(ac, noise), tr(bc))
    s_oo = mul(mul(bc, noise), tr(bc))
    resid = col([v - b for v, b in zip(val, bm)])
    gain = tr(solve(s_oo, tr(s_to)))
    mean = [a + d for a, d in zip(am, flat(mul(gain, resid)))]
    cov = sub(s_tt, mul(gain, tr(s_to)))
    quad = flat(mul(tr(resid), solve(s_oo, resid)))[0]
    ll = -(quad + logdet(s_oo) + len(val) * mpmath.log(2 * mpmath.pi)) / 2
    return mean, cov, ll


def reference(md, seq):
    n = md["n"]
    xs, us, zs, noise = unroll(md, 0, md["m0"], md["P0"])
    obs = observed(zs, seq, 0)
    marg, ll = [], None
    for x in xs:
        mu, c, ll = condition(x, obs, noise)
        marg.append((mu, c))
    steps = []
    for t in range(md["T"] + 1):
        zero = zeros(n, n)

        def ev(x0):
            xs, us, zs, noise = unroll(md, t, x0, zero)
            o = observed(zs, seq, t)
            k, cov, _ = condition(us[0], o, noise)
            return k, cov, o, noise

        k0, cov, o0, noise = ev([mpf(0)] * n)
        gain, jac = [], []
        for i in range(n):
            e = [mpf(0)] * n
            e[i] = mpf(1)
            ki, _, oi, _ = ev(e)
            gain.append([a - b for a, b in zip(ki, k0)])
            jac.append([a - b for a, b in zip(oi[0], o0[0])])
        gain, jac = tr(gain), tr(jac)
        if o0[0]:
            sz = mul(mul(o0[1], noise), tr(o0[1]))
            v2 = mul(tr(jac), solve(sz, jac))
            resid = col([v - b for v, b in zip(o0[2], o0[0])])
            v1 = [-x for x in flat(mul(tr(jac), solve(sz, resid)))]
        else:
            v2, v1 = zeros(n, n), [mpf(0)] * n
        steps.append(
            {
                "gain": gain,
                "offset": k0,
                "cov": cov,
                "v2": v2,
                "v1": v1,
                "state_mean": marg[t][0],
                "state_cov": marg[t][1],
            }
        )
    return steps, ll


# ---- random models (plain floats; the reference uses their exact values) ----


def randn(rng, r, c, s):
    return [[rng.gauss(0, s) for _ in range(c)] for _ in range(r)]


def psd(rng, n, rank, s, ridge):
    b = randn(rng, n, rank, s)
    return [
        [sum(b[i][l] * b[j][l] for l in range(rank)) + (ridge if i == j else 0.0) for j in range(n)]
        for i in range(n)
    ]


def scaled(a, s):
    return [[v * s for v in r] for r in a]


def make_case(seed, n, m, p, horizon, r_scale, p0_scale, q_rank, missing):
    rng = random.Random(seed)
    d = n + m
    F = randn(rng, n, d, 0.4)
    for i in range(n):
        F[i][i] += 0.6
    model = {
        "n": n,
        "m": m,
        "p": p,
        "T": horizon,
        "m0": [rng.gauss(0, 1) for _ in range(n)],
        "P0": psd(rng, n, n, 0.5, 0.05) if p0_scale is None else scaled(
            [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)], p0_scale
        ),
        "F": F,
        "f": [rng.gauss(0, 0.3) for _ in range(n)],
        "Q": psd(rng, n, q_rank, 0.2, 0.0),
        "K": randn(rng, m, n, 0.3),
        "k": [rng.gauss(0, 0.3) for _ in range(m)],
        "S": psd(rng, m, m, 0.7, 0.1),
        "G": randn(rng, p, d, 0.8),
        "g": [rng.gauss(0, 0.3) for _ in range(p)],
        "R": scaled(psd(rng, p, p, 0.3, 0.1), r_scale),
    }
    # Features that a trajectory of the model could have produced: a draw of the
    # prior closed loop (so that the demonstration is consistent with R ~ 0).
    x = [model["m0"][i] + rng.gauss(0, 0.5) for i in range(n)]
    seq = []
    for t in range(horizon + 1):
        u = [
            sum(model["K"][i][j] * x[j] for j in range(n)) + model["k"][i] + rng.gauss(0, 1.0)
            for i in range(m)
        ]
        xi = x + u
        z = [sum(model["G"][i][j] * xi[j] for j in range(d)) + model["g"][i] for i in range(p)]
        z = [v + rng.gauss(0, 1) * (r_scale**0.5) * 0.3 for v in z]
        z = [None if rng.random() < missing else v for v in z]
        seq.append(z)
        x = [
            sum(F[i][j] * xi[j] for j in range(d)) + model["f"][i] + rng.gauss(0, 0.2)
            for i in range(n)
        ]
    return model, seq


COVS = ("P0", "Q", "S", "R")


def perturbed(model, rng):
    out = dict(model)
    for key in ("m0", "f", "k", "g"):
        v = model[key]
        s = max(abs(x) for x in v)
        out[key] = [x + EPS * s * rng.choice((-1, 1)) for x in v]
    for key in ("F", "K", "G"):
        a = model[key]
        s = max(abs(x) for r in a for x in r)
        out[key] = [[x + EPS * s * rng.choice((-1, 1)) for x in r] for r in a]
    for key in COVS:
        a = model[key]
        dd = [1 + EPS * rng.choice((-1, 1)) for _ in a]
        out[key] = [[a[i][j] * dd[i] * dd[j] for j in range(len(a))] for i in range(len(a))]
    return out


def as_mp(model):
    out = dict(model)
    for key in ("m0", "f", "k", "g"):
        out[key] = [mpf(x) for x in model[key]]
    for key in ("F", "K", "G") + COVS:
        out[key] = mat(model[key])
    return out


def rel_change(a, b):
    fa = [x for x in flatten(a)]
    fb = [x for x in flatten(b)]
    scale = max(abs(x) for x in fa)
    if scale == 0:
        return mpf(0)
    return max(abs(x - y) for x, y in zip(fa, fb)) / scale


def flatten(v):
    if isinstance(v, list):
        for x in v:
            yield from flatten(x)
    else:
        yield v


KEYS = ("gain", "offset", "cov", "v2", "v1", "state_mean", "state_cov")


def main():
    cases = []
    spec = []
    for k in (8, 20, 50, 100, 290):
        for seed in (1, 2):
            spec.append(("R = 1e-%d R~" % k, 100 * k + seed, 10.0**-k, None))
    for k in (4, 8, 12):
        for seed in (1, 2):
            spec.append(("P0 = 1e%d I, R = 1e-4 R~" % k, 1000 + 100 * k + seed, 1e-4, 10.0**k))
    for name, seed, r_scale, p0_scale in spec:
        # Alternate the shapes: state and action features (p = 2 < n + m) with full
        # process noise, and a rank-deficient Q with a missing entry.
        if seed % 2 == 1:
            shape = dict(n=2, m=1, p=2, horizon=3, q_rank=2, missing=0.0)
        else:
            shape = dict(n=3, m=1, p=2, horizon=3, q_rank=2, missing=0.15)
        model, seq = make_case(seed, r_scale=r_scale, p0_scale=p0_scale, **shape)
        steps, ll = reference(as_mp(model), seq)
        prng = random.Random(seed + 7)
        change = [{k: mpf(0) for k in KEYS} for _ in steps]
        ll_change = mpf(0)
        for _ in range(3):
            ps, pll = reference(as_mp(perturbed(model, prng)), seq)
            for t, (a, b) in enumerate(zip(steps, ps)):
                for key in KEYS:
                    change[t][key] = max(change[t][key], rel_change(a[key], b[key]))
            ll_change = max(ll_change, abs(pll - ll) / max(abs(ll), 1))
        enc = {
            "name": name,
            "seed": seed,
            "model": {
                key: (
                    model[key]
                    if key in ("n", "m", "p", "T")
                    else [bits(x) for x in flatten(model[key])]
                )
                for key in model
            },
            "demo": [[None if v is None else bits(v) for v in z] for z in seq],
            "log_likelihood": mpmath.nstr(ll, 20),
            "log_likelihood_change": mpmath.nstr(ll_change, 3),
            "steps": [
                {
                    key: {
                        "value": [mpmath.nstr(x, 20) for x in flatten(s[key])],
                        "change": mpmath.nstr(change[t][key], 3),
                    }
                    for key in KEYS
                }
                for t, s in enumerate(steps)
            ],
        }
        cases.append(enc)
        print(name, seed, "log p(Z) =", mpmath.nstr(ll, 12), flush=True)
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), "extreme_oracle.json")
    with open(path, "w") as fh:
        json.dump({"generator": "extreme_oracle.py", "eps": EPS, "cases": cases}, fh, indent=0)
        fh.write("\n")


if __name__ == "__main__":
    main()
