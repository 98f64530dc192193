"""Golden traces (issue 18, point 4): what the Python cores computed before they were made
faster, recorded once so that every later change can be shown to give the same numbers.

Each workload below is deterministic (no wall clock, seeded randomness) and small:

- ``broad_<trial>_<mode>``: ``robovie orient``'s filter (``orient_samples``, the shipped
  ``[filter]`` keys with ``mode`` set) on the first :data:`BROAD_SECONDS` of a BROAD trial,
  ``gyr[:, 2]`` dropped (the robot's gyro has two axes); quaternions (n, 4).
- ``sim_walk_<mode>``: the kinematic simulated board walking on a 6° incline in the
  in-process pipeline (:class:`robovie.stages.loop.ClosedLoop`: bridge → fusion → slope →
  corrector, corrections on): every message published on the bus (raw IMU counts,
  orientation, slope, offsets), in order. ``mode`` = the fusion filter mode (tilt = shipped).
- ``physics_walk``: one short MuJoCo lockstep run (``run_lockstep``: 6° uphill, seed 0,
  corrections on, 2 s of walking after the stand), every bus message and its summary.

Regenerate (only when a change of numbers is intended, and say why in the commit)::

    .venv/bin/python tests/golden/traces.py --write

``tests/golden/test_golden_traces.py`` recomputes every workload and compares it with the
stored files: floats within :data:`RTOL` relative (with an absolute floor of
:data:`ATOL` for values near zero), everything else (ints, bools, strings, keys, message
counts) exactly.
"""
from __future__ import annotations

import gzip
import json
import math
import sys
import os
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
# the shared data beside the clone (../shared, as CI has it); BROAD_DIR overrides, as for the bench
BROAD_DIR = Path(os.environ.get("BROAD_DIR", Path(__file__).resolve().parents[2].parent / "shared" / "data" / "broad"))
BROAD_TRIALS = ("01_undisturbed_slow_rotation_A", "21_undisturbed_fast_combined")
BROAD_MODES = ("tilt", "full")
BROAD_SECONDS = 15.0
SIM_MODES = ("tilt", "full")
RTOL = 1e-9
ATOL = 1e-12


# -- workloads ------------------------------------------------------------------------------
def broad_quats(trial: str, mode: str) -> np.ndarray:
    from robovie.fusion import load_fusion_config
    from robovie.fusion.offline import orient_samples
    from robovie.fusion.settings import filter_settings

    d = np.load(BROAD_DIR / f"{trial}.npz")
    n = int(round(BROAD_SECONDS * float(d["sampling_rate"])))
    fs = float(d["sampling_rate"])
    t = np.arange(n) / fs
    settings = filter_settings(load_fusion_config(), mode=mode)
    return orient_samples(t, d["gyr"][:n].astype(float), d["acc"][:n].astype(float), settings, no_z_gyro=True)


IDENTITY = ("pub", "pub_id")   # the publisher's identity (bus contract v2): random per process, not computed


def _computed(msg: dict) -> dict:
    return {k: v for k, v in msg.items() if k not in IDENTITY}


def _recorder(pipeline) -> list:
    log: list = []

    def tap(t, key, msg, payload):
        log.append([t, key, _computed(msg)])
    pipeline.taps.append(tap)
    return log


# Keys whose shipped default changed after 2aaace1 for an intended change of behaviour
# (issue 19: the slope's gait-cycle mean, bench/results/slope_cycle.md; the ankle-roll gyro
# damping, bench/results/terms.md), held at their old values here: the traces keep proving
# that the compiled cores compute what the Python did, on the path they were recorded on.
LEGACY = ["slope-estimator:walking_cycle.enabled=false", "corrector:gains.gyro_ankle_roll_rad_per_rad_s=0.0",
          # and the values before robovie tune's (issue 19, study s2 trial 18: bench/results/tuned.md)
          "corrector:gains.c_b=0.5", "corrector:gains.c_r=1.0", "corrector:gains.c=0.05",
          "corrector:gains.c_walking=0.01", "corrector:gains.foot_follow_pitch=1.0", "corrector:gains.c_before_slope=0.02",
          "corrector:gains.gyro_ankle_pitch_rad_per_rad_s=0.0", "corrector:gains.gyro_hip_pitch_rad_per_rad_s=0.0",
          "corrector:gains.lateral_ankle_roll_deg_per_deg=0.0", "corrector:limits.balance_max_deg=6.0",
          "fusion:filter.tilt_beta_walking=0.1", "slope-estimator:walking.q_deg2=2.5e-5",
          "slope-estimator:walking_cycle.q_deg2=1.0e-4",
          # and the roll slope driver's share before study s3 trial 0 (bench/results/tuned.md)
          "corrector:gains.c_walking_roll_ratio=1.0"]
# and the physics' experimenter's hand (config/sim.toml hold_s, issue 19: it touches the
# 6° uphill robot's sag in its first seconds)
LEGACY_SIM = ["sim.hold_s=0"]


def sim_walk(mode: str) -> dict:
    from robovie.stages.loop import ClosedLoop

    overrides = LEGACY + ([] if mode == "tilt" else [f'fusion:filter.mode="{mode}"'])
    loop = ClosedLoop(scenario="fixed:pitch_deg=6", walk="default", overrides=overrides, seed=0)
    log = _recorder(loop.pipeline)
    loop.run(8.0)                 # stand 4 s, blend 0.5 s, 3.5 s walking
    return {"messages": log}


