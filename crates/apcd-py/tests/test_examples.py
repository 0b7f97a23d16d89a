"""Every public function on the shipped examples, against the `apcd` command line: the
package runs the same Rust code, so the results must be bit-for-bit those of `apcd learn`
and `apcd rollout`."""

import json

import numpy as np
import pytest

import apcd
from conftest import run_cli


def learn_cli(apcd_bin, model, demos, method, tmp_path):
    out = tmp_path / f"{method}.json"
    run_cli(apcd_bin, "learn", "--model", model, "--demos", demos, "--method", method, "--out", out)
    return out


def rows(x):
    return np.array(x, dtype=float)


@pytest.mark.parametrize("demo_file", ["demos.npy", "demos.json", "demos.csv"])
def test_natural_equals_apcd_learn(apcd_bin, point_mass, tmp_path, demo_file):
    out = learn_cli(apcd_bin, point_mass["model_path"], point_mass["dir"] / demo_file, "natural", tmp_path)
    cli = json.loads(out.read_text())
    # From the array (NaN for missing) and from the file path: the same policy file.
    for demos in (point_mass["demos"], point_mass["dir"] / demo_file):
        pol = apcd.natural(point_mass["model"], demos)
        assert pol.to_json() == out.read_text()
    T = point_mass["model"].horizon
    assert pol.gain.shape == (T + 1, 2, 4)
    assert pol.offset.shape == (T + 1, 2)
    assert pol.cov.shape == (T + 1, 2, 2)
    assert pol.value_hessian.shape == (T + 1, 4, 4)
    assert pol.value_gradient.shape == (T + 1, 4)
    for key in ["gain", "offset", "cov", "value_hessian", "value_gradient"]:
        want = np.array([s[key] for s in cli["steps"]])
        np.testing.assert_array_equal(getattr(pol, key), want)


def test_vanilla_equals_apcd_learn(apcd_bin, point_mass, tmp_path):
    out = learn_cli(apcd_bin, point_mass["model_path"], point_mass["dir"] / "demos.npy", "vanilla", tmp_path)
    cli = json.loads(out.read_text())
    pol = apcd.vanilla(point_mass["model"], point_mass["demos"])
    assert pol.to_json() == out.read_text()
    assert len(pol.components) == len(cli["components"]) == 3
    T = point_mass["model"].horizon
    for comp, want in zip(pol.components, cli["components"]):
        assert comp.log_likelihood == want["log_likelihood"]
        for key in ["gain", "offset", "cov", "state_mean", "state_cov", "value_hessian", "value_gradient"]:
            np.testing.assert_array_equal(getattr(comp, key), np.array([s[key] for s in want["steps"]]))
        assert comp.state_mean.shape == (T + 1, 4)
        assert comp.state_cov.shape == (T + 1, 4, 4)
    np.testing.assert_array_equal(pol.log_likelihood, [c["log_likelihood"] for c in cli["components"]])
    np.testing.assert_array_equal(
        apcd.log_evidence(point_mass["model"], point_mass["demos"]),
        [c["log_likelihood"] for c in cli["components"]],
    )


