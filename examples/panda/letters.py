"""The Franka Panda learns to write the HelloWorld letters from recorded hand positions
only (docs/nonlinear.md §9.9): both APCDs in joint space, evaluated leave-one-out in
apcd's own model of the arm and executed in a physics engine (PyBullet, computed torque at
1 kHz, `physics.py`).

    python examples/panda/letters.py [--data data/helloworld] [--letters h,e,l,o] [--word hello]

Set-up (fixed beforehand, not tuned): each demonstration (1000 points, cm) resampled to
T + 1 = 100 points, Δt = 0.05 s (5 s per letter), in metres; the letters stay where they
were written in the base frame `panda_link0` (x ≈ 0.33–0.46 m, y ≈ −0.10–0.09 m) on the
plane z = 0.25 m; features the hand's position (3) and its z axis (3), which the
demonstrations give as (x, y, 0.25) and (0, 0, −1) — pen down. Feature noise 3 mm on the
position, 0.03 on the axis; prior on the joint accelerations N(0, I) (rad/s²)²; process
noise 10⁻⁴ rad and 10⁻³ rad/s per step; the start posture is the damped-least-squares
inverse kinematics of the demonstrations' mean first point from the Panda's ready
posture, with covariance 10⁻⁶. For each demonstration: both APCDs learn from the other 7,
and the learned policy's noise-free mean-action closed loop starts from the inverse
kinematics of the held-out demonstration's own first point; the score is the hand path's
RMSE against the held-out demonstration in the writing plane (cm), in apcd's model and
executed on PyBullet's Panda — beside the same RMSE
of the mean of the other 7 demonstrations, the path a policy that follows the average
demonstration would draw —, beside the baseline of `baseline.py` (ProMP on the hand
positions conditioned on the start, PyBullet's inverse kinematics, the same computed-torque
loop), and the joint-limit violations (joint positions outside the
URDF's limits over all steps, counted, not clipped) and the largest commanded torque
against the URDF's effort limit.

Writes `letters.json` (per letter and method: RMSE mean and spread over the 8 folds,
iterations, violations) and `letters.png` beside this script (or in --out).
"""

import argparse
import json
import pathlib
import time

import numpy as np

import apcd

import baseline
import physics

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]
URDF = HERE / "panda.urdf"
N_JOINTS = 7
#: The Panda's "ready" posture (franka_ros), the start of the inverse kinematics.
Q_READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
PLANE_Z = 0.25
T = 99
DT = 0.05


def model(start_q, horizon=T):
    """The student: the Panda's chain panda_link0 → panda_hand, features position and z axis."""
    n = N_JOINTS
    return apcd.SerialArm(
        urdf=URDF, base_link="panda_link0", tip_link="panda_hand",
        features=["position", "axis_z"], horizon=horizon, dt=DT,
        initial_mean=np.concatenate([start_q, np.zeros(n)]),
        initial_cov=1e-6 * np.eye(2 * n),
        process_cov=np.diag([1e-8] * n + [1e-6] * n),
        prior_S=np.eye(n),
        feature_cov=np.diag([0.003**2] * 3 + [0.03**2] * 3))


def inverse_kinematics(arm, target, q=Q_READY, iterations=200, damping=1e-4):
    """Damped least squares, q ← q + Jᵀ (J Jᵀ + λ I)⁻¹ (target − h(q)), on the position and
    the z axis; returns q and the final residual norm."""
    q = q.copy()
    for _ in range(iterations):
        e = target - arm.forward_kinematics(q)
        if np.linalg.norm(e) < 1e-10:
            break
        J = arm.jacobian(q)
        q = q + J.T @ np.linalg.solve(J @ J.T + damping * np.eye(len(e)), e)
    return q, float(np.linalg.norm(target - arm.forward_kinematics(q)))


def demonstrations(data, letter, place=None):
    """The letter's demonstrations as feature sequences (N, T + 1, 6): where it was written,
    or with `place` = s (word_layout) turned a quarter turn about z onto the word's line of
    writing along y, (x, y) -> (WORD_LINE_X + y, s - x)."""
    raw = np.load(data / f"{letter}.npy")  # (8, 1000, 2), cm
    idx = np.linspace(0, raw.shape[1] - 1, T + 1).round().astype(int)
    xy = raw[:, idx, :] / 100.0
    if place is not None:
        xy = np.stack([WORD_LINE_X + xy[..., 1], place - xy[..., 0]], axis=-1)
    shape = xy.shape[:2]
    return np.concatenate(
        [xy, np.full(shape + (1,), PLANE_Z), np.zeros(shape + (2,)), -np.ones(shape + (1,))], axis=2)


