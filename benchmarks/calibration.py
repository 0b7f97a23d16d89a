#!/usr/bin/env python3
"""Calibrated N-APCD and V-APCD on real demonstrations (issue 24 part 1): held-out
log-likelihood per step, coverage of the 1-sigma / 2-sigma predictive ellipses and path
RMSE, before and after `apcd tune --calibrate`, against ProMP, leave-one-out.

    python3 benchmarks/calibration.py --choose            # which noise scalar (allowed sets)
    python3 benchmarks/calibration.py [--methods natural,vanilla] [--sets dev|check|all]
                                      [--out docs/calibration_results.json]

It reuses the loaders, the point-mass student, the noise-free closed loop and the ProMP
baseline of benchmarks/real_data.py (same splits, same student, same ProMP with its
observation noise chosen by inner leave-one-out). Per held-out demonstration:

  uncalibrated  sigma2 by `apcd tune --params sigma2` on the training demonstrations (as
                real_data.py), `apcd learn`;
  calibrated    `apcd tune --calibrate --method M` on the training demonstrations only
                (sigma2 by the evidence, then cov_scale by their inner leave-one-out
                likelihood), the policy file written by it (with "cov_scale");
  heldout-both  (natural only, for comparison) sigma2 and cov_scale both by the inner
                held-out likelihood (`--objective heldout --params sigma2,cov_scale`);

each scored by `apcd evaluate` on the held-out demonstration (exact for natural; the
particle filter, 500 particles x 4 replicas, for vanilla; the calibration's inner
objective of vanilla uses 200 x 2), and its path RMSE from (first position, 0) as in
real_data.py (a). ProMP: its own trajectory density (per step) and the share of the
held-out points inside the 1/2-sigma ellipses of its per-step marginal (2x2 block of the
trajectory covariance plus the observation noise); its RMSE is the LQR-tracked mean.

The allowed sets (letters h, e, l, o; LASA Angle, CShape, GShape, JShape, Sine, Worm,
Multi_Models_1) chose the calibration; the checking sets below were fixed before any
checking run and are scored with the same settings.
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_data as rd  # noqa: E402

ROOT = rd.ROOT
DEV = rd.LETTERS + rd.LASA_DEV
# Fixed before the checking runs: every other LASA shape for N-APCD; for V-APCD (the
# particle filter makes it slow) the three other multi-modal shapes and three single-mode
# ones.
CHECK = ["BendedLine", "DoubleBendedLine", "JShape_2", "Khamesh", "LShape", "Leaf_1",
         "Leaf_2", "Line", "Multi_Models_2", "Multi_Models_3", "Multi_Models_4", "NShape",
         "PShape", "RShape", "Saeghe", "Sharpc", "Snake", "Spoon", "Sshape", "Trapezoid",
         "WShape", "Zshape", "heee"]
CHECK_VANILLA = ["Multi_Models_2", "Multi_Models_3", "Multi_Models_4", "BendedLine",
                 "Leaf_1", "Snake"]
INNER_PARTICLES = ["--particles", "200", "--replicas", "2"]


class Runner(rd.Apcd):
    """real_data.py's command runner plus the calibration commands."""

    def write_model(self, model):
        mp = self.path("model", ".json")
        mp.write_text(json.dumps(model))
        return mp

    def calibrate(self, model_path, demos, method, extra=()):
        out, pol, rep = (self.path("cal", ".json"), self.path("calpol", ".json"),
                         self.path("calrep", ".json"))
        inner = INNER_PARTICLES if method == "vanilla" else []
        self.run("tune", "--model", model_path, "--demos", demos, "--method", method,
                 *(extra or ["--calibrate"]), "--out", out, "--policy-out", pol,
                 "--report", rep, *inner)
        return out, pol, json.loads(rep.read_text())