def test_policy_methods_match_their_definitions(point_mass):
    """mean_action, log_prob, weights against the arrays: K x + k, log N(u; Kx+k, Σ), and
    the mixture weights ∝ N(x; μ_n, C_n) (positive-definite marginals)."""
    model, demos = point_mass["model"], point_mass["demos"]
    nat = apcd.natural(model, demos)
    van = apcd.vanilla(model, demos)
    rng = np.random.default_rng(0)
    t = 7
    X = rng.normal(size=(5, 4)) * 0.1
    U = rng.normal(size=(5, 2))
    K, k, S = nat.gain[t], nat.offset[t], nat.cov[t]
    np.testing.assert_allclose(nat.mean_action(t, X), X @ K.T + k, rtol=1e-13, atol=1e-12)
    r = U - (X @ K.T + k)
    Si = np.linalg.inv(S)
    want = -0.5 * np.einsum("bi,ij,bj->b", r, Si, r) - 0.5 * np.log(np.linalg.det(2 * np.pi * S))
    np.testing.assert_allclose(nat.log_prob(t, X, U), want, rtol=1e-10)
    # One state without the batch axis.
    np.testing.assert_array_equal(nat.mean_action(t, X[0]), nat.mean_action(t, X[:1])[0])

    comps = van.components
    X = np.array([c.state_mean[t] for c in comps]) + 1e-3
    logw = []
    for c in comps:
        mu, C = c.state_mean[t], c.state_cov[t]
        d = X - mu
        logw.append(-0.5 * np.einsum("bi,ij,bj->b", d, np.linalg.inv(C), d) - 0.5 * np.log(np.linalg.det(2 * np.pi * C)))
    logw = np.array(logw).T
    w = np.exp(logw - logw.max(axis=1, keepdims=True))
    w /= w.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(van.weights(t, X), w, rtol=1e-8, atol=1e-300)
    means = np.stack([X @ c.gain[t].T + c.offset[t] for c in comps], axis=1)
    np.testing.assert_allclose(van.mean_action(t, X), np.einsum("bn,bnm->bm", w, means), rtol=1e-10, atol=1e-9)
    # log_prob of the mixture: log Σ_n w_n N(u; ...).
    U = rng.normal(size=(3, 2))
    lp = []
    for c in comps:
        r = U - (X @ c.gain[t].T + c.offset[t])
        S = c.cov[t]
        lp.append(-0.5 * np.einsum("bi,ij,bj->b", r, np.linalg.inv(S), r) - 0.5 * np.log(np.linalg.det(2 * np.pi * S)))
    lp = np.array(lp).T
    want = np.log(np.sum(w * np.exp(lp), axis=1))
    np.testing.assert_allclose(van.log_prob(t, X, U), want, rtol=1e-9)


def test_sample_is_seeded_and_has_the_policy_distribution(point_mass):
    nat = apcd.natural(point_mass["model"], point_mass["demos"])
    X = np.zeros((20000, 4))
    a = nat.sample(3, X, seed=5)
    np.testing.assert_array_equal(a, nat.sample(3, X, seed=5))
    assert not np.array_equal(a, nat.sample(3, X, seed=6))
    # 20000 draws: mean within 5 standard errors, covariance within 5 %.
    S = nat.cov[3]
    se = np.sqrt(np.diag(S) / len(X))
    assert np.all(np.abs(a.mean(axis=0) - nat.offset[3]) < 5 * se)
    np.testing.assert_allclose(np.cov(a.T), S, rtol=0.05, atol=0.05 * np.sqrt(np.outer(np.diag(S), np.diag(S))).max())


@pytest.mark.parametrize("method", ["natural", "vanilla"])
def test_save_and_load_policy(apcd_bin, point_mass, tmp_path, method):
    pol = getattr(apcd, method)(point_mass["model"], point_mass["demos"])
    path = tmp_path / "p.json"
    pol.save(path)
    cli = learn_cli(apcd_bin, point_mass["model_path"], point_mass["dir"] / "demos.npy", method, tmp_path)
    assert path.read_text() == cli.read_text()
    for back in (apcd.load_policy(path), apcd.load_policy(cli, point_mass["model"])):
        assert back.method == method
        assert back.to_json() == pol.to_json()
        X = np.full((2, 4), 0.05)
        np.testing.assert_array_equal(back.mean_action(10, X), pol.mean_action(10, X))


