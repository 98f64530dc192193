"""The torso's sway at the walk's start on an uphill (issue 19, slopes_diagnosis.md §8).

For each seed and uphill slope: one lockstep run (the slope table's function, shipped configs,
corrections on, the randomised robot) of 2 s of walking after the erect start, and the torso's
true roll when the walk starts and its largest |roll| over the first 0.6 s of walking, with
whether the run fell. ``--set`` runs it with a key changed (as bench/slopes/run.py).

    .venv/bin/python bench/slopes/walk_start_sway.py --seeds validation --slopes 0,8,10 [--set ...] [--out F.md]
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys


def _one(job):
    seed, slope, overrides = job
    from robovie.physics.lockstep import run_lockstep
    r = run_lockstep("incline_uphill", seed, slope_deg=slope, corrections=True, duration_s=2.0,
                     robot="randomised", trace=True, overrides=list(overrides))
    walk = [x for x in r.extra["trace"] if x["walk_t"] is not None]
    start = walk[0]["torso_roll_deg"] if walk else float("nan")
    sway = max((abs(x["torso_roll_deg"]) for x in walk if x["walk_t"] <= 0.6), default=float("nan"))
    return seed, slope, start, sway, bool(r.fell)


def main(argv=None) -> int:
    from robovie.tune import load_tune_config, parse_seeds, seed_sets
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="validation")
    ap.add_argument("--slopes", default="0,8,10")
    ap.add_argument("--set", action="append", default=[], metavar="SERVICE:section.key=value")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out")
    a = ap.parse_args(argv)
    seeds = parse_seeds(a.seeds, seed_sets(load_tune_config()))
    slopes = [float(s) for s in a.slopes.split(",")]
    jobs = [(s, d, tuple(a.set)) for d in slopes for s in seeds]
    with mp.get_context("spawn").Pool(a.workers) as pool:
        rows = pool.map(_one, jobs)
    lines = [f"`bench/slopes/walk_start_sway.py --seeds {a.seeds} --slopes {a.slopes}"
             + "".join(f" --set {s}" for s in a.set) + "`", "",
             "| uphill | seeds | fell | roll at the walk's start, median (fell / walked) | largest roll in 0.6 s, median (fell / walked) |",
             "|---|---|---|---|---|"]
    med = lambda v: f"{statistics.median(v):.1f}°" if v else "—"  # noqa: E731
    for d in slopes:
        r = [x for x in rows if x[1] == d]
        fell, ok = [x for x in r if x[4]], [x for x in r if not x[4]]
        lines.append(f"| {d:g}° | {len(r)} | {len(fell)} | {med([abs(x[2]) for x in fell])} / {med([abs(x[2]) for x in ok])} "
                     f"| {med([x[3] for x in fell])} / {med([x[3] for x in ok])} |")
    lines += ["", "Per run (seed: start roll / largest roll in 0.6 s, F = fell):", ""]
    for d in slopes:
        lines.append(f"- {d:g}°: " + ", ".join(f"{s}: {st:+.1f}/{sw:.1f}{' F' if f else ''}"
                                               for s, dd, st, sw, f in rows if dd == d))
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
