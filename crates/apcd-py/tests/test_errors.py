"""Every class of bad input raises a Python exception (never a crash, never a NaN):
apcd.ModelError (a ValueError) with `field`, `step` and the command line's one-line
message, or TypeError for arrays that are not real numbers."""

import copy
import json

import numpy as np
import pytest

import apcd
from conftest import run_cli


def kw_of(j):
    return dict(
        horizon=j["horizon"],
        initial_mean=np.array(j["initial"]["mean"]),
        initial_cov=np.array(j["initial"]["cov"]),
        F=np.array(j["transition"]["F"]),
        Q=np.array(j["transition"]["Q"]),
        S=np.array(j["prior"]["S"]),
        G=np.array(j["emission"]["G"]),
        R=np.array(j["emission"]["R"]),
    )


def test_model_error_is_a_value_error():
    assert issubclass(apcd.ModelError, ValueError)


def cli_error(apcd_bin, model_path, demos_path):
    r = run_cli(apcd_bin, "learn", "--model", model_path, "--demos", demos_path, "--method", "natural", check=False)
    assert r.returncode == 1
    line = r.stderr.strip()
    assert line.startswith("apcd: error: ") and "\n" not in line
    return line[len("apcd: error: "):]


@pytest.mark.parametrize(
    "edit, field, step",
    [
        (lambda j: j["emission"].__setitem__("R", {"per_step": [j["emission"]["R"]] * 3 + [[[1.0, 0.0], [0.0, -1.0]]] + [j["emission"]["R"]] * 47}), "emission.R", 3),
        (lambda j: j["transition"].__setitem__("F", {"per_step": [j["transition"]["F"]] * 49}), "transition.F", None),
        (lambda j: j["prior"].__setitem__("S", [[1.0, 2.0], [0.0, 1.0]]), "prior.S", None),
        (lambda j: j.__delitem__("horizon"), "horizon", None),
    ],
)
def test_model_file_errors_match_the_command_line(apcd_bin, point_mass, tmp_path, edit, field, step):
    j = copy.deepcopy(point_mass["json"])
    edit(j)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(j))
    with pytest.raises(apcd.ModelError) as e:
        apcd.load_model(path)
    assert str(e.value) == cli_error(apcd_bin, path, point_mass["dir"] / "demos.npy")
    assert e.value.field == field
    assert e.value.step == step


def test_array_model_errors_name_field_and_step(apcd_bin, point_mass, tmp_path):
    j = point_mass["json"]
    T = j["horizon"]
    kw = kw_of(j)
    # A non-positive-definite R at step 4, the same message as the file (without its name).
    R = np.repeat(kw["R"][None], T + 1, axis=0)
    R[4] = [[1.0, 0.0], [0.0, -2.0]]
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "R": apcd.per_step(R)})
    assert (e.value.field, e.value.step) == ("emission.R", 4)
    jj = copy.deepcopy(j)
    jj["emission"]["R"] = {"per_step": R.tolist()}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(jj))
    assert cli_error(apcd_bin, path, point_mass["dir"] / "demos.npy") == f"{path}: {e.value}"

    Q = kw["Q"].copy()
    Q[0, 0] = np.nan
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "Q": Q})
    assert (e.value.field, e.value.step) == ("transition.Q", None)
    assert "non-finite" in str(e.value)

    F = np.repeat(kw["F"][None], T, axis=0)
    F[7, 0, 0] = np.inf
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "F": apcd.per_step(F)})
    assert (e.value.field, e.value.step) == ("transition.F", 7)

    # Wrong number of per-step entries, wrong shapes, wrong number of dimensions.
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "F": apcd.per_step(F[:-1])})
    assert e.value.field == "transition.F"
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "G": kw["G"][:, :5]})
    assert e.value.field == "emission.G"
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "F": kw["F"].ravel()})
    assert e.value.field == "transition.F"
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "F": apcd.per_step(kw["F"])})
    assert e.value.field == "transition.F"
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "initial_cov": -np.eye(4)})
    assert e.value.field == "initial.cov"
    with pytest.raises(apcd.ModelError) as e:
        apcd.LinearGaussianModel(**{**kw, "S": np.zeros((0, 0)), "F": kw["F"][:, :4], "G": kw["G"][:, :4]})
    assert e.value.field == "action_dim"


