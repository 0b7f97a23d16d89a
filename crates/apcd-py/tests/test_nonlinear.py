"""The nonlinear models (`planar_arm`, `pendulum`) from Python, against the `apcd` command
line and against the mathematics:

- `natural` / `vanilla` give the policy file of `apcd learn` byte for byte (from the
  model file and from arrays), `load_policy` reads it back and `save` rewrites it
  unchanged; `simulate` gives the arrays of `apcd rollout` bit for bit;
- the converged N-APCD nominal satisfies the dynamics x_{t+1} = f(x_t, u_t) from m_0
  (checked with the model equations written out here in NumPy) and is a stationary point
  of the deterministic problem (finite-difference gradient over the actions); each
  converged V-APCD component's nominal trajectory is a stationary point of the negative
  log-posterior written out in NumPy, whose value is the library's objective;
- bad input raises ModelError naming the field (the command line's message); a run that
  does not converge warns (or raises with require_convergence=True), as `apcd learn`.
"""

import copy
import json
import warnings

import numpy as np
import pytest

import apcd
from conftest import EXAMPLES, run_cli

# --- the two models, written out independently of the library ---------------------------

DT_ARM, LINKS, BASE = 0.05, [1.0, 0.8], [0.1, -0.2]
DT_PEND, LENGTH, MASS, GRAVITY, DAMPING = 0.05, 0.9, 1.3, 9.81, 0.2


def arm_f(x, u):
    q, qd = x[:2], x[2:]
    return np.concatenate([q + DT_ARM * qd + 0.5 * DT_ARM**2 * u, qd + DT_ARM * u])


def arm_h(x):
    phi = np.cumsum(x[:2])
    return np.array(BASE) + np.array([np.dot(LINKS, np.cos(phi)), np.dot(LINKS, np.sin(phi))])


def pend_f(x, u):
    c = 1.0 / (MASS * LENGTH**2)
    w = x[1] + DT_PEND * (-(GRAVITY / LENGTH) * np.sin(x[0]) - DAMPING * c * x[1] + c * u[0])
    return np.array([x[0] + DT_PEND * w, w])


def pend_h(x):
    return np.array([LENGTH * np.sin(x[0]), -LENGTH * np.cos(x[0])])


def arm_json(T=30):
    return {
        "kind": "planar_arm",
        "horizon": T,
        "dt": DT_ARM,
        "links": LINKS,
        "base": BASE,
        "initial": {"mean": [0.6, 0.9, 0.0, 0.0], "cov": (np.diag([1e-3, 1e-3, 1e-2, 1e-2])).tolist()},
        "process_cov": np.diag([1e-6, 1e-6, 1e-4, 1e-4]).tolist(),
        "prior": {"K": [[-1.0, 0.0, -0.5, 0.0], [0.0, -1.0, 0.0, -0.5]], "k": [0.2, -0.1], "S": [[4.0, 0.5], [0.5, 3.0]]},
        "feature_cov": [[4e-4, 0.0], [0.0, 4e-4]],
    }


def pendulum_json(T=30):
    return {
        "kind": "pendulum",
        "horizon": T,
        "dt": DT_PEND,
        "length": LENGTH,
        "mass": MASS,
        "gravity": GRAVITY,
        "damping": DAMPING,
        "initial": {"mean": [0.8, 0.0], "cov": [[1e-3, 0.0], [0.0, 1e-3]]},
        "process_cov": {"per_step": [[[1e-5, 0.0], [0.0, 1e-4 * (1 + 0.01 * t)]] for t in range(T)]},
        "prior": {"k": [0.3], "S": [[2.0]]},
        "feature_cov": [[1e-3, 0.0], [0.0, 1e-3]],
    }


def from_arrays(j):
    """The model of the file `j`, built from NumPy arrays."""
    def param(v):
        return apcd.per_step(np.array(v["per_step"])) if isinstance(v, dict) else np.array(v)

    kw = dict(
        horizon=j["horizon"],
        dt=j["dt"],
        initial_mean=np.array(j["initial"]["mean"]),
        initial_cov=np.array(j["initial"]["cov"]),
        process_cov=param(j["process_cov"]),
        prior_S=param(j["prior"]["S"]),
        feature_cov=param(j["feature_cov"]),
    )
    if "K" in j["prior"]:
        kw["prior_K"] = param(j["prior"]["K"])
    if "k" in j["prior"]:
        kw["prior_k"] = param(j["prior"]["k"])
    if j["kind"] == "planar_arm":
        return apcd.PlanarArm(links=np.array(j["links"]), base=np.array(j["base"]), **kw)
    return apcd.Pendulum(length=j["length"], mass=j["mass"], gravity=j["gravity"], damping=j["damping"], **kw)


