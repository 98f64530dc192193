"""Speed (issue 18, point 5): the cores today against the Python before issue 18, side by side.

    .venv/bin/python bench/speed.py [--base 2aaace1] [--prev COMMIT] [--rounds 2] [--out bench/results/speed.md]

The same measurements run in child processes on two source trees: ``base`` (the commit
before issue 18's changes, unpacked with ``git archive`` into a temporary directory and put
first on PYTHONPATH) and this tree, alternating ``--rounds`` times (a shared machine's load
moves; each figure is the best round); with ``--prev`` a third tree (the previous step of
the work, e.g. the main branch before a merge) runs in the same rounds and gets its own
column. Measured in each child:

- the start: importing the cores and the in-process pipeline (numba's compiled kernels are
  compiled or loaded from their cache here, robovie/jit.py), CPU and wall seconds;

- per-stage µs per update (p50/p90) in the in-process pipeline on the kinematic simulated
  walk of tests/golden (``ClosedLoop``, 6° incline, 8 s): the bridge's cycle (USB codec,
  the board and its IMU model), fusion, slope estimator, corrector;
- the orientation filter alone (``make_filter``, shipped ``tilt`` and ``full``) per sample
  on 15 s of BROAD trial 01 (gz dropped), beside imufusion's and VQF's ``update`` on the
  same samples (both C/C++ called from Python, per sample);
- small helpers (quat_normalize, roll_pitch_from_quat, sole_in_torso, the IMU model) per call, and
  SlopeEstimator.update as the slope stage calls it (and update_batch per sample, where the tree has it);
- ``replay-pipeline`` (``robovie.recorder.replay_pipeline``, the command's function) on an
  MCAP of the walk's raw IMU samples: recording seconds per wall second;
- ``sim-run --sim physics`` (``run_lockstep``: 6° uphill, seed 0, corrections on, 10 s of
  walking): simulated seconds per wall second and per CPU second (this process only).

Writes bench/results/speed.md (and .json beside it).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
GOLDEN = REPO / "tests" / "golden"
# the shared data beside the clone (../shared); BROAD_DIR overrides, as for bench/fusion_broad.py
BROAD = Path(os.environ.get("BROAD_DIR", Path(__file__).resolve().parents[2] / "shared" / "data" / "broad")) \
    / "01_undisturbed_slow_rotation_A.npz"
# per-call costs are timed in this process's CPU time: on a shared machine the wall clock also
# counts the other processes' turns (the real-time factors give both)
CLOCK = time.process_time


# -- child: the measurements ------------------------------------------------------------------
def _pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))]


def _golden_raw():
    sys.path.insert(0, str(GOLDEN))
    import traces
    return [m for m in traces.load("sim_walk_tilt")["messages"] if m[1] == "robovie/imu/raw"]


def stage_costs() -> dict:
    from robovie.stages.loop import ClosedLoop
    loop = ClosedLoop(scenario="fixed:pitch_deg=6", walk="default", seed=0)
    times: dict[str, list] = {}

    def wrap(stage, meth):
        f = getattr(stage, meth)
        lst = times.setdefault(f"{stage.name}.{meth}", [])

        def timed(*a, _f=f, _l=lst):
            t0 = CLOCK()
            r = _f(*a)
            _l.append(CLOCK() - t0)
            return r
        setattr(stage, meth, timed)
    for st in loop.pipeline.stages:
        for meth in ("on", "tick"):
            if callable(getattr(st, meth, None)):
                wrap(st, meth)
    c0 = time.process_time()
    loop.run(8.0)
    cpu = time.process_time() - c0
    out = {k: {"n": len(v), "p50_us": _pct(v, 0.5) * 1e6, "p90_us": _pct(v, 0.9) * 1e6,
               "mean_us": statistics.fmean(v) * 1e6} for k, v in times.items() if v}
    out["_loop"] = {"sim_s": 8.0, "cpu_s": cpu}
    return out


def broad_counts(d, n):
    """BROAD's samples as VS-IX001 counts (t, acc x y z, gyro x y; board axes: z to the feet)."""
    import numpy as np
    fs = float(d["sampling_rate"])
    acc = d["acc"][:n] / 9.81 * 1000.0
    gyr = np.degrees(d["gyr"][:n])
    t = np.arange(n) / fs
    aa = np.gradient(gyr[:, :2], t, axis=0) / 5.0
    return np.column_stack([t, acc[:, 1], acc[:, 0], -acc[:, 2], aa[:, 1], aa[:, 0]])


def orient_rt() -> dict:
    """``robovie orient``'s cores over 15 s of BROAD trial 01: raw counts (FusionCore) and
    physical units (the tilt filter), recorded seconds per CPU second."""
    import numpy as np
    from robovie.fusion import load_fusion_config
    from robovie.fusion.offline import orient_raw, orient_samples
    from robovie.fusion.settings import filter_settings
    from robovie.stages.fusion import load_calibration_or_default
    d = np.load(BROAD)
    fs = float(d["sampling_rate"])
    n = int(15 * fs)
    counts = broad_counts(d, n)
    cfg = load_fusion_config()
    cal = load_calibration_or_default(None)
    out = {}
    r = []
    for _ in range(3):
        c0 = time.process_time()
        orient_raw(counts, cal, cfg)
        r.append(time.process_time() - c0)
    out["raw_rt_cpu"] = (n / fs) / min(r)
    r = []
    gyr = d["gyr"][:n].astype(float)
    for _ in range(3):
        c0 = time.process_time()
        orient_samples(np.arange(n) / fs, gyr, d["acc"][:n].astype(float), filter_settings(cfg), no_z_gyro=True)
        r.append(time.process_time() - c0)
    out["phys_rt_cpu"] = (n / fs) / min(r)
    return out


def filter_costs() -> dict:
    import numpy as np
    from robovie.fusion import load_fusion_config
    from robovie.fusion.factory import make_filter
    from robovie.fusion.settings import filter_settings
    d = np.load(BROAD)
    fs = float(d["sampling_rate"])
    n = int(15 * fs)
    t = (np.arange(n) / fs).tolist()
    gyr = d["gyr"][:n].astype(float)
    gyr[:, 2] = 0.0
    acc = d["acc"][:n].astype(float)
    gl, al = gyr.tolist(), acc.tolist()
    out = {}

    def best(fn, reps=3):
        r = []
        for _ in range(reps):
            t0 = CLOCK()
            fn()
            r.append((CLOCK() - t0) / n * 1e6)
        return min(r)
    for mode in ("tilt", "full"):
        s = filter_settings(load_fusion_config(), mode=mode)

        def run(s=s):
            f = make_filter(s)
            upd = f.update
            for i in range(n):
                upd(t[i], gl[i], al[i])
        out[f"robovie {mode} filter.update"] = best(run)
    for mode in ("tilt", "full"):
        s = filter_settings(load_fusion_config(), mode=mode)
        f = make_filter(s)
        if hasattr(f, "update_batch"):      # step 3: the compiled loop (robovie orient on physical units)
            out[f"robovie {mode} filter.update_batch"] = best(lambda s=s: make_filter(s).update_batch(t, gyr, acc))
    # FusionCore on the same samples as VS-IX001 counts (1 g = 1000 counts, the gyro's angular
    # acceleration at 5 deg/s² per count): the whole per-sample path, conditioning included
    from robovie.fusion.pipeline import FusionCore
    from robovie.stages.fusion import load_calibration_or_default
    cal = load_calibration_or_default(None)
    counts = broad_counts(d, n)
    keys = ("t", "acc_x_counts", "acc_y_counts", "acc_z_counts", "gyro_x_counts", "gyro_y_counts")
    msgs = [dict(zip(keys, r)) for r in counts.tolist()]

    def run_core():
        core = FusionCore(cal)
        proc = core.process
        for m in msgs:
            proc(m)
    out["robovie FusionCore.process (dict in, dict out)"] = best(run_core)
    if hasattr(FusionCore, "process_batch"):
        out["robovie FusionCore.process_batch"] = best(
            lambda: FusionCore(cal).process_batch(counts[:, 0], counts[:, 1:4], counts[:, 4:6]))
    try:
        import imufusion
        gdeg, ag = np.degrees(gyr), acc / 9.81

        def run_if():
            a = imufusion.Ahrs()
            for i in range(n):
                a.update_no_magnetometer(gdeg[i], ag[i])   # this imufusion takes Δt from its settings
        out["imufusion Ahrs.update_no_magnetometer"] = best(run_if)
    except ImportError:
        pass
    try:
        from vqf import VQF

        gc, ac = np.ascontiguousarray(gyr), np.ascontiguousarray(acc)

        def run_vqf():
            v = VQF(1.0 / fs)
            for i in range(n):
                v.update(gc[i], ac[i])
        out["vqf VQF.update"] = best(run_vqf)
    except ImportError:
        pass
    return out


def helper_costs() -> dict:
    import timeit

    import numpy as np
    from robovie import frames, kinematics
    from robovie.robot_model import load_robot_model
    from robovie.sim.factory import build_board, default_spec
    model = load_robot_model()
    q = np.array([0.99, 0.05, -0.08, 0.02])
    legs = kinematics.leg_joints_rad(model, "left", {n: 8.0 for n in model.leg_joint_names("left")})
    board = build_board(default_spec(body="kinematic"))
    f, a = np.array([0.3, -0.2, 9.7]), np.array([0.5, -1.2, 0.1])
    cases = {"frames.quat_normalize": lambda: frames.quat_normalize(q),
             "frames.roll_pitch_from_quat": lambda: frames.roll_pitch_from_quat(q),
             "frames.quat_multiply": lambda: frames.quat_multiply(q, q),
             "kinematics.sole_in_torso": lambda: kinematics.sole_in_torso(model, "left", legs),
             "sim IMU model convert": lambda: board.imu.convert(f, a)}
    out = {}
    for k, fn in cases.items():
        n = 2000
        out[k] = min(timeit.repeat(fn, number=n, repeat=3, timer=CLOCK)) / n * 1e6
    out.update(slope_costs(model))
    return out


