"""Per-update cost of SlopeEstimator (FK measurement + the §8.3 Kalman filter), µs p50/p99.

Run: .venv/bin/python bench/slope_cost.py  → bench/results/slope_cost.md
"""
from __future__ import annotations

import math
import platform
import time
from pathlib import Path

import numpy as np

from robovie import frames
from robovie.robot_model import load_robot_model
from robovie.slope import SlopeEstimator, load_slope_config


def measure(fn, n):
    ts = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter_ns()
        fn(k)
        ts[k] = (time.perf_counter_ns() - t0) / 1e3
    return np.percentile(ts, 50), np.percentile(ts, 99)


def main(n=3000):
    model = load_robot_model()
    rows = []
    offsets = {"left_ankle_pitch": -3.0, "right_ankle_pitch": 3.0}
    for feet in ("both", "right"):
        est = SlopeEstimator(model, config=load_slope_config(overrides={"measurement": {"feet": feet}}))
        qs = [frames.quat_from_roll_pitch(math.radians(0.2 * math.sin(k)), math.radians(3 + 0.2 * math.cos(k)))
              for k in range(n)]
        for k in range(200):       # initialise first
            est.update(k * 0.005, qs[k], now_s=k * 0.005, offsets_deg=offsets)
        base = 1.0
        p50, p99 = measure(lambda k: est.update(base + k * 0.005, qs[k], now_s=base + k * 0.005,
                                                offsets_deg=offsets), n)
        rows.append((f"update, FK measurement, feet={feet}", p50, p99))
    est = SlopeEstimator(model)
    for k in range(200):
        est.update(k * 0.005, qs[k], now_s=k * 0.005, offsets_deg={})
    p50, p99 = measure(lambda k: est.update(2.0 + k * 0.005, [math.nan] * 4, now_s=2.0 + k * 0.005,
                                            offsets_deg={}), n)
    rows.append(("update, rejected sample (predict only)", p50, p99))
    est = SlopeEstimator(model, measure=lambda q, j: (0.0, 0.0), standing_pose_deg={})
    for k in range(200):
        est.update(k * 0.005, qs[k], now_s=k * 0.005, offsets_deg={})
    p50, p99 = measure(lambda k: est.update(2.0 + k * 0.005, qs[k], now_s=2.0 + k * 0.005,
                                            offsets_deg={}), n)
    rows.append(("update, Kalman only (stub measurement)", p50, p99))
    lines = ["# SlopeEstimator cost per update", "",
             f"{n} updates each after initialisation; `time.perf_counter_ns`; {platform.python_version()}, "
             f"{platform.machine()}, shared 2-core machine (other work running, so p99 is noisy).",
             "Budget: one update per IMU sample, 5 ms at the thesis' 200 Hz.", "",
             "| case | p50 µs | p99 µs |", "|---|---:|---:|"]
    lines += [f"| {c} | {a:.1f} | {b:.1f} |" for c, a, b in rows]
    out = Path(__file__).with_name("results") / "slope_cost.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