def make_demos(kind, T, N=3, seed=0):
    """N noisy demonstrations (N, T+1, 2) of a simple closed loop, with one missing entry."""
    rng = np.random.default_rng(seed)
    f, h = (arm_f, arm_h) if kind == "planar_arm" else (pend_f, pend_h)
    out = np.empty((N, T + 1, 2))
    for n in range(N):
        x = np.array([0.6, 0.9, 0.0, 0.0]) if kind == "planar_arm" else np.array([0.8, 0.0])
        x = x + 0.02 * rng.standard_normal(x.shape)
        for t in range(T + 1):
            out[n, t] = h(x) + 0.02 * rng.standard_normal(2)
            if kind == "planar_arm":
                u = np.array([np.sin(0.2 * t), -0.5]) - 0.5 * x[2:]
            else:
                u = np.array([2.0 * np.cos(0.3 * t)])
            x = f(x, u)
    out[1, 5, 0] = np.nan
    return out


@pytest.fixture(params=["planar_arm", "pendulum"])
def case(request, tmp_path):
    j = arm_json() if request.param == "planar_arm" else pendulum_json()
    model_path = tmp_path / "model.json"
    model_path.write_text(json.dumps(j))
    demos = make_demos(j["kind"], j["horizon"])
    demos_path = tmp_path / "demos.npy"
    np.save(demos_path, demos)
    return {"json": j, "model_path": model_path, "demos": demos, "demos_path": demos_path, "dir": tmp_path}


def learn_cli(apcd_bin, case, method, *extra):
    out = case["dir"] / f"cli_{method}.json"
    r = run_cli(apcd_bin, "learn", "--model", case["model_path"], "--demos", case["demos_path"],
                "--method", method, "--out", out, *extra)
    return out, r.stderr


# --- the command line's results ------------------------------------------------------------

@pytest.mark.parametrize("method", ["natural", "vanilla"])
def test_learn_equals_apcd_learn(apcd_bin, case, method):
    out, _ = learn_cli(apcd_bin, case, method)
    want = out.read_text()
    learn = getattr(apcd, method)
    from_file = apcd.load_model(case["model_path"])
    assert type(from_file).__name__ == {"planar_arm": "PlanarArm", "pendulum": "Pendulum"}[case["json"]["kind"]]
    assert isinstance(from_file, apcd.NonlinearModel) and from_file.kind == case["json"]["kind"]
    # The model from the file and from arrays, the demonstrations as an array and as a
    # file: the same policy file, byte for byte.
    for model, demos in [(from_file, case["demos_path"]), (from_arrays(case["json"]), case["demos"])]:
        pol = learn(model, demos)
        assert pol.to_json() == want
        path = case["dir"] / f"py_{method}.json"
        pol.save(path)
        assert path.read_bytes() == out.read_bytes()
    cli = json.loads(want)
    T, n, m = model.horizon, model.state_dim, model.action_dim
    if method == "natural":
        assert isinstance(pol, apcd.NaturalPolicy) and isinstance(pol, apcd.NonlinearNaturalPolicy)
        assert (pol.iterations, pol.converged) == (cli["iterations"], cli["converged"])
        assert pol.converged
        for key in ["gain", "offset", "cov", "value_hessian", "value_gradient", "nominal_state", "nominal_action"]:
            np.testing.assert_array_equal(getattr(pol, key), np.array([s[key] for s in cli["steps"]]))
        assert pol.nominal_state.shape == (T + 1, n) and pol.nominal_action.shape == (T + 1, m)
        trace = pol.objective_trace
        assert pol.objective == trace[-1] and np.all(np.diff(trace) <= 0)
    else:
        assert isinstance(pol, apcd.VanillaPolicy) and isinstance(pol, apcd.NonlinearVanillaPolicy)
        assert len(pol) == len(cli["components"]) == 3
        np.testing.assert_array_equal(pol.iterations, [c["iterations"] for c in cli["components"]])
        np.testing.assert_array_equal(pol.converged, [c["converged"] for c in cli["components"]])
        assert pol.converged.dtype == bool and pol.converged.all()
        np.testing.assert_array_equal(pol.log_likelihood, [c["log_likelihood"] for c in cli["components"]])
        for comp, want_c in zip(pol.components, cli["components"]):
            assert isinstance(comp, apcd.VanillaComponent) and isinstance(comp, apcd.NonlinearVanillaComponent)
            assert (comp.iterations, comp.converged) == (want_c["iterations"], want_c["converged"])
            for key in ["gain", "offset", "cov", "state_mean", "state_cov", "value_hessian", "value_gradient",
                        "nominal_state", "nominal_action"]:
                np.testing.assert_array_equal(getattr(comp, key), np.array([s[key] for s in want_c["steps"]]))
            # The smoothed mean of x_t is the trajectory it was linearised about.
            np.testing.assert_array_equal(comp.nominal_state, comp.state_mean)
            assert np.all(np.diff(comp.objective_trace) <= 0)


