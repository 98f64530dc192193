"""Acceleration compensation of the known walk in fusion: measurements (bench/results/accel_comp.md).

For each run (lockstep, MuJoCo body, randomised robot) at the monitor rate (50 Hz) while walking:

* fusion's roll / pitch error against the torso's truth (RMS, mean);
* the accelerometer's deviation from the gravity direction: the body's specific force ``f``
  (torso frame, noise-free, the 5 ms mean the board samples) against ``R^T g ẑ``: the angle
  (roll-like: about x, from the y component; pitch-like: about y, from x), and the torso's
  own linear acceleration ``a = f − R^T g ẑ``;
* the prediction of :class:`robovie.fusion.walk_accel.WalkAccelTable` at the walk time
  (with lags 0..60 ms): per axis correlation, residual RMS and share of variance explained.

    PYTHONPATH=src .venv/bin/python bench/accel_comp.py --runs flat:0,incline_downhill:0 [--set fusion:...]
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from robovie.frames import GRAVITY_M_S2


def one_run(scenario: str, seed: int, slope: float | None, duration_s: float, overrides=(), oracle=()):
    from robovie.physics.lockstep import run_lockstep
    rec, hi = [], []

    def on_tick(t, body):
        rec.append((body.torso_matrix().copy(), body.imu_inputs()[0]))
        if not hasattr(body, "_bench_wrapped"):
            # what the board reads at every board step (200 Hz): the specific force with its time
            # and the torso's attitude then (a bench observer only, the body is unchanged)
            inner = body.imu_inputs

            def imu_inputs():
                out = inner()
                hi.append((body.t_s, body.torso_matrix().copy(), out[0].copy()))
                return out
            body.imu_inputs = imu_inputs
            body._bench_wrapped = True

    s = run_lockstep(scenario, seed, slope_deg=slope, robot="randomised", duration_s=duration_s, trace=True,
                     on_tick=on_tick, overrides=list(overrides), oracle=tuple(oracle))
    rows = s.extra["trace"]
    n = min(len(rows), len(rec))
    wt = np.array([np.nan if r["walk_t"] is None else r["walk_t"] for r in rows[:n]])
    R = np.array([x[0] for x in rec[:n]])
    f = np.array([x[1] for x in rec[:n]])
    g_t = np.einsum("kji,j->ki", R, np.array([0.0, 0.0, GRAVITY_M_S2]))   # R^T g ẑ
    a = f - g_t
    fr = np.array([r["fusion_roll_deg"] for r in rows[:n]])
    fp = np.array([r["fusion_pitch_deg"] for r in rows[:n]])
    tr = np.array([r["torso_roll_deg"] for r in rows[:n]])
    tp = np.array([r["torso_pitch_deg"] for r in rows[:n]])
    starts = [r["t"] - r["walk_t"] for r in rows[:n] if r["walk_t"] is not None]
    walk_start = starts[0] if starts else np.nan
    th = np.array([x[0] for x in hi])
    Rh = np.array([x[1] for x in hi])
    fh = np.array([x[2] for x in hi])
    gh = np.einsum("kji,j->ki", Rh, np.array([0.0, 0.0, GRAVITY_M_S2]))
    return dict(summary=s, walk_t=wt, hi_t=th, hi_walk_t=th - walk_start, hi_f=fh, hi_g_t=gh, hi_a=fh - gh, f=f, g_t=g_t, a=a, err_roll=fr - tr, err_pitch=fp - tp)


def accel_angles_deg(v):
    """(roll-like, pitch-like) direction of a specific-force vector in the torso frame (deg):
    the roll an accelerometer-only estimate would read (atan2(f_y, f_z)) and the pitch
    (atan2(-f_x, |f_yz|))."""
    return (np.degrees(np.arctan2(v[:, 1], v[:, 2])),
            np.degrees(np.arctan2(-v[:, 0], np.hypot(v[:, 1], v[:, 2]))))


def analyse(r, table, lags_s=(0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06), skip_s=1.0):
    w = np.isfinite(r["walk_t"]) & (np.nan_to_num(r["walk_t"], nan=-1) >= skip_s)
    out = {"n": int(w.sum()), "fell": r["summary"].fell, "fall_t_s": r["summary"].fall_t_s}
    if w.sum() < 10:
        return out
    er, ep = r["err_roll"][w], r["err_pitch"][w]
    out.update(fusion_roll_rms=float(np.sqrt(np.mean(er ** 2))), fusion_pitch_rms=float(np.sqrt(np.mean(ep ** 2))),
               fusion_roll_mean=float(er.mean()), fusion_pitch_mean=float(ep.mean()))
    fr, fpi = accel_angles_deg(r["f"][w])
    gr, gp = accel_angles_deg(r["g_t"][w])
    out.update(acc_dev_roll_rms=float(np.sqrt(np.mean((fr - gr) ** 2))),
               acc_dev_pitch_rms=float(np.sqrt(np.mean((fp_ := fpi - gp) ** 2))))
    a = r["a"][w]
    out["lin_acc_rms_m_s2"] = np.sqrt(np.mean(a ** 2, axis=0)).round(3).tolist()
    best = None
    per_lag = {}
    for lag in lags_s:
        table.lag_s = lag
        p = np.array([table.at_m_s2(t) for t in r["walk_t"][w]])
        res = a - p
        expl = 1.0 - np.var(res, axis=0) / np.var(a, axis=0)
        corr = [float(np.corrcoef(a[:, i], p[:, i])[0, 1]) for i in range(3)]
        # the accelerometer's direction after subtracting the prediction
        cr, cp = accel_angles_deg(r["f"][w] - p)
        per_lag[lag] = dict(explained=expl.round(3).tolist(), corr=np.round(corr, 3).tolist(),
                            resid_rms=np.sqrt(np.mean(res ** 2, axis=0)).round(3).tolist(),
                            comp_dev_roll_rms=float(np.sqrt(np.mean((cr - gr) ** 2))),
                            comp_dev_pitch_rms=float(np.sqrt(np.mean((cp - gp) ** 2))))
        if best is None or expl[1] > per_lag[best]["explained"][1]:
            best = lag
    out["per_lag"] = per_lag
    out["best_lag_y"] = best
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", required=True, help="scenario:seed[:slope],... e.g. flat:0,incline_downhill:1:10")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--set", action="append", default=[], help="SERVICE:section.key=value")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    from robovie.fusion.walk_accel import WalkAccelTable
    from robovie.robot_model import load_robot_model
    from robovie.walk import load_walk
    model = load_robot_model()
    table = WalkAccelTable(load_walk("default", model=model), model)
    results = {}
    for spec in args.runs.split(","):
        parts = spec.split(":")
        scen, seed = parts[0], int(parts[1])
        slope = float(parts[2]) if len(parts) > 2 else None
        r = one_run(scen, seed, slope, args.duration, args.set)
        res = analyse(r, table)
        results[spec] = res
        print(spec, json.dumps({k: v for k, v in res.items() if k != "per_lag"}), flush=True)
        for lag, v in res.get("per_lag", {}).items():
            print(f"   lag {lag:.2f}: {json.dumps(v)}", flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(results, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