def slope_costs(model) -> dict:
    """SlopeEstimator.update as the slope stage calls it (walk pose + offsets in force, the FK
    measurement), past its initialisation, µs per call; and update_batch per sample where the
    tree has it (issue 18 step 4)."""
    import numpy as np
    from robovie import frames
    from robovie.slope import SlopeEstimator
    from robovie.walk import load_walk
    walk = load_walk("default", model=model)
    n = 6000
    t = np.arange(n) * 0.005
    poses = [walk.pose_at(v) for v in t]
    q = frames.quat_from_roll_pitch(0.02, -0.07)
    names = list(SlopeEstimator(model, walk).joint_names) if hasattr(SlopeEstimator, "update_batch") else []
    off = {"left_ankle_pitch": 1.5, "right_ankle_pitch": 1.5, "left_ankle_roll": -0.5}
    out = {}
    best = None
    for _ in range(3):
        est = SlopeEstimator(model, walk)
        for k in range(300):                       # the rest initialisation (200 samples) first
            est.update(-2.0 + k * 0.005, q, now_s=-2.0 + k * 0.005, offsets_deg={})
        c0 = CLOCK()
        for k in range(n):
            est.update(t[k], q, now_s=t[k], pose=poses[k], offsets_deg=off)
        d = (CLOCK() - c0) / n * 1e6
        best = d if best is None else min(best, d)
    out["SlopeEstimator.update (walk pose + offsets, FK)"] = best
    if names:
        Q = np.tile(q, (n, 1))
        PI = np.array([p[0] for p in poses])
        PS = np.array([p[1] for p in poses])
        OFF = np.array([[off.get(nm, 0.0) for nm in names]] * n)
        best = None
        for _ in range(3):
            est = SlopeEstimator(model, walk)
            for k in range(300):
                est.update(-2.0 + k * 0.005, q, now_s=-2.0 + k * 0.005, offsets_deg={})
            c0 = CLOCK()
            est.update_batch(t, Q, t, pose_index=PI, pose_since_s=PS, offsets_deg=OFF)
            d = (CLOCK() - c0) / n * 1e6
            best = d if best is None else min(best, d)
        out["SlopeEstimator.update_batch per sample"] = best
    return out


def replay_rt() -> dict:
    from robovie import bus
    from robovie.recorder import replay_pipeline
    from robovie.recorder.writer import McapRecorder
    from robovie.stages.pipeline import offline_pipeline
    raw = _golden_raw()
    with tempfile.TemporaryDirectory() as td:
        src, dst = Path(td) / "in.mcap", Path(td) / "out.mcap"
        rec = McapRecorder(src)
        for t, key, msg in raw:
            rec.record(key, bus.encode(key, msg), int(round(t * 1e9)), decoded=msg)
        rec.close()
        c0 = time.process_time()
        r = replay_pipeline(src, dst, lambda **kw: offline_pipeline((), walk="default", **kw))
        cpu = time.process_time() - c0
    return {"duration_s": r["duration_s"], "wall_s": r["wall_s"], "cpu_s": cpu,
            "rt_wall": r["speed_x_realtime"], "rt_cpu": r["duration_s"] / cpu, "inputs": r["inputs"]}


def simrun_rt(repeats: int = 3) -> dict:
    """The same run ``repeats`` times in this child, the best CPU and the best wall (a shared
    machine's load moves within a child too: one run's spread was ±15 % in step 6)."""
    from robovie.physics.lockstep import run_lockstep
    cpus, walls = [], []
    for _ in range(repeats):
        c0 = time.process_time()
        s = run_lockstep("incline_uphill", 0, slope_deg=6.0, corrections=True, duration_s=10.0)
        cpus.append(time.process_time() - c0)
        walls.append(s.wall_s)
    cpu, wall = min(cpus), min(walls)
    sim_s = s.extra["sim_s"]
    return {"sim_s": sim_s, "wall_s": wall, "cpu_s": cpu, "rt_wall": sim_s / wall, "rt_cpu": sim_s / cpu,
            "cpu_runs_s": cpus, "fell": s.fell, "progress_m": s.progress_m}