def test_dtypes_and_layouts(point_mass):
    kw = kw_of(point_mass["json"])
    d = point_mass["demos"]
    ref = apcd.natural(apcd.LinearGaussianModel(**kw), d).to_json()
    # Complex, string, boolean and ragged inputs are rejected with a TypeError.
    for bad in (kw["Q"].astype(complex), np.array([["a"] * 4] * 4), np.eye(4, dtype=bool), [[1.0, 2.0], [3.0]]):
        with pytest.raises(TypeError, match="transition.Q"):
            apcd.LinearGaussianModel(**{**kw, "Q": bad})
    # Fortran order, strided views, float32, integer arrays and nested lists are copied.
    F_strided = np.zeros((4, 12))
    F_strided[:, ::2] = kw["F"]
    m = apcd.LinearGaussianModel(
        **{
            **kw,
            "F": F_strided[:, ::2],
            "Q": np.asfortranarray(kw["Q"]),
            "R": kw["R"].tolist(),
            "initial_mean": np.zeros(4, dtype=np.int32),
        }
    )
    assert apcd.natural(m, d).to_json() == ref
    # Non-contiguous and float32 demonstrations.
    wide = np.zeros((3, 51, 4))
    wide[:, :, ::2] = d
    assert apcd.natural(m, wide[:, :, ::2]).to_json() == ref
    d32 = d.astype(np.float32)
    assert apcd.natural(m, d32).to_json() == apcd.natural(m, d32.astype(np.float64)).to_json()
    with pytest.raises(TypeError, match="demonstrations"):
        apcd.natural(m, d.astype(complex))
    with pytest.raises(TypeError, match="model"):
        apcd.natural("model.json", d)


def test_demonstration_errors(point_mass):
    m, d = point_mass["model"], point_mass["demos"]
    cases = [
        (d[:, :10], "demonstrations", None),
        (d[:, :, :1], "demonstrations", None),
        (d[0], "demonstrations", None),
        (np.zeros((0, 51, 2)), "demonstrations", None),
    ]
    for demos, field, step in cases:
        for f in (apcd.natural, apcd.vanilla, apcd.log_evidence):
            with pytest.raises(apcd.ModelError) as e:
                f(m, demos)
            assert (e.value.field, e.value.step) == (field, step)
    bad = d.copy()
    bad[2, 17, 1] = np.inf
    with pytest.raises(apcd.ModelError) as e:
        apcd.natural(m, bad)
    assert (e.value.field, e.value.step, e.value.sequence) == ("demonstrations", 17, 2)
    assert str(e.value) == "demonstrations: sequence 2 at step 17, feature 1: not a finite number"
    with pytest.raises(apcd.ModelError):
        apcd.natural(m, point_mass["dir"] / "model.json")


