"""``robovie orient``: offline orientation of a CSV of IMU samples (the same filter
factory as the fusion service and the benches: robovie.fusion.factory.make_filter).

Input columns ``t,gx,gy,gz,ax,ay,az`` (s, rad/s, any acceleration unit), or with ``--raw``
the VS-IX001 counts ``t,acc_x_counts,acc_y_counts,acc_z_counts,gyro_x_counts,gyro_y_counts``
plus a calibration (conditioned by FusionCore, torso frame). Output
``t,qw,qx,qy,qz,roll_deg,pitch_deg`` (sensor → earth, earth z up).
"""
from __future__ import annotations

import argparse

import numpy as np

from robovie.config import ConfigError
from robovie.fusion import load_fusion_config
from robovie.fusion.offline import RAW_COLUMNS, orient_raw, orient_samples, with_angles
from robovie.fusion.settings import FILTER_MODES, filter_settings

PHYS_COLUMNS = ("t", "gx", "gy", "gz", "ax", "ay", "az")
OUT_HEADER = "t,qw,qx,qy,qz,roll_deg,pitch_deg"


def read_columns(in_path, columns) -> np.ndarray:
    """The named ``columns`` of a CSV with a header row, in that order."""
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

    Every filter key from ``config`` (default: defaults.toml), ``mode`` and ``beta`` over it.
    ``progress(done, total)`` is called every ~1 % of the rows and at the end."""
    cfg = config or load_fusion_config()
    changes = {k: v for k, v in (("mode", mode), ("beta", beta)) if v is not None}
    settings = filter_settings(cfg, **changes)      # refuses an unknown mode
    if raw:
        if calibration is None:
            raise ValueError("raw=True needs a calibration")
        run_cfg = dict(cfg, filter={**cfg["filter"], **changes})
        out = orient_raw(read_columns(in_path, RAW_COLUMNS), calibration, run_cfg,
                         imu_to_torso=imu_to_torso, progress=progress)
    else:
        rows = read_columns(in_path, PHYS_COLUMNS)
        out = with_angles(rows[:, 0], orient_samples(rows[:, 0], rows[:, 1:4], rows[:, 4:7], settings,
                                                     no_z_gyro=no_z_gyro, progress=progress))
    np.savetxt(out_path, out, delimiter=",", header=OUT_HEADER, comments="", fmt="%.9g")
    if progress is not None:
        progress(len(out), len(out))
    return len(out)


def add_orient_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("input", help="CSV: t,gx,gy,gz,ax,ay,az (or raw counts with --raw)")
    parser.add_argument("output", help="CSV out: t,qw,qx,qy,qz,roll_deg,pitch_deg")
    parser.add_argument("--mode", choices=FILTER_MODES, default=None, help="filter mode (default from config)")
    parser.add_argument("--beta", type=float, default=None, help="Madgwick gain β (default from config)")
    parser.add_argument("--no-z-gyro", action="store_true", help="ignore gz (emulate the 2-axis VS-IX001)")
    parser.add_argument("--raw", action="store_true", help="input is VS-IX001 counts; needs --calibration")
    parser.add_argument("--calibration", default=None, help="calibration TOML (with --raw)")
    parser.add_argument("--config", default=None,
                        help="fusion config TOML over the defaults (only keys of defaults.toml)")
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    return parser


def run_orient(args) -> int:
    import sys
    from robovie.calibration import load_calibration

    try:
        cfg = load_fusion_config(args.config)
    except ConfigError as e:          # a misspelt key, a wrong type, a missing file: named
        print(f"robovie orient: {args.config}: {e}", file=sys.stderr)
        return 2
    cal = load_calibration(args.calibration) if args.calibration else None
    if args.raw and cal is None:
        print("robovie orient: --raw needs --calibration", file=sys.stderr)
        return 2

    def progress(done, total):
        print(f"\r{done}/{total}", end="" if done < total else "\n", file=sys.stderr)

    orient_csv(args.input, args.output, mode=args.mode, beta=args.beta, no_z_gyro=args.no_z_gyro,
               raw=args.raw, calibration=cal, progress=None if args.quiet else progress, config=cfg)
    return 0
