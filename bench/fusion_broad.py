"""BROAD benchmark of the fusion modes (inclination RMSE, the dataset README's metric).

Per trial and mode, with the full gyro and with gyr[:, 2] dropped (the VS-IX001 has no Z
gyro), against VQF fed the same inputs. β is swept; the table uses, per configuration,
the β with the lowest mean RMSE over the trials (the sweep is reported too).

    .venv/bin/python bench/fusion_broad.py [--quick]

Writes bench/results/fusion_broad.md and .json. A few minutes on one core.
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from robovie.fusion.madgwick import OrientationFilter

DATA = Path(os.environ.get("BROAD_DIR", "/work/shared/data/broad"))
OUT = Path(__file__).resolve().parent / "results"


def inclination_rmse_deg(q_est, q_true, movement):
    """README metric: e = q_est ⊗ q_true*, 2·acos(sqrt(e_w² + e_z²)), RMSE over movement."""
    a, b = q_est, q_true
    bw, bx, by, bz = b[:, 0], -b[:, 1], -b[:, 2], -b[:, 3]
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    ew = aw * bw - ax * bx - ay * by - az * bz
    ez = aw * bz + ax * by - ay * bx + az * bw
    err = 2.0 * np.arccos(np.clip(np.sqrt(ew * ew + ez * ez), 0.0, 1.0))
    ok = (movement == 1) & np.all(np.isfinite(q_true), axis=1)
    return math.degrees(math.sqrt(float(np.mean(err[ok] ** 2))))


def run_filter(mode, beta, t, gyr, acc, **kw):
    f = OrientationFilter(mode=mode, beta=beta, max_gap_s=1.0, **kw)
    out = np.empty((len(t), 4))
    g = gyr.tolist()
    a = acc.tolist()
    tl = t.tolist()
    upd = f.update
    for i in range(len(tl)):
        upd(tl[i], g[i], a[i])
        out[i] = f.q
    return out


def run_vqf(gyr, acc, ts):
    from vqf import VQF
    v = VQF(ts)
    r = v.updateBatch(np.ascontiguousarray(gyr, dtype=float), np.ascontiguousarray(acc, dtype=float))
    return r["quat6D"]


def load_trials():
    trials = []
    for p in sorted(glob.glob(str(DATA / "*.npz"))):
        d = np.load(p)
        fs = float(d["sampling_rate"])
        n = d["gyr"].shape[0]
        trials.append(dict(name=Path(p).stem, t=np.arange(n) / fs, ts=1.0 / fs,
                           gyr=d["gyr"].astype(float), acc=d["acc"].astype(float),
                           quat=d["quat"].astype(float), movement=d["movement"]))
    return trials


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer β values")
    ap.add_argument("--betas", default=None, help="comma-separated β sweep")
    ap.add_argument("--gravity-rate-gains", default="0.5", help="projected+gravity-rate variant gains")
    args = ap.parse_args()
    betas = [float(b) for b in args.betas.split(",")] if args.betas else (
        [0.03, 0.1, 0.3] if args.quick else [0.02, 0.05, 0.1, 0.2, 0.4])
    gr_gains = [float(x) for x in args.gravity_rate_gains.split(",") if x]
    trials = load_trials()
    # configuration name -> (mode, drop gz, extra kwargs)
    configs = {
        "full / 3-axis gyro": ("full", False, {}),
        "projected / 3-axis gyro": ("projected", False, {}),
        "full / gz dropped": ("full", True, {}),
        "thesis / gz dropped": ("thesis", True, {}),
        "projected / gz dropped": ("projected", True, {}),
        # filter-level rest detection + gyro-bias learning (defaults.toml filter.rest_*)
        "full+rest / 3-axis gyro": ("full", False, {"rest_gyro_rad_s": 0.035}),
        "projected+rest / gz dropped": ("projected", True, {"rest_gyro_rad_s": 0.035}),
    }
    for k in gr_gains:
        configs[f"projected+gravity-rate k={k:g} / gz dropped"] = (
            "projected", True, {"gravity_rate_gain": k, "gravity_rate_tau_s": 0.05})
    sweep = {c: {b: {} for b in betas} for c in configs}
    t0 = time.time()
    for tr in trials:
        gyr2 = tr["gyr"].copy()
        gyr2[:, 2] = 0.0
        for c, (mode, drop, kw) in configs.items():
            for b in betas:
                q = run_filter(mode, b, tr["t"], gyr2 if drop else tr["gyr"], tr["acc"], **kw)
                sweep[c][b][tr["name"]] = inclination_rmse_deg(q, tr["quat"], tr["movement"])
        print(f"{tr['name']}: {time.time() - t0:.0f}s", flush=True)
    vqf = {"VQF / 3-axis gyro": {}, "VQF / gz dropped": {}}
    for tr in trials:
        gyr2 = tr["gyr"].copy()
        gyr2[:, 2] = 0.0
        vqf["VQF / 3-axis gyro"][tr["name"]] = inclination_rmse_deg(run_vqf(tr["gyr"], tr["acc"], tr["ts"]), tr["quat"], tr["movement"])
        vqf["VQF / gz dropped"][tr["name"]] = inclination_rmse_deg(run_vqf(gyr2, tr["acc"], tr["ts"]), tr["quat"], tr["movement"])

    names = [tr["name"] for tr in trials]
    best = {}
    for c in configs:
        means = {b: float(np.mean([sweep[c][b][n] for n in names])) for b in betas}
        b_best = min(means, key=means.get)
        best[c] = dict(beta=b_best, per_trial=sweep[c][b_best], mean=means[b_best], sweep_mean=means)
    for c, per in vqf.items():
        best[c] = dict(beta=None, per_trial=per, mean=float(np.mean(list(per.values()))), sweep_mean={})

    cols = list(best)
    lines = ["# BROAD inclination RMSE (deg), movement phases", "",
             f"`bench/fusion_broad.py`; {len(trials)} trials from {DATA}; metric from the dataset README. "
             "Madgwick modes use, per configuration, the β with the lowest mean over trials (sweep below). "
             "`thesis` ignores gz by construction (ω_z = 0, §6.2.3), so only its gz-dropped row is shown. "
             f"Run time {time.time() - t0:.0f} s.", ""]
    short = [c.replace(" / ", "<br>") for c in cols]
    lines.append("| trial | " + " | ".join(short) + " |")
    lines.append("|---|" + "---|" * len(cols))
    for n in names:
        lines.append(f"| {n} | " + " | ".join(f"{best[c]['per_trial'][n]:.2f}" for c in cols) + " |")
    lines.append("| **mean** | " + " | ".join(f"**{best[c]['mean']:.2f}**" for c in cols) + " |")
    lines.append("| β | " + " | ".join("-" if best[c]["beta"] is None else f"{best[c]['beta']:g}" for c in cols) + " |")
    lines += ["", "## β sweep (mean RMSE over trials, deg)", "",
              "| configuration | " + " | ".join(f"β={b:g}" for b in betas) + " |",
              "|---|" + "---|" * len(betas)]
    for c in configs:
        lines.append(f"| {c} | " + " | ".join(f"{best[c]['sweep_mean'][b]:.2f}" for b in betas) + " |")
    from robovie.fusion import load_fusion_config
    dcfg = load_fusion_config()["filter"]
    dname = f"{dcfg['mode']}{'+rest' if dcfg.get('rest_gyro_rad_s', 0.0) > 0 else ''} / gz dropped"
    if dname in configs and dcfg["beta"] in betas and dcfg.get("gravity_rate_gain", 0.0) == 0.0:
        lines += ["", f"## Default config (mode `{dcfg['mode']}`, β = {dcfg['beta']:g}, defaults.toml) vs VQF, gz dropped", "",
                  "| trial | default | VQF gz dropped | default better |", "|---|---|---|---|"]
        for n in names:
            a, v = sweep[dname][dcfg["beta"]][n], vqf["VQF / gz dropped"][n]
            lines.append(f"| {n} | {a:.2f} | {v:.2f} | {'yes' if a < v else 'no'} |")
    text = "\n".join(lines) + "\n"
    OUT.mkdir(exist_ok=True)
    (OUT / "fusion_broad.md").write_text(text)
    (OUT / "fusion_broad.json").write_text(json.dumps(
        {"betas": betas, "best": best, "sweep": {c: {str(b): v for b, v in s.items()} for c, s in sweep.items()}},
        indent=1))
    print(text)


if __name__ == "__main__":
    main()
