"""Per-tick cost of Corrector.tick, µs p50/p99.

Run: .venv/bin/python bench/corrector_cost.py  → bench/results/corrector_cost.md
"""
from __future__ import annotations

import math
import platform
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from robovie import frames
from robovie.corrector import Corrector
from robovie.robot_model import load_robot_model


def measure(fn, n):
    ts = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter_ns()
        fn(k)
        ts[k] = (time.perf_counter_ns() - t0) / 1e3
    return np.percentile(ts, 50), np.percentile(ts, 99)


def main(n=3000):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "unit"))
    from test_corrector_core import synthetic_walk  # 4-pose walk built with the IK
    model = load_robot_model()
    walk = synthetic_walk()
    q = frames.quat_from_roll_pitch(math.radians(-2.0), math.radians(3.0))
    rows = []
    cases = [("standing, pitch only (no IK)", None, 5.0, 0.0),
             ("standing, pitch + roll (uphill leg FK+IK)", None, 5.0, 8.0),
             ("walking, pitch only (both feet follow the pitch: FK + IK per leg)", walk, 5.0, 0.0),
             ("walking, pitch + roll (FK + IK per leg, uphill leg raised)", walk, 5.0, 8.0)]
    for name, w, pitch, roll in cases:
        c = Corrector(model, w)
        est = SimpleNamespace(slope_pitch_deg=pitch, slope_roll_deg=roll, ready=True)
        pose = (lambda k: walk.pose_at((k * 0.02) % walk.period_s)) if w else (lambda k: None)
        for k in range(100):
            c.tick(k * 0.02, (q, k * 0.02), (est, k * 0.02), pose(k))
        p50, p99 = measure(lambda k: c.tick(2 + k * 0.02, (q, 2 + k * 0.02), (est, 2 + k * 0.02),
                                            pose(k)), n)
        rows.append((name, p50, p99))
    c = Corrector(model)
    p50, p99 = measure(lambda k: c.tick(k * 0.02, (q, -1.0), None), n)
    rows.append(("stale input (ramp/hold path)", p50, p99))
    lines = ["# Corrector cost per tick", "",
             f"{n} ticks per case; `time.perf_counter_ns`; {platform.python_version()}, "
             f"{platform.machine()}, shared 2-core machine (other work running, so p99 is noisy).",
             "Budget: one tick per motor command, 20 ms at the thesis' 50 Hz. Walking cases include "
             "evaluating the walk's periodic spline (robovie.walk) for all 17 joints.", "",
             "| case | p50 µs | p99 µs |", "|---|---:|---:|"]
    lines += [f"| {c} | {a:.1f} | {b:.1f} |" for c, a, b in rows]
    out = Path(__file__).with_name("results") / "corrector_cost.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