def promp_scores(promp, pm, test):
    """ProMP's log-likelihood per step and coverage of the held-out demonstration."""
    steps = test.shape[0]
    ll = promp.log_density(pm, test, promp.noise) / steps
    mean = pm.mean_trajectory(promp.T)
    cov = pm.cov_trajectory(promp.T)
    inside = np.zeros(2)
    for t in range(steps):
        idx = [t, steps + t]
        c = cov[np.ix_(idx, idx)] + promp.noise * np.eye(2)
        d = test[t] - mean[t]
        d2 = d @ np.linalg.solve(c, d)
        inside += [d2 <= 1.0, d2 <= 4.0]
    return ll, inside / steps


def split(apcd, y, i, ext, methods):
    horizon = y.shape[1] - 1
    test = y[i]
    train = np.delete(y, i, axis=0)
    x0 = np.concatenate([test[0], [0.0, 0.0]])
    demos = apcd.save_demos(train)
    test_path = apcd.save_demos(test[None])
    model = apcd.write_model(rd.student_model(train, ext))
    tuned, _ = apcd.tune(rd.student_model(train, ext), demos)
    out = {}

    def score(model_path, pol_path, rep=None):
        ev = apcd.evaluate(model_path, pol_path, test_path)
        path_rmse = rd.rmse(rd.closed_loop(rd.read_policy(pol_path), x0, horizon), test)
        row = {"ll": ev["mean_log_likelihood_per_step"], "rmse": path_rmse,
               "cov1": ev["coverage_1sigma"], "cov2": ev["coverage_2sigma"]}
        if rep is not None:
            row["cov_scale"] = rep["cov_scale"]
            row["sigma2"] = rep["params"].get("sigma2")
        return row

    for method in methods:
        out[f"{method}/uncalibrated"] = score(tuned, apcd.learn(tuned, demos, method))
        cal, pol, rep = apcd.calibrate(model, demos, method)
        out[f"{method}/calibrated"] = score(cal, pol, rep)
        if method == "natural":
            both, pol, rep = apcd.calibrate(tuned, demos, method, [
                "--objective", "heldout", "--params", "sigma2,cov_scale"])
            out["natural/heldout-both"] = score(both, pol, rep)
    promp = rd.ProMPBaseline(train, ext)
    ll, cov = promp_scores(promp, promp.promp, test)
    tracker = rd.lqr_tracker(rd.plan_states(promp.plan()))
    out["ProMP"] = {"ll": ll, "cov1": cov[0], "cov2": cov[1],
                    "rmse": rd.rmse(rd.closed_loop(tracker, x0, horizon), test)}
    return out


def run_set(apcd, name, methods):
    y = rd.load(name)
    ext = rd.extent(y)
    splits = [split(apcd, y, i, ext, methods) for i in range(len(y))]
    table = {}
    for key in splits[0]:
        rows = [s[key] for s in splits]
        table[key] = {k: float(np.mean([r[k] for r in rows])) for k in ("ll", "rmse", "cov1", "cov2")}
        if "cov_scale" in rows[0]:
            table[key]["cov_scale_geomean"] = float(np.exp(np.mean([np.log(r["cov_scale"]) for r in rows])))
    table["demos"] = len(y)
    return table


def choose(apcd):
    """The decision between the noise scalars: the inner leave-one-out objective per step
    on the whole of each allowed set, after sigma2 by the evidence, for cov_scale,
    process_scale and both (natural; and vanilla on two sets)."""
    rows = {}
    for name in DEV:
        y = rd.load(name)
        ext = rd.extent(y)
        demos = apcd.save_demos(y)
        tuned, _ = apcd.tune(rd.student_model(y, ext), demos)
        rows[name] = {}
        cases = [("natural", p) for p in ["cov_scale", "process_scale", "cov_scale,process_scale"]]
        if name in ("h", "Multi_Models_1"):
            cases += [("vanilla", p) for p in ["cov_scale", "process_scale"]]
        for method, params in cases:
            _, _, rep = apcd.calibrate(tuned, demos, method,
                                       ["--objective", "heldout", "--params", params])
            rows[name][f"{method}/{params}"] = {
                "ll": rep["heldout_log_likelihood_per_step"], "params": rep["params"],
                "at_bound": rep["at_bound"]}
        print(name, json.dumps(rows[name]), flush=True)
    return rows