def closed_loop(arm, policy, start_q):
    """The noise-free closed loop x_{t+1} = f(x_t, mean action), from (start_q, 0)."""
    n = N_JOINTS
    x = np.concatenate([start_q, np.zeros(n)])
    states = [x]
    for t in range(T):
        u = policy.mean_action(t, x)
        x = arm.transition(t, x, u)
        states.append(x)
    return np.array(states)


def violations(arm, states):
    lo, hi = arm.joint_limits.T
    q = states[:, :N_JOINTS]
    return int(np.sum((q < lo) | (q > hi)))


def run_letter(data, letter, place=None):
    demos = demonstrations(data, letter, place)
    probe = model(Q_READY)
    out = {"rmse_cm": {}, "rmse_cm_pybullet": {}, "model_vs_pybullet_mm": {}, "iterations": {},
           "violations": {}, "peak_torque_over_effort": {}, "paths": {}, "paths_pybullet": {}}
    sim = physics.PandaSim()
    for method in ("natural", "vanilla"):
        rmse, rmse_sim, gap, iters, viol, paths, paths_sim = [], [], 0.0, [], 0, [], []
        torque = 0.0
        for k in range(len(demos)):
            train = np.delete(demos, k, axis=0)
            q0, _ = inverse_kinematics(probe, train[:, 0].mean(axis=0))
            arm = model(q0)
            policy = getattr(apcd, method)(arm, train)
            iters.append(policy.iterations if method == "natural"
                         else max(c.iterations for c in policy.components))
            start, residual = inverse_kinematics(probe, demos[k, 0])
            assert residual < 1e-8, residual
            states = closed_loop(arm, policy, start)
            hand = arm.forward_kinematics(states[:, :N_JOINTS])
            rmse.append(100 * np.sqrt(np.mean(np.sum((hand[:, :2] - demos[k, :, :2]) ** 2, axis=1))))
            viol += violations(arm, states)
            paths.append(hand[:, :2])
            sim_states, sim_hand = physics.execute(policy, start, T, DT, sim)
            rmse_sim.append(100 * np.sqrt(np.mean(np.sum((sim_hand[:, :2] - demos[k, :, :2]) ** 2, axis=1))))
            gap = max(gap, 1000 * float(np.abs(sim_hand - hand[:, :3]).max()))
            viol += violations(arm, sim_states)
            paths_sim.append(sim_hand[:, :2])
            torque = max(torque, float(np.max(sim.peak_torque / sim.effort)))
        out["rmse_cm"][method] = {"mean": float(np.mean(rmse)), "std": float(np.std(rmse, ddof=1)),
                                  "folds": [float(r) for r in rmse]}
        out["rmse_cm_pybullet"][method] = {"mean": float(np.mean(rmse_sim)),
                                           "std": float(np.std(rmse_sim, ddof=1)),
                                           "folds": [float(r) for r in rmse_sim]}
        out["model_vs_pybullet_mm"][method] = gap
        out["paths_pybullet"][method] = paths_sim
        out["peak_torque_over_effort"][method] = torque
        out["iterations"][method] = iters
        out["violations"][method] = viol
        out["paths"][method] = paths
    # The baseline: ProMP (start-conditioned) + PyBullet's IK + the same computed torque.
    rmse_promp, track = [], 0.0
    for k in range(len(demos)):
        train = np.delete(demos, k, axis=0)
        plan = baseline.promp_plan(train[:, :, :2], demos[k, 0, :2])
        start, _ = inverse_kinematics(probe, demos[k, 0])
        q_ref = baseline.joint_plan(sim, plan, PLANE_Z, start)
        _, hand = physics.execute(baseline.Tracker(q_ref, DT), q_ref[0], T, DT, sim)
        rmse_promp.append(100 * np.sqrt(np.mean(np.sum((hand[:, :2] - demos[k, :, :2]) ** 2, axis=1))))
        track = max(track, 1000 * float(np.abs(hand[:, :2] - plan).max()))
    out["rmse_cm_pybullet"]["promp_ik"] = {"mean": float(np.mean(rmse_promp)),
                                           "std": float(np.std(rmse_promp, ddof=1)),
                                           "folds": [float(r) for r in rmse_promp]}
    out["promp_ik_tracking_mm"] = track
    # The reference a joint-space policy should reach: the mean of the other 7
    # demonstrations' hand paths, itself (what the N-APCD's nominal tracks).
    ref = [100 * np.sqrt(np.mean(np.sum((np.delete(demos, k, axis=0)[:, :, :2].mean(axis=0)
                                          - demos[k, :, :2]) ** 2, axis=1)))
           for k in range(len(demos))]
    out["rmse_cm"]["mean_of_others"] = {"mean": float(np.mean(ref)), "std": float(np.std(ref, ddof=1)),
                                        "folds": [float(r) for r in ref]}
    out["demos"] = demos[:, :, :2]
    sim.close()
    return out


