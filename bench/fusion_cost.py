"""Per-sample cost of the fusion core against imufusion and ahrs, same run, same data.

    .venv/bin/python bench/fusion_cost.py

Writes bench/results/fusion_cost.md. Median of a few repeats over a synthetic 5000-sample
recording (µs per sample, this machine, shared cores: compare within the table only).
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

from robovie.calibration import Calibration
from robovie.fusion.factory import make_filter
from robovie.fusion.pipeline import FusionCore
from robovie.fusion.settings import filter_settings

OUT = Path(__file__).resolve().parent / "results"
N = 5000
DT = 0.005


def data():
    rng = np.random.default_rng(0)
    t = np.arange(N) * DT
    gyr = rng.normal(0, 0.5, (N, 3))
    acc = rng.normal(0, 0.5, (N, 3)) + [0, 0, 9.81]
    return t, gyr, acc


def time_per_sample(fn, repeats=5):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) / N * 1e6)
    return statistics.median(out)


def main():
    t, gyr, acc = data()
    tl, gl, al = t.tolist(), gyr.tolist(), acc.tolist()
    gl2 = [[g[0], g[1], 0.0] for g in gl]
    rows = []

    # every filter from make_filter: the shipped settings (defaults.toml) per mode, and the plain
    # Madgwick step (ramp, rest detection, low-pass off) for the comparison with the peers below
    plain = {"init_s": 0.0, "rest_gyro_rad_s": 0.0, "acc_lp_tau_s": 0.0}
    variants = [(f"robovie `{m}`, shipped settings", m, g, {}) for m, g in
                (("full", gl), ("projected", gl2), ("thesis", gl2), ("tilt", gl2))]
    variants += [(f"robovie `{m}`, plain Madgwick step (ramp, rest, low-pass off)", m, g, plain) for m, g in
                 (("full", gl), ("projected", gl2), ("thesis", gl2))]
    variants.append(("robovie `projected` + gravity-rate k=0.5, plain", "projected", gl2,
                     {**plain, "gravity_rate_gain": 0.5}))
    for name, mode, g, changes in variants:
        settings = filter_settings(mode=mode, **changes)

        def run(settings=settings, g=g):
            f = make_filter(settings)
            for i in range(N):
                f.update(tl[i], g[i], al[i])
        rows.append((name, time_per_sample(run)))

    cal = Calibration([14, -22, 31], [968, 1034, 1000], [2.6, -1.8], [4.8, 5.3])
    samples = [{"t": tl[i], "acc_x_counts": 14 + al[i][1] * 100, "acc_y_counts": -22 + al[i][0] * 100,
                "acc_z_counts": 31 - al[i][2] * 100, "gyro_x_counts": 2.6, "gyro_y_counts": -1.8} for i in range(N)]

    def run_core():
        c = FusionCore(cal)
        for s in samples:
            c.process(s)
    rows.append(("robovie FusionCore.process (counts → dict, default config)", time_per_sample(run_core)))

    import imufusion
    def run_imufusion():
        ahrs_ = imufusion.Ahrs()
        gdeg = np.degrees(gyr)
        ag = acc / 9.81
        for i in range(N):
            ahrs_.update_no_magnetometer(gdeg[i], ag[i])  # this imufusion takes Δt from its settings
    rows.append(("imufusion.Ahrs.update_no_magnetometer (C)", time_per_sample(run_imufusion)))

    from ahrs.filters import Madgwick
    def run_ahrs():
        m = Madgwick(gain=0.05)
        q = np.array([1.0, 0, 0, 0])
        for i in range(N):
            q = m.updateIMU(q, gyr[i], acc[i], dt=DT)
    rows.append(("ahrs.filters.Madgwick.updateIMU (numpy)", time_per_sample(run_ahrs, repeats=3)))

    lines = ["# Fusion per-sample cost (µs/sample, median of repeats)", "",
             f"`bench/fusion_cost.py`, {N} samples, measured in one run on this (shared, 2-core) machine.",
             "At the thesis' 200 Hz IMU loop the budget is 5000 µs per sample.", "",
             "| implementation | µs/sample |", "|---|---|"]
    lines += [f"| {name} | {us:.1f} |" for name, us in rows]
    text = "\n".join(lines) + "\n"
    OUT.mkdir(exist_ok=True)
    (OUT / "fusion_cost.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