def test_policy_call_errors(point_mass, tmp_path):
    m, d = point_mass["model"], point_mass["demos"]
    for pol in (apcd.natural(m, d), apcd.vanilla(m, d), apcd.vanilla(m, d).components[0]):
        with pytest.raises(apcd.ModelError) as e:
            pol.mean_action(51, np.zeros((1, 4)))
        assert e.value.field == "t"
        with pytest.raises(apcd.ModelError) as e:
            pol.mean_action(0, np.zeros((2, 3)))
        assert e.value.field == "X"
        with pytest.raises(apcd.ModelError) as e:
            pol.log_prob(0, np.zeros((2, 4)), np.zeros((3, 2)))
        assert e.value.field == "U"
        with pytest.raises(TypeError):
            pol.mean_action(0, np.zeros((2, 4), dtype=complex))
        with pytest.raises(OverflowError):
            pol.mean_action(-1, np.zeros((2, 4)))
    # A policy for another model.
    short = apcd.LinearGaussianModel(**{**kw_of(point_mass["json"]), "horizon": 10})
    pol = apcd.natural(short, d[:, :11])
    with pytest.raises(apcd.ModelError):
        apcd.simulate(m, pol, runs=2, seed=0)
    path = tmp_path / "p.json"
    pol.save(path)
    with pytest.raises(apcd.ModelError) as e:
        apcd.load_policy(path, m)
    assert e.value.field == "horizon"
    with pytest.raises(apcd.ModelError):
        apcd.simulate(m, apcd.natural(m, d), runs=0, seed=0)
    with pytest.raises(TypeError):
        apcd.simulate(m, "policy", runs=1, seed=0)
    broken = tmp_path / "broken.json"
    broken.write_text("{")
    with pytest.raises(apcd.ModelError):
        apcd.load_policy(broken)
    with pytest.raises(apcd.ModelError):
        apcd.load_policy(tmp_path / "missing.json")


def test_neurotic_breakdown_names_the_step():
    A = np.eye(2)
    B = np.array([[0.0], [1.0]])
    with pytest.raises(apcd.ModelError) as e:
        apcd.lqer(A, B, np.eye(2), 100 * np.eye(2), np.eye(1), np.zeros((21, 2)), 10.0)
    assert e.value.field == "risk"
    assert e.value.step is not None


def test_discrete_errors(grid_world):
    j = grid_world["json"]
    kw = dict(
        horizon=j["horizon"],
        initial=np.array(j["initial"]),
        transition=np.array(j["transition"]),
        prior=np.array(j["prior"]),
        emission=np.array(j["emission"]),
    )
    prior = kw["prior"].copy()
    prior[3, 0] += 0.5
    with pytest.raises(apcd.ModelError) as e:
        apcd.DiscreteModel(**{**kw, "prior": prior})
    assert e.value.field == "prior"
    with pytest.raises(apcd.ModelError) as e:
        apcd.DiscreteModel(**{**kw, "transition": kw["transition"][:, :, :3]})
    assert e.value.field == "transition"
    m, d = grid_world["model"], grid_world["demos"]
    bad = d.copy()
    bad[1, 4] = 9
    with pytest.raises(apcd.ModelError) as e:
        apcd.natural(m, bad)
    assert e.value.field.startswith("demonstrations")
    bad[1, 4] = -3
    with pytest.raises(apcd.ModelError) as e:
        apcd.vanilla(m, bad)
    assert (e.value.field, e.value.step, e.value.sequence) == ("demonstrations", 4, 1)
    with pytest.raises(TypeError):
        apcd.natural(m, d.astype(float))
    pol = apcd.natural(m, d)
    with pytest.raises(apcd.ModelError):
        pol.mean_action(0, np.array([20]))


def test_discrete_symbols_out_of_range_are_errors(grid_world):
    """An action outside 0..U (or a negative one) is an error naming it, not a log
    probability of -inf; a uint64 entry beyond int64 is named as the unsigned number it
    is, not wrapped to a negative one."""
    pol = apcd.natural(grid_world["model"], grid_world["demos"])
    U = grid_world["model"].actions
    with pytest.raises(apcd.ModelError, match=f"U: action {U} is not in 0..{U}") as e:
        pol.log_prob(0, [0], [U])
    assert e.value.field == "U"
    with pytest.raises(apcd.ModelError, match=f"U: action -1 is not in 0..{U}"):
        pol.log_prob(0, [0], [-1])
    assert np.isfinite(pol.log_prob(0, [0], [U - 1])).all()
    big = np.array([2**63 + 5], dtype=np.uint64)
    with pytest.raises(apcd.ModelError, match="X: 9223372036854775813 is larger than any symbol"):
        pol.mean_action(0, big)
    with pytest.raises(apcd.ModelError, match="demonstrations: 9223372036854775813 is larger"):
        apcd.natural(grid_world["model"], np.full((1, grid_world["model"].horizon + 1), 2**63 + 5, dtype=np.uint64))


