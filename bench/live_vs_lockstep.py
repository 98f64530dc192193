"""The in-process lockstep against the live pipeline of processes, on the same robot.

For each seed: :func:`robovie.physics.lockstep.run_lockstep` (the services' stages in the
one event loop, simulated clock) and ``robovie up --sim physics`` (the same stages as
processes on a real Zenoh bus, the MuJoCo board in real time, judged through
robovie/sim/truth), same scenario, seed and walk time. Reported per seed: fell or not, and
the mean torso pitch and roll while walking; the issue's criterion is the same falls and
the mean torso pitch within 0.5°.

    .venv/bin/python bench/live_vs_lockstep.py [--scenario incline_uphill:slope_deg=6]
        [--seeds 0,1,2,3] [--walk-s 20]

Writes bench/results/live_vs_lockstep.md. Run it on an otherwise idle machine: the live
side is real time, and a starved simulator process steps its physics late.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "sim")


def lockstep(scenario: str, seed: int, walk_s: float) -> dict:
    from robovie.physics.lockstep import run_lockstep
    kind, _, rest = scenario.partition(":")
    slope = None
    if rest.startswith("slope_deg="):
        slope = float(rest.split("=", 1)[1])
    s = run_lockstep(kind, seed, slope_deg=slope, corrections=True, duration_s=walk_s, trace=True)
    walk = [r for r in s.extra["trace"] if r["walk_t"] is not None]
    return {"fell": s.fell, "fall_t_s": s.fall_t_s,
            "pitch_deg": statistics.mean(r["torso_pitch_deg"] for r in walk) if walk else math.nan,
            "roll_deg": statistics.mean(r["torso_roll_deg"] for r in walk) if walk else math.nan,
            "rt_factor": s.extra["sim_s"] / s.wall_s}


def live(scenario: str, seed: int, walk_s: float, tmp: Path) -> dict:
    from robovie import bus
    from robovie.bus.session import free_port_base, tool_session
    from robovie.bus.tools import query_json, subscribe_queue
    base = free_port_base()
    env = dict(os.environ, ROBOVIE_ZENOH_PORT_BASE=str(base))
    os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(base)
    up = subprocess.Popen([sys.executable, "-m", "robovie.cli", "up", "--sim", "physics", "--scenario", scenario,
                           "--sim-set", f"sim.seed={seed}", "--sim-socket", str(tmp / f"sim-{seed}.sock"),
                           "--without", "recorder", "--status-every", "0"], env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    truth = []
    try:
        with tool_session() as s:
            sub, q = subscribe_queue(s, bus.SIM_TRUTH)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                if len(query_json(s, f"{bus.STATUS_PREFIX}/*", timeout_s=0.5)) >= len(STAGES):
                    break
            end = time.monotonic() + 60 + walk_s
            while time.monotonic() < end:
                try:
                    key, payload, _z, _r = q.get(timeout=0.2)
                except Exception:
                    continue
                m = bus.decode(key, payload)
                truth.append(m)
                walking = [x for x in truth if x["pose_index"] != -1]
                if m.get("fallen") or (walking and walking[-1]["t"] - walking[0]["t"] >= walk_s):
                    break
            sub.undeclare()
    finally:
        os.killpg(up.pid, 2)
        up.wait(20)
    walk = [m for m in truth if m["pose_index"] != -1]
    fell = [m for m in truth if m.get("fallen")]
    return {"fell": bool(fell), "fall_t_s": (fell[0]["t"] - walk[0]["t"]) if fell and walk else None,
            "pitch_deg": statistics.mean(m["torso_pitch_deg"] for m in walk) if walk else math.nan,
            "roll_deg": statistics.mean(m["torso_roll_deg"] for m in walk) if walk else math.nan}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="incline_uphill:slope_deg=6")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--walk-s", type=float, default=20.0)
    ap.add_argument("--out", default=str(ROOT / "bench/results/live_vs_lockstep.md"))
    a = ap.parse_args(argv)
    import tempfile
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in [int(x) for x in a.seeds.split(",")]:
            ls, lv = lockstep(a.scenario, seed, a.walk_s), live(a.scenario, seed, a.walk_s, Path(tmp))
            rows.append((seed, ls, lv))
            print(seed, ls, lv, file=sys.stderr, flush=True)
    load = os.getloadavg()[0]
    fmt = lambda d: ("fell at %.1f s" % d["fall_t_s"] if d["fell"] and d["fall_t_s"] is not None  # noqa: E731
                     else "fell" if d["fell"] else "walked")
    lines = ["# Lockstep (in process) against the live pipeline (processes), physics", "",
             f"`bench/live_vs_lockstep.py --scenario {a.scenario} --seeds {a.seeds} --walk-s {a.walk_s:g}`; "
             f"corrections on, shipped configs; load average {load:.1f} at the end "
             f"({os.cpu_count()} cores). Torso means over the walk (truth).", "",
             "| seed | lockstep | live | pitch lockstep | pitch live | Δ pitch | roll lockstep | roll live |",
             "|---|---|---|---|---|---|---|---|"]
    for seed, ls, lv in rows:
        lines.append(f"| {seed} | {fmt(ls)} | {fmt(lv)} | {ls['pitch_deg']:+.2f}° | {lv['pitch_deg']:+.2f}° | "
                     f"{lv['pitch_deg'] - ls['pitch_deg']:+.2f}° | {ls['roll_deg']:+.2f}° | {lv['roll_deg']:+.2f}° |")
    same = sum(ls["fell"] == lv["fell"] for _s, ls, lv in rows)
    within = sum(abs(lv["pitch_deg"] - ls["pitch_deg"]) <= 0.5 for _s, ls, lv in rows)
    lines += ["", f"Same outcome on {same} of {len(rows)} seeds; mean pitch within 0.5° on {within} of {len(rows)}.",
              f"Lockstep speed: {statistics.mean(ls['rt_factor'] for _s, ls, _l in rows):.1f}× real time."]
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