def physics_walk() -> dict:
    from robovie.physics.lockstep import run_lockstep

    log: list = []

    def tap(t, key, msg, payload):
        log.append([t, key, _computed(msg)])
    s = run_lockstep("incline_uphill", 0, slope_deg=6.0, corrections=True, duration_s=2.0, taps=(tap,),
                     overrides=LEGACY, sim_overrides=LEGACY_SIM)
    d = s.as_dict()
    d.pop("wall_s")
    d.pop("cpu_s")
    d.pop("build_s")
    d.pop("robot")          # the report of which robot (issue 19), not computed: the spread's draw is in the run
    d["extra"] = {k: v for k, v in d["extra"].items() if k != "trace"}
    return {"messages": log, "summary": d}


def workloads() -> dict:
    """name → zero-argument function computing it."""
    out = {}
    for trial in BROAD_TRIALS:
        for mode in BROAD_MODES:
            out[f"broad_{trial[:2]}_{mode}"] = (lambda tr=trial, m=mode: broad_quats(tr, m))
    for mode in SIM_MODES:
        out[f"sim_walk_{mode}"] = (lambda m=mode: sim_walk(m))
    out["physics_walk"] = physics_walk
    return out


# -- storage --------------------------------------------------------------------------------
def path_of(name: str) -> Path:
    return HERE / (f"{name}.npz" if name.startswith("broad_") else f"{name}.json.gz")


def _plain(x):
    """JSON-able, floats exact (json writes repr, which round-trips); NaN/inf as strings."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else {"float": repr(x)}
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def _unplain(x):
    if isinstance(x, dict):
        if set(x) == {"float"}:
            return float(x["float"])
        return {k: _unplain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_unplain(v) for v in x]
    return x


def write(name: str, value) -> Path:
    p = path_of(name)
    if isinstance(value, np.ndarray):
        np.savez_compressed(p, value=value)
    else:
        with gzip.open(p, "wt", encoding="utf-8") as fh:
            json.dump(_plain(value), fh, separators=(",", ":"))
    return p


def load(name: str):
    p = path_of(name)
    if p.suffix == ".npz":
        with np.load(p) as d:
            return d["value"]
    with gzip.open(p, "rt", encoding="utf-8") as fh:
        return _unplain(json.load(fh))


# -- comparison -----------------------------------------------------------------------------
def differences(got, want, where: str = "", limit: int = 10) -> list[str]:
    """Where ``got`` differs from ``want``: floats beyond RTOL/ATOL, anything else unequal."""
    out: list[str] = []

    def cmp(g, w, at):
        if len(out) >= limit:
            return
        if isinstance(w, np.ndarray) or isinstance(g, np.ndarray):
            g, w = np.asarray(g, dtype=float), np.asarray(w, dtype=float)
            if g.shape != w.shape:
                out.append(f"{at}: shape {g.shape} != {w.shape}")
                return
            bad = ~(np.isclose(g, w, rtol=RTOL, atol=ATOL) | (np.isnan(g) & np.isnan(w)))
            if bad.any():
                i = np.argwhere(bad)[0]
                out.append(f"{at}{list(i)}: {g[tuple(i)]!r} != {w[tuple(i)]!r} ({int(bad.sum())} values)")
            return
        if isinstance(w, dict):
            if not isinstance(g, dict) or set(g) != set(w):
                out.append(f"{at}: keys {sorted(g) if isinstance(g, dict) else type(g)} != {sorted(w)}")
                return
            for k in w:
                cmp(g[k], w[k], f"{at}.{k}")
            return
        if isinstance(w, (list, tuple)):
            if not isinstance(g, (list, tuple)) or len(g) != len(w):
                out.append(f"{at}: length {len(g) if isinstance(g, (list, tuple)) else type(g)} != {len(w)}")
                return
            for i, (a, b) in enumerate(zip(g, w)):
                cmp(a, b, f"{at}[{i}]")
            return
        if isinstance(w, float) or (isinstance(g, float) and isinstance(w, int) and not isinstance(w, bool)):
            g = float(g)
            if math.isnan(w) and math.isnan(g):
                return
            if not (abs(g - w) <= ATOL + RTOL * abs(w)):
                out.append(f"{at}: {g!r} != {w!r}")
            return
        if g != w or type(g) is not type(w) and not (isinstance(g, int) and isinstance(w, int)):
            out.append(f"{at}: {g!r} != {w!r}")

    cmp(_unplain(_plain(got)), want, where)
    return out


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--write", action="store_true", help="recompute and overwrite the stored traces")
    ap.add_argument("names", nargs="*", help="only these workloads")
    args = ap.parse_args(argv)
    wl = workloads()
    bad = 0
    for name in args.names or wl:
        value = wl[name]()
        if args.write:
            p = write(name, value)
            print(f"{p.name}: {p.stat().st_size / 1024:.0f} KiB")
        else:
            d = differences(value, load(name), name)
            bad += bool(d)
            print(f"{name}: {'same' if not d else 'DIFFERS'}", *d, sep="\n  ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