@pytest.mark.parametrize("method", ["natural", "vanilla"])
def test_load_policy_reads_the_file_back(apcd_bin, case, method):
    out, _ = learn_cli(apcd_bin, case, method)
    model = apcd.load_model(case["model_path"])
    learned = getattr(apcd, method)(model, case["demos"])
    for loaded in (apcd.load_policy(out), apcd.load_policy(out, model)):
        assert type(loaded) is type(learned)
        assert loaded.to_json() == out.read_text()
        assert loaded.objective is None if method == "natural" else loaded.components[0].objective is None
        a = learned if method == "natural" else learned.components[2]
        b = loaded if method == "natural" else loaded.components[2]
        for key in ["gain", "offset", "cov", "nominal_state", "nominal_action"]:
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
        assert (a.iterations, a.converged) == (b.iterations, b.converged)
        path = case["dir"] / "again.json"
        loaded.save(path)
        assert path.read_bytes() == out.read_bytes()
    # A policy of another model's horizon is refused, naming the file.
    short = arm_json(7) if case["json"]["kind"] == "planar_arm" else pendulum_json(7)
    other = apcd.load_model(write(case["dir"] / "other.json", short))
    with pytest.raises(apcd.ModelError) as e:
        apcd.load_policy(out, other)
    assert str(out) in str(e.value) and "horizon" in str(e.value)
    # A nonlinear policy file with a malformed extra names the field and the step.
    j = json.loads(out.read_text())
    steps = j["steps"] if method == "natural" else j["components"][1]["steps"]
    steps[4]["nominal_action"] = [1.0] * (model.action_dim + 1)
    bad = write(case["dir"] / "bad_policy.json", j)
    with pytest.raises(apcd.ModelError) as e:
        apcd.load_policy(bad)
    prefix = "" if method == "natural" else "components[1]."
    assert (e.value.field, e.value.step) == (prefix + "nominal_action", 4)
    assert str(e.value).startswith(f"{bad}: {prefix}nominal_action at step 4")
    # Beside the nonlinear extras, the file is as strict as a linear one: a misspelt
    # field is refused, with or without the model.
    j = json.loads(out.read_text())
    steps = j["steps"] if method == "natural" else j["components"][0]["steps"]
    steps[2]["nominal_stat"] = steps[2]["nominal_state"]
    typo = write(case["dir"] / "typo_policy.json", j)
    for args in [(typo,), (typo, model)]:
        with pytest.raises(apcd.ModelError) as e:
            apcd.load_policy(*args)
        assert "unknown field `nominal_stat`" in str(e.value)


def write(path, j):
    path.write_text(json.dumps(j))
    return path


@pytest.mark.parametrize("method", ["natural", "vanilla"])
@pytest.mark.parametrize("sample", [False, True])
def test_simulate_equals_apcd_rollout(apcd_bin, case, method, sample):
    policy_path, _ = learn_cli(apcd_bin, case, method)
    out = case["dir"] / "rollout"
    run_cli(apcd_bin, "rollout", "--model", case["model_path"], "--policy", policy_path,
            "--runs", 6, "--seed", 11, "--out", out, *(["--sample"] if sample else []))
    model = apcd.load_model(case["model_path"])
    for policy in (getattr(apcd, method)(model, case["demos"]), apcd.load_policy(policy_path)):
        got = apcd.simulate(model, policy, runs=6, seed=11, sample=sample)
        for key in ["states", "actions", "features"]:
            np.testing.assert_array_equal(got[key], np.load(out / f"{key}.npy"))
    T = model.horizon
    assert got["states"].shape == (6, T + 1, model.state_dim)
    # mean_actions=False is sample=True.
    again = apcd.simulate(model, policy, runs=6, seed=11, mean_actions=not sample)
    np.testing.assert_array_equal(again["actions"], got["actions"])