def start_cost() -> dict:
    """Import the cores and the in-process pipeline, and build it once (the kinematic loop of
    stage_costs): what a service's start does. Since the kernels load in the constructors of
    the classes that call them (robovie/jit.py), importing alone no longer loads them; the
    build counts them, as a service's start does."""
    c0, w0 = time.process_time(), time.perf_counter()
    import robovie.fusion.factory  # noqa: F401
    import robovie.physics.lockstep  # noqa: F401
    import robovie.stages.loop  # noqa: F401
    robovie.stages.loop.ClosedLoop(scenario="fixed:pitch_deg=6", walk="default", seed=0)
    return {"cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - w0}


def child(out_path: str) -> int:
    import robovie
    res = {"robovie_file": robovie.__file__, "start": start_cost()}
    for name, fn in (("stages", stage_costs), ("filters", filter_costs), ("helpers", helper_costs),
                     ("orient", orient_rt), ("replay", replay_rt), ("simrun", simrun_rt)):
        res[name] = fn()
    Path(out_path).write_text(json.dumps(res))
    return 0


# -- parent: both trees, the report ----------------------------------------------------------
def unpack_base(commit: str) -> Path:
    """``commit``'s src tree, unpacked once per commit (keyed by its hash, so a branch name
    that has moved is not served an old tree); bench/replay_speed.py uses it too."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", commit], check=True,
                         capture_output=True, text=True).stdout.strip()
    d = Path(tempfile.gettempdir()) / f"robovie-speed-base-{sha}"
    if not (d / "src" / "robovie").exists():
        d.mkdir(parents=True, exist_ok=True)
        arch = subprocess.run(["git", "-C", str(REPO), "archive", sha, "src"], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(d)], input=arch.stdout, check=True)
    return d / "src"


def run_child(src: Path | None) -> dict:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as fh:
        out = fh.name
    subprocess.run([sys.executable, __file__, "--child", out], check=True, env=env)
    r = json.loads(Path(out).read_text())
    os.unlink(out)
    return r


def _best(runs: list[dict], path: tuple, low=True):
    vals = []
    for r in runs:
        v = r
        for p in path:
            v = v.get(p) if isinstance(v, dict) else None
        if isinstance(v, (int, float)):
            vals.append(v)
    return (min(vals) if low else max(vals)) if vals else None


# The two targets this bench does not run (each takes its own hour or a fresh clone), as measured
# on 2026-12-24 (issue 18): the figures and their sources.
TARGETS_MEASURED_APART = [
    "- The slope table over 16 seeds, all five scenarios, corrections off and on, in ≤ 15 min: **not met**. "
    "Measured once in one run (`bench/slopes/run.py --out …`, its defaults: the tuning seeds 0–15, the randomised "
    "robot, the bisection at 0.5° for half / 75 % / every seed; main `b2005d7`, before step 8; the table itself is "
    "`bench/results/slopes_tuning16.md`): 1664 runs, 31 432 s simulated, 3944 s of CPU in the runs (8.0× real "
    "time by CPU), 80.7 min of wall on 2 processes beside two helpers' test suites (load average 2–13). On two "
    "otherwise idle cores that CPU alone is ≥ 32.9 min; at the quiet uphill run's factor (~12× by CPU) the table "
    "would take ~22 min. 15 min needs ~17.5× real time by CPU over this mix of runs, i.e. about the sim-run "
    "target. The runs are the search's own: 104 levels × 16 seeds (70 levels probed for the half, 20 for 75 %, 14 "
    "for every seed); stopping an every-seed probe at its first failure would save 43 runs (3 %).",
    "- `.ci/run` on a fresh clone in ≤ 6 min (the tests): **not met**. The suite (1200 tests) took 573 s in the "
    "last fresh-clone `.ci/run` before this step (the compose check after it 86 s) and 594 s on main today "
    "beside a helper's work; the sum of its tests' durations is ~1160 s and its processes' CPU 880–980 s "
    "(`bench/results/suite_time.md`). Two cores give 720 core-seconds in 6 min, so even perfectly packed the "
    "suite needs ≥ ~455 s; ~300 s of its test time is real-time waiting by design (live pipelines of real "
    "processes, each ~0.8 core while it runs: the closed loop's planes, the recorder's 30 s, the physics walks "
    "live, the README's `up` and `record`/`play` lines). The rest follows the service shells' and Zenoh's "
    "per-message CPU and the in-process simulations (`suite_time.md`, the citime section).",
]


def report(base: list[dict], new: list[dict], args, load: str, prev: list[dict] | None = None) -> str:
    P = bool(prev)
    pc = f"prev (`{args.prev}`)" if P else ""

    def cols(path, fmt, low=True):
        """base, [prev,] now cells and the speed-ups now vs base [and vs prev]."""
        b, n = _best(base, path, low), _best(new, path, low)
        p = _best(prev, path, low) if P else None
        if n is None:
            return None
        sp = (lambda x, y: x / y) if low else (lambda x, y: y / x)
        cells = ([fmt.format(b) if b is not None else "—"] + ([fmt.format(p) if p is not None else "—"] if P else [])
                 + [fmt.format(n)])
        ups = ([f"{sp(b, n):.2f}×" if b is not None else "—"]
               + ([f"{sp(p, n):.2f}×" if p is not None else "—"] if P else []))
        return cells, ups, (b, p, n)

    head_vals = "| base | " + (f"prev | " if P else "") + "now |"
    head_ups = " vs base |" + (" vs prev |" if P else "")
    rule = lambda n: "|" + "---|" * n       # noqa: E731
    L = ["# Speed: the cores against the Python before issue 18", "",
         f"`bench/speed.py --base {args.base}" + (f" --prev {args.prev}" if P else "") + f" --rounds {args.rounds}`: "
         f"each figure is the best of {args.rounds} rounds, the base tree (`{args.base}`, the Python before issue 18)"
         + (f", the previous step (`{args.prev}`)" if P else "") + " and this tree alternating in child "
         "processes (git archive). **The machine was shared and loaded** (2 cores, other sessions' tests running; "
         f"load average at the start: {load}): absolute µs and wall-clock factors are pessimistic and noisy, "
         "the ratios within one table are what to read. Per-call costs are this process's CPU time "
         "(`time.process_time`), which leaves out the other processes' turns but not their cache "
         "pressure; the real-time factors are given by wall and by CPU time.", ""]
    L += ["## Start: importing the cores and building the in-process pipeline once (the kinematic loop; numba kernels compiled or loaded here)", "",
          "| | " + head_vals[2:] + head_ups, rule(3 + P + 1 + P)]
    for k in ("cpu_s", "wall_s"):
        r = cols(("start", k), "{:.2f} s")
        if r:
            L.append(f"| {k.replace('_s', '')} | " + " | ".join(r[0]) + " | " + " | ".join(r[1]) + " |")
    L += ["", "A speed-up below 1 is the price of the compiled kernels at start: loading numba and the "
          "cached machine code (compiling them when there is no cache yet takes seconds more, once).", ""]
    L += ["## Per-stage µs per update in the in-process pipeline (kinematic walk, 6°, 8 s)", "",
          "| stage call | calls | base p50 | " + ("prev p50 | " if P else "") + "now p50 | base p90 | "
          + ("prev p90 | " if P else "") + "now p90 | p50" + head_ups, rule(2 + 2 * (2 + P) + 1 + P)]
    keys = [k for k in new[0]["stages"] if not k.startswith("_")]
    for k in keys:
        r50, r90 = cols(("stages", k, "p50_us"), "{:.1f}"), cols(("stages", k, "p90_us"), "{:.1f}")
        if r50 is None or r90 is None:
            continue
        L.append(f"| `{k}` | {new[0]['stages'][k]['n']} | " + " | ".join(r50[0]) + " | " + " | ".join(r90[0])
                 + " | " + " | ".join(r50[1]) + " |")
    r = cols(("stages", "_loop", "cpu_s"), "{:.2f}")
    if r:
        (bc, pcv, nc) = r[2]
        L += ["", f"Whole loop: {bc:.2f} → " + (f"{pcv:.2f} → " if P and pcv else "") + f"{nc:.2f} CPU s for 8 s "
              f"simulated ({8 / bc:.1f}× → " + (f"{8 / pcv:.1f}× → " if P and pcv else "") + f"{8 / nc:.1f}× real "
              f"time by CPU; {bc / nc:.2f}× vs base" + (f", {pcv / nc:.2f}× vs prev" if P and pcv else "") + ").", ""]
    L += ["## Orientation filter per sample: BROAD trial 01, 15 s, gz dropped", "",
          "| implementation | " + head_vals[2:] + head_ups + " now ÷ imufusion |", rule(2 + P + 1 + P + 1 + 1)]
    imuf = _best(new, ("filters", "imufusion Ahrs.update_no_magnetometer"))
    for k in new[0]["filters"]:
        r = cols(("filters", k), "{:.2f}")
        if r is None:
            continue
        ratio = f"{r[2][2] / imuf:.1f}×" if imuf else "—"
        L.append(f"| {k} | " + " | ".join(r[0]) + " | " + " | ".join(r[1]) + f" | {ratio} |")
    L += ["", "(µs per sample; imufusion and vqf are the same C/C++ in every tree: their columns show the "
          "load's noise.)", ""]
    L += ["## Helpers, µs per call", "", "| call | " + head_vals[2:] + head_ups, rule(1 + 2 + P + 1 + P)]
    for k in new[0]["helpers"]:
        r = cols(("helpers", k), "{:.2f}")
        if r:
            L.append(f"| {k} | " + " | ".join(r[0]) + " | " + " | ".join(r[1]) + " |")
    L += ["", "## Real-time factors (simulated or recorded seconds per second)", "",
          "| run | clock | " + head_vals[2:] + head_ups, rule(2 + 2 + P + 1 + P)]
    for name, key in (("`replay-pipeline` (8 s of the walk's raw IMU, MCAP in and out)", "replay"),
                      ("`sim-run --sim physics` (6° uphill, 10 s walk + 4.5 s stand/blend; best of 3 per child)", "simrun")):
        for clock in ("rt_cpu", "rt_wall"):
            r = cols((key, clock), "{:.1f}×", low=False)
            if r:
                L.append(f"| {name} | {'CPU' if clock == 'rt_cpu' else 'wall'} | " + " | ".join(r[0]) + " | "
                         + " | ".join(r[1]) + " |")
    for name, clock in (("`robovie orient --raw` (15 s of BROAD 01 as counts: FusionCore)", "raw_rt_cpu"),
                        ("`robovie orient` (15 s of BROAD 01, physical units: the tilt filter)", "phys_rt_cpu")):
        r = cols(("orient", clock), "{:.0f}×", low=False)
        if r:
            L.append(f"| {name} | CPU | " + " | ".join(r[0]) + " | " + " | ".join(r[1]) + " |")
    sim, rep = _best(new, ("simrun", "rt_cpu"), low=False), _best(new, ("replay", "rt_cpu"), low=False)
    proc = _best(new, ("filters", "robovie FusionCore.process (dict in, dict out)"))
    batch = _best(new, ("filters", "robovie FusionCore.process_batch"))
    tilt = _best(new, ("filters", "robovie tilt filter.update"))
    met = lambda ok: "**met**" if ok else "**not met**"       # noqa: E731
    L += ["", "## Targets of issue 18", "",
          f"- `sim-run --sim physics` ≥ 20× real time: {met(sim >= 20)} ({sim:.1f}× by CPU).",
          f"- `replay-pipeline` ≥ 300× real time: {met(rep >= 300)} ({rep:.1f}× by CPU in this table's run; "
          "the replay-pipeline step below measured 13.7× on the same 8 s walk and 12.6× on a 21.7 s `robovie up` "
          "recording, 1.13–1.33× faster than before in its own run). Why: writing the output as the recorder "
          "writes it (each message's JSON and msgpack records, ~20 µs a message in the writer's bench; ~6.8 messages "
          "per raw sample of a `robovie up` recording, 29 554 for 21.7 s) caps a replay at ~37× even with the stages "
          "free, where 300× leaves ~17 µs per raw sample for everything; and the stages' batch paths cannot replace "
          "the loop while the corrector is Python and the slope ↔ corrector loop, the bus hops and the input gates "
          "must give the live path's results message for message (the replay-pipeline step below).",
          (f"- FusionCore ≤ 3× imufusion: the whole per-sample path, conditioning included, "
           + (f"batch {met(batch <= 3 * imuf)} ({batch / imuf:.1f}× imufusion's per-sample cost), "
              if batch else "(no batch entry), ")
           + f"per dict through `process` {met(proc <= 3 * imuf)} ({proc / imuf:.1f}×: the dict in and out "
           "is Python)." if imuf and proc else "- FusionCore ≤ 3× imufusion: imufusion not installed."),
          ] + TARGETS_MEASURED_APART + [""]
    L += ["## What each step did, and where the time goes now", "",
          "- Step 1 (`2aaace1` → `5fa084f`): the hot small-vector helpers in plain float math (no numpy "
          "dispatch on 3- and 4-vectors), the slope Kalman filter as two scalar filters.",
          "- Step 2 (`f6349bf`): every schema validates through per-field functions built once (an "
          "accepting path that only takes what is plainly valid; anything else goes to the full check, "
          "which gives the verdict and its message: same refusals, tests/unit/test_bus_fast_validate.py), "
          "the publisher name and derived id cached; the tilt EKF and the Madgwick thesis/full steps "
          "compiled with numba (robovie/jit.py: explicit signatures, compiled or loaded at import, i.e. "
          "at a service's start, cache=True, no fastmath; the kernels are the algorithms' only source). "
          "Golden traces (tests/golden) unchanged within 1e-9.",
          "- Where the time went after step 2 (cProfile of `sim-run --sim physics` 6° uphill, share of the event "
          "loop): the bridge's cycle 33 % (pyusb's real code path into the simulated board, the MuJoCo "
          "body's step 15 %, of it `mj_step` 6 %), fusion 18 % (the EKF step, kernel and adapter, is ~10 % of it: the rest is "
          "the Python around it — conditioning, rest detection, the filter's per-sample bookkeeping, small "
          "numpy products), slope estimator 18 % (forward kinematics and the frames helpers in Python), "
          "the bus contract per message 11 %, corrector 5 %. The profile is flat: no single function "
          "above 7 %. The targets need each core's whole per-sample path compiled as one kernel "
          "(FusionCore.process with its conditioning state, the slope measurement with its FK) and the "
          "batch entry points of the issue, not more per-function kernels: a numba call from Python "
          "costs about 1 µs, a Python function call 0.1–0.3 µs, so compiling small pieces gains little.", ""]
    L += STEP3 + STEP4 + STEP5 + STEP_REPLAY + STEP6 + STEP7 + STEP8
    return "\n".join(L)


STEP3 = [
    "## Step 3: FusionCore's whole per-sample path as one compiled kernel, and batch entry points", "",
    "- `robovie.fusion.core_kernel.process_k` is FusionCore.process without the dict: the drop and ADC-rail "
    "checks, the accelerometer conditioning, the rest detector, the gyro integrator with its leak, both "
    "moving-average bias windows, the tilt-rate reference, the mounting / IMU → torso mapping, the recovery "
    "boost, the init-refuse rule, the max_step substeps and the filter update, in one numba call. The filter "
    "update of every mode (its Δt, gaps, initialisation, gain ramp, rest detection and bias learning, strapdown "
    "low-pass, ζ) is one compiled function too (`madgwick.filter_update`); OrientationFilter, TiltFilter and "
    "the conditioning classes are views over the same compiled functions and state arrays, so each algorithm "
    "has one source. `FusionCore.process(dict)` stays the live API (parse → one kernel call → dict); "
    "`FusionCore.process_batch` and `OrientationFilter.update_batch` loop the same kernels inside numba, and "
    "`robovie orient` (raw counts and physical units) runs on them.",
    "- Equal results: the golden traces (tests/golden) are unchanged; beyond them the new FusionCore was "
    "compared with the Python of before on 21 awkward workloads (the simulated walk, the same with "
    "dropouts, zero axes, ADC-rail reads, gaps, repeated, backward and NaN times, and BROAD 01 as counts, "
    "each in 7 configurations: every mode, ζ, the strapdown low-pass, standing removal, bias-mode switches, "
    "a reset) and on the visual-gyroscope path: bit for bit the same. Three roundings had to be matched: "
    "numpy's `M @ v` (OpenBLAS dgemv sums fma(m2, v2, fma(m0, v0, m1·v1)) here: `conditioning.mat3_vec`, "
    "checked against numpy by tests/unit/test_fusion_kernel.py), Python's `x ** 2` (libm pow, which differs "
    "from x·x for ~0.1 % of x: `math.pow` with a run-time exponent) and `math.hypot` (CPython's own "
    "algorithm, not libm's: written out in `madgwick._hypot2_k`). tests/unit/test_fusion_kernel.py shows "
    "`process_batch` == `process` bit for bit on the simulated walk, the perturbed walk and BROAD counts.",
    "- The kernels allocate nothing per sample (the tilt EKF's step matrices live in a workspace beside its "
    "covariance): that halved the kernel's cost.",
    "- Noise: three runs of this bench on the loaded machine (load 4–7) gave FusionCore.process_batch 1.5–2.6× "
    "imufusion's per-sample cost and process (dict) 4.6–5.8×, `fusion.on` in the pipeline 3.3–3.7× faster than "
    "the previous step. The whole-loop and sim-run lines move by less than the run-to-run spread of the "
    "bridge's cycle: fusion's saving (~130 µs × 1600 calls ≈ 0.2 s of ~2 s) is real but not resolved there. "
    "`fusion.on` in the loop (55 µs p50) is well above process() alone (6 µs): the stage's bias-mode choice, "
    "the visual gyroscope's history (on by default) and cache pressure from the rest of the loop; the kernel "
    "itself measured 13 µs p50 inside the loop against 2–4 µs alone.",
    "- Start: the new kernels are loaded from numba's cache at import (the start row above: +0.1 s CPU over the "
    "previous step in this run, +0.45 s in a noisier one). Compiling every fusion kernel with no cache "
    "(`NUMBA_CACHE_DIR` empty, `import robovie.fusion.pipeline`) took 33 s CPU (50 s wall at load 4.6), once: "
    "scripts/setup and the Dockerfile do it at install, so a service's start only loads them.",
    "- Where the time goes now: `fusion.on` is no longer a large part of anything. cProfile of the "
    "replay-pipeline run above: MCAP writing ~37 % (the mcap writer's chunk building and each message's "
    "JSON schema/metadata), the slope estimator ~25 % (its FK measurement in Python), the bus contract "
    "(encode, validate) ~17 %, the corrector ~6 %, fusion ~5 %, config loading ~6 %. Replay's 300× and "
    "sim-run's 20× need those compiled or batched (the slope measurement with its FK as one kernel, a "
    "batch path for slope / corrector, MCAP written in bulk), not more fusion work: putting replay-pipeline's "
    "fusion stage on `process_batch` would gain at most the ~5 % it costs.",
    "",
]

STEP4 = [
    "## Step 4: the slope estimator's whole update as one compiled kernel; the physics body's servo model compiled",
    "",
    "In step 4's own run the prev column was step 3 (`97d461a`, main before that step) and now was step 4; "
    "the figures quoted in the paragraphs of steps 1–4 are from their own runs.",
    "",
    "- `robovie.slope.kernel.update_k` is SlopeEstimator.update without the objects: the input checks (time, "
    "orientation, age, order), the auto mode with its noise switch, the command (the walk's periodic spline at "
    "the pose's time, or the standing pose, plus the offsets in force), the §7.1.4 measurement with the legs' "
    "forward kinematics (`slope.measure.measure_k` over `kinematics_kernel.leg_chain_k` and its quaternion "
    "kernels), the bad-input counts, the rest initialisation's collection, the two scalar Kalman filters "
    "(`slope.kalman.kf_predict` / `kf_update`), the gait-cycle mean (`kernel.cycle_add`, its window a ring "
    "buffer with the same math.fsum resync every 1024 adds) and the readiness, in one numba call. The classes "
    "(SlopeKalman, RestInitializer, CycleMean, SlopeEstimator) are views over its state arrays and the same "
    "kernels. One exception to one source per algorithm, on purpose: the leg chain and the four quaternion "
    "helpers the measurement needs (`robovie/kinematics_kernel.py`) are compiled twins of "
    "`kinematics._leg_chain` and of frames' helpers, which stay plain Python: frames and kinematics are "
    "imported by the bus contract (bus → robot_model → kinematics → frames), so compiling them there loaded "
    "numba in every process and tool (`import robovie.robot_model` 0.2 → 1.1 s wall, measured); tests/unit/test_slope_kernel.py "
    "pins each twin to its Python bit for bit (every branch of Shepperd's method seen). Left in Python: the "
    "message's dicts into arrays, the SlopeEstimate it returns, a stand-in `measure=` (tests; the kernel is "
    "split around it: `pre_k`, `post_k`), and the verdict on a full rest batch (numpy's percentile, mean and "
    "variance, once per 200 samples: the kernel returns NEED_INIT and the class finishes the sample), so those "
    "round as before.",
    "- `SlopeEstimator.update_batch(t, quat, now, pose_index=, pose_since_s=, offsets_deg=)` loops the same "
    "kernel over arrays (offsets per sample as an N × joints array) and continues from / into the live "
    "state; tests/unit/test_slope_kernel.py shows batch == per-sample bit for bit, bad inputs, window growth "
    "and the rest batch included.",
    "- Physics body (`PhysicsBody._physics_step`): the servo model (sensed position in the backlash, error, "
    "deadband, saturated P law) was ~25 µs of numpy on 17 values around each ~30 µs `mj_step`; "
    "`physics.body.servo_ctrl_k` reads `qpos` and writes `ctrl` (numpy views into MjData) in one call "
    "(~3 µs; robovie.physics is imported only where MuJoCo runs, so this kernel loads nowhere else). The "
    "fixed floor's plane matrix in the fall check is built once. MuJoCo is still the physics "
    "and the bridge still talks to the simulated board through pyusb's own code path.",
    "- Equal results: the golden traces (tests/golden) pass unregenerated. The new estimator against the "
    "Python it replaced (kept only as the test's reference, tests/unit/slope_reference.py), every field of "
    "every SlopeEstimate compared by repr: 7 workloads (walk with changing offsets, no cycle / left foot, "
    "fixed walking mode / right foot / 3 s window, every bad input, explicit joints, small rest batches, "
    "rejected rest batches, a reset) × (FK, stand-in measure): bit for bit. The body: 4 bodies (nominal, "
    "deadband + backlash, moving floor, perturbed robot) × 1200 board steps, imu inputs and truth: bit for "
    "bit (tests/unit/test_physics_servo_kernel.py: the kernel against the numpy model it replaced, zeros' "
    "signs included, and a body stepped with each). `robovie sim-run --json` before and after on 8 runs (physics: uphill 6° seed 0, hand tilt 8° seed 3, "
    "flat seed 5, flat seed 1 randomised, uphill 4° seed 2 randomised, sideways 5° seed 4 nominal, downhill 6° "
    "corrections off, and kinematic flat_then_incline) and against main's tree on 4 more (hand tilt 10° seed 7, "
    "downhill 8° seed 11 and sideways 6° seed 9 with `--set corrector:gains.c_walking=0.02`, all randomised, "
    "flat_then_incline seed 2): every number identical but wall_s, rt_factor, cpu_s. "
    "No new rounding had to be matched: the FK and the quaternion helpers were already plain float math in a "
    "fixed order, numba keeps it (no fastmath, no FMA contraction); numba has no math.fmod, np.fmod is exact "
    "as well, and math.fmod(±inf) raising (→ bad_pose) is written out; np.clip is max then min, np.sign 0 at 0.",
    "- Per call: SlopeEstimator.update as the stage calls it 96 → 11.5 µs (8.4×; the kernel itself ~3 µs, the "
    "rest is the dicts in and the frozen SlopeEstimate out), update_batch 0.75 µs per sample; "
    "`slope-estimator.on` p90 (the orientation samples) 134 → 40 µs in the pipeline. sim-run 1.17× (6.7× → "
    "7.9× real time by CPU) and replay-pipeline 1.26× (10.6× → 13.4×) faster than step 3 in this run.",
    "- Start: the new kernels load from the cache (start row: the same as step 3 within 0.01 s here). Compiling every "
    "kernel with no cache (`NUMBA_CACHE_DIR` empty, `import robovie.fusion.pipeline, robovie.slope, "
    "robovie.physics.body`) took 41 s CPU against 33 s for fusion's alone: +8 s once, at install "
    "(scripts/setup and the Dockerfile now import the slope and physics modules too).",
    "- `pytest -q tests/unit` (wall, on the same loaded machine): before this step (`97d461a`, 819 tests) "
    "2 min 8 s (122 s CPU, load average 6–7), after (845 tests; the 26 new ones, tests/unit/test_slope_kernel.py "
    "and test_physics_servo_kernel.py, take ~11 s) 2 min 7 s (118 s CPU, load average 4): the suite's time is "
    "not in the slope or body paths, and the new tests cost about what the cheaper estimator saves.",
    "- Load during this run: 2 cores; a `robovie tune` study at nice 19 the whole time (idle CPU only) and "
    "another session's slope table (bench/slopes/run.py, nice 0, both cores; load average 3.9–4.8): wall "
    "factors are pessimistic, the CPU-time figures are the ones to compare.",
    "- Not done in this step: the corrector's tick as one kernel — after the slope kernel its tick is ~5 % of a "
    "sim-run's CPU (725 ticks × ~145 µs of ~1.9 s; 9 % of the profiled loop), less than the bridge cycle (MuJoCo, "
    "the board, pyusb's path: ~45 %) or the bus contract per message (~15 %), so it was left; "
    "replay-pipeline on batch paths — slope and corrector form a closed loop there (the slope's FK needs the "
    "offsets the corrector published a bus hop earlier), so a batch slope path alone cannot replace the loop; "
    "it needs the corrector compiled too and the loop's bus delays inside the batch.",
    "- Where the time goes now (cProfile, sim-run uphill 6° seed 0, 3.7 s of event loop profiled): the "
    "bridge's cycle ~47 % (pyusb's own code path ~0.3 s; the simulated board's handling 1.0 s, of it the "
    "body's step 0.65 s with `mj_step` 0.31 s, and the IMU model 0.15 s), the bus contract per message "
    "(publish, encode, validate) ~14 %, the corrector ~9 %, the slope estimator ~7 % (before this step 1.13 "
    "s of 5.5 s, ~20 %), fusion ~6 %. The 20× target needs the bridge's cycle (the board, the body's "
    "bookkeeping, pyusb's path: ~1 s) and the per-message bus contract cut, beyond the cores.",
    "",
]

STEP5 = [
    "## Step 5: the bridge cycle's board side compiled, the bus contract's accepting path written out",
    "",
    "In step 5's own run the prev column was step 4 (`09e1cef`, main before that step) and now was step 5; "
    "its figures below are from that run.",
    "",
    "- Compiled (numba with robovie/jit.py's settings: one explicit signature, cache, loaded at start, prewarmed "
    "by scripts/setup and the Dockerfile): `robovie.sim.imu_kernel.convert_k`, the VS-IX001 model's "
    "conversion (mounting and misalignment, g units, zero, scale, the gyro offset and its shift with the "
    "specific force, α over its scale, noise, rounding half to even, the ADC clip, dropouts) in one call, "
    "with `finite6_k` the input check. The noise and dropout draws stay the numpy Generator's, in the same "
    "order (`standard_normal(5)` is `(3)` then `(2)`, `random(10)` is `random(5)` twice: the Generator fills "
    "arrays draw by draw). The module is kept apart from imu_model.py, which the CLI imports, and is "
    "loaded when a model is built, so numba loads only where a simulated board starts. In "
    "`robovie.physics.body`: `fall_k` (the fall check: frames' matrix_to_quat and inclination_rad through the "
    "kinematics_kernel twins, then the IMU's height over the plane, `height_k`), `hand_k` (the "
    "experimenter's backstop while held) and `imu_sense_k` (the mean specific force, the angular velocity "
    "and its difference, written in place).",
    "- Python removed around the same operations: a board update at a time already brought up to date is "
    "skipped (the three packets of one bridge cycle; not when the motor test would fire again), the IMU "
    "mirror variables are set in one write, the value-less requests (IMU read, status read) are built once "
    "per id or index after the same checks, a single packet's count byte is checked first, the servo "
    "kernel's checked arrays are kept between physics steps, the feet's contacts come from MuJoCo's "
    "contact arrays, and a fixed floor's plane matrix for the progress is built once. The bridge still talks "
    "to the simulated board through pyusb's own code path (`Device.write`/`read` → the in-process backend "
    "→ the board). Nothing there was bypassed.",
    "- Bus contract: each schema's accepting path is now one generated function (`Field.plain_source` → "
    "`Schema._build_plain`, built once per schema at import), with every field's test written out in field "
    "order and no function call per field. A pub name or id that has matched its pattern once is "
    "remembered (at most 256 per field) instead of running the regular expression on every message, and "
    "`encode` asks for the identity only when pub/pub_id are missing. The full check still gives every "
    "verdict and message. Micro-benchmark, best of 5: validate 3.5 / 5.0 / 4.9 → 2.0 / 2.5 / 3.5 µs and "
    "encode 6.3 / 7.7 / 7.7 → 3.8 / 4.8 / 5.3 µs (imu/raw, orient, offsets). In the loop, `encode` went "
    "from 17 → 12 µs.",
    "- Equal results: the golden traces (tests/golden) pass unregenerated. `robovie sim-run --json` before "
    "(`09e1cef`) and after, on 13 runs: physics uphill 6° seed 0, hand tilt 8° seed 3, flat seed 5, flat "
    "seed 1 randomised, uphill 4° seed 2 randomised, sideways 5° seed 4 nominal, downhill 6° corrections off, "
    "downhill 8° seed 11 randomised `--hold 0`, sideways 6° seed 9 randomised with "
    "`--set corrector:gains.c_walking=0.02`, uphill 7° seed 6 `--hold 0`; kinematic flat_then_incline seed "
    "2, uphill 6° seed 1 corrections off, hand tilt 10° seed 7. Every field is identical except wall_s, "
    "rt_factor and cpu_s (a fall, with its time and cause, included). These were checked after each commit of "
    "the step. Unit tests, each kernel against what it replaced (~12 s in all):",
    "  - tests/unit/test_sim_imu_kernel.py: the Python conversion is kept there as the reference. It is run "
    "on 5 quirk sets × 3 dropout settings × 600 inputs (scales 1e-300 to 1e3, −0.0), with the Generator's "
    "state compared after every conversion. It also covers rounding ties (±0.5, 1.5, 2.5), the clip, list "
    "and int inputs, bad inputs refused with the same message and no draw, and an overflow raising "
    "Python's own OverflowError with the same text.",
    "  - tests/unit/test_physics_body_kernels.py:",
    "    - `height_k` against numpy's dot. numpy sums a 3-term dot in order, ((n0·d0 + n1·d1) + n2·d2): "
    "every one of 200 000 random cases, and pinned here.",
    "    - `fall_k` against the frames helpers on 6000 rotations, every branch of Shepperd's method, with "
    "thresholds at and just off the values; non-finite matrices let the helpers raise their error.",
    "    - `hand_k` against the numpy on 8000 states (an upright torso, where the 1e-12 floor applies, and "
    "NaN included), and `imu_sense_k` against its numpy.",
    "    - Bodies stepped to a fall with the old and the new check on fixed, moving and two-floor scenes, and "
    "held bodies with the numpy hand: the same MuJoCo state.",
    "    - feet_in_contact against the loop over contact objects, and every kernel with its one signature "
    "after a run.",
    "  - tests/unit/test_bus_fast_validate.py (the generated function and its bounded memo), "
    "test_protocol_codec.py (the request table) and test_sim_body_board.py (a board with the update skip "
    "and one without, through the same packets with writes between them: the same replies, memory, "
    "latches, counters and body) each gained one test. The existing hypothesis tests hold the accepting "
    "path to the full check's verdicts and messages.",
    "  - On top of main (`211bbd9`, three commits after this step's base, the corrector's phase term "
    "shipped 0): the branch merges without conflict, and the same 13 runs give the same numbers as main's "
    "tree.",
    "- Per call and real time, by CPU (this run): sim IMU model convert 14.4 → 5.0 µs (2.9×), "
    "`usb-bridge.tick` p50 in the kinematic pipeline 351 → 323 µs. `sim-run --sim physics` went from 7.9× "
    "→ 9.1× real time (1.15× vs step 4, 2.13× vs base). Repeated in-process runs of the same sim-run "
    "(`simrun_rt`, 3 each, on the same loaded machine) gave 1.73 s → 1.51–1.53 s CPU for 14.5 s simulated "
    "(8.4× → 9.5×). Per component in that run (CPU, each top-level method wrapped): the fall check "
    "28 → 7 µs and the IMU conversion 30 → 17 µs per board step, the body's step 183 → 142 µs (with "
    "`mj_step` 2 × ~48 µs in it), publish 31 → 25 µs per message. replay-pipeline 13.5× → 14.0× (it runs no "
    "board: only the bus contract's share).",
    "- Start: physics.body loads from the cache in ~0.1 s CPU and sim.imu_kernel in 0.01 s (start row: "
    "within the noise of step 4). Compiling every kernel with no cache (`NUMBA_CACHE_DIR` empty, "
    "`import robovie.fusion.pipeline, robovie.slope, robovie.physics.body, robovie.sim.imu_kernel`) took "
    "31.0 s CPU, against 30.5 s for step 4's set on the same machine: +0.5 s, once, at install.",
    "- Where the time goes now (cProfile, sim-run uphill 6° seed 0, 2.87 s of event loop profiled):",
    "  - the bridge's cycle 42 %: pyusb's own code path ~0.27 s; the board's handling 0.67 s, of which the "
    "body's step is 0.47 s (`mj_step` 0.29 s of it) and the IMU model 0.06 s;",
    "  - the bus contract per message ~17 %: publish with encode and validate 0.38 s, the subscribers' "
    "admission 0.11 s;",
    "  - the corrector ~9 %, the slope estimator ~8 %, fusion ~6 %.",
    "  - Unprofiled (the 1.8 s wrapped run): `mj_step` is 0.28 s, ~16 %. No other function's own time "
    "is above ~5 %.",
    "- What 20× needs: 20× is ~0.73 s CPU for the 14.5 s run against ~1.5 s now, and MuJoCo alone takes "
    "0.28 s of it. What is left is flat per-message and per-packet Python: pyusb's path (~0.2 s, which "
    "stays unless it is bypassed), the bus contract (a dict in and a dict out per message, ~0.35 s with "
    "admission), the three cores' adapters and the corrector's IK. Compiling more small pieces gains a few "
    "per cent each.",
    "- Not done in this step:",
    "  - the corrector's tick as one kernel. Its IK, FK, laws and smoothing are Python, 0.12–0.14 s "
    "(~8 %), the largest core left; it was not started for lack of time.",
    "  - the walk's spline for the board's command. Walk.joints_deg_at is numpy on 17 values, ~18 µs per "
    "board step in the loop. Compiling it in walk.py would load numba wherever a walk is loaded.",
    "- Load during this run: 2 cores, a `robovie tune` study the whole time (load average 3–7): the "
    "CPU-time figures and ratios are the ones to read.",
    "",
]

STEP6 = [
    "## Step 6: the corrector's tick, the walk's command and per-message Python without numpy on small vectors",
    "",
    "In the tables above the prev column is step 5 as merged (`eb2cca9`, main before this step) and now is "
    "step 6 as measured before its rebase onto the replay-pipeline merge (`bede599`: the recorder's paths and "
    "the TOML parse cache, not in either column; sim-run results are the same with it, below). The "
    "replay-pipeline line moved too (10.8× → 13.7× by CPU here; 14.0× → 13.9× in the first run): the corrector "
    "is ~17 % of a replay. Nothing new is compiled in this step: each cut is plain Python doing the same IEEE operations in "
    "the same order, so it stays the one source, and none of it loads numba where it was not loaded "
    "(walk.py is imported by the CLI and the tools).",
    "",
    "- The corrector's tick (`Corrector.tick`): the orientation, when it is the bus message's list of four "
    "floats, is checked, pre-scaled and normalised in float math (its norm `q @ q` was numpy's 4-element dot, "
    "which sums in order here: pinned by tests/unit/test_corrector_fast.py, so a BLAS that sums another way "
    "fails a test instead of moving the offsets); any other input keeps the numpy path. The safety layer's "
    "clamps `max(a, min(b, x))` per joint are the comparisons the builtins make (`min(b, x)` is x only when "
    "x < b: the same value with NaN and −0.0), the raised foot's pose is built directly instead of "
    "`dataclasses.replace`, the finite checks use `map`. Replaying the 1250 ticks of two physics runs "
    "(uphill 6° seed 0, sideways 12° randomised seed 3) through a fresh corrector, best of 5, trees alternating: "
    "150 → 82 µs per tick (1.8×); `corrector.tick` in the kinematic pipeline above 155 → 99 µs p50 (200 → "
    "140 µs in a first run of this bench, at load 5–6).",
    "- The walk's command (`Walk.joints_deg_at`): `PeriodicCubicSpline.values_at` keeps each segment's "
    "coefficients as float tuples and evaluates Horner's rule in float math, numpy's elementwise evaluation "
    "operation for operation (no FMA in either): 8.5 → 4.3 µs per call. And the simulated board builds the "
    "body's command (the spline plus the latched offsets) only when the body reads it: "
    "`PhysicsBody.command_due(t)` is the test of its 50 Hz servo update (zero-order hold), so 3 of 4 board "
    "steps build nothing (a body without `command_due`, the kinematic one, gets it every step as before).",
    "- Per message and per run: `Pipeline.publish` makes each stage's publisher name (a regular expression) "
    "once per source instead of once per message; every message is still encoded and validated by the bus "
    "contract as before (the only change in stages/pipeline.py). `stages.config.service_defaults` parsed "
    "config/common.toml once per key of every layer (52 of the 69 TOML parses of a `run_lockstep`): once per "
    "call now. The slope stage keeps its offsets history's times beside it for the bisect instead of building "
    "a 64-item list per orientation sample.",
    "- Equal results: the golden traces (tests/golden) pass unregenerated. `robovie sim-run --json` on 15 runs "
    "before (main, `eb2cca9`) and after each commit of the step: physics uphill 6° seed 0, downhill 6° seed 1 "
    "corrections off, downhill 8° seed 11 randomised `--hold 0`, sideways 5° seed 4 nominal, sideways 6° seed 9 "
    "randomised `--set corrector:gains.c_walking=0.02`, hand tilt 8° seed 3, flat seed 5, flat seed 1 "
    "randomised, uphill 4° seed 2 randomised, uphill 7° seed 6 `--hold 0`, sideways 15° seed 10 randomised "
    "(a fall), uphill 10° seed 3 with the phase modulation, torso-pitch integral and wide stance on, "
    "downhill 12° seed 5 randomised with `c_walking_fast` and `walking_slope_rate_deg_s` on; kinematic "
    "flat_then_incline seed 2 and hand tilt 10° seed 7 corrections off. Every field identical except "
    "wall_s, rt_factor and cpu_s; after the rebase onto `bede599` the same 15 again, identical to both "
    "`eb2cca9`'s and `bede599`'s. Unit tests against what was replaced:",
    "  - tests/unit/test_corrector_fast.py: the corrector module as it was (tests/unit/corrector_reference.py, "
    "kept only as the test's reference, with the numpy walk evaluation) and the current one on 6 gain sets "
    "(shipped, the thesis' terms only, balance and phase terms on, fast follow, slope rate, arms from the slope) "
    "× 2 walks × 4 input streams (list, tuple, numpy, int, 1e300-scaled, subnormal, NaN, zero, infinite and "
    "short quaternions, missing and stale inputs, a fall, NaN slopes, bad poses, clamped offsets, disabled, "
    "reset): every CorrectorOutput by repr and the state after; the spline against numpy's on 6000+ times "
    "per walk (knots, ±0, negative, huge), zeros' signs included; the dot's order on 50 000 vectors.",
    "  - tests/unit/test_physics_command_due.py: `command_due` is True exactly at the steps that read the "
    "command (900 jittered steps); a board whose body hides it gives the same MuJoCo state, command and servo "
    "targets bit for bit after 3.5 s with the offsets changing.",
    "- sim-run, by CPU (best of 3 runs per child, 2 rounds): in the tables above 8.7× → 10.8× real time "
    "(1.24×; the load fell from 7.2 to 3.8 during the run, and prev's first round ran at the top of it); "
    "in a first run of the same bench half an hour earlier (load 5–6 all along) 8.4× → 8.7× (1.03×). "
    "Alternating the two trees in one shell between those runs (4 rounds × 3 in-process runs each, load "
    "average 4–5): main 1.454 s CPU best, 1.49 s median for the 14.5 s run, this step 1.334 s best, 1.41 s "
    "median, i.e. 10.0× → 10.9× by the best (1.09×), 1.06× by the median; and after the rebase, against main "
    "`bede599` the same way (load 0.2 → 3): 1.484 → 1.335 s best (9.8× → 10.9×, 1.11×), 1.61 → 1.50 s median "
    "(1.07×). Read together: about 1.05–1.1× "
    "faster, the size the removed costs predict (~0.05 s corrector, ~0.03 s of commands, ~0.02 s per-message "
    "and set-up of ~1.45 s). The kinematic whole-loop line (1.01× here, 0.95× in the first run) moves with the "
    "unchanged stages' noise (the bridge's and fusion's rows move by as much).",
    "- Start: unchanged (no new kernel; physics/body.py is a kernel source, so its edit compiled every kernel "
    "afresh once: the prewarm of scripts/setup and the Dockerfile does that at install).",
    "- Where the time goes now (each top-level method wrapped, thread CPU time, sim-run uphill 6° seed 0, load "
    "average ~4, 2.5 s CPU with the wrappers): the bridge's cycle 43 % (pyusb's own path ~0.15 s, the board's "
    "handling 0.7 s, of it the body's step 0.53 s with `mj_step` 0.28 s and the IMU read 0.12 s), publish "
    "13 % (encode and validate 6 % of it), the slope stage 7 %, fusion 6 %, the corrector 5 %, the "
    "subscribers' admission 3 %. Inside the loop every piece costs about twice what it costs alone (the "
    "corrector 82 µs alone, 140–180 µs per tick in the loop; `mj_step` 36 → 47 µs): cache pressure of the "
    "whole loop's working set on a shared machine.",
    "- Not done in this step:",
    "  - the corrector's tick as one compiled kernel. After the cuts above it is ~4–5 % of the run (725 ticks); "
    "a kernel would save at most that, and needs the leg IK as a compiled twin in kinematics_kernel "
    "(kinematics stays numba-free: the bus contract imports it), the laws, smoothing, phase warp and balance "
    "terms in one kernel over state arrays, and the reasons and notes rebuilt outside it: more than this step "
    "could finish and prove bit for bit.",
    "  - the bus contract per message (publish, encode, validate, admission: ~16 %) and pyusb's own path "
    "(~0.15 s): each is Python per message or per packet that the issue keeps as it is (the contract checks "
    "every message; the bridge talks through pyusb's real code path), with no single piece above ~5 %.",
    "- What 20× needs is unchanged from step 5: ~0.73 s CPU for the 14.5 s run against ~1.35–1.4 s now, with "
    "MuJoCo's ~0.3 s of it; the rest is flat per-message and per-packet Python.",
    "- Load during this run: 2 cores shared with two other sessions (their tests and a helper's replay work); "
    "load average 4–6 the whole step. The CPU-time figures and the ratios are the ones to read.",
    "",
]


STEP_REPLAY = [
    "## Replay-pipeline: the recorder's reading and writing cut, the one event loop kept", "",
    "Figures from `bench/replay_speed.py --base eb2cca9 --rounds 3 --reps 2` (bench/results/replay_speed.md, "
    ".json): main before this step (`eb2cca9`) and this tree alternating in child processes, best of 3 rounds × "
    "2 runs, CPU seconds of the replay in a process that has the stages imported (as bench/speed.py's replay "
    "line). Load average 4.9–6 on the 2 cores during the run (another helper's physics runs and this session's): "
    "the ratios are what to read, and they moved by ±15 % between runs of the same trees.", "",
    "| input | recorded s | messages out | before CPU s | after CPU s | before × | after × | speed-up |",
    "|---|---|---|---|---|---|---|---|",
    "| the walk's raw IMU (tests/golden, the input of the replay line above) | 8.0 | 10400 | 0.660 | 0.582 | 12.1× | 13.7× | 1.13× |",
    "| `robovie up --record-dir` for 28 s (the simulated robot standing, then walking; every service's topics) | 21.7 | 29554 | 2.049 | 1.715 | 10.6× | 12.6× | 1.19× |",
    "| the same with bad input (dropouts, a 0.6 s gap, the bridge restarting with a new pub_id and seq from 0, a duplicate, two samples swapped, a forged future t, a stale t, ADC-rail and all-zero reads, an undecodable payload, a truth gap) | 21.7 | 27604 | 1.939 | 1.460 | 11.2× | 14.8× | 1.33× |",
    "",
    "`robovie replay-pipeline IN -o OUT` as a command (a fresh process, its whole CPU time): 5.6–6.2× → 6.7–7.7× "
    "real time on the 21.7 s recordings, 3.7 → 4.2× on the 8 s walk: the start (Python, numba loading the cores' "
    "cached kernels — `robovie.fusion.core_kernel` alone 2.5 s wall at import in `-X importtime` — and the "
    "configs) is ~2 s CPU, as much as the replay of 20 s itself.", "",
    "What was cut (src/robovie/recorder/, src/robovie/config.py; the stages, the event loop and the bus contract "
    "are unchanged):",
    "- MCAP writing: mcap's Writer built a `Message` record object per message and wrote its header as five "
    "struct packs into a placeholder it then patched (`RecordBuilder.start_record`/`finish_record`), and a "
    "chunk's message index as two packs per entry. `writer._Writer` / `_ChunkBuilder` / `_MessageIndex` write the "
    "same bytes with one pack per message and two per index, and a sample's JSON and msgpack records in one "
    "call (`add_pair`); chunks are closed at the same sizes, and compressed, indexed and summarised by mcap's "
    "own code. `McapRecorder.record` looks a key's two channel ids up once, builds the JSON encoder once "
    "(`json.dumps` with arguments builds a `JSONEncoder` per call), and has no guard object per message. "
    "The recorder's format, its chunk closing by age (`flush_seconds`), the unbuffered writes, the refusal to "
    "overwrite and the stop on a disk error are unchanged (tests/unit/test_recorder_writer.py, "
    "test_recorder_crash.py, tests/integration/test_recorder_service.py pass as they were). "
    "Writer alone (bench: 14 251 messages of the `robovie up` recording through `McapRecorder.record`): "
    "35–40 → 20 µs per message, 10 µs of it the JSON channel's `json.dumps` (float repr), which stays.",
    "- Reading: the reader let mcap's StreamReader break every chunk into `Message` objects (the JSON channels "
    "too, which replay-pipeline does not read) and parse every message index. It now takes the chunks whole "
    "and breaks them up itself (`reader._chunk_records`: one unpack per record, the data cut only for the roles "
    "asked for), the message indexes read past as padding. Same records, same CRC checks, same `cut_short` "
    "verdicts.",
    "- Configs: building the offline pipeline parsed the same few TOML files ~70 times (~0.1 s); each text is now "
    "parsed once per process and every caller gets a deep copy (`robovie.config._loads`).",
    "",
    "Equal results:",
    "- The output of replay-pipeline before (main's tree) and after, on the three inputs above, with the "
    "publisher id fixed (it is drawn per process): every message — topic, log time, publish time, sequence, "
    "payload bytes, every channel (JSON, msgpack, invalid) — read with the repo's reader is the same, and the "
    "report (inputs, outputs, dropped per stage and reason, refused) too; the bench checks it in every run of both "
    "trees (a sha-256 over the messages). mcap's own indexed reader (`make_reader(...).iter_messages`) reads "
    "every message of the new files. tests/golden pass unregenerated.",
    "- tests/unit/test_recorder_fast_writer.py: 3000-operation writer sessions (messages and pairs on many "
    "channels, log times going back, empty and 5 kB payloads, sequence 2³²−1, schemas and channels registered "
    "midway, flushes, metadata, an attachment) through the stock `mcap.writer.Writer` and `_Writer`, with no "
    "compression, zstd and lz4 and chunk sizes 1 B, 4 kB, 256 kB: the same file, byte for byte.",
    "- tests/unit/test_recorder_fast_reader.py: recordings (zstd, lz4, none; invalid payloads, flushes) read whole "
    "and cut at ~60 byte offsets each, and one with a corrupted chunk: the same messages (topic, times, "
    "sequence, bytes) and the same cut-short verdict as mcap's `breakup_chunk` path. Left different on purpose: "
    "a record inside a CRC-valid chunk that runs past the chunk's end raises (cut short) where mcap's reader "
    "returned the short data.",
    "",
    "Not done, and why:",
    "- A batch replay path (arrays through `FusionCore.process_batch`, `SlopeEstimator.update_batch`). The "
    "loop is closed: the slope estimator's FK needs the offsets the corrector published a bus hop earlier, the "
    "corrector's tick runs on the recording's clock, every subscriber's input gate refuses by arrival time "
    "(stale, future, a second publisher after a restart: 140 samples per stage in the bad input above), and the "
    "fusion stage switches its bias mode per sample. A batch path equal message for message needs the corrector "
    "compiled (another helper's area today) and the gates and bus hops inside the batch; it was not started.",
    "- Where the time goes now (cProfile, the `robovie up` recording, shares of the profiled replay): the "
    "recorder's writing ~24 % (a third of it the JSON text), the corrector's tick ~17 %, the slope stage ~11 %, "
    "the fusion stage ~8 %, the bus contract per message (encode ~7 %, the input gates ~6 %, decoding the "
    "input ~5 %), the event queue ~7 %, reading ~5 %, configs ~2 %. Per raw sample (200 Hz) that is ~300 µs "
    "of Python spread over ~6 messages; 300× real time leaves ~17 µs per raw sample, so the target needs the "
    "whole fusion → slope → corrector chain as one compiled batch and the recording written in bulk (the JSON "
    "channel's float text alone is ~10 µs per message), not cheaper per-message Python.",
    "",
]

STEP7 = [
    "## Step 7: the in-process loop's per-message and per-packet Python (sim-run), nothing new compiled",
    "",
    "In the tables above prev is main before this step (`2f8b2db`) and now is step 7 (`02d94be`, branch "
    "simfast2). sim-run by CPU 8.5× → 10.3× real time in that run (1.21× vs prev; 2.66× vs base; step 6's "
    "own table had 10.8× for it at load 3.8, this run's prev is 8.5× at load 2.4–2.7 with another session's "
    "tests on both cores: compare within one table). The kinematic whole-loop line (1.03×) and replay-pipeline "
    "(1.02×) gain little: both keep a tap, so their payloads are packed as before. Nothing is "
    "compiled and no kernel changed (no new numba cache, the start row is unchanged within its noise); the "
    "bridge still talks to the simulated board through pyusb's own `Device.write`/`read`, the same packets go "
    "over the wire, every message is still validated by the bus contract and admitted by each subscriber's "
    "`InputGate` with the same verdicts. Four commits, each with its own tests:",
    "",
    "- 7a (`63235a8`) the board and the loop: the board's two replies (`var_reply_packet`, `imu_reply_packet`) "
    "are one `struct` pack each for plain ints in range (anything else takes the bytearray path and its errors); "
    "`parse_request` keeps what it parsed per packet bytes (bounded at 4096, emptied when full; refused packets "
    "are not kept, they raise every time): the bridge sends the same two requests every cycle. The offset "
    "writer looks each joint up once per offset (`model.joints.get`, the joint's own `clamp_deg` and "
    "`offset_var`, as `RobotModel.clamp_deg`/`offset_var_of` did). `Pipeline` makes each (key, publisher) "
    "pair's delivery targets once (the key's subscribers but the publisher, in order) and pushes them directly "
    "(the same `round(t, 9)` grid and sequence numbers), and `run_until` hoists its lookups; the gate's "
    "publisher table without a `setdefault({})` per message. tests/unit/test_protocol_codec.py: the struct "
    "path against the bytearray path on 3000 random replies (edges, ids 0–255) and the refusals; the memo's "
    "tuples, its bound and refusals not kept.",
    "- 7b (`042717c`) per message: the in-process pipeline packs a payload only while a tap takes one. "
    "`bus.check_publication` is `encode` without msgpack (the same `_publishable`: its checks, its "
    "EncodeError messages); the lockstep's monitor became a payload-less observer (`Pipeline.observers`, "
    "called before the taps, as the first tap it was), so a sim-run packs nothing; a run with taps (the golden "
    "traces, the recorder) packs as before. The publisher id is drawn once per process and forgotten in a "
    "forked child (`os.register_at_fork`) instead of an `os.getpid()` per message (`derived_id` asked for it "
    "on every publication). The gate reads its stale-bound memo inline. The fusion stage calls "
    "`FusionCore.set_bias_mode` when the mode changes: with the core's own mode it rewrote β, the tilt "
    "filter's roll ratio and the gyro leak with the values they held (only set_bias_mode writes them; the "
    "kernels only read them). Tests: check_publication against encode (hypothesis, 300 one-field changes of "
    "valid messages: the same verdict and message, and encode's bytes unpack to what check_publication "
    "checked), the id in a forked child (tests/unit/test_bus_fast_validate.py); a pipeline with and without "
    "a tap (the same deliveries, refusals, seq, strict errors; observers before taps), the fusion stage "
    "against setting the mode on every sample in tilt and full mode (every output, β, roll ratio, leak and "
    "the kernel's parameter vector after each sample; tests/unit/test_sim_loop_fast_paths.py).",
    "- 7c (`f926d9d`): the bridge hands pyusb its packet as `array('B')`, the type pyusb passes to its backend "
    "(`usb._interop.as_array` returns an array as is; for bytes it went through `create_buffer(bytes)`, a "
    "TypeError it catches, ~1 µs per transfer): the same bytes to the libusb and the simulated backends. "
    "The gate's `check` keeps a known publisher's bookkeeping inline (`_seen` only for a new one).",
    "- 7d (`02d94be`): the offset writer reuses a joint's servo units when its offset is the same float as its "
    "previous one (34 % of the 12 308 offsets of the uphill run; its clamp counted again, as to_units counts "
    "it; non-floats and refusals take to_units). The slope estimator reads the orientation message's list of "
    "four floats as they are instead of through `np.asarray(...).tolist()` (what that gives back for them). "
    "Tests: 3000 random submits (repeats, ±0, clamps at the joints' limits and at ±32767 units, NaN, inf, "
    "strings, unknown joints) through this writer and one calling to_units every time: the same pending "
    "writes, clamp counts, errors and due writes; `_quat` on lists, tuples, arrays, ints, bools and numpy "
    "floats against the array path, types included.",
    "- Equal results: the golden traces (tests/golden) pass unregenerated after each commit. "
    "`robovie sim-run --json` (the CLI's main, all runs in one process) before (`2f8b2db`) and after each "
    "commit on 13 runs: physics uphill 6° seed 0, downhill 6° seed 1 corrections off, downhill 8° seed 11 "
    "randomised `--hold 0`, sideways 5° seed 4 nominal, sideways 6° seed 9 randomised "
    "`--set corrector:gains.c_walking=0.02`, hand tilt 8° seed 3, flat seed 5, flat seed 1 randomised, uphill "
    "4° seed 2 randomised, uphill 7° seed 6 `--hold 0`, sideways 15° seed 10 randomised; kinematic "
    "flat_then_incline seed 2 and hand tilt 10° seed 7 corrections off: every field identical but wall_s, "
    "cpu_s and rt_factor (none of them falls on today's shipped gains: sideways 15° seed 10 did before). "
    "Three runs that fall, before and after: sideways 20° seed 10 randomised (right, standing), downhill "
    "14° seed 3 randomised `--hold 0` (forward, standing), uphill 12° seed 2 corrections off `--hold 0` "
    "(backward, walking): the same fall, time, cause and every other field. As separate "
    "`robovie sim-run --json` processes of both trees: uphill 6° seed 0, sideways 6° seed 9 randomised with "
    "the c_walking override, downhill 12° seed 5 randomised (6 s), kinematic uphill 6° seed 1 corrections "
    "off: identical. The branch merged onto main `e1e3752` (clean, `git merge-tree`) gives main's 13 "
    "summaries. Whole suite once (tests/, 2 workers, load 5–19 from other sessions' suites): 1165 passed, "
    "3 live-process timing tests failed (the doctor's IMU read rate 159.5 Hz and dropouts 2.07 %, the gyro "
    "wizard's 'samples 107 ms apart: the PC paused', the bad-input pipeline's p95 5.82 > 5.58°) and pass "
    "when run again (3 passed, at load 14–19).",
    "- Per step (tests/unit are not timed): the five trees (`2f8b2db`, 7a–7d) alternating in child processes, "
    "6 rounds of 3 in-process runs each (the uphill 6° run, 14.5 s simulated, after a first run that loads the "
    "kernels), best CPU per tree over the rounds: 1.481 → 1.328 (7a, 1.12×) → 1.221 (7b, 1.09×) → 1.203 "
    "(7c, 1.01×) → 1.184 s (7d, 1.02×): 1.25× in all, 9.8× → 12.2× real time by that best. The medians of the "
    "rounds' bests: 1.65 → 1.58 → 1.45 → 1.49 → 1.37 s (1.20×): the load went from 2 to 6 during the second "
    "set of rounds (another session's tests on both cores), and 7c and 7d are each within the noise; the "
    "bench table's 1.21× is between the two.",
    "- Where the time goes now (signal-sampled CPU profile, ITIMER_PROF, 5 runs): MuJoCo's `mj_step` ~20 %; "
    "pyusb's own code path ~8 % (its `synchronized` wrapper around every resource-manager call, "
    "`setup_request`, `as_array`); the bus contract per message ~8 % (the accepting path of validate ~3 %, "
    "the gates ~4 %, the rest of publish); the compiled kernels with their dispatch (fusion's process_k, the "
    "slope's update_k, the IMU model, the servo and the fall check) ~10 %; the rest is Python spread over "
    "~100 functions, none above ~2 % (the body's step and fall check, the board's handling, the fusion, "
    "slope and corrector stages' dicts in and out, the monitor's truth, the offsets' path).",
    "- What 20× needs: ~0.73 s CPU for the 14.5 s run against ~1.2 s at best now; MuJoCo and pyusb's path "
    "alone are ~0.35 s of it. The remaining Python is per message (3.2 messages and 6.5 admissions per bridge "
    "cycle) and per packet (5.4 transfers per cycle: 3.4 writes, 2 reads), each piece small; the next gains are structural: the "
    "board's whole cycle (its update, the body's bookkeeping, the IMU conversion and the reply) and each "
    "stage's message in and out behind one call each, or fewer dict round trips between the stages.",
    "- Not done: the accepting path of validate rewritten with one dict lookup per field (measured within the "
    "noise on this loaded machine), a cheaper truth for the monitor (~0.5 %), the body's per-step "
    "accumulation in floats (~0.3 %): each below what this machine's noise lets one see.",
    "- Load during this step: 2 cores shared with another helper and the main session's test runs; load "
    "average 1.2–6. The CPU-time ratios from alternated runs are what to read.",
    "",
]


STEP8 = [
    "## Step 8: the monitor's truth, one rounding per publication, the build's copies, the jittered hop's draws (sim-run)",
    '',
    "Four commits on branch simfast3 (base: main `b2005d7`). Nothing is compiled and no kernel changed; the bridge still talks to the simulated board through pyusb's `Device.write`/`read` and the in-process backend, every message is validated by the bus contract and admitted by each subscriber's `InputGate` as before (neither was touched), the service shells are unchanged, and numba loads nowhere new (`import robovie.walk, robovie.robot_model, robovie.bus, robovie.kinematics, robovie.cli.main` still leaves it out). In the tables above prev is main before this step (`b2005d7`) and now is main after it (the start row also counts the kernels' load since this step: it builds the kinematic loop once, where importing alone had stopped loading them after the kernels moved into the constructors); the figures in this section's paragraphs are from its own runs. In that re-run (3 rounds, load 0.7 at its start) the loop lines of now came out below prev (sim-run 12.3× → 10.1×, the kinematic loop 7.9× → 6.6× by CPU) while the per-call rows agree within ~10 %; four child runs right after it, alternating the two trees, gave the sim-run's best CPU 1.661 and 1.305 s for prev, 1.256 and 1.292 s for now: a child's best moves by ±25 % from one to the next on this machine, and the in-process alternation below (the same process and caches for both trees) is the measure of this step.",
    '',
    '- 8a (`dc837c3`) the lockstep and the pipeline:',
    "  - the monitor read the physics body's whole `truth()` at every 50 Hz tick (the joints in degrees, positions, progress, commanded joints, contacts: ~25 µs alone). It now reads `PhysicsBody.attitude()` — the torso's quaternion, roll and pitch, the plane, the heading and the feet's contacts, the values `truth()` gives under the same keys (`truth()` is built on it) — and only when it uses them: walking, tracing (then the whole truth, as before), or at a fall. In the 4.5 s of standing and blending it reads nothing;",
    "  - `Pipeline.publish` rounds a publication's delivery time (`round(t + bus_delay_s, 9)`, ~0.55 µs) once when every subscriber gets the same hop, not once per subscriber (two per message on average); a jittered hop (the randomised robot's) is still asked per subscriber. `run_until` hoists `t0_s`, the clock's `now_s` and the stall plan out of its loop;",
    "  - the simulated loop's stage clock (`robovie.stages.loop.sim_pipeline`, ~7 reads per bridge cycle) is `t0_s + clock.now_s()` itself, the arithmetic of `Pipeline.now()`, without the lambda and the two calls through the pipeline.",
    "- 8b (`3d7aae4`) building a run: `robovie.config.copy_data` copies configuration data (dicts and lists rebuilt in order, strings, numbers, booleans and None as they are, anything else handed to `copy.deepcopy`) where `copy.deepcopy` made ~15 000 calls per build; the robot model and the walk file are parsed once per text (`config.loads_toml`, as the config files already were: each run parsed them twice). Building the board and the stages: 30 → 21 ms CPU per run (a sweep builds every run). The monitor's largest offset is `max(map(abs, …))`.",
    "- 8c (`91dec65`) the randomised robot's bus hop (`BusJitter`) draws its exponentials 512 at a time: the Generator fills an array draw by draw, as the scalar calls drew in turn (the same values, bit for bit, across block ends; the Generator is the hop's alone), instead of one scalar numpy call (~1 µs) for each of the ~19 000 deliveries of a randomised 14.5 s run.",
    "- Equal results: bench/simrun_equal.py (new: the 16 runs below through the CLI's main in one process, every field but wall_s, cpu_s, rt_factor, build_s and loop_rt_factor; `--diff FILE` compares) on main's tree (`b2005d7`) and after each commit: all 16 identical — physics uphill 6° seed 0, downhill 6° seed 1 corrections off, downhill 8° seed 11 randomised `--hold 0`, sideways 5° seed 4 nominal, sideways 6° seed 9 randomised `--set corrector:gains.c_walking=0.02`, hand tilt 8° seed 3, flat seed 5, flat seed 1 randomised, uphill 4° seed 2 randomised, uphill 7° seed 6 `--hold 0`, sideways 15° seed 10 randomised; kinematic flat_then_incline seed 2 and hand tilt 10° seed 7 corrections off; and the three that fall: sideways 20° seed 10 randomised (to the right, standing), downhill 14° seed 3 randomised `--hold 0` (forward, standing), uphill 12° seed 2 corrections off `--hold 0` (backward, walking), the same fall, time and cause. tests/golden pass unregenerated. tests/unit/test_sim_loop_step8.py: the one rounding against the per-subscriber one on awkward times (on and just off the 1 ns grid, halfway cases, repeats) and delays (0, 1e-10, 1/3, …): the same deliveries, times, order, heap and counters; the stage clock against `now()`; `attitude()` against `truth()`'s entries by repr on a fixed, a moving and a two-floor scene; a traced run (the whole truth) against a plain one, their summaries by repr, for a walk, a fall standing, a fall walking and the kinematic body; `copy_data` against `copy.deepcopy` on every shipped TOML file and odd values (tuples, dates, arrays, an OrderedDict, NaN, −0.0), the pipeline configs, walk and robot model built as with deepcopy and tomllib; the block-drawing hop against the scalar one (5 means incl. 1e-300 and 0).",
    "- Measured. On this machine in this step (2 cores, another session's slope table on both of them all along; load average 3.9–6.6), alternating child processes moved by ±15 % between rounds of the same tree, so the trees were also alternated run by run inside one process (bench/simrun_ab.py, new: each tree's modules imported from its own `git archive`, swapped into `sys.modules` before each of its runs; the same process, load and caches for all). The uphill 6° run (14.5 s simulated), CPU seconds:",
    '',
    '  | tree | best | median | real time by the best |',
    '  |---|---|---|---|',
    '  | main `b2005d7` | 1.276 | 1.463 | 11.4× |',
    '  | 8a `dc837c3` | 1.223 | 1.430 | 11.9× |',
    '  | 8b `3d7aae4` | 1.217 | 1.346 | 11.9× |',
    '  | 8c `91dec65` | 1.179 | 1.375 | 12.3× |',
    '',
    "  (16 runs per tree, `bench/simrun_ab.py --runs 16`, load 3.9–4.8.) The randomised sideways 6° seed 9 run (`--scenario randomised --runs 12`, load 6.3–8.5): main 1.348 s best, 1.518 s median; 8b 1.297, 1.425; 8c 1.253, 1.445 (10.8× → 11.6× real time by the best, 1.08×; 8c's block draws 1.297 → 1.253 by the best, within the median's noise). 8c does not touch the uphill run (a spread robot: no jittered hop), so 8b → 8c (1.217 → 1.179 best, 1.346 → 1.375 median) is this method's noise, ~3 %. Read together: main → step 8 is 1.06× by the median, 1.08× by the best (11.4× → 12.3× real time); the paired child processes (both trees at once, 5 rounds of 4 runs) gave 1.254 → 1.214 s best (1.03×), 1.435 → 1.285 s for the median of the rounds' bests (1.12×). A count that does not depend on the load: Python and builtin calls per run under cProfile 2 273 068 → 2 115 677 (−6.9 %, 784 → 730 per bridge cycle) for the uphill run, 2 327 595 → 2 216 539 (−4.8 %) for the randomised sideways 6° seed 9 run.",
    "- Where the time goes now (signal-sampled CPU profile, ITIMER_PROF, 5 uphill runs, 1936 samples; a C call is counted in the Python function that made it): `_physics_step` 20.6 % (MuJoCo's `mj_step` and the servo kernel); the bridge's cycle 43 % inclusive, of it the board's handling 27 % (the body's step 26 %) and pyusb's own code 8–10 % (its `synchronized` wrapper alone 4.6 %); `Pipeline.publish` 11.5 % inclusive (the contract's check 3.4 %); the monitor's tick 11 % (most of it the body steps that fall due on its tick: the board brings itself up to date there); the slope stage 8 % (the `SlopeEstimate` it builds, a frozen dataclass of 13 fields set one `object.__setattr__` at a time, 1.7 %), the corrector's tick 7.6 %, fusion 7 %. No Python function's own time is above 7 % (publish).",
    "- The whole suite once (tests/, 2 workers, load 5–8 from another session's slope table): 1220 passed, 1 failed — `test_readme_line_runs[scripts/up]`, which waited 90 s for `scripts/up` while `scripts/setup` made this worktree's first `.venv` (a pip install); run again with the venv there: passed (19 s).",
    '- Looked at and not done (sizes measured alone, each ≤ 1 % of a run):',
    "  - calling the numba kernels' compiled entry points instead of their dispatchers (`servo_ctrl_k` 1.26 → 0.73 µs per call; ~24 000 kernel calls per run, ~12 ms): the entry point skips the dispatcher's type checks, so an array of another dtype would be read as the wrong numbers instead of refused;",
    "  - the body's per-step accumulation in floats, the command's defaults built lazily, the IMU model's draws into kept buffers (~3, ~1 and ~4 ms): physics/body.py and sim/imu_model.py are kernel sources, whose edit recompiles every kernel (robovie/jit.py), for less than this machine's noise;",
    '  - flattening the per-packet chain (backend → board → protocol, ~8–10 µs per cycle alone) or the `SlopeEstimate` construction (~2.4 µs alone, ~7 µs in the loop): ~1 % each;',
    '  - the garbage collector: 1–2 generation-0 collections per run, nothing to gain.',
    "- What 20× needs: ~0.725 s CPU for the 14.5 s run against ~1.18–1.38 s now (~410 µs per 5 ms bridge cycle). MuJoCo's `mj_step` is ~0.25 s of it, pyusb's path ~0.12 s and the contract's per-message check with the gates' admissions ~0.08 s, which the issue's rules keep: ~0.27 s would be left for everything else, against ~0.75 s now. The Python left is ~730 calls per bridge cycle spread over ~100 functions, the largest 7 %; a 2.5× cut of it does not come from more of this step's kind. It needs the simulated board's whole cycle (the packet's handling, the body's step bookkeeping, the IMU conversion, the reply) as one compiled unit behind the in-process backend, and each stage's dict in and out as one call into its kernel, with the bus contract's check and the gates where they are.",
    "",
]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--child", metavar="OUT_JSON", help=argparse.SUPPRESS)
    ap.add_argument("--base", default="2aaace1", help="the commit before issue 18 (default 2aaace1)")
    ap.add_argument("--prev", default=None, help="a third tree: the previous step (e.g. main before a merge)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default=str(HERE / "results" / "speed.md"))
    ap.add_argument("--render", metavar="JSON", help="write the report again from a run's .json, measuring nothing")
    args = ap.parse_args(argv)
    if args.child:
        return child(args.child)
    if args.render:
        d = json.loads(Path(args.render).read_text())
        text = report(d["base"], d["now"], args, d.get("load", "?"), d.get("prev") or None)
        Path(args.out).write_text(text)
        print(text)
        return 0
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "?"
    base_src = unpack_base(args.base)
    prev_src = unpack_base(args.prev) if args.prev else None
    base, new, prev = [], [], []
    for r in range(args.rounds):
        print(f"round {r + 1}: base", file=sys.stderr, flush=True)
        base.append(run_child(base_src))
        assert base[-1]["robovie_file"].startswith(str(base_src)), base[-1]["robovie_file"]
        if prev_src is not None:
            print(f"round {r + 1}: prev", file=sys.stderr, flush=True)
            prev.append(run_child(prev_src))
            assert prev[-1]["robovie_file"].startswith(str(prev_src)), prev[-1]["robovie_file"]
        print(f"round {r + 1}: now", file=sys.stderr, flush=True)
        new.append(run_child(None))
        assert not new[-1]["robovie_file"].startswith(str(base_src))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # the measurements first: a report that fails can be written again from them (--render)
    out.with_suffix(".json").write_text(json.dumps({"base": base, "prev": prev, "now": new, "load": load}, indent=1))
    text = report(base, new, args, load, prev)
    out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
