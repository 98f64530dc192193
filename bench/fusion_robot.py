"""Fusion accuracy on the simulated robot (issue acceptance): torso inclination RMSE vs truth.

In-process, lockstep: the simulated board (`robovie.sim.factory.build_board`, every VS-IX001
quirk on) → FusionStage (what the fusion service runs) at 200 Hz, compared with the
board's truth; `vgyro` variants feed `robovie.sim.vgyro.VisualGyroSim` (what `robovie
vgyro-sim` publishes) from the truth. Scenarios as `robovie sim --scenario`; the walk
starts after `stand_s` + `blend_s` (sim.toml). Writes bench/results/fusion_robot.md.

    .venv/bin/python bench/fusion_robot.py [--seconds 15] [--quick] [--set KEY=VALUE ...]
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from robovie import protocol as P
from robovie.frames import quat_conjugate, quat_multiply, remove_heading
from robovie.robot_model import load_robot_model
from robovie.sim.clock import ManualClock
from robovie.sim.factory import build_board, default_spec
from robovie.sim.vgyro import VisualGyroSim
from robovie.stages.config import service_config
from robovie.stages.fusion import FusionStage

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["flat", "hand_tilt", "fixed:pitch_deg=10", "fixed:pitch_deg=-10", "fixed:roll_deg=10",
             "fixed:roll_deg=-10", "flat_then_incline"]
VARIANTS = {  # name → fusion --set overrides
    "default": [],
    "default, previous walking settings (β 0.05, direction-only accelerometer, no walking leak)": [
        "filter.tilt_beta_walking=0.05", "filter.tilt_acc_vector_mean=false", "bias.walking_leak_tau_s=0.0"],
    "default, no walking leak (bias.walking_leak_tau_s 0)": ["bias.walking_leak_tau_s=0.0"],
    "default, direction-only accelerometer (tilt_acc_vector_mean off)": ["filter.tilt_acc_vector_mean=false"],
    "projected mode (Madgwick, the previous default)": ['filter.mode="projected"'],
    "projected + vgyro": ['filter.mode="projected"', "fusion.use_vgyro=true"],
    "default, zero-axis samples used": ["conditioning.skip_zero_accel=false"],
    "standing-only bias (no removal when standing)": ["bias.standing_removal=false"],
    "no bias removal at all": ['fusion.bias_mode="standing"', "bias.standing_removal=false"],
    "thesis path (thesis mode, offset only, no rest/rail/bound/boost/zero skip, no mounting)": [
        'filter.mode="thesis"', "conditioning.skip_zero_accel=false",
        'fusion.bias_mode="standing"', "bias.standing_removal=false", "rest.enabled=false",
        "conditioning.reject_adc_rail=false", "bias.max_rate_deg_s=0.0", "filter.init_s=0.0"],
    "default + vgyro": ["fusion.use_vgyro=true"],
    "no bias removal + vgyro": ['fusion.bias_mode="standing"', "bias.standing_removal=false",
                                "fusion.use_vgyro=true"],
}


def inclination_error_deg(q_est, q_true) -> float:
    """Angle of the heading-free error rotation (roll/pitch error, yaw ignored)."""
    e = quat_multiply(remove_heading(q_est), quat_conjugate(remove_heading(q_true)))
    e = remove_heading(e)
    return math.degrees(2.0 * math.atan2(math.sqrt(e[1] ** 2 + e[2] ** 2), abs(e[0])))


def run(scenario: str, sets: list[str], seconds: float, seed: int = 0, mounting: bool = True,
        start_error_deg: float = 0.0, skip_s: float = 0.0):
    clock = ManualClock()
    board = build_board(default_spec(scenario=scenario, seed=seed), clock)
    cfg = service_config("fusion", ["fusion.use_vgyro=false", *sets])
    fs = FusionStage(cfg)
    if not mounting:
        from dataclasses import replace
        from robovie.fusion.pipeline import FusionCore
        cal = replace(fs.core.calibration, acc_mounting_rotvec_deg=(0.0, 0.0, 0.0))
        fs.core = FusionCore(cal, config=cfg)      # its own filter, of the same settings (use_vgyro is off)
    cam = VisualGyroSim(15.0, 0.05, 0.5, 1) if cfg["fusion"]["use_vgyro"] else None
    model = load_robot_model()
    errs, ts = [], []
    for k in range(int(seconds * 200)):
        clock.advance(0.005)
        ax, ay, az, gx, gy = P.parse_imu_reply(board.handle(P.read_imu_packet())[0])
        status = P.parse_var_reply(board.handle(P.read_var_packet(model.status_var))[0])[1]
        t = 1000.0 + k * 0.005
        o = fs.on_raw(dict(t=t, acc_x_counts=ax, acc_y_counts=ay, acc_z_counts=az, gyro_x_counts=gx,
                           gyro_y_counts=gy, pose_status=status))
        tr = board.truth()
        if k == 1 and start_error_deg:
            from robovie.frames import quat_from_roll_pitch
            fs.core.filter.q = tuple(quat_multiply(quat_from_roll_pitch(math.radians(start_error_deg), 0.0),
                                                   np.asarray(tr["torso_quat"])).tolist())
        if cam is not None:
            cam.on_truth(t, tr["torso_quat"])
            for tc, q in cam.due(t):
                fs.on_vgyro(dict(t=tc, quat_wxyz=q), t)
        if o is None:
            continue
        ts.append(t - 1000.0)
        errs.append(inclination_error_deg(np.asarray(o["quat_wxyz"]), np.asarray(tr["torso_quat"])))
    ts, errs = np.array(ts), np.array(errs)
    m = ts >= skip_s
    return float(np.sqrt(np.mean(errs[m] ** 2))), float(np.max(errs[m])), ts, errs


def convergence_time_s(ts, errs, within_deg=1.5) -> float:
    """First time after which the error stays below ``within_deg``."""
    bad = np.nonzero(errs > within_deg)[0]
    return 0.0 if bad.size == 0 else float(ts[min(bad[-1] + 1, len(ts) - 1)] - ts[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--quick", action="store_true", help="default variant only, no file written")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--scenario", action="append")
    a = ap.parse_args(argv)
    scenarios = a.scenario or SCENARIOS
    variants = {"default": []} if a.quick else VARIANTS
    t0 = time.monotonic()
    rows = []
    for vname, sets in variants.items():
        row = [vname]
        for sc in scenarios:
            rmse, mx, _, _ = run(sc, sets + a.set, a.seconds)
            row.append(f"{rmse:.2f} ({mx:.1f})")
            print(f"{vname:60s} {sc:22s} RMSE {rmse:.2f}  max {mx:.1f}", flush=True)
        rows.append(row)
    if a.quick:
        return 0
    row = ["default, calibration without the mounting correction"]
    for sc in scenarios:
        rmse, mx, _, _ = run(sc, a.set, a.seconds, mounting=False)
        row.append(f"{rmse:.2f} ({mx:.1f})")
    rows.append(row)
    conv = []
    for name, sets in (("β ramp (default: beta_init 1.0 over 1 s)", []),
                       ("no ramp (base β throughout)", ["filter.init_s=0.0"])):
        _, _, ts, errs = run("flat", sets + a.set, 4.0, start_error_deg=30.0)
        m = ts < 3.0   # at rest, before the walk starts
        conv.append((name, convergence_time_s(ts[m], errs[m], 1.0)))
    lines = ["# Fusion on the simulated robot: torso inclination RMSE vs truth (deg)", "",
             f"`bench/fusion_robot.py`, {a.seconds:g} s per run at 200 Hz, lockstep, board `sim_default` with every "
             "VS-IX001 quirk on (misalignment, zeros, scales, noise, gyro offset and its shift under tilt, "
             "dropouts, 12-bit clip), seed 0, kinematic body; the walk starts after 3 s of rest "
             "(`sim.stand_s` + `sim.blend_s`). Cell: RMSE (max). Error = angle of the heading-free "
             "error rotation. Acceptance: ≤ 1.5°.", "",
             "| variant | " + " | ".join(f"`{s}`" for s in scenarios) + " |",
             "|---|" + "---|" * len(scenarios)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    from robovie.fusion import load_fusion_config
    fc = load_fusion_config()
    tilt = fc["filter"]["mode"] == "tilt"
    sb = fc["filter"]["tilt_beta_standing"] if tilt else fc["filter"]["beta_standing"]
    wb = fc["filter"]["tilt_beta_walking"] if tilt else fc["filter"]["beta"]
    lines += ["", f"Variants: *default* = defaults.toml (`filter.mode` {fc['filter']['mode']}, β "
              f"{wb:g} walking / {sb:g} standing, |a|-weighted accelerometer (tilt), rest detector, "
              "ADC-rail rejection, zero-axis skip, |ω| bound, fast initial gain, mounting correction; "
              f"`bias.standing_removal` {str(fc['bias']['standing_removal']).lower()}), `fusion.bias_mode=auto`. "
              "*vgyro*: the simulated visual gyroscope (15 Hz, 50 ms latency, 0.5° noise) as `robovie vgyro-sim`.",
              "", "The walking β 0.1 (was 0.05) costs RMSE here and buys a smaller *mean* error, which is what the "
              "slope estimate and the corrector integrate: in-process closed loop walking on 10° with corrections, "
              "seeds 0-3, fusion mean pitch error ≤ 0.17° and torso mean -0.12..+0.01° (β 0.05 with the |a| weighting: up to "
              "+0.49°, torso -0.21..+0.08°; the previous default, seeds 0-1: +0.46/+0.57°, torso -0.54/-0.29°); see `filter.tilt_beta_walking` in defaults.toml. "
              "The walking leak costs `hand_tilt` and `flat_then_incline` (a slow tilt while walking leaks with the errors) "
              "and is what makes fusion work on the MuJoCo body (`bias.walking_leak_tau_s` in defaults.toml).",
              "", "## Convergence from a 30° roll error (flat, at rest; ≥ 3.0 = not within 3 s)", "",
              "| gain | time until the error stays < 1° (s) |", "|---|---|"]
    lines += [f"| {n} | {c:.2f} |" for n, c in conv]
    lines += ["", f"Run time {time.monotonic() - t0:.0f} s.", ""]
    out = ROOT / "bench/results/fusion_robot.md"
    out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