def test_simulate_follows_the_model_equations(case):
    """The closed loop of `simulate`: each state is f(x, u) of the previous plus the
    process noise, and each feature h(x) plus the feature noise; with the mean actions of
    the policy (the equations of the model written out in NumPy)."""
    model = apcd.load_model(case["model_path"])
    pol = apcd.natural(model, case["demos"])
    r = apcd.simulate(model, pol, runs=3, seed=5)
    f, h = (arm_f, arm_h) if model.kind == "planar_arm" else (pend_f, pend_h)
    X, U, Z = r["states"], r["actions"], r["features"]
    for run in range(3):
        for t in range(model.horizon + 1):
            np.testing.assert_allclose(U[run, t], pol.gain[t] @ X[run, t] + pol.offset[t], rtol=1e-12, atol=1e-12)
            assert np.abs(Z[run, t] - h(X[run, t])).max() < 0.2  # noise of sd ~0.03
            if t < model.horizon:
                assert np.abs(X[run, t + 1] - f(X[run, t], U[run, t])).max() < 0.1  # sd <= 0.011
    with pytest.raises(apcd.ModelError) as e:
        apcd.simulate(model, pol, runs=0)
    assert e.value.field == "runs"


# --- the mathematics ---------------------------------------------------------------------

def deterministic_cost(j, demos, x0, actions):
    """The N-APCD objective of docs/nonlinear.md §9.4 for the actions u_{0:T} with
    x_0 = m_0, x_{t+1} = f(x_t, u_t):
    sum_t [ (1/N) sum_n ½|z^n_t - h(x_t)|²_{R^-1} + ½|u_t - K x_t - k|²_{S^-1} ]
    (missing entries of z^n_t are left out of its Gaussian: R is diagonal here)."""
    f, h = (arm_f, arm_h) if j["kind"] == "planar_arm" else (pend_f, pend_h)
    n = len(x0)
    m = len(j["prior"]["S"])
    K = np.array(j["prior"].get("K", np.zeros((m, n))))
    k = np.array(j["prior"].get("k", np.zeros(m)))
    Sinv = np.linalg.inv(np.array(j["prior"]["S"]))
    Rdiag = np.diag(np.array(j["feature_cov"]))
    x, cost = np.array(x0, dtype=float), 0.0
    for t, u in enumerate(actions):
        e = demos[:, t, :] - h(x)
        cost += 0.5 * np.nansum(e**2 / Rdiag) / demos.shape[0]
        d = u - K @ x - k
        cost += 0.5 * d @ Sinv @ d
        if t < len(actions) - 1:
            x = f(x, u)
    return cost


def test_converged_natural_nominal_solves_the_deterministic_problem(case):
    j, demos = case["json"], case["demos"]
    model = apcd.load_model(case["model_path"])
    pol = apcd.natural(model, demos)
    assert pol.converged and pol.iterations >= 2
    f = arm_f if j["kind"] == "planar_arm" else pend_f
    xs, us = pol.nominal_state, pol.nominal_action
    # The nominal trajectory satisfies the dynamics from m_0 (to rounding).
    np.testing.assert_array_equal(xs[0], j["initial"]["mean"])
    for t in range(model.horizon):
        np.testing.assert_allclose(xs[t + 1], f(xs[t], us[t]), rtol=0, atol=1e-12)
    # ... and the cost computed here equals the library's objective.
    cost = deterministic_cost(j, demos, xs[0], us)
    assert abs(cost - pol.objective) <= 1e-10 * abs(cost)
    # Stationary: the central-difference gradient over all actions vanishes (relative to
    # the gradient at the start of the iteration, the prior's mean actions); differences
    # of step 1e-5 are exact to ~1e-9 here.
    def grad(u):
        g = np.zeros_like(u)
        for idx in np.ndindex(u.shape):
            e = np.zeros_like(u)
            e[idx] = 1e-5
            g[idx] = (deterministic_cost(j, demos, xs[0], u + e) - deterministic_cost(j, demos, xs[0], u - e)) / 2e-5
        return g
    g = grad(us)
    u0 = np.zeros_like(us) + np.array(j["prior"].get("k", 0.0))  # not a stationary point
    assert np.abs(g).max() < 1e-6 * max(1.0, np.abs(grad(u0)).max()), np.abs(g).max()