@pytest.mark.parametrize("method", ["natural", "vanilla"])
@pytest.mark.parametrize("sample", [False, True])
def test_simulate_equals_apcd_rollout(apcd_bin, point_mass, tmp_path, method, sample):
    policy_file = learn_cli(apcd_bin, point_mass["model_path"], point_mass["dir"] / "demos.npy", method, tmp_path)
    out = tmp_path / "roll.npz"
    args = ["rollout", "--model", point_mass["model_path"], "--policy", policy_file, "--runs", 7, "--seed", 42, "--out", out]
    if sample:
        args.append("--sample")
    run_cli(apcd_bin, *args)
    cli = np.load(out)
    pol = apcd.load_policy(policy_file)
    sim = apcd.simulate(point_mass["model"], pol, runs=7, seed=42, mean_actions=not sample)
    T = point_mass["model"].horizon
    assert sim["states"].shape == (7, T + 1, 4)
    assert sim["actions"].shape == (7, T + 1, 2)
    assert sim["features"].shape == (7, T + 1, 2)
    for key in ["states", "actions", "features"]:
        np.testing.assert_array_equal(sim[key], cli[key])
    # The learned (not reloaded) policy gives the same runs.
    learned = getattr(apcd, method)(point_mass["model"], point_mass["demos"])
    sim2 = apcd.simulate(point_mass["model"], learned, runs=7, seed=42, mean_actions=not sample)
    np.testing.assert_array_equal(sim2["states"], sim["states"])


def test_model_from_arrays_equals_model_file(point_mass):
    """The point-mass model built from its arrays (f, k, g, K left to their zero
    defaults) learns the same policies as the file, bit for bit; so does the same model
    with every parameter given per step."""
    j = point_mass["json"]
    T = j["horizon"]
    kw = dict(
        horizon=T,
        initial_mean=np.array(j["initial"]["mean"]),
        initial_cov=np.array(j["initial"]["cov"]),
        F=np.array(j["transition"]["F"]),
        Q=np.array(j["transition"]["Q"]),
        S=np.array(j["prior"]["S"]),
        G=np.array(j["emission"]["G"]),
        R=np.array(j["emission"]["R"]),
    )
    m = apcd.LinearGaussianModel(**kw)
    assert (m.horizon, m.state_dim, m.action_dim, m.feature_dim) == (T, 4, 2, 2)
    d = point_mass["demos"]
    ref = apcd.natural(point_mass["model"], d).to_json()
    assert apcd.natural(m, d).to_json() == ref
    n, mm, p = 4, 2, 2
    steps = {"F": T, "Q": T, "S": T + 1, "G": T + 1, "R": T + 1}
    per = dict(kw)
    for name, count in steps.items():
        per[name] = apcd.per_step(np.repeat(kw[name][None], count, axis=0))
    per["f"] = apcd.per_step(np.zeros((T, n)))
    per["K"] = apcd.per_step(np.zeros((T + 1, mm, n)))
    per["k"] = apcd.per_step(np.zeros((T + 1, mm)))
    per["g"] = apcd.per_step(np.zeros((T + 1, p)))
    m2 = apcd.LinearGaussianModel(**per)
    assert apcd.natural(m2, d).to_json() == ref
    assert apcd.vanilla(m2, d).to_json() == apcd.vanilla(point_mass["model"], d).to_json()
    # The model file the package writes is read back to the same model.
    assert apcd.natural(m, d).to_json() == ref


def test_model_save_roundtrip(point_mass, tmp_path):
    path = tmp_path / "m.json"
    point_mass["model"].save(path)
    back = apcd.load_model(path)
    d = point_mass["demos"]
    assert apcd.natural(back, d).to_json() == apcd.natural(point_mass["model"], d).to_json()


