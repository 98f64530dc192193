"""`robovie sim-run --json` on the equal-results set of bench/results/speed.md (issue 18 steps
7-8), every run in this one process through the CLI's main, one line per run with every field
but the timing ones (wall_s, cpu_s, rt_factor, build_s, loop_rt_factor).

    PYTHONPATH=<tree>/src python bench/simrun_equal.py > before.txt          # main's tree
    PYTHONPATH=src python bench/simrun_equal.py --diff before.txt            # this tree: exit 1 on a difference

The set: 11 physics runs (uphill, downhill, sideways, hand tilt, flat; nominal, spread and
randomised robots, --hold 0, a --set override, corrections off), 2 kinematic runs and 3 that
fall (standing to the right, standing forward, walking backward)."""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys

RUNS = (
    "--sim physics --scenario incline_uphill --slope 6 --seed 0",
    "--sim physics --scenario incline_downhill --slope 6 --seed 1 --corrections off",
    "--sim physics --scenario incline_downhill --slope 8 --seed 11 --robot randomised --hold 0",
    "--sim physics --scenario incline_sideways --slope 5 --seed 4 --robot nominal",
    "--sim physics --scenario incline_sideways --slope 6 --seed 9 --robot randomised --set corrector:gains.c_walking=0.02",
    "--sim physics --scenario hand_tilt --slope 8 --seed 3",
    "--sim physics --scenario flat --seed 5",
    "--sim physics --scenario flat --seed 1 --robot randomised",
    "--sim physics --scenario incline_uphill --slope 4 --seed 2 --robot randomised",
    "--sim physics --scenario incline_uphill --slope 7 --seed 6 --hold 0",
    "--sim physics --scenario incline_sideways --slope 15 --seed 10 --robot randomised",
    "--sim kinematic --scenario flat_then_incline --seed 2",
    "--sim kinematic --scenario hand_tilt --slope 10 --seed 7 --corrections off",
    # the three that fall
    "--sim physics --scenario incline_sideways --slope 20 --seed 10 --robot randomised",
    "--sim physics --scenario incline_downhill --slope 14 --seed 3 --robot randomised --hold 0",
    "--sim physics --scenario incline_uphill --slope 12 --seed 2 --corrections off --hold 0",
)
TIMING = ("wall_s", "cpu_s", "rt_factor", "build_s", "loop_rt_factor")


def lines() -> list[str]:
    from robovie.cli.main import main
    out = []
    for r in RUNS:
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            main(["sim-run", *r.split(), "--json"])
        d = json.loads(buf.getvalue().strip().splitlines()[-1])
        for k in TIMING:
            d.pop(k, None)
        out.append(f"{r} {json.dumps(d, sort_keys=True)}")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--diff", metavar="FILE", help="compare with a previous output; exit 1 on any difference")
    a = ap.parse_args(argv)
    got = lines()
    if a.diff is None:
        print("\n".join(got))
        return 0
    with open(a.diff) as f:
        want = f.read().splitlines()
    bad = [(w, g) for w, g in zip(want, got) if w != g]
    if len(want) != len(got) or bad:
        for w, g in bad:
            print(f"DIFF\n  before {w}\n  after  {g}")
        print(f"{len(bad)} of {len(got)} runs differ" + ("" if len(want) == len(got) else f" ({len(want)} before)"))
        return 1
    print(f"all {len(got)} runs identical")
    return 0


if __name__ == "__main__":
    sys.exit(main())
