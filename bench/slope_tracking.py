"""Slope tracking on a plane tilted by hand (thesis §8.6; sim `hand_tilt`: 0 → 12° roll over
3 s with wobble), standing, corrections off, fusion in the loop, in-process
(robovie.stages.loop: the simulated board's packets through the same stages the services
run). Lag = time from the tilt's start to the estimate reaching 90 % of the 12° step, minus
the same for the plane itself; noise = std of (estimate − plane) once the plane holds.
Default tuning vs a faster one (standing.q_deg2 ×16: K ≈ 4× larger).

    .venv/bin/python bench/slope_tracking.py      # writes bench/results/slope_tracking.md
"""
from __future__ import annotations

import statistics
from pathlib import Path

from robovie.stages.loop import ClosedLoop

START, DUR, STEP = 2.5, 3.0, 12.0
TUNINGS = {"default (standing q=4e-5, r=0.1)": [],
           "faster (standing q=6.4e-4, r=0.1)": ["slope-estimator:standing.q_deg2=6.4e-4"]}


def t90(rows, key):
    for r in rows:
        if r.t >= START and getattr(r, key) >= 0.9 * STEP:
            return r.t
    return float("nan")


def run(overrides, seed):
    loop = ClosedLoop(scenario=f"hand_tilt:roll_deg={STEP},start_s={START},duration_s={DUR}", walk="standing",
                      corrections=False, overrides=overrides, seed=seed)
    rows = loop.run(START + DUR + 4.0)
    lag = t90(rows, "slope_roll_deg") - t90(rows, "plane_roll_deg")
    hold = [r for r in rows if r.t > START + DUR + 1.0]
    err = [r.slope_roll_deg - r.plane_roll_deg for r in hold]
    move = [r.slope_roll_deg - r.plane_roll_deg for r in rows if START <= r.t <= START + DUR]
    return lag, statistics.mean(err), statistics.pstdev(err), max(abs(e) for e in move)


def main():
    lines = ["# Slope tracking on a hand-tilted plane (0 → 12° roll over 3 s, 0.5° wobble at 1.3 Hz)", "",
             "In-process closed loop (`robovie.stages.loop`), kinematic body, every IMU quirk on, fusion in the loop,",
             "standing, corrections off; 3 seeds each. Lag: estimate's 90 % time minus the plane's.", "",
             "| tuning | lag 90 % (s) | mean err holding (deg) | std err holding (deg) | max err while tilting (deg) |",
             "|---|---|---|---|---|"]
    for name, ov in TUNINGS.items():
        res = [run(ov, seed) for seed in range(3)]
        cols = [statistics.mean(x[i] for x in res) for i in range(4)]
        lines.append(f"| {name} | {cols[0]:.2f} | {cols[1]:+.2f} | {cols[2]:.2f} | {cols[3]:.2f} |")
        print(lines[-1], flush=True)
    out = Path(__file__).parent / "results" / "slope_tracking.md"
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