def test_policy_file_of_another_kind_says_so(point_mass, grid_world, tmp_path):
    """A discrete policy file with a linear-Gaussian model and the reverse: one line naming
    both kinds, not a schema error about fields the user never wrote ("unknown field
    `kind`") nor "expected apcd.LinearGaussianModel ... found LinearGaussianModel"."""
    apcd.natural(point_mass["model"], point_mass["demos"]).save(tmp_path / "linear.json")
    apcd.natural(grid_world["model"], grid_world["demos"]).save(tmp_path / "discrete.json")
    arm = apcd.load_model(point_mass["dir"].parent / "arm" / "model.json")
    with pytest.raises(apcd.ModelError, match="a discrete policy file; the model is linear-Gaussian") as e:
        apcd.load_policy(tmp_path / "discrete.json", point_mass["model"])
    assert e.value.field == "model"
    with pytest.raises(apcd.ModelError, match="a discrete policy file; the model is planar_arm"):
        apcd.load_policy(tmp_path / "discrete.json", arm)
    with pytest.raises(apcd.ModelError, match="a linear-Gaussian policy file; the model is discrete"):
        apcd.load_policy(tmp_path / "linear.json", grid_world["model"])
    with pytest.raises(TypeError, match="expected apcd.LinearGaussianModel.*found str"):
        apcd.load_policy(tmp_path / "linear.json", "model.json")


def test_huge_run_counts_are_errors_before_any_allocation(point_mass, grid_world):
    """`simulate` with more runs than the limit of results held in memory (that of the
    command line, apcd_formats::limits) raises ModelError naming `runs` and the sizes (it
    aborted the interpreter, or raised PanicException for a discrete model); a count beyond
    the machine word is Python's OverflowError."""
    pol = apcd.natural(point_mass["model"], point_mass["demos"])
    with pytest.raises(apcd.ModelError, match=r"runs 1000000000000: runs of 8568 bytes each would need .* GiB of memory; at most \d+ fit in 8 GiB") as e:
        apcd.simulate(point_mass["model"], pol, runs=10**12)
    assert e.value.field == "runs"
    dpol = apcd.natural(grid_world["model"], grid_world["demos"])
    with pytest.raises(apcd.ModelError, match="runs 4611686018427387904: runs of"):
        apcd.simulate(grid_world["model"], dpol, runs=2**62)
    with pytest.raises(OverflowError):
        apcd.simulate(point_mass["model"], pol, runs=2**64)
    assert apcd.simulate(point_mass["model"], pol, runs=3)["states"].shape[0] == 3


@pytest.mark.parametrize("n, m", [(10**6, 2), (4, 10**6), (2**40, 2**40)])
def test_a_policy_file_declaring_huge_sizes_is_an_error_not_an_abort(point_mass, tmp_path, n, m):
    """load_policy without a model builds a model of the file's own sizes: huge declared
    sizes are refused before anything is allocated (it aborted the interpreter with a
    failed allocation of 8 TB). Run in a child interpreter, so that an abort fails this test
    instead of ending pytest."""
    import subprocess
    import sys

    text = json.loads(apcd.natural(point_mass["model"], point_mass["demos"]).to_json())
    text["state_dim"], text["action_dim"] = n, m
    path = tmp_path / "huge.json"
    path.write_text(json.dumps(text))
    code = (
        "import apcd, sys\n"
        "try:\n"
        f"    apcd.load_policy({str(path)!r})\n"
        "except apcd.ModelError as e:\n"
        "    print(e)\n"
        "    sys.exit(0)\n"
        "sys.exit(3)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    assert f"state_dim = {n} with action_dim = {m}" in out.stdout, out.stdout
    assert "GiB are read into memory" in out.stdout
