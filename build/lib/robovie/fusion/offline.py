"""Offline orientation of a recording: the core of ``robovie orient`` (CSV in, CSV out).

Input columns ``t,gx,gy,gz,ax,ay,az`` (s, rad/s, any acceleration unit), or with
``raw=True`` the VS-IX001 counts ``t,acc_x_counts,acc_y_counts,acc_z_counts,gyro_x_counts,
gyro_y_counts`` plus a calibration (conditioned by :class:`FusionCore`, torso frame).
Output ``t,qw,qx,qy,qz,roll_deg,pitch_deg`` (sensor → earth, earth z up).
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from robovie.frames import roll_pitch_from_quat
from robovie.fusion import load_fusion_config
from robovie.fusion.madgwick import FILTER_MODES, OrientationFilter, filter_from_config

PHYS_COLUMNS = ("t", "gx", "gy", "gz", "ax", "ay", "az")
RAW_COLUMNS = ("t", "acc_x_counts", "acc_y_counts", "acc_z_counts", "gyro_x_counts", "gyro_y_counts")
OUT_HEADER = "t,qw,qx,qy,qz,roll_deg,pitch_deg"


def _read(in_path, columns):
    with open(in_path) as fh:
        header = [h.strip() for h in fh.readline().strip().split(",")]
    missing = [c for c in columns if c not in header]
    if missing:
        raise ValueError(f"{in_path}: missing columns {missing} (have {header})")
    data = np.loadtxt(in_path, delimiter=",", skiprows=1, ndmin=2)
    return data[:, [header.index(c) for c in columns]]


def orient_csv(in_path, out_path, mode=None, beta=None, no_z_gyro=False, raw=False,
               calibration=None, progress=None, config=None, imu_to_torso=None) -> int:
    """Filter a whole recording; returns the number of rows written.

    ``progress(done, total)`` is called every ~1 % of the rows and at the end.
    """
    cfg = config or load_fusion_config()
    mode = mode or cfg["filter"]["mode"]
    beta = cfg["filter"]["beta"] if beta is None else beta
    if mode not in FILTER_MODES:
        raise ValueError(f"mode must be one of {FILTER_MODES}")
    rows = _read(in_path, RAW_COLUMNS if raw else PHYS_COLUMNS)
    n = rows.shape[0]
    out = np.empty((n, 7))
    every = max(1, n // 100)
    if raw:
        if calibration is None:
            raise ValueError("raw=True needs a calibration")
        from robovie.fusion.pipeline import FusionCore
        run_cfg = dict(cfg, filter=dict(cfg["filter"], mode=mode, beta=beta))
        core = FusionCore(calibration, imu_to_torso=imu_to_torso, config=run_cfg)
        keys = RAW_COLUMNS
        for i in range(n):
            r = core.process(dict(zip(keys, rows[i].tolist())))
            out[i, 0] = rows[i, 0]
            out[i, 1:5] = r["quat_wxyz"]
            out[i, 5] = r["roll_deg"]
            out[i, 6] = r["pitch_deg"]
            if progress is not None and i % every == 0:
                progress(i, n)
    else:
        if mode == "tilt":    # the EKF with its configured keys (robovie.fusion.tilt)
            f = filter_from_config(cfg, mode=mode, beta=beta)
        else:
            f = OrientationFilter(mode=mode, beta=beta, max_gap_s=cfg["filter"]["max_gap_s"],
                                  gravity_rate_gain=cfg["filter"].get("gravity_rate_gain", 0.0),
                                  gravity_rate_tau_s=cfg["filter"].get("gravity_rate_tau_s", 0.05))
        t = rows[:, 0].tolist()
        gyr = rows[:, 1:4].copy()
        if no_z_gyro:
            gyr[:, 2] = 0.0
        gyr = gyr.tolist()
        acc = rows[:, 4:7].tolist()
        for i in range(n):
            f.update(t[i], gyr[i], acc[i])
            q = f.q
            roll, pitch = roll_pitch_from_quat(q)
            out[i] = (t[i], q[0], q[1], q[2], q[3], math.degrees(roll), math.degrees(pitch))
            if progress is not None and i % every == 0:
                progress(i, n)
    np.savetxt(out_path, out, delimiter=",", header=OUT_HEADER, comments="", fmt="%.9g")
    if progress is not None:
        progress(n, n)
    return n


def add_orient_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("input", help="CSV: t,gx,gy,gz,ax,ay,az (or raw counts with --raw)")
    parser.add_argument("output", help="CSV out: t,qw,qx,qy,qz,roll_deg,pitch_deg")
    parser.add_argument("--mode", choices=FILTER_MODES, default=None, help="filter mode (default from config)")
    parser.add_argument("--beta", type=float, default=None, help="Madgwick gain β (default from config)")
    parser.add_argument("--no-z-gyro", action="store_true", help="ignore gz (emulate the 2-axis VS-IX001)")
    parser.add_argument("--raw", action="store_true", help="input is VS-IX001 counts; needs --calibration")
    parser.add_argument("--calibration", default=None, help="calibration TOML (with --raw)")
    parser.add_argument("--config", default=None, help="fusion config TOML over the defaults")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    return parser


def run_orient(args) -> int:
    import sys
    from robovie.calibration import load_calibration

    cfg = load_fusion_config(args.config)
    cal = load_calibration(args.calibration) if args.calibration else None
    if args.raw and cal is None:
        print("robovie orient: --raw needs --calibration", file=sys.stderr)
        return 2

    def progress(done, total):
        print(f"\r{done}/{total}", end="" if done < total else "\n", file=sys.stderr)

    orient_csv(args.input, args.output, mode=args.mode, beta=args.beta, no_z_gyro=args.no_z_gyro,
               raw=args.raw, calibration=cal, progress=None if args.quiet else progress, config=cfg)
    return 0
