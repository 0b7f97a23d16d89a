"""The paper's sweep: in process, on a ProcessPoolExecutor and on a local Dask cluster the
rows are bit-for-bit identical, and identical to `apcd.experiment.reproduce(auto=False)`
(the sweep of `apcd reproduce --no-auto`) and to the command's results.json; with its
evidence-tuned rows, `reproduce` equals the command's results.json without --no-auto."""

import json
import pickle
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import pytest

import apcd
from apcd import experiment
from conftest import run_cli

GRID = {"sigma2": [1e2, 1e4], "n": [1, 3], "subsets": 2, "seed": 3}


@pytest.fixture(scope="module")
def in_process():
    return experiment.sweep(GRID)


def test_tasks_are_small_and_picklable():
    tasks = experiment.tasks(GRID)
    assert len(tasks) == 2 * 2 * 2 * 2
    assert all(len(pickle.dumps(t)) < 1000 for t in tasks)
    assert [t["method"] for t in tasks[:8]] == ["natural"] * 8


def test_in_process_equals_reproduce_and_the_command(in_process, apcd_bin, tmp_path):
    rows = experiment.reproduce(sigma2=GRID["sigma2"], n=GRID["n"], max_subsets=2, seed=3, auto=False)
    assert in_process == list(rows)
    assert set(rows.teacher) == {"mean_cost", "certainty_equivalent"}
    # The task sweep has the fixed-σ² rows only: the command's evidence-tuned
    # ("sigma2": "auto") rows are left out here with --no-auto.
    run_cli(apcd_bin, "reproduce", "--seed", 3, "--sigma2", "1e2,1e4", "--n", "1,3", "--max-subsets", 2,
            "--no-auto", "--out", tmp_path)
    cli = json.loads((tmp_path / "results.json").read_text())
    assert cli["rows"] == in_process
    assert cli["teacher"] == rows.teacher
    # The quick sweep of the command, through the same entry point.
    assert experiment.reproduce(quick=True, seed=3, n=[1], sigma2=[1e2], auto=False) == [
        r for r in experiment.sweep({"sigma2": [1e2], "n": [1], "subsets": 4, "seed": 3})
    ]


def test_reproduce_has_the_evidence_tuned_rows_of_the_command(in_process, apcd_bin, tmp_path):
    # By default, as the command without --no-auto: every row of its results.json,
    # the fixed-σ² ones (those of the task sweep) and per method and N one "auto" row.
    rows = experiment.reproduce(sigma2=GRID["sigma2"], n=GRID["n"], max_subsets=2, seed=3)
    run_cli(apcd_bin, "reproduce", "--seed", 3, "--sigma2", "1e2,1e4", "--n", "1,3", "--max-subsets", 2,
            "--out", tmp_path)
    cli = json.loads((tmp_path / "results.json").read_text())
    assert list(rows) == cli["rows"]
    assert rows.teacher == cli["teacher"]
    auto = [r for r in rows if r["sigma2"] == "auto"]
    assert [(r["method"], r["n"]) for r in auto] == [(m, k) for m in ("natural", "vanilla") for k in (1, 3)]
    for r in auto:
        tuned = r["sigma2_tuned"]
        assert len(tuned) == r["subsets"] == 2 and all(s > 0 for s in tuned)
        geomean = (tuned[0] * tuned[1]) ** 0.5
        assert abs(r["sigma2_tuned_geomean"] - geomean) <= 1e-12 * geomean
    assert [r for r in rows if r["sigma2"] != "auto"] == in_process


def test_one_thread_equals_many(in_process):
    assert experiment.sweep(GRID, threads=1) == in_process
    with ThreadPoolExecutor(max_workers=3) as ex:
        assert experiment.sweep(GRID, executor=ex) == in_process


def test_process_pool_equals_in_process(in_process):
    with ProcessPoolExecutor(max_workers=2) as ex:
        assert experiment.sweep(GRID, executor=ex) == in_process


def test_dask_cluster_equals_in_process(in_process):
    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            assert experiment.sweep(GRID, executor=client.get_executor()) == in_process


def test_grid_errors():
    for grid in (
        {"sigma2": [1e2], "n": [0]},
        {"sigma2": [1e2], "n": [51]},
        {"sigma2": [-1.0], "n": [1]},
        {"sigma2": [1e2], "n": [1], "method": ["other"]},
        {"sigma2": [1e2], "n": [1], "subsets": 0},
        {"sigma2": [1e2]},
        {"sigma2": [1e2], "n": [1], "typo": 1},
    ):
        with pytest.raises(ValueError):
            experiment.tasks(grid)


def test_sweep_and_reproduce_share_one_validation(apcd_bin, tmp_path):
    """`experiment.sweep` refuses what `apcd reproduce` refuses, with the command's words:
    repeated σ², a fractional N (it was truncated to 1), 10**9 experiments (they aborted the
    interpreter), thread counts far beyond the cores."""
    def cli_error(*args):
        r = run_cli(apcd_bin, "reproduce", *args, "--out", tmp_path / "x", check=False)
        assert r.returncode != 0
        return r.stderr.strip()

    with pytest.raises(ValueError, match="is listed twice") as e:
        experiment.sweep({"sigma2": [1e2, 1e2], "n": [1]})
    assert "apcd: error: " + str(e.value).removeprefix("sweep: ") == cli_error("--sigma2", "1e2,1e2", "--n", "1")
    with pytest.raises(ValueError, match=r"sweep: n = 1.7 is not a whole number"):
        experiment.sweep({"sigma2": [1e2], "n": [1.7]})
    with pytest.raises(ValueError, match="sweep: n = -1 is negative"):
        experiment.tasks({"sigma2": [1e2], "n": [-1]})
    with pytest.raises(ValueError, match="1000000000 experiments would need about"):
        experiment.sweep({"sigma2": [1e2], "n": [1], "experiments": 10**9})
    assert "1000000000 experiments would need about" in cli_error("--experiments", "1000000000", "--n", "1")
    with pytest.raises(ValueError, match="at most .* worker threads"):
        experiment.sweep({"sigma2": [1e2], "n": [1], "subsets": 1}, threads=5000)
    with pytest.raises(ValueError, match="at most .* worker threads"):
        experiment.reproduce(quick=True, threads=5000)