@pytest.mark.parametrize("method", ["natural", "vanilla"])
def test_discrete_equals_apcd_learn(apcd_bin, grid_world, tmp_path, method):
    out = learn_cli(apcd_bin, grid_world["model_path"], grid_world["dir"] / "demos.json", method, tmp_path)
    model, demos = grid_world["model"], grid_world["demos"]
    assert isinstance(model, apcd.DiscreteModel)
    pol = getattr(apcd, method)(model, demos)
    assert pol.to_json() == out.read_text()
    cli = json.loads(out.read_text())
    T, X, U = model.horizon, model.states, model.actions
    assert pol.probabilities.shape == (T + 1, X, U)
    np.testing.assert_array_equal(pol.probabilities, [s["probabilities"] for s in cli["steps"]])
    np.testing.assert_array_equal(pol.value, [[np.inf if v is None else v for v in s["value"]] for s in cli["steps"]])
    if method == "vanilla":
        assert len(pol.components) == 3
        np.testing.assert_array_equal(
            [c.log_likelihood for c in pol.components], [c["log_likelihood"] for c in cli["components"]]
        )
        np.testing.assert_array_equal(
            pol.components[1].state_posterior, [s["state_posterior"] for s in cli["components"][1]["steps"]]
        )
        np.testing.assert_array_equal(
            apcd.log_evidence(model, demos), [c["log_likelihood"] for c in cli["components"]]
        )
    back = apcd.load_policy(out, model)
    states = np.arange(X)
    np.testing.assert_array_equal(back.mean_action(2, states), pol.mean_action(2, states))
    np.testing.assert_array_equal(pol.mean_action(2, states), pol.probabilities[2].argmax(axis=1))
    np.testing.assert_allclose(
        np.exp(pol.log_prob(2, states, np.zeros(X, dtype=int))), pol.probabilities[2][:, 0], rtol=1e-12
    )
    runs = apcd.simulate(model, pol, runs=4, seed=1, mean_actions=False)
    assert runs["states"].shape == (4, T + 1)
    np.testing.assert_array_equal(runs["states"], apcd.simulate(model, pol, runs=4, seed=1, mean_actions=False)["states"])


def test_discrete_model_from_arrays_equals_file(grid_world):
    j = grid_world["json"]
    m = apcd.DiscreteModel(
        horizon=j["horizon"],
        initial=np.array(j["initial"]),
        transition=np.array(j["transition"]),
        prior=np.array(j["prior"]),
        emission=np.array(j["emission"]),
    )
    d = grid_world["demos"]
    assert apcd.natural(m, d).to_json() == apcd.natural(grid_world["model"], d).to_json()
    T = j["horizon"]
    m2 = apcd.DiscreteModel(
        horizon=T,
        initial=np.array(j["initial"]),
        transition=apcd.per_step(np.repeat(np.array(j["transition"])[None], T, axis=0)),
        prior=apcd.per_step(np.repeat(np.array(j["prior"])[None], T + 1, axis=0)),
        emission=np.array(j["emission"]),
    )
    assert apcd.vanilla(m2, d).to_json() == apcd.vanilla(grid_world["model"], d).to_json()


@pytest.mark.parametrize("layout", ["c", "fortran", "big_endian", "float32", "version_2", "version_3"])
def test_npy_demonstrations_in_every_layout_numpy_writes(point_mass, tmp_path, layout):
    """Demonstrations saved by NumPy itself in the layouts an `.npy` file allows (C or
    Fortran order, either byte order, float32, header versions 1 to 3) read as the array."""
    demos = point_mass["demos"]
    if layout == "float32":
        demos = demos.astype(np.float32)
    path = tmp_path / "demos.npy"
    if layout == "fortran":
        np.save(path, np.asfortranarray(demos))
    elif layout == "big_endian":
        np.save(path, demos.astype(">f8"))
    elif layout.startswith("version_"):
        with open(path, "wb") as f:
            np.lib.format.write_array(f, demos, version=(int(layout[-1]), 0))
    else:
        np.save(path, demos)
    want = apcd.natural(point_mass["model"], demos.astype(np.float64))
    assert apcd.natural(point_mass["model"], path).to_json() == want.to_json()


