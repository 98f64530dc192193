"""Acceleration compensation of the known walk in fusion: measurements (bench/results/accel_comp.md).

For each run (lockstep, MuJoCo body, randomised robot), while walking:

* fusion's roll / pitch error against the torso's truth at the monitor rate (50 Hz): RMS, mean,
  and the roll error's gait-locked part (its mean per 1/20 of the walk cycle);
* at the board rate (200 Hz: what the board reads, a bench observer wraps ``imu_inputs``), over
  centred means of 5 / 50 / 200 ms: the torso's own linear acceleration ``a = f − Rᵀ g ẑ`` (``f`` the
  body's specific force, torso frame, before the VS-IX001 quirk model), the accelerometer's direction
  deviation from gravity (roll-like atan2(f_y, f_z), pitch-like), before and after subtracting the
  configured share of the prediction;
* the prediction of :class:`robovie.fusion.walk_accel.WalkAccelTable` at lags 0..60 ms: per axis
  correlation and share of the truth's variance explained.

    PYTHONPATH=src .venv/bin/python bench/accel_comp.py --runs flat:0,incline_downhill:1:10 [--configs off,comp]
        [--set fusion:...] [--out FILE.json]
"""
from __future__ import annotations

import argparse
import json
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
    """(roll-like, pitch-like) direction of specific-force vectors in the torso frame (deg): the roll
    an accelerometer-only estimate reads (atan2(f_y, f_z)) and the pitch (atan2(-f_x, |f_yz|))."""
    return (np.degrees(np.arctan2(v[:, 1], v[:, 2])),
            np.degrees(np.arctan2(-v[:, 0], np.hypot(v[:, 1], v[:, 2]))))


def _mean_filter(x, n):
    """Centred moving mean over n samples, per column (n = 1: unchanged)."""
    if n <= 1:
        return x
    k = np.ones(n) / n
    return np.stack([np.convolve(x[:, i], k, mode="same") for i in range(x.shape[1])], 1)


def _rms(x, axis=None):
    return np.sqrt(np.mean(np.asarray(x) ** 2, axis=axis))


def analyse(r, table, gain=(0.0, 1.0, 0.0), windows_ms=(5, 50, 200), lags_s=(0.0, 0.02, 0.04, 0.06),
            skip_s=1.0):
    """Section 1-3 numbers of one run: fusion's error at the monitor rate (walk time ≥ skip_s), and at the
    board rate per centred-mean window the linear acceleration, the prediction's fit per lag and the
    accelerometer's direction deviation before / after subtracting ``gain`` × prediction (at table.lag_s)."""
    w = np.nan_to_num(r["walk_t"], nan=-1.0) >= skip_s
    out = {"fell": r["summary"].fell, "fall_t_s": r["summary"].fall_t_s}
    er, ep = r["err_roll"][w], r["err_pitch"][w]
    ph = np.floor((r["walk_t"][w] % 1.0) * 20).astype(int)
    prof = np.array([er[ph == k].mean() if np.any(ph == k) else 0.0 for k in range(20)])
    out.update(fusion_roll_rms=float(_rms(er)), fusion_roll_gait_locked_rms=float(_rms(prof[ph])),
               fusion_roll_mean=float(er.mean()), fusion_pitch_rms=float(_rms(ep)), fusion_pitch_mean=float(ep.mean()))
    wt = r["hi_walk_t"]
    hw = wt >= skip_s

    def predicted(lag_s):
        lag0, table.lag_s = table.lag_s, lag_s
        try:
            return np.array([table.at_m_s2(t) if t >= 0 else np.zeros(3) for t in wt])
        finally:
            table.lag_s = lag0
    pred = {lag: predicted(lag) for lag in lags_s}
    p_used = predicted(table.lag_s) * np.asarray(gain)
    for n_ms in windows_ms:
        n = max(1, int(round(n_ms / 5)))
        f, g = _mean_filter(r["hi_f"], n)[hw], _mean_filter(r["hi_g_t"], n)[hw]
        a = f - g
        fr, fp = accel_angles_deg(f)
        gr, gp = accel_angles_deg(g)
        cr, cp = accel_angles_deg(_mean_filter(r["hi_f"] - p_used, n)[hw])
        row = {"lin_acc_rms_m_s2": _rms(a, 0).round(3).tolist(),
               "acc_roll_dev_rms_deg": float(_rms(fr - gr)), "acc_pitch_dev_rms_deg": float(_rms(fp - gp)),
               "comp_roll_dev_rms_deg": float(_rms(cr - gr)), "comp_pitch_dev_rms_deg": float(_rms(cp - gp))}
        for lag, p in pred.items():
            pl = _mean_filter(p, n)[hw]
            res = a - pl
            row[f"lag_{lag:.2f}"] = {
                "corr": [round(float(np.corrcoef(a[:, i], pl[:, i])[0, 1]), 3) for i in range(3)],
                "explained": (1.0 - np.var(res, axis=0) / np.var(a, axis=0)).round(3).tolist(),
                "pred_rms_m_s2": _rms(pl, 0).round(3).tolist()}
        out[f"window_{n_ms}ms"] = row
    return out


CONFIGS = {"off": [], "comp": ["fusion:conditioning.walk_accel_comp=true"],
           "comp_beta0.3": ["fusion:conditioning.walk_accel_comp=true", "fusion:filter.tilt_beta_walking=0.3"],
           "beta0.3": ["fusion:filter.tilt_beta_walking=0.3"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", required=True, help="scenario:seed[:slope],... e.g. flat:0,incline_downhill:1:10")
    ap.add_argument("--configs", default="off", help=f"comma list of {list(CONFIGS)}")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--set", action="append", default=[], help="SERVICE:section.key=value (on top of each config)")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    from robovie.fusion import load_fusion_config
    from robovie.fusion.walk_accel import WalkAccelTable
    from robovie.robot_model import load_robot_model
    from robovie.walk import load_walk
    c = load_fusion_config()["conditioning"]
    model = load_robot_model()
    table = WalkAccelTable(load_walk("default", model=model), model, n=c["walk_accel_table_samples"],
                           double_support_m=c["walk_accel_double_support_m"], lag_s=c["walk_accel_lag_s"])
    results = {}
    for cname in args.configs.split(","):
        for spec in args.runs.split(","):
            parts = spec.split(":")
            scen, seed = parts[0], int(parts[1])
            slope = float(parts[2]) if len(parts) > 2 else None
            r = one_run(scen, seed, slope, args.duration, CONFIGS[cname] + args.set)
            res = analyse(r, table, gain=c["walk_accel_gain"])
            results[f"{cname}|{spec}"] = res
            print(f"{cname}|{spec}", json.dumps(res), flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(results, fh, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
