"""Two builds of `apcd` on the same command, alternated run by run (A B, B A, ...), one
fresh process per run, so that both see the same load and the same disk.

    python3 benchmarks/alternate.py LABEL DIR ROUNDS A=BINARY B=BINARY -- ARGS...

runs `BINARY ARGS...` in DIR for each build, 3 warm-up rounds then ROUNDS measured ones,
and prints per build the wall time (fastest, median, 90th percentile), the median CPU
time (user + system of the child) and the ratio of the median wall time to the first
build's (the reference). Standard library only.
"""
import resource
import statistics
import subprocess
import sys
import time


def run(cmd, cwd):
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=cwd, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t1 = time.perf_counter()
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return t1 - t0, cpu


def main():
    sep = sys.argv.index("--")
    label, cwd, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
    builds = [b.split("=", 1) for b in sys.argv[4:sep]]
    args = sys.argv[sep + 1:]
    warm = 3
    res = {name: ([], []) for name, _ in builds}
    for i in range(warm + rounds):
        order = builds if i % 2 == 0 else list(reversed(builds))
        for name, binary in order:
            wall, cpu = run([binary] + args, cwd)
            if i >= warm:
                res[name][0].append(wall)
                res[name][1].append(cpu)
    ref = statistics.median(res[builds[0][0]][0])
    for name, _ in builds:
        w, c = res[name]
        med = statistics.median(w)
        print(f"{label}\t{name}\tn={len(w)}\twall min {min(w) * 1e3:.2f} ms"
              f"\tmedian {med * 1e3:.2f} ms\tp90 {sorted(w)[int(0.9 * len(w))] * 1e3:.2f} ms"
              f"\tcpu median {statistics.median(c) * 1e3:.2f} ms\tratio {med / ref:.2f}")


main()