def markdown(results):
    keys = [k for k in next(iter(results.values())) if k != "demos"]
    lines = []
    for field, title in [("ll", "held-out log-likelihood per step (higher is better)"),
                         ("cov1", "share inside the 1σ ellipse (ideal 39.3 %)"),
                         ("cov2", "share inside the 2σ ellipse (ideal 86.5 %)"),
                         ("rmse", "path RMSE from the held-out start")]:
        lines.append(f"\n**{title}**\n")
        lines.append("| | " + " | ".join(keys) + " |")
        lines.append("|---|" + "---|" * len(keys))
        for name, t in results.items():
            cells = []
            for k in keys:
                v = t.get(k, {}).get(field)
                cells.append("" if v is None else (f"{100 * v:.0f} %" if field.startswith("cov") else f"{v:.3g}"))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summary_table(results, method):
    """One row per set: held-out log-likelihood per step, coverage and path RMSE of the
    uncalibrated and calibrated `method` against ProMP (bold: the higher likelihood of
    calibrated and ProMP)."""
    both = any(f"{method}/heldout-both" in t for t in results.values())
    head = ["set", "LL uncal.", "LL cal.", "LL ProMP"]
    head += ["LL σ²+c held-out"] if both else []
    head += ["1σ / 2σ uncal.", "1σ / 2σ cal.", "1σ / 2σ ProMP", "RMSE uncal.", "RMSE cal.", "RMSE ProMP"]
    head += ["RMSE σ²+c held-out"] if both else []
    head += ["c (geo. mean)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    pct = lambda r: f"{100 * r['cov1']:.0f} / {100 * r['cov2']:.0f} %"
    for name, t in results.items():
        if f"{method}/calibrated" not in t:
            continue
        u, c, pm = t[f"{method}/uncalibrated"], t[f"{method}/calibrated"], t["ProMP"]
        bold = lambda v, w: f"**{v:.3g}**" if v >= w else f"{v:.3g}"
        row = [name, f"{u['ll']:.3g}", bold(c["ll"], pm["ll"]), bold(pm["ll"], c["ll"])]
        h = t.get(f"{method}/heldout-both")
        row += [f"{h['ll']:.3g}"] if both else []
        row += [pct(u), pct(c), pct(pm), f"{u['rmse']:.3g}", f"{c['rmse']:.3g}", f"{pm['rmse']:.3g}"]
        row += [f"{h['rmse']:.3g}"] if both else []
        row += [f"{c['cov_scale_geomean']:.3g}"]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--apcd", default=str(ROOT / "target" / "release" / "apcd"))
    ap.add_argument("--methods", default="natural,vanilla")
    ap.add_argument("--sets", default="dev", help="dev, check, all, or a comma-separated list")
    ap.add_argument("--choose", action="store_true")
    ap.add_argument("--out", default=None)
    ap.add_argument("--tables", nargs="*", default=None,
                    help="print the summary tables of saved result files and exit")
    args = ap.parse_args()
    if args.tables is not None:
        merged = {}
        for f in args.tables:
            for name, t in json.loads(Path(f).read_text()).items():
                merged.setdefault(name, {}).update(t)
        for method in ("natural", "vanilla"):
            print(f"\n{method}\n\n" + summary_table(merged, method))
        return
    with tempfile.TemporaryDirectory() as work:
        apcd = Runner(args.apcd, work)
        if args.choose:
            rows = choose(apcd)
            if args.out:
                Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")
            return
        methods = args.methods.split(",")
        sets = {"dev": DEV, "check": CHECK_VANILLA if methods == ["vanilla"] else CHECK,
                "all": DEV + CHECK}.get(args.sets, None) or args.sets.split(",")
        results = {}
        for name in sets:
            t = time.time()
            results[name] = run_set(apcd, name, methods)
            print(name, f"{time.time() - t:.0f}s", json.dumps(results[name]), flush=True)
            if args.out:
                Path(args.out).write_text(json.dumps(results, indent=1) + "\n")
        print(markdown(results))


if __name__ == "__main__":
    main()
