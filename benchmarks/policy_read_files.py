"""The files of BENCHMARKS.md "Reading a policy": the point-mass model of
examples/point_mass with horizon T, and N circle demonstrations observed every 100 steps.

    python benchmarks/policy_read_files.py T N DIR   # writes DIR/model.json, DIR/demos.npy
"""
import json
import pathlib
import sys

import numpy as np

T, N, out = int(sys.argv[1]), int(sys.argv[2]), pathlib.Path(sys.argv[3])
root = pathlib.Path(__file__).resolve().parent.parent
m = json.loads((root / "examples/point_mass/model.json").read_text())
m["horizon"] = T
m.pop("description", None)
out.mkdir(parents=True, exist_ok=True)
(out / "model.json").write_text(json.dumps(m))
d = np.full((N, T + 1, 2), np.nan)
t = np.arange(T + 1)
obs = t % 100 == 0
for k in range(N):
    d[k, obs, 0] = np.cos(2 * np.pi * t[obs] / (T + 1)) * (1 + 0.1 * k)
    d[k, obs, 1] = np.sin(2 * np.pi * t[obs] / (T + 1)) * (1 + 0.1 * k)
np.save(out / "demos.npy", d)
