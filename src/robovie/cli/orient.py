"""``robovie orient``: offline orientation of a CSV of IMU samples (the same filter
factory as the fusion service and the benches, robovie.fusion)."""
from __future__ import annotations

import argparse

from robovie.fusion.madgwick import FILTER_MODES
from robovie.fusion import load_fusion_config
from robovie.fusion.offline import orient_csv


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

