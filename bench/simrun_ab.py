"""CPU time of `run_lockstep` in several trees, alternated run by run in ONE process (issue 18
step 8): each tree's robovie modules are imported from its own src directory, kept apart and
swapped into sys.modules before each of its runs, so every tree runs in the same process, on
the same load and caches, one run after the other's. On a shared 2-core machine this is
steadier than alternating child processes (the load moves between them).

    python bench/simrun_ab.py --runs 16 /path/to/main/src /path/to/this/src
    (trees made with e.g. `git archive COMMIT src | tar -x -C DIR`; a tree's first run loads or
    compiles its numba kernels and is not timed)

Prints per tree the CPU seconds of each run, the best and the median, and checks that every
tree's summary (timing fields aside) is the same."""
from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time

SCENARIOS = {
    "uphill": ("incline_uphill", 0, dict(slope_deg=6.0, duration_s=10.0)),
    "randomised": ("incline_sideways", 9, dict(slope_deg=6.0, duration_s=10.0, robot="randomised")),
}
TIMING = ("wall_s", "cpu_s", "rt_factor", "build_s", "loop_rt_factor")


def _ours(name: str) -> bool:
    return name == "robovie" or name.startswith("robovie.")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("trees", nargs="+", help="src directories (each holds a robovie package)")
    ap.add_argument("--runs", type=int, default=8, help="timed runs per tree (default 8)")
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), default="uphill")
    a = ap.parse_args(argv)
    scenario, seed, kw = SCENARIOS[a.scenario]
    base_path, mods, lock, times, summaries, sim_s = list(sys.path), {}, {}, {}, {}, float("nan")

    def activate(tree: str) -> None:
        for n in [n for n in sys.modules if _ours(n)]:
            del sys.modules[n]
        sys.modules.update(mods.get(tree, {}))
        sys.path[:] = [tree] + base_path
        importlib.invalidate_caches()

    for tree in a.trees:
        activate(tree)
        L = importlib.import_module("robovie.physics.lockstep")
        if not L.__file__.startswith(tree):
            raise SystemExit(f"{tree}: imported {L.__file__} (set PYTHONPATH empty)")
        L.run_lockstep(scenario, seed, **kw)        # kernels loaded, lazy imports done: not timed
        mods[tree] = {n: m for n, m in sys.modules.items() if _ours(n)}
        lock[tree], times[tree] = L, []
    for i in range(a.runs):
        for tree in (a.trees if i % 2 == 0 else a.trees[::-1]):
            activate(tree)
            c = time.process_time()
            s = lock[tree].run_lockstep(scenario, seed, **kw)
            times[tree].append(time.process_time() - c)
            d = s.sim_run_summary()
            summaries.setdefault(tree, repr({k: v for k, v in d.items() if k not in TIMING}))
            sim_s = d["sim_s"]
    same = len(set(summaries.values())) == 1
    for tree in a.trees:
        t = times[tree]
        print(f"{tree}: best {min(t):.3f} s ({sim_s / min(t):.1f}x real time) median {statistics.median(t):.3f} s  "
              + " ".join(f"{x:.3f}" for x in t))
    print("the same summary in every tree:", same)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
