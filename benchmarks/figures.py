"""Figures of benchmarks/real_data.py: the grids of every LASA shape and every letter with
their demonstrations and the executed apcd paths (docs/real_data.md), and the per-letter
examples of examples/helloworld and examples/lasa."""

import tempfile

import numpy as np

import baselines as bl
import real_data as rd


def view(name, p):
    """Plot coordinates: the letters were written facing the robot, so they read upright
    rotated by 180 degrees, (-x, -y); LASA shapes as recorded."""
    p = np.asarray(p)
    if name in rd.LETTERS:
        return -p[:, 0], -p[:, 1]
    return p[:, 0], p[:, 1]


def grids(paths, datasets, out_dir):
    """One grid per family (LASA shapes, letters): each panel a data set's demonstrations
    (grey) and the executed held-out paths of N-APCD (blue) and V-APCD (orange, dashed)
    from each demonstration's start, learned without that demonstration."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for family, names, cols, fname in [("LASA", [d for d in datasets if d in rd.LASA], 6, "real_data_lasa.png"),
                                       ("HelloWorld", [d for d in datasets if d in rd.LETTERS], 4, "real_data_letters.png")]:
        if not names:
            continue
        rows = (len(names) + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.6 * rows), squeeze=False)
        for ax in axes.ravel():
            ax.axis("off")
        for ax, name in zip(axes.ravel(), names):
            y = rd.load(name)
            for d in y:
                ax.plot(*view(name, d), color="0.65", lw=0.9)
            for method, style in [("N-APCD", dict(color="C0", lw=1.1)),
                                  ("V-APCD", dict(color="C1", lw=1.0, ls="--"))]:
                for f in range(len(y)):
                    p = paths.get((name, method, f))
                    if p is not None:
                        ax.plot(*view(name, p), **style)
            sx, sy = view(name, y[:, 0, :])
            ax.plot(sx, sy, "k.", ms=3)
            ax.set_title(name, fontsize=9)
            ax.set_aspect("equal", adjustable="datalim")
        fig.suptitle(f"{family}: demonstrations (grey), held-out N-APCD (blue) and V-APCD "
                     "(orange, dashed) paths from each start", fontsize=10)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=90)
        plt.close(fig)
        written.append(out_dir / fname)
    return written


# ---------------------------------------------------------------- examples/helloworld, examples/lasa

def learn_all(apcd, y, ext, method="natural"):
    demos = apcd.save_demos(y)
    tuned, _ = apcd.tune(rd.student_model(y, ext), demos)
    return rd.read_policy(apcd.learn(tuned, demos, method))


def figures(apcd, out_dir, names, hello=True):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out_dir.mkdir(parents=True, exist_ok=True)
    policies = {}
    for name in names:
        y = rd.load(name)
        ext = rd.extent(y)
        fig, axes = plt.subplots(1, 2, figsize=(9, 4.2))
        for ax, method, label in zip(axes, ["natural", "vanilla"], ["N-APCD", "V-APCD"]):
            pol = learn_all(apcd, y, ext, method)
            policies[(name, method)] = pol
            for n, d in enumerate(y):
                ax.plot(*view(name, d), color="0.6", lw=1.0, label="demonstrations" if n == 0 else None)
                path = bl.closed_loop(pol, np.concatenate([d[0], [0, 0]]), y.shape[1] - 1)
                ax.plot(*view(name, path), color="C0", lw=1.2, label="student (from each start)" if n == 0 else None)
            push = ((y.shape[1] - 1) // 3, 0.1 * ext * np.array([1.0, 1.0]) / np.sqrt(2.0))
            path = bl.closed_loop(pol, np.concatenate([y[0, 0], [0, 0]]), y.shape[1] - 1, push)
            ax.plot(*view(name, path), color="C3", lw=1.2, ls="--", label="student pushed at T/3")
            sx, sy = view(name, y[:, 0, :])
            ax.plot(sx, sy, "k.", ms=4, label="starts")
            ax.set_title(f"{name}: {label} point-mass student")
            unit = "cm" if name in rd.LETTERS else "mm"
            ax.set_xlabel(("-x" if name in rd.LETTERS else "x") + f" ({unit})")
            ax.set_ylabel(("-y" if name in rd.LETTERS else "y") + f" ({unit})")
            ax.set_aspect("equal", adjustable="datalim")
            ax.legend(fontsize=7, loc="best")
        fig.tight_layout()
        fig.savefig(out_dir / f"{name}.png", dpi=110)
        plt.close(fig)
    if hello:
        fig, ax = plt.subplots(figsize=(10, 3))
        offset = 0.0
        for k, name in enumerate("hello"):
            y = rd.load(name)
            pol = policies.get((name, "natural")) or learn_all(apcd, y, rd.extent(y))
            path = bl.closed_loop(pol, np.concatenate([y[0, 0], [0, 0]]), y.shape[1] - 1)
            px, py = view(name, path)
            dx, dy = view(name, y[0])
            shift = offset - min(px.min(), dx.min())
            ax.plot(dx + shift, dy, color="0.7", lw=1.0, label="a demonstration" if k == 0 else None)
            ax.plot(px + shift, py, color="C0", lw=1.6, label="N-APCD student" if k == 0 else None)
            offset = shift + max(px.max(), dx.max()) + 1.0
        ax.set_aspect("equal")
        ax.set_title('"hello" written by the point-mass student, letter after letter (cm)')
        ax.legend(fontsize=8, loc="upper right")
        fig.tight_layout()
        fig.savefig(out_dir / "hello.png", dpi=110)
        plt.close(fig)


def examples(apcd_bin):
    """examples/helloworld/*.png (each letter, and "hello") and examples/lasa/*.png."""
    root = rd.ROOT / "examples"
    with tempfile.TemporaryDirectory() as work:
        apcd = rd.Apcd(apcd_bin, work)
        figures(apcd, root / "helloworld", rd.LETTERS)
        figures(apcd, root / "lasa", ["GShape", "Multi_Models_1"], hello=False)