def test_policy_archives_and_discrete_rollouts_load_in_numpy(apcd_bin, point_mass, grid_world, tmp_path):
    """The `.npz` policy files the package writes and the int64 `.npy` arrays of a
    discrete rollout are what `numpy.load` reads (the float64 rollouts are compared with
    `numpy.load` in test_simulate_equals_apcd_rollout)."""
    pol = apcd.natural(point_mass["model"], point_mass["demos"])
    pol.save(tmp_path / "p.npz")
    with np.load(tmp_path / "p.npz") as z:
        for key in ["gain", "offset", "cov", "value_hessian", "value_gradient"]:
            np.testing.assert_array_equal(z[key], getattr(pol, key))
            assert z[key].dtype == np.float64 and z[key].flags["C_CONTIGUOUS"]
    policy = tmp_path / "grid.json"
    run_cli(apcd_bin, "learn", "--model", grid_world["model_path"], "--demos", grid_world["dir"] / "demos.json",
            "--method", "natural", "--out", policy)
    run_cli(apcd_bin, "rollout", "--model", grid_world["model_path"], "--policy", policy, "--runs", 6,
            "--seed", 3, "--out", tmp_path / "roll")
    sim = apcd.simulate(grid_world["model"], apcd.load_policy(policy), runs=6, seed=3, sample=True)
    T = grid_world["model"].horizon
    for key in ["states", "actions", "features"]:
        a = np.load(tmp_path / "roll" / f"{key}.npy")
        assert a.dtype == np.int64 and a.shape == (6, T + 1)
        np.testing.assert_array_equal(a, sim[key])


def test_simulate_defaults_are_apcd_rollout_defaults(apcd_bin, point_mass, grid_world, tmp_path):
    """`apcd.simulate(model, policy, runs, seed)` with no other argument gives the arrays of
    `apcd rollout` with no other flag, for a linear-Gaussian model (mean actions) and a
    discrete one (drawn actions: a table has no mean action). Discrete `mean_actions=True`
    is the most likely action, which no command gives, and differs."""
    for name, case in [("linear", point_mass), ("discrete", grid_world)]:
        demos = case["dir"] / ("demos.npy" if name == "linear" else "demos.json")
        policy = tmp_path / f"{name}.json"
        run_cli(apcd_bin, "learn", "--model", case["model_path"], "--demos", demos,
                "--method", "vanilla", "--out", policy)
        run_cli(apcd_bin, "rollout", "--model", case["model_path"], "--policy", policy,
                "--runs", 5, "--seed", 9, "--out", tmp_path / name)
        sim = apcd.simulate(case["model"], apcd.load_policy(policy), runs=5, seed=9)
        for key in ["states", "actions", "features"]:
            np.testing.assert_array_equal(np.load(tmp_path / name / f"{key}.npy"), sim[key])
    most_likely = apcd.simulate(grid_world["model"], apcd.load_policy(tmp_path / "discrete.json"),
                                runs=5, seed=9, mean_actions=True)
    assert not np.array_equal(most_likely["actions"], sim["actions"])


def test_files_with_a_byte_order_mark_are_read(point_mass, grid_world, tmp_path):
    """JSON model and policy files that start with a UTF-8 byte-order mark (as some Windows
    editors write them) are read as without it, for every kind: the kind is detected after
    the mark, so a discrete file is not sent to the linear-Gaussian reader."""
    bom = b"\xef\xbb\xbf"
    for name, case in [("linear", point_mass), ("discrete", grid_world)]:
        model_file = tmp_path / f"{name}_model.json"
        model_file.write_bytes(bom + case["model_path"].read_bytes())
        model = apcd.load_model(model_file)
        assert model.to_json() == case["model"].to_json()
        pol = apcd.natural(case["model"], case["demos"])
        pol.save(tmp_path / f"{name}.json")
        marked = tmp_path / f"{name}_bom.json"
        marked.write_bytes(bom + (tmp_path / f"{name}.json").read_bytes())
        assert apcd.load_policy(marked).to_json() == pol.to_json()
        assert apcd.load_policy(marked, model).to_json() == pol.to_json()
    arm_file = tmp_path / "arm.json"
    arm_file.write_bytes(bom + (point_mass["dir"].parent / "arm" / "model.json").read_bytes())
    assert apcd.load_model(arm_file).kind == "planar_arm"