#: The word's line of writing: along y, the letters turned a quarter turn about z (as
#: written they read with x to the left and y downwards; turned, with y to the right and x
#: downwards: (x, y) -> (WORD_LINE_X + y, s - x)), centred at y = 0, 1 cm between letters.
#: Side by side along x, where they were written, the word would span 48 cm of x and its
#: last letter stand at x ≈ 0.2 m, too close to the base: there the Panda's 'o' left its
#: joint limits at 1510 (step, joint) pairs and needed 5.4 times its effort limits.
WORD_LINE_X = 0.40
WORD_GAP = 0.01


def word_layout(data, word):
    """The placement s of each letter of `word` (demonstrations(..., place=s)): the letters
    one after another along y, each as wide as its demonstrations' extent in x, WORD_GAP
    between neighbours, the word centred at y = 0. Returns [(letter, s)]."""
    extents = [(c, demonstrations(data, c)[:, :, 0]) for c in word]
    widths = [x.max() - x.min() for _, x in extents]
    cursor = -(sum(widths) + WORD_GAP * (len(word) - 1)) / 2
    layout = []
    for (c, x), w in zip(extents, widths):
        layout.append((c, float(cursor + x.max())))
        cursor += w + WORD_GAP
    return layout


def word_figure(word, runs, path):
    """The word as the Panda wrote it on PyBullet: per letter its demonstrations (grey, the
    held-out one of each fold) and the executed hand paths of both APCDs, one path per fold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(13, 4.8))
    # The V-APCD first, so that the N-APCD's tighter band stays visible on top of it.
    styles = (("vanilla", "tab:orange", "V-APCD"), ("natural", "tab:blue", "N-APCD"))
    for i, r in enumerate(runs):
        first = i == 0
        for k, d in enumerate(r["demos"]):
            ax.plot(100 * d[:, 1], 100 * d[:, 0], color="0.65", lw=1.0,
                    label="held-out demonstrations" if first and k == 0 else None)
        for method, colour, name in styles:
            for k, pth in enumerate(r["paths_pybullet"][method]):
                ax.plot(100 * pth[:, 1], 100 * pth[:, 0], color=colour, lw=1.0, alpha=0.75,
                        label=f"{name} executed on PyBullet (one path per held-out demonstration)"
                        if first and k == 0 else None)
    rmse = {m: np.mean([r["rmse_cm_pybullet"][m]["mean"] for r in runs]) for m, _, _ in styles}
    ax.set_title(f"'{word}' written by the Franka Panda in PyBullet (computed torque, 1 kHz), "
                 f"leave-one-out per letter: mean hand-path RMSE N-APCD {rmse['natural']:.2f} cm, "
                 f"V-APCD {rmse['vanilla']:.2f} cm", fontsize=10)
    # Upright for a reader in front of the robot (large x) facing it: y to the right, x
    # growing downwards.
    ax.set_xlabel("y in panda_link0 (cm): the line of writing")
    ax.set_ylabel("x in panda_link0 (cm), growing downwards")
    ax.set_aspect("equal")
    ax.invert_yaxis()
    ax.legend(fontsize=9, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=3, frameon=False)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    plt.close(fig)


def figure(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    letters = list(results)
    fig, axes = plt.subplots(1, len(letters), figsize=(4 * len(letters), 5.4))
    for ax, letter in zip(np.atleast_1d(axes), letters):
        r = results[letter]
        for i, d in enumerate(r["demos"]):
            ax.plot(100 * d[:, 0], 100 * d[:, 1], color="0.6", lw=1,
                    label="held-out demonstrations" if i == 0 else None)
        for method, colour, name in (("natural", "tab:blue", "N-APCD"), ("vanilla", "tab:orange", "V-APCD")):
            for i, p in enumerate(r["paths_pybullet"][method]):
                ax.plot(100 * p[:, 0], 100 * p[:, 1], color=colour, lw=1.2, alpha=0.8,
                        label=f"{name} on PyBullet: {r['rmse_cm_pybullet'][method]['mean']:.2f} cm"
                        if i == 0 else None)
        ax.set_title(f"'{letter}': hand paths, leave-one-out")
        # The letters read upright with x growing to the left and y downwards: the writer
        # stood at the robot's side (+y), facing −y.
        ax.set_xlabel("x in panda_link0 (cm), growing to the left")
        ax.set_ylabel("y in panda_link0 (cm), growing downwards")
        ax.set_aspect("equal")
        ax.invert_xaxis()
        ax.invert_yaxis()
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=1)
    fig.suptitle("Franka Panda in PyBullet (computed torque, 1 kHz): joint-space APCDs learned from hand positions only")
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    tmp.replace(path)


def write_letters(results, out, start):
    """letters.json and letters.png of the table's letters."""
    summary = {k: {f: v[f] for f in ("rmse_cm", "rmse_cm_pybullet", "model_vs_pybullet_mm", "iterations",
                                     "violations", "peak_torque_over_effort", "promp_ik_tracking_mm")}
               for k, v in results.items()}
    tmp = out / "letters.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1) + "\n")
    tmp.replace(out / "letters.json")
    figure(results, out / "letters.png")
    print(f"{len(results)} letters in {time.perf_counter() - start:.1f} s -> {out}/letters.json, letters.png")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=pathlib.Path, default=ROOT / "data" / "helloworld")
    ap.add_argument("--letters", default="h,e,l,o", help="the letters of the table ('' for none)")
    ap.add_argument("--out", type=pathlib.Path, default=HERE)
    ap.add_argument("--word", default="hello",
                    help="also write this word, the letters one after another on the line of "
                         "writing (word.png); '' for none")
    args = ap.parse_args()
    if not args.data.is_dir():
        ap.error(f"--data {args.data}: not a directory (the HelloWorld letters, see its README)")
    results = {}
    start = time.perf_counter()
    for letter in filter(None, args.letters.split(",")):
        results[letter] = run_letter(args.data, letter)
        r = results[letter]
        print(f"{letter}: N-APCD {r['rmse_cm']['natural']['mean']:.2f} ± {r['rmse_cm']['natural']['std']:.2f} cm "
              f"(PyBullet {r['rmse_cm_pybullet']['natural']['mean']:.2f}), "
              f"V-APCD {r['rmse_cm']['vanilla']['mean']:.2f} ± {r['rmse_cm']['vanilla']['std']:.2f} cm "
              f"(PyBullet {r['rmse_cm_pybullet']['vanilla']['mean']:.2f}), "
              f"model vs PyBullet at most {max(r['model_vs_pybullet_mm'].values()):.3f} mm, "
              f"ProMP+IK on PyBullet {r['rmse_cm_pybullet']['promp_ik']['mean']:.2f} cm "
              f"(mean of the other demonstrations {r['rmse_cm']['mean_of_others']['mean']:.2f} cm), "
              f"joint-limit violations {r['violations']['natural']} / {r['violations']['vanilla']}, "
              f"peak torque / effort limit {max(r['peak_torque_over_effort'].values()):.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    if results:
        write_letters(results, args.out, start)
    if args.word:
        start = time.perf_counter()
        layout = word_layout(args.data, args.word)
        runs = [run_letter(args.data, c, place) for c, place in layout]
        word = {"word": args.word, "line_x_m": WORD_LINE_X, "gap_m": WORD_GAP,
                "letters": [{"letter": c, "place_m": place,
                             "y_range_m": [float(demonstrations(args.data, c, place)[..., 1].min()),
                                           float(demonstrations(args.data, c, place)[..., 1].max())],
                             **{f: r[f] for f in ("rmse_cm", "rmse_cm_pybullet", "model_vs_pybullet_mm",
                                                  "iterations", "violations", "peak_torque_over_effort")}}
                            for (c, place), r in zip(layout, runs)]}
        for (c, place), r in zip(layout, runs):
            y = demonstrations(args.data, c, place)[..., 1]
            print(f"{args.word}: {c} at y = {100 * y.min():+.1f}..{100 * y.max():+.1f} cm: N-APCD {r['rmse_cm_pybullet']['natural']['mean']:.2f} cm, "
                  f"V-APCD {r['rmse_cm_pybullet']['vanilla']['mean']:.2f} cm on PyBullet, iterations "
                  f"{r['iterations']['natural']} / {r['iterations']['vanilla']}, joint-limit violations "
                  f"{r['violations']['natural']} / {r['violations']['vanilla']}, peak torque / effort "
                  f"{max(r['peak_torque_over_effort'].values()):.3f}")
        tmp = args.out / "word.json.tmp"
        tmp.write_text(json.dumps(word, indent=1) + "\n")
        tmp.replace(args.out / "word.json")
        word_figure(args.word, runs, args.out / "word.png")
        print(f"'{args.word}' in {time.perf_counter() - start:.1f} s -> {args.out}/word.json, word.png")


if __name__ == "__main__":
    main()
