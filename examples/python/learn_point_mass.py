"""Learn on the point-mass example and plot the learned policies' rollouts.

    python examples/python/learn_point_mass.py [--out point_mass_rollouts.png]

Reads examples/point_mass (model and three demonstrations with missing entries), learns
the natural and the vanilla APCD, simulates 20 closed-loop runs of each (mean actions,
the same noise for both policies: common random numbers) and plots the paths of the
point mass with the demonstrated positions.
"""

import argparse
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import apcd  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
EXAMPLE = HERE.parent / "point_mass"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="point_mass_rollouts.png")
    ap.add_argument("--runs", type=int, default=20)
    args = ap.parse_args()

    model = apcd.load_model(EXAMPLE / "model.json")
    demos = np.load(EXAMPLE / "demos.npy")  # (N, T+1, p), NaN = missing
    policies = {"natural (N-APCD)": apcd.natural(model, demos), "vanilla (V-APCD)": apcd.vanilla(model, demos)}

    fig, axes = plt.subplots(1, 2, figsize=(11, 5), sharex=True, sharey=True)
    for ax, (name, policy) in zip(axes, policies.items()):
        runs = apcd.simulate(model, policy, runs=args.runs, seed=1)
        for path in runs["states"]:
            ax.plot(path[:, 0], path[:, 1], color="tab:blue", alpha=0.35, lw=1)
        for i, z in enumerate(demos):
            ax.plot(z[:, 0], z[:, 1], ".", ms=4, color=f"C{i + 1}", label=f"demonstration {i}")
        ax.plot([0], [0], "k*", ms=10, label="start")
        ax.set_title(f"{name}: {args.runs} rollouts")
        ax.set_xlabel("$p_x$ [m]")
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("$p_y$ [m]")
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle("Point mass: policies learned from position-only demonstrations")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
