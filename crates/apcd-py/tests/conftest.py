"""Shared fixtures: the repository's examples and the `apcd` command line (built once)."""

import json
import os
import pathlib
import subprocess

import numpy as np
import pytest

import apcd

ROOT = pathlib.Path(__file__).resolve().parents[3]
EXAMPLES = ROOT / "examples"


def _target_dir() -> pathlib.Path:
    return pathlib.Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target"))


@pytest.fixture(scope="session")
def apcd_bin() -> pathlib.Path:
    """The `apcd` binary of this checkout (cargo build --release -p apcd-cli)."""
    subprocess.run(
        ["cargo", "build", "--quiet", "--release", "-p", "apcd-cli"], cwd=ROOT, check=True
    )
    path = _target_dir() / "release" / "apcd"
    assert path.exists(), path
    return path


@pytest.fixture(scope="session")
def point_mass():
    d = EXAMPLES / "point_mass"
    return {
        "dir": d,
        "model_path": d / "model.json",
        "model": apcd.load_model(d / "model.json"),
        "demos": np.load(d / "demos.npy"),
        "json": json.loads((d / "model.json").read_text()),
    }


@pytest.fixture(scope="session")
def grid_world():
    d = EXAMPLES / "grid_world"
    seqs = json.loads((d / "demos.json").read_text())["sequences"]
    demos = np.array([[-1 if z is None else z for z in s] for s in seqs], dtype=np.int64)
    return {
        "dir": d,
        "model_path": d / "model.json",
        "model": apcd.load_model(d / "model.json"),
        "demos": demos,
        "json": json.loads((d / "model.json").read_text()),
    }


def run_cli(apcd_bin, *args, check=True):
    """Runs `apcd ARGS...`; returns the completed process (text mode)."""
    return subprocess.run(
        [str(apcd_bin), *map(str, args)], capture_output=True, text=True, check=check
    )
