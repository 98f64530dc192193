"""BROAD benchmark of the fusion modes (inclination RMSE, the dataset README's metric).

Every filter is built by ``make_filter`` from defaults.toml ``[filter]`` plus the changes a
row names, nothing else. The headline table is the shipped configuration per mode (no change
but the mode): the figures ``robovie orient --mode M`` gives on the same data (the test
tests/unit/test_fusion_offline.py checks that). Then the variants, each with the feature under
test switched as its name says, per trial and mode, with the full gyro and with gyr[:, 2]
dropped (the VS-IX001 has no Z gyro), against VQF fed the same inputs; β is swept and the
table uses, per variant, the β with the lowest mean RMSE over the trials (the sweep is
reported too). The last table is the shipped default (mode from defaults.toml) vs VQF, both
with gz dropped.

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

from robovie.fusion import load_fusion_config
from robovie.fusion.offline import orient_samples
from robovie.fusion.settings import filter_settings

# the shared data beside the clone (../shared, as CI has it); BROAD_DIR overrides
DATA = Path(os.environ.get("BROAD_DIR", Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"))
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


def run_filter(t, gyr, acc, **changes):
    """Quaternions (n, 4) of the filter ``make_filter(defaults.toml [filter] + changes)``, through
    the batch function ``robovie orient`` runs (robovie.fusion.offline.orient_samples)."""
    return orient_samples(t, gyr, acc, filter_settings(**changes))


_TRIALS = None


def _rmse_job(job):
    """RMSE of one (trial, gz dropped, [filter] changes) run; trials loaded once per process."""
    global _TRIALS
    if _TRIALS is None:
        _TRIALS = {t["name"]: t for t in load_trials()}
    name, drop, changes = job
    tr = _TRIALS[name]
    gyr = tr["gyr"].copy()
    if drop:
        gyr[:, 2] = 0.0
    return inclination_rmse_deg(run_filter(tr["t"], gyr, tr["acc"], **changes), tr["quat"], tr["movement"])


def _run_jobs(jobs, n_proc):
    if n_proc <= 1:
        return [_rmse_job(j) for j in jobs]
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(n_proc) as ex:
        return list(ex.map(_rmse_job, jobs))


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
    ap.add_argument("--trials", default=None, help="comma-separated trial number prefixes (e.g. 01,11,14)")
    ap.add_argument("--betas", default=None, help="comma-separated β sweep")
    ap.add_argument("--gravity-rate-gains", default="0.5", help="projected+gravity-rate variant gains")
    ap.add_argument("--jobs", type=int, default=1, help="processes (runs are independent; same figures)")
    args = ap.parse_args()
    betas = [float(b) for b in args.betas.split(",")] if args.betas else (
        [0.03, 0.1, 0.3] if args.quick else [0.02, 0.05, 0.1, 0.2, 0.4])
    gr_gains = [float(x) for x in args.gravity_rate_gains.split(",") if x]
    trials = load_trials()
    if args.trials:
        trials = [t for t in trials if t["name"][:2] in args.trials.split(",")]
    names = [tr["name"] for tr in trials]
    dflt = load_fusion_config()["filter"]
    t0 = time.time()
    # headline: the shipped configuration per mode, every key from defaults.toml (β too)
    shipped_rows = {"full / 3-axis gyro": ("full", False), "projected / 3-axis gyro": ("projected", False),
                    "thesis / gz dropped": ("thesis", True), "tilt / gz dropped": ("tilt", True)}
    shipped = {c: {} for c in shipped_rows}
    jobs, where = [], []
    for n in names:
        for c, (mode, drop) in shipped_rows.items():
            jobs.append((n, drop, {"mode": mode}))
            where.append((shipped[c], n))
    # variant name -> (mode, drop gz, [filter] changes over defaults.toml). "+rest": filter-level
    # rest detection (filter.rest_gyro_rad_s from defaults.toml), "+lp": the inertial-frame
    # accelerometer low-pass (filter.acc_lp_tau_s); without them those keys are 0. The fast
    # initial ramp (init_s, beta_init) and every other key stay as shipped.
    rest, lp = dflt["rest_gyro_rad_s"], dflt["acc_lp_tau_s"]
    off = {"rest_gyro_rad_s": 0.0, "acc_lp_tau_s": 0.0, "gravity_rate_gain": 0.0}
    configs = {
        "full / 3-axis gyro": ("full", False, off),
        "projected / 3-axis gyro": ("projected", False, off),
        "full / gz dropped": ("full", True, off),
        "thesis / gz dropped": ("thesis", True, off),
        "projected / gz dropped": ("projected", True, off),
        "full+rest / 3-axis gyro": ("full", False, {**off, "rest_gyro_rad_s": rest}),
        "full+rest+lp / 3-axis gyro": ("full", False, {**off, "rest_gyro_rad_s": rest, "acc_lp_tau_s": lp}),
        "full+rest+lp / gz dropped": ("full", True, {**off, "rest_gyro_rad_s": rest, "acc_lp_tau_s": lp}),
        "projected+rest / gz dropped": ("projected", True, {**off, "rest_gyro_rad_s": rest}),
        # the tilt EKF ignores the z gyro by construction, so the 3-axis row equals this one
        "tilt+rest / gz dropped": ("tilt", True, {**off, "rest_gyro_rad_s": rest}),
    }
    for k in gr_gains:
        configs[f"projected+gravity-rate k={k:g} / gz dropped"] = (
            "projected", True, {**off, "gravity_rate_gain": k, "gravity_rate_tau_s": 0.05})
    sweep = {c: {b: {} for b in betas} for c in configs}
    for n in names:
        for c, (mode, drop, kw) in configs.items():
            for b in betas:
                jobs.append((n, drop, {"mode": mode, "beta": b, **kw}))
                where.append((sweep[c][b], n))
    for (dest, n), rmse in zip(where, _run_jobs(jobs, args.jobs)):
        dest[n] = rmse
    print(f"{len(jobs)} runs: {time.time() - t0:.0f}s", flush=True)
    vqf = {"VQF / 3-axis gyro": {}, "VQF / gz dropped": {}}
    for tr in trials:
        gyr2 = tr["gyr"].copy()
        gyr2[:, 2] = 0.0
        vqf["VQF / 3-axis gyro"][tr["name"]] = inclination_rmse_deg(run_vqf(tr["gyr"], tr["acc"], tr["ts"]), tr["quat"], tr["movement"])
        vqf["VQF / gz dropped"][tr["name"]] = inclination_rmse_deg(run_vqf(gyr2, tr["acc"], tr["ts"]), tr["quat"], tr["movement"])

    best = {}
    for c in configs:
        means = {b: float(np.mean([sweep[c][b][n] for n in names])) for b in betas}
        b_best = min(means, key=means.get)
        best[c] = dict(beta=b_best, per_trial=sweep[c][b_best], mean=means[b_best], sweep_mean=means)
    for c, per in vqf.items():
        best[c] = dict(beta=None, per_trial=per, mean=float(np.mean(list(per.values()))), sweep_mean={})

    for c, per in shipped.items():
        best[f"shipped {c}"] = dict(beta=dflt["beta"], mode=shipped_rows[c][0], per_trial=per,
                                    mean=float(np.mean(list(per.values()))), sweep_mean={})
    lines = ["# BROAD inclination RMSE (deg), movement phases", "",
             f"`bench/fusion_broad.py`; {len(trials)} trials from {DATA}; metric from the dataset README. "
             "Measurement notes (how the defaults were chosen): `bench/results/fusion_broad_notes.md`.", "",
             f"## Shipped configuration (every key from defaults.toml, β = {dflt['beta']:g}; only the mode set)", "",
             "What `robovie orient --mode M` gives on these trials (`--no-z-gyro` for the gz-dropped columns).", "",
             "| trial | " + " | ".join(c.replace(" / ", "<br>") for c in shipped) + " |",
             "|---|" + "---|" * len(shipped)]
    for n in names:
        lines.append(f"| {n} | " + " | ".join(f"{shipped[c][n]:.2f}" for c in shipped) + " |")
    lines.append("| **mean** | " + " | ".join(f"**{np.mean(list(shipped[c].values())):.2f}**" for c in shipped) + " |")
    cols = [c for c in best if not c.startswith("shipped ")]
    lines += ["", "## Variants: defaults.toml with the named features switched, β swept", "",
              "Not the shipped configuration: each row switches the feature its name says (without `+rest` "
              "/ `+lp`: filter-level rest detection / the accelerometer low-pass off; gravity-rate off unless "
              "named) and uses, per variant, the β with the lowest mean over trials (sweep below). "
              "`thesis` (ω_z = 0, §6.2.3) and `tilt` (the EKF estimates ω_z itself) ignore gz by construction, "
              "so only their gz-dropped columns are shown (the 3-axis ones are the same numbers). "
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
    dcfg = load_fusion_config()["filter"]
    # the shipped default as the robot runs it (2-axis gyro, β = filter.beta), and the tilt mode
    # with its shipped keys if it is not the default
    defaults = [("default", dcfg["mode"])] + ([("tilt", "tilt")] if dcfg["mode"] != "tilt" else [])
    for label, mode in defaults:
        per = dict(shipped.get(f"{mode} / gz dropped", {}))     # the headline row, if it is one
        for tr in ([] if per else trials):
            gyr2 = tr["gyr"].copy()
            gyr2[:, 2] = 0.0
            per[tr["name"]] = inclination_rmse_deg(run_filter(tr["t"], gyr2, tr["acc"], mode=mode),
                                                   tr["quat"], tr["movement"])
        what = ("Default config" if label == "default" else "Tilt mode (not the default)")
        lines += ["", f"## {what} (mode `{mode}`, β = {dcfg['beta']:g}, every other key from defaults.toml) "
                  "vs VQF, both with gz dropped", "",
                  f"| trial | {label} | VQF gz dropped | {label} better |", "|---|---|---|---|"]
        for n in names:
            a, v = per[n], vqf["VQF / gz dropped"][n]
            lines.append(f"| {n} | {a:.2f} | {v:.2f} | {'yes' if a < v else 'no'} |")
        lines.append(f"| **mean** | **{np.mean(list(per.values())):.2f}** | "
                     f"**{np.mean(list(vqf['VQF / gz dropped'].values())):.2f}** | |")
        best[f"{label} / gz dropped"] = dict(beta=dcfg["beta"], mode=mode, per_trial=per,
                                             mean=float(np.mean(list(per.values()))), sweep_mean={})
    text = "\n".join(lines) + "\n"
    OUT.mkdir(exist_ok=True)
    (OUT / "fusion_broad.md").write_text(text)
    (OUT / "fusion_broad.json").write_text(json.dumps(
        {"betas": betas, "best": best, "sweep": {c: {str(b): v for b, v in s.items()} for c, s in sweep.items()}},
        indent=1))
    print(text)


if __name__ == "__main__":
    main()
