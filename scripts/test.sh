#!/usr/bin/env bash
# The test command of the README: the Rust workspace's tests and the Python package's
# pytest suite, on a fresh clone or an existing checkout.
#
#   1. a virtual environment in .venv (created if missing) with the Python test
#      dependencies and the package `apcd` built from crates/apcd-py;
#   2. cargo test --workspace --release;
#   3. pytest crates/apcd-py/tests.
#
# Everything is built in the release profile — the extension, the tests and the README's
# `cargo run --release` — so a fresh clone compiles the dependencies once.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
VENV=.venv

if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
fi
# The test dependencies (quick when they are already there, so an older venv gets new ones):
# pin is Pinocchio, the reference kinematics of the serial-arm tests; pybullet the physics
# engine the Panda example executes its policies in; similaritymeasures and dtaidistance the
# reference path metrics; gmr the GMR baseline of benchmarks/real_data.py; pytransform3d
# what movement-primitives' DMPs import.
"$VENV/bin/python" -m pip install --quiet "maturin==1.16.*" pytest numpy scipy matplotlib \
    "dask[distributed]" movement-primitives pykalman pin "pybullet==3.2.7" \
    similaritymeasures dtaidistance gmr pytransform3d
export PATH="$PWD/$VENV/bin:$PATH"
# The package, rebuilt from this checkout (fast when cargo's artifacts are current).
"$VENV/bin/python" -m pip install --quiet --no-build-isolation --no-deps --force-reinstall ./crates/apcd-py

# --- Rust tests (the workspace; keep this one line) ---
cargo test --workspace --release

# --- Python tests ---
"$VENV/bin/python" -m pytest -q crates/apcd-py/tests benchmarks/test_real_data.py \
    benchmarks/test_promp_em.py benchmarks/test_baselines.py
