"""The paper's experiment (docs/derivation.md §5) from Python.

A force-controlled planar unit mass tracks a reference path under a risk-sensitive LQER
teacher; the teacher's noisy position measurements are the demonstrations; the V-APCD and
the N-APCD learn the controller back and are scored by their mean action on the teacher's
own cost, on the same 100 experiments (common random numbers).

- ``reproduce(...)``: the sweep of ``apcd reproduce`` (Rust threads), returning the rows
  of ``results.json`` (``Results``, a list of dicts with a ``teacher`` attribute).
- ``sweep(grid, executor=None)``: any grid of (method, sigma2, N, subsets); in process by
  default, or one small picklable task per learned policy submitted to any
  ``concurrent.futures.Executor`` (``ProcessPoolExecutor``, Dask's
  ``client.get_executor()``, Ray's executor). The rows are bit-for-bit the same whatever
  runs the tasks: every task rebuilds the deterministic set-up of the seed and scores its
  policy with the same Rust code.
"""

from __future__ import annotations

import numbers
from concurrent.futures import Executor
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

from . import _apcd

__all__ = ["Results", "reproduce", "sweep", "tasks", "run_task", "rows"]

#: The grid of the full sweep (``apcd reproduce``).
FULL_GRID: Dict[str, Any] = {
    "method": ["natural", "vanilla"],
    "sigma2": [10.0**e for e in range(7)],
    "n": [1, 2, 3, 5, 10, 20, 50],
    "subsets": None,
    "seed": 1,
    "experiments": 100,
}


class Results(list):
    """The rows of ``results.json`` (a list of dicts: method, sigma2, n, subsets,
    ratio_mean, ratio_std, ratio_min, ratio_max, ce_ratio_mean; an evidence-tuned row has
    sigma2 "auto", sigma2_tuned and sigma2_tuned_geomean), with the teacher's summary as
    ``teacher`` (mean_cost, certainty_equivalent)."""

    teacher: Dict[str, float]

    def __init__(self, rows: Sequence[Dict[str, Any]], teacher: Dict[str, float]):
        super().__init__(rows)
        self.teacher = teacher


def reproduce(
    quick: bool = False,
    seed: int = 1,
    sigma2: Optional[Sequence[float]] = None,
    n: Optional[Sequence[int]] = None,
    max_subsets: Optional[int] = None,
    experiments: Optional[int] = None,
    threads: Optional[int] = None,
    auto: bool = True,
) -> Results:
    """The paper's experiment as ``apcd reproduce`` runs it (without writing files).

    ``quick``: sigma2 in {1e2, 1e4}, N in {1, 3, 10}, at most 4 subsets; otherwise the
    full sweep (sigma2 = 1e0..1e6, N = 1, 2, 3, 5, 10, 20, 50, the subset rule of §5).
    ``sigma2``, ``n``, ``max_subsets``, ``experiments`` override the set-up as the
    command's options do. Returns the rows of ``results.json``: per (method, sigma2, N)
    the mean over subsets of mean_J(student)/mean_J(teacher), its spread, and the
    certainty-equivalent ratio. With ``auto`` (the default, as for the command) each
    method and N also gets the evidence-tuned row: ``"sigma2": "auto"``, the sigma2 tuned
    on each subset's demonstrations in ``sigma2_tuned`` and their geometric mean in
    ``sigma2_tuned_geomean``; ``auto=False`` is the command's ``--no-auto``.
    """
    teacher, rows = _apcd._reproduce(
        quick=quick,
        seed=seed,
        sigma2=None if sigma2 is None else [float(s) for s in sigma2],
        n=None if n is None else [int(k) for k in n],
        max_subsets=max_subsets,
        experiments=experiments,
        threads=threads,
        auto=bool(auto),
    )
    return Results(rows, teacher)


def _grid(grid: Mapping[str, Any]) -> Tuple[List[str], List[float], List[int], Optional[int], int, int]:
    allowed = {"method", "sigma2", "n", "subsets", "seed", "experiments"}
    unknown = set(grid) - allowed
    if unknown:
        raise ValueError(f"sweep: unknown grid keys {sorted(unknown)} (allowed: {sorted(allowed)})")
    if "sigma2" not in grid or "n" not in grid:
        raise ValueError("sweep: the grid needs 'sigma2' and 'n'")

    def listed(v: Any) -> List[Any]:
        return [v] if isinstance(v, (str, int, float)) else list(v)

    methods = [str(m) for m in listed(grid.get("method", ["natural", "vanilla"]))]
    sigma2 = [float(s) for s in listed(grid["sigma2"])]
    ns = [_count("n", k) for k in listed(grid["n"])]
    subsets = grid.get("subsets")
    return (
        methods,
        sigma2,
        ns,
        None if subsets is None else _count("subsets", subsets),
        _count("seed", grid.get("seed", 1)),
        _count("experiments", grid.get("experiments", 100)),
    )


def _count(name: str, value: Any) -> int:
    """A non-negative whole number, as the command line reads one: ``1.7`` (or ``True``) is
    refused, not truncated; the ranges are checked by the sweep's own validation."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"sweep: {name} = {value!r} is not a whole number")
    if value < 0:
        raise ValueError(f"sweep: {name} = {value} is negative")
    return int(value)


def tasks(grid: Mapping[str, Any]) -> List[Dict[str, Any]]:
    """The tasks of a grid, one per learned policy, in the order of the rows: small dicts
    {method, sigma2, n, subset, demos, seed, experiments} (picklable)."""
    return _apcd._sweep_tasks(*_grid(grid))


def run_task(task: Mapping[str, Any]) -> Tuple[float, float]:
    """Scores one task: (mean_J(student)/mean_J(teacher), CE(student)/CE(teacher)).

    A module-level function, so executors pickle it by reference; the first task of a
    seed in a process builds the set-up (teacher, noise, demonstrations) and caches it.
    """
    return _apcd._run_task(dict(task))


def rows(task_list: Sequence[Mapping[str, Any]], results: Sequence[Tuple[float, float]]) -> List[Dict[str, Any]]:
    """The rows (as in ``results.json``) from the tasks and their results, in task order."""
    return _apcd._sweep_rows([dict(t) for t in task_list], [tuple(map(float, r)) for r in results])


def sweep(grid: Mapping[str, Any], executor: Optional[Executor] = None, threads: Optional[int] = None) -> List[Dict[str, Any]]:
    """Runs a sweep over a grid of configurations and returns its rows.

    ``grid``: a mapping with ``sigma2`` (list of prior variances), ``n`` (list of numbers
    of demonstrations) and optionally ``method`` (default ["natural", "vanilla"]),
    ``subsets`` (at most this many subsets per N; default: the rule's P), ``seed``
    (default 1) and ``experiments`` (default 100; the first half provide demonstrations).

    ``executor=None`` runs every task in this process on Rust threads (``threads``, default
    one per core). Otherwise each task is submitted with ``executor.map(run_task, tasks)``
    to any ``concurrent.futures.Executor`` (``ProcessPoolExecutor``, a Dask cluster's
    ``client.get_executor()``, Ray's); the rows are identical either way, and identical
    to ``reproduce(..., auto=False)`` for the same configuration (the evidence-tuned rows
    tune sigma2 per subset, which is not one task of this grid).
    """
    task_list = tasks(grid)
    if executor is None:
        results = _apcd._run_tasks(task_list, threads)
    else:
        results = list(executor.map(run_task, task_list))
    return rows(task_list, results)