def test_transition_and_feature_are_the_model_equations(case):
    model = apcd.load_model(case["model_path"])
    f, h = (arm_f, arm_h) if model.kind == "planar_arm" else (pend_f, pend_h)
    rng = np.random.default_rng(3)
    for t in (0, 7):
        x, u = rng.standard_normal(model.state_dim), rng.standard_normal(model.action_dim)
        np.testing.assert_allclose(model.transition(t, x, u), f(x, u), rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(model.feature(t, x, u), h(x), rtol=1e-14, atol=1e-15)
    with pytest.raises(apcd.ModelError) as e:
        model.transition(model.horizon, np.zeros(model.state_dim), np.zeros(model.action_dim))
    assert e.value.field == "t"
    with pytest.raises(apcd.ModelError) as e:
        model.feature(0, np.zeros(model.state_dim + 1), np.zeros(model.action_dim))
    assert e.value.field == "x"


def test_batch_methods_of_the_learned_policies(case):
    model = apcd.load_model(case["model_path"])
    n, m = model.state_dim, model.action_dim
    nat = apcd.natural(model, case["demos"])
    van = apcd.vanilla(model, case["demos"])
    X = np.random.default_rng(1).standard_normal((5, n)) * 0.1 + nat.nominal_state[3]
    np.testing.assert_allclose(nat.mean_action(3, X), X @ nat.gain[3].T + nat.offset[3], rtol=1e-12, atol=1e-14)
    assert van.mean_action(3, X).shape == (5, m)
    assert van.weights(3, X).shape == (5, 3)
    assert nat.sample(3, X, seed=2).shape == (5, m)
    np.testing.assert_array_equal(nat.sample(3, X, seed=2), nat.sample(3, X, seed=2))
    U = nat.mean_action(3, X)
    S = nat.cov[3]
    want = -0.5 * m * np.log(2 * np.pi) - 0.5 * np.log(np.linalg.det(S))  # at the mean
    np.testing.assert_allclose(nat.log_prob(3, X, U), np.full(5, want), rtol=1e-12)
    assert van.log_prob(3, X, U).shape == (5,)


# --- errors and non-convergence ------------------------------------------------------------

def cli_error(apcd_bin, model_path, demos_path, *extra):
    r = run_cli(apcd_bin, "learn", "--model", model_path, "--demos", demos_path, "--method", "natural",
                *extra, check=False)
    assert r.returncode == 1, r.stderr
    line = r.stderr.strip()
    assert line.startswith("apcd: error: ") and "\n" not in line
    return line[len("apcd: error: "):]


def per_step_bad(j, key, steps, step, bad):
    mats = [j[key]] * steps
    mats[step] = bad
    return {"per_step": mats}


ARM_ERRORS = [
    (lambda j: j.__setitem__("links", [1.0]), "links", None),
    (lambda j: j.__setitem__("links", [1.0, -0.5]), "links", None),
    (lambda j: j.__setitem__("dt", 0.0), "dt", None),
    (lambda j: j.__setitem__("process_cov", per_step_bad(j, "process_cov", 30, 6, np.diag([1e-6, -1.0, 1e-4, 1e-4]).tolist())), "process_cov", 6),
    (lambda j: j.__setitem__("feature_cov", per_step_bad(j, "feature_cov", 31, 30, [[1.0, 0.0], [0.0, 0.0]])), "feature_cov", 30),
    (lambda j: j["prior"].__setitem__("S", [[1.0, 2.0], [0.0, 1.0]]), "prior.S", None),
    (lambda j: j["prior"].__setitem__("K", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), "prior.K", None),
    (lambda j: j["initial"].__setitem__("cov", np.eye(3).tolist()), "initial.cov", None),
]

PENDULUM_ERRORS = [
    (lambda j: j.__setitem__("length", 0.0), "length", None),
    (lambda j: j.__setitem__("mass", -1.0), "mass", None),
    (lambda j: j["initial"].__setitem__("mean", [0.1, 0.2, 0.3]), "initial.mean", None),
    (lambda j: j.__setitem__("process_cov", {"per_step": j["process_cov"]["per_step"][:-1]}), "process_cov", None),
]


@pytest.mark.parametrize("kind, edit, field, step",
                         [("planar_arm", *e) for e in ARM_ERRORS] + [("pendulum", *e) for e in PENDULUM_ERRORS])
def test_bad_models_raise_model_error_naming_the_field(apcd_bin, tmp_path, kind, edit, field, step):
    j = copy.deepcopy(arm_json() if kind == "planar_arm" else pendulum_json())
    edit(j)
    path = write(tmp_path / "bad.json", j)
    np.save(tmp_path / "demos.npy", make_demos(kind, 30))
    cli = cli_error(apcd_bin, path, tmp_path / "demos.npy")
    with pytest.raises(apcd.ModelError) as e:
        apcd.load_model(path)
    assert str(e.value) == cli
    assert (e.value.field, e.value.step) == (field, step)
    # From arrays: the same field, step and message (without the file name).
    with pytest.raises(apcd.ModelError) as e:
        from_arrays(j)
    assert (e.value.field, e.value.step) == (field, step)
    assert cli == f"{path}: {e.value}"


def test_bad_arguments(case):
    j = case["json"]
    model = apcd.load_model(case["model_path"])
    if model.kind == "planar_arm":
        with pytest.raises(apcd.ModelError) as e:
            from_arrays({**j, "base": [0.0, 0.0, 1.0]})
        assert e.value.field == "base" and "expected 2 numbers, found 3" in str(e.value)
    with pytest.raises(apcd.ModelError) as e:
        apcd.natural(model, case["demos"][:, :, :1])
    assert e.value.field == "demonstrations"
    with pytest.raises(apcd.ModelError) as e:
        apcd.vanilla(model, case["demos"][:, :-2])
    assert e.value.field == "demonstrations"
    for kw, field in [({"tolerance": -1.0}, "tolerance"), ({"tolerance": float("nan")}, "tolerance"),
                      ({"max_iterations": 0}, "max_iterations")]:
        for learn in (apcd.natural, apcd.vanilla):
            with pytest.raises(apcd.ModelError) as e:
                learn(model, case["demos"], **kw)
            assert e.value.field == field
    with pytest.raises(TypeError):
        apcd.natural(model, case["demos"].astype(complex))
    with pytest.raises(apcd.ModelError) as e:
        apcd.natural(model, case["demos"]).save(case["dir"] / "p.npz")
    assert str(e.value) == f"{case['dir'] / 'p.npz'}: nonlinear policies are written as JSON (.npz is not supported for them yet)"
    assert not (case["dir"] / "p.npz").exists()
    # A discrete policy cannot drive a nonlinear model.
    with pytest.raises(TypeError):
        apcd.simulate(model, object())


def test_iteration_options_are_for_nonlinear_models_only(point_mass):
    with pytest.raises(TypeError) as e:
        apcd.natural(point_mass["model"], point_mass["demos"], tolerance=1e-6)
    assert "nonlinear" in str(e.value)
    with pytest.raises(TypeError):
        apcd.vanilla(point_mass["model"], point_mass["demos"], max_iterations=3)


@pytest.mark.parametrize("method", ["natural", "vanilla"])
def test_non_convergence_is_reported_like_apcd_learn(apcd_bin, case, method):
    out, stderr = learn_cli(apcd_bin, case, method, "--max-iterations", 2)
    warning = [l for l in stderr.splitlines() if l.startswith("apcd: warning: ")]
    assert len(warning) == 1, stderr
    with pytest.warns(apcd.ConvergenceWarning) as rec:
        pol = apcd.__dict__[method](apcd.load_model(case["model_path"]), case["demos"], max_iterations=2)
    assert issubclass(apcd.ConvergenceWarning, RuntimeWarning)
    (w,) = [r for r in rec if r.category is apcd.ConvergenceWarning]
    # The command line's line after "<method> APCD of <model> from <demos>: ".
    tail = warning[0].split(f"{case['demos_path']}: ", 1)[1]
    assert str(w.message) == f"{method} APCD: {tail}"
    assert pol.to_json() == out.read_text()
    if method == "natural":
        assert not pol.converged and pol.iterations == 2 and pol.outcome == "iteration_limit"
        assert "the iteration did not converge: stopped at the iteration limit of 2 iterations (tolerance 1e-12)" in tail
    else:
        assert not pol.converged.any() and (pol.iterations == 2).all()
        assert {c.outcome for c in pol.components} == {"iteration_limit"}
    assert apcd.load_policy(out).to_json() == out.read_text()
    # Required: ModelError with the command line's message, nothing returned.
    r = run_cli(apcd_bin, "learn", "--model", case["model_path"], "--demos", case["demos_path"], "--method",
                method, "--max-iterations", 2, "--require-convergence", "--out", case["dir"] / "x.json", check=False)
    assert r.returncode == 1 and not (case["dir"] / "x.json").exists()
    with pytest.raises(apcd.ModelError) as e:
        apcd.__dict__[method](apcd.load_model(case["model_path"]), case["demos"], max_iterations=2,
                              require_convergence=True)
    assert str(e.value) == f"{method} APCD: {tail}"
    assert r.stderr.strip().endswith(tail)
    if method == "vanilla":
        assert e.value.sequence == 0
    # A looser tolerance converges, silently.
    with warnings.catch_warnings():
        warnings.simplefilter("error", apcd.ConvergenceWarning)
        pol = apcd.__dict__[method](apcd.load_model(case["model_path"]), case["demos"], tolerance=1e-6,
                                    require_convergence=True)
    assert np.all(pol.converged)


def test_the_arm_example_equals_the_command_line(apcd_bin, tmp_path):
    d = EXAMPLES / "arm"
    out = tmp_path / "natural.json"
    run_cli(apcd_bin, "learn", "--model", d / "model.json", "--demos", d / "demos.json", "--method", "natural",
            "--out", out)
    model = apcd.load_model(d / "model.json")
    assert repr(model) == "apcd.PlanarArm(horizon=200, state_dim=4, action_dim=2, feature_dim=2)"
    pol = apcd.natural(model, d / "demos.json")
    assert pol.to_json() == out.read_text() and pol.converged
    run_cli(apcd_bin, "rollout", "--model", d / "model.json", "--policy", out, "--runs", 4, "--seed", 1,
            "--out", tmp_path / "r.npz")
    want = np.load(tmp_path / "r.npz")
    got = apcd.simulate(model, pol, runs=4, seed=1)
    for key in ["states", "actions", "features"]:
        np.testing.assert_array_equal(got[key], want[key])


def test_threads_learn_in_parallel_without_the_gil():
    """Threads give the results of one call after the other, and the GIL is released while
    the iteration runs: with a switch interval far longer than the call, the main thread's
    loop runs while the worker is inside `apcd.natural` (as test_threads.py for the linear
    model)."""
    import sys
    import threading
    import time
    from concurrent.futures import ThreadPoolExecutor

    model = from_arrays(arm_json())
    demos = [make_demos("planar_arm", 30, seed=s) for s in range(4)]
    serial = [apcd.vanilla(model, d).to_json() for d in demos]
    with ThreadPoolExecutor(max_workers=4) as ex:
        assert list(ex.map(lambda d: apcd.vanilla(model, d).to_json(), demos)) == serial

    T = 4000
    long_model = from_arrays(arm_json(T))
    long_demos = make_demos("planar_arm", T, N=2)
    span = {}
    started = threading.Event()

    def worker():
        started.set()
        span["start"] = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", apcd.ConvergenceWarning)
            apcd.natural(long_model, long_demos)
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
            time.sleep(0)
        th.join()
    finally:
        sys.setswitchinterval(old)
    assert len([t for t in ticks if span["start"] < t < span["end"]]) > 0


def test_log_evidence_points_to_the_laplace_approximation(case):
    model = apcd.load_model(case["model_path"])
    with pytest.raises(TypeError) as e:
        apcd.log_evidence(model, case["demos"])
    assert "vanilla(model, demos).log_likelihood" in str(e.value)


def test_model_files_written_from_python(apcd_bin, case):
    """A model built from arrays, saved, is the model of `apcd learn`: the command line's
    policy file from it is the Python one, and it reads back to the same file."""
    j = case["json"]
    model = from_arrays(j)
    path = case["dir"] / "saved.json"
    model.save(path)
    assert json.loads(model.to_json()) == json.loads(path.read_text())
    back = apcd.load_model(path)
    assert type(back) is type(model) and back.to_json() == model.to_json()
    assert apcd.load_model(case["model_path"]).to_json() == model.to_json()
    out = case["dir"] / "from_saved.json"
    run_cli(apcd_bin, "learn", "--model", path, "--demos", case["demos_path"], "--method", "natural", "--out", out)
    assert apcd.natural(model, case["demos"]).to_json() == out.read_text()
    if j["kind"] == "planar_arm":
        np.testing.assert_array_equal(back.links, j["links"])
        np.testing.assert_array_equal(back.base, j["base"])
        assert back.dt == j["dt"]
    else:
        assert (back.dt, back.length, back.mass, back.gravity, back.damping) == (
            j["dt"], j["length"], j["mass"], j["gravity"], j["damping"])
    with pytest.raises(TypeError):
        apcd.NonlinearModel()


def test_a_diverging_rollout_is_one_error_like_apcd_rollout(apcd_bin, case):
    pol_path, _ = learn_cli(apcd_bin, case, "natural")
    j = json.loads(pol_path.read_text())
    for s in j["steps"]:
        s["gain"] = (1e300 * np.ones_like(np.array(s["gain"]))).tolist()
    bad = write(case["dir"] / "diverging.json", j)
    r = run_cli(apcd_bin, "rollout", "--model", case["model_path"], "--policy", bad, "--runs", 2, "--seed", 1,
                "--out", case["dir"] / "o", check=False)
    assert r.returncode == 1
    model = apcd.load_model(case["model_path"])
    with pytest.raises(apcd.ModelError) as e:
        apcd.simulate(model, apcd.load_policy(bad), runs=2, seed=1)
    assert r.stderr.strip() == f"apcd: error: rollout of {bad} in {case['model_path']}: {e.value}"
    assert e.value.field == "simulation" and e.value.step is not None


def negative_log_posterior(j, z, X, U):
    """-log p(x, u | Z^n) up to its constant (docs/nonlinear.md §9.3), written out:
    ½|x_0 - m_0|²_{P_0^-1} + Σ_t ½|x_{t+1} - f(x_t, u_t)|²_{Q_t^-1}
    + Σ_t ½|u_t - K x_t - k|²_{S^-1} + Σ_t ½|z_t - h(x_t)|²_{R^-1} (missing entries left out;
    R is diagonal here)."""
    f, h = (arm_f, arm_h) if j["kind"] == "planar_arm" else (pend_f, pend_h)
    n, m = X.shape[1], U.shape[1]
    pc = j["process_cov"]
    Qs = [np.array(q) for q in pc["per_step"]] if isinstance(pc, dict) else [np.array(pc)] * (len(X) - 1)
    K = np.array(j["prior"].get("K", np.zeros((m, n))))
    k = np.array(j["prior"].get("k", np.zeros(m)))
    Si = np.linalg.inv(np.array(j["prior"]["S"]))
    Rdiag = np.diag(np.array(j["feature_cov"]))
    d0 = X[0] - np.array(j["initial"]["mean"])
    J = 0.5 * d0 @ np.linalg.solve(np.array(j["initial"]["cov"]), d0)
    for t in range(len(X)):
        J += 0.5 * np.nansum((z[t] - h(X[t])) ** 2 / Rdiag)
        d = U[t] - K @ X[t] - k
        J += 0.5 * d @ Si @ d
        if t + 1 < len(X):
            w = X[t + 1] - f(X[t], U[t])
            J += 0.5 * w @ np.linalg.solve(Qs[t], w)
    return J


def test_vanilla_components_are_at_the_map_trajectory(case):
    """Each converged V-APCD component's (nominal_state, nominal_action) is a stationary
    point of the negative log-posterior written out above (central differences over the
    whole stacked trajectory), and the library's objective is that function's value."""
    j, demos = case["json"], case["demos"]
    van = apcd.vanilla(apcd.load_model(case["model_path"]), demos)
    for c in (0, 1):  # sequence 1 has a missing entry
        comp = van.components[c]
        assert comp.converged
        X, U = comp.nominal_state, comp.nominal_action
        v = np.concatenate([X.ravel(), U.ravel()])

        def J(v):
            return negative_log_posterior(j, demos[c], v[: X.size].reshape(X.shape), v[X.size:].reshape(U.shape))

        def grad(v, h=1e-7):
            g = np.zeros_like(v)
            for i in range(len(v)):
                e = np.zeros_like(v)
                e[i] = h
                g[i] = (J(v + e) - J(v - e)) / (2 * h)
            return g

        assert abs(J(v) - comp.objective) <= 1e-12 * abs(J(v))
        away = v + 1e-3 * np.random.default_rng(c).standard_normal(v.shape)  # not stationary
        assert np.abs(grad(v)).max() < 1e-7 * np.abs(grad(away)).max()


@pytest.mark.parametrize("method", ["natural", "vanilla"])
def test_a_tolerance_below_rounding_stalls_like_apcd_learn(apcd_bin, method, tmp_path):
    """With tolerance 0 no run can converge; one that stops because no step lowers the
    objective beyond its rounding is "stalled", as `apcd learn` says: no ConvergenceWarning,
    require_convergence accepts it, the file (with its "outcome") is the command's byte for
    byte and reads back with the same outcome."""
    d = EXAMPLES / "arm"
    out = tmp_path / "p.json"
    r = run_cli(apcd_bin, "learn", "--model", d / "model.json", "--demos", d / "demos.json", "--method", method,
                "--tolerance", 0, "--max-iterations", 400, "--require-convergence", "--out", out)
    assert "stalled at the floor of rounding" in r.stderr
    model = apcd.load_model(d / "model.json")
    with warnings.catch_warnings():
        warnings.simplefilter("error", apcd.ConvergenceWarning)
        pol = apcd.__dict__[method](model, d / "demos.json", tolerance=0.0, max_iterations=400,
                                    require_convergence=True)
    outcomes = {pol.outcome} if method == "natural" else {c.outcome for c in pol.components}
    assert outcomes == {"stalled"}
    assert pol.to_json() == out.read_text()
    back = apcd.load_policy(out)
    assert back.to_json() == out.read_text()
    assert (back.outcome if method == "natural" else back.components[0].outcome) == "stalled"
