"""Models and policies pickle and copy through their file bytes: `pickle`, `copy.deepcopy`
and a `ProcessPoolExecutor` give back the same class with the same arrays, bit for bit, and
the same file (`to_json`); components and teachers refuse with a TypeError that says what
to pickle instead. `DiscreteModel.save` writes the file `load_model` reads back."""

import concurrent.futures
import copy
import multiprocessing
import pickle

import numpy as np
import pytest

import apcd
from conftest import EXAMPLES

ARRAYS = ["gain", "offset", "cov", "value_hessian", "value_gradient"]


def cases():
    pm = apcd.load_model(EXAMPLES / "point_mass" / "model.json")
    demos = np.load(EXAMPLES / "point_mass" / "demos.npy")
    gw = apcd.load_model(EXAMPLES / "grid_world" / "model.json")
    gw_demos = EXAMPLES / "grid_world" / "demos.json"
    arm = apcd.load_model(EXAMPLES / "arm" / "model.json")
    arm_demos = EXAMPLES / "arm" / "demos.json"
    per_step = apcd.LinearGaussianModel(
        horizon=3, initial_mean=np.zeros(1), initial_cov=np.eye(1),
        F=apcd.per_step(np.array([[[1.0, 0.1]], [[0.9, 0.2]], [[1.1, 0.3]]])), Q=0.01 * np.eye(1),
        S=np.eye(1), G=np.array([[1.0, 0.0]]), R=apcd.per_step(np.full((4, 1, 1), 0.1 / 3)))
    pend = apcd.Pendulum(
        horizon=5, dt=0.05, length=0.9, mass=1.3, gravity=9.81, damping=0.2,
        initial_mean=np.array([0.3, 0.0]), initial_cov=1e-3 * np.eye(2),
        process_cov=1e-5 * np.eye(2), prior_S=np.eye(1), feature_cov=1e-3 * np.eye(2))
    out = {"point_mass": pm, "per_step": per_step, "grid_world": gw, "arm": arm, "pendulum": pend}
    with pytest.warns(apcd.ConvergenceWarning):
        arm_v = apcd.vanilla(arm, arm_demos, max_iterations=2)
    out.update({
        "natural": apcd.natural(pm, demos),
        "vanilla": apcd.vanilla(pm, demos),
        "discrete_natural": apcd.natural(gw, gw_demos),
        "discrete_vanilla": apcd.vanilla(gw, gw_demos),
        "arm_natural": apcd.natural(arm, arm_demos),
        "arm_vanilla": arm_v,
    })
    return out


CASES = cases()


def assert_same(a, b):
    assert type(a) is type(b)
    assert a.to_json() == b.to_json()
    for key in ARRAYS + ["state_mean", "state_cov", "log_likelihood", "nominal_state", "probabilities"]:
        if hasattr(a, key) and not callable(getattr(a, key)):
            x, y = np.asarray(getattr(a, key)), np.asarray(getattr(b, key))
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), key
    if hasattr(a, "components"):
        for ca, cb in zip(a.components, b.components):
            for key in ARRAYS + ["state_mean", "state_cov"]:
                if hasattr(ca, key):
                    assert np.asarray(getattr(ca, key)).tobytes() == np.asarray(getattr(cb, key)).tobytes()


@pytest.mark.parametrize("name", list(CASES))
def test_pickle_and_deepcopy_round_trip_bit_for_bit(name):
    obj = CASES[name]
    assert_same(obj, pickle.loads(pickle.dumps(obj)))
    assert_same(obj, copy.deepcopy(obj))
    assert_same(obj, copy.copy(obj))


def _mean_action(policy, x):
    return policy.mean_action(10, x)


def test_policies_and_models_go_to_a_process_pool():
    pol = CASES["vanilla"]
    x = np.linspace(-1, 1, 20).reshape(5, 4)
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        got = ex.submit(_mean_action, pol, x).result()
        model = ex.submit(copy.copy, CASES["grid_world"]).result()
    assert got.tobytes() == pol.mean_action(10, x).tobytes()
    assert_same(model, CASES["grid_world"])


def test_per_step_pickles():
    p = apcd.per_step(np.arange(6.0).reshape(3, 2))
    q = pickle.loads(pickle.dumps(p))
    assert type(q) is apcd.PerStep and np.array_equal(q.array, p.array)


def test_components_and_teachers_say_what_to_pickle_instead():
    with pytest.raises(TypeError, match="pickle the policy it belongs to"):
        pickle.dumps(CASES["vanilla"].components[0])
    with pytest.raises(TypeError, match="pickle the policy it belongs to"):
        copy.deepcopy(CASES["discrete_vanilla"].components[0])
    teacher = apcd.lqr(np.eye(1), np.eye(1), np.eye(1), np.eye(1), np.eye(1), np.zeros((3, 1)))
    with pytest.raises(TypeError, match="no file format"):
        pickle.dumps(teacher)


def test_discrete_model_save_round_trip(tmp_path):
    m = CASES["grid_world"]
    m.save(tmp_path / "m.json")
    assert (tmp_path / "m.json").read_text() == m.to_json()
    assert_same(apcd.load_model(tmp_path / "m.json"), m)
