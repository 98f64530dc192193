"""The live physics pipeline (``robovie up --sim physics``) with injected process pauses.

Our CI machines pause processes for ~130 ms and more under load. This bench starts the live
robot as tests/integration/test_physics_live.py does (private port base, ``--sim-socket``,
no recorder), and once the walk has begun pauses one process (or all of them, as a VM pause
does) with SIGSTOP/SIGCONT for ``--pause-ms`` every ``--every-s`` seconds (a small random
jitter, seeded, so pauses land at every gait phase). Reported per run: fell or not (and
when, which way), the pauses made, the largest offset step between two consecutive
robovie/offsets messages and the largest gap between them.

    PYTHONPATH=src .venv/bin/python bench/live_stalls.py --target fusion --pause-ms 300 \
        --every-s 1.5 --runs 3 [--walk-s 20] [--scenario flat] [--out bench/results/live_stalls.md]

``--target``: sim | usb-bridge | fusion | slope-estimator | corrector | all | none.
Timing on a shared machine: the numbers are what this machine did, not a guarantee.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "sim")


def children_of(pid: int) -> dict[str, int]:
    """{service name: pid} of ``robovie up``'s children (their command lines name them)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid != pid:
                continue
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        words = [c.decode(errors="replace") for c in cmd if c]
        for name in STAGES:
            if name == "sim" and len(words) > 3 and words[1:4] == ["-m", "robovie.cli", "sim"]:
                out[name] = int(d.name)
            elif any(w.endswith(f"services/{name}/main.py") for w in words):
                out[name] = int(d.name)
    return out


def one_run(target: str, pause_s: float, every_s: float, walk_s: float, scenario: str, seed: int,
            tmp: Path, extra_sets=(), trace_out: str | None = None) -> dict:
    from robovie import bus
    from robovie.bus.session import free_port_base, tool_session
    from robovie.bus.tools import query_json, subscribe_queue
    base = free_port_base()
    os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(base)
    env = dict(os.environ)
    argv = [sys.executable, "-m", "robovie.cli", "up", "--sim", "physics", "--scenario", scenario,
            "--sim-socket", str(tmp / f"sim-{seed}.sock"), "--without", "recorder", "--status-every", "0"]
    for s in extra_sets:
        argv += ["--set", s]
    log = open(tmp / f"up-{seed}.log", "w")
    up = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    rng = random.Random(seed)
    truth, offsets, pauses = [], [], 0
    kids: dict[str, int] = {}
    try:
        with tool_session() as s:
            tq = subscribe_queue(s, bus.SIM_TRUTH)
            oq = subscribe_queue(s, bus.OFFSETS)
            traced = {k: ([], subscribe_queue(s, k)) for k in ((bus.ORIENT, bus.IMU_RAW, bus.SLOPE) if trace_out else ())}
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:
                if len(query_json(s, f"{bus.STATUS_PREFIX}/*", timeout_s=0.5)) >= len(STAGES):
                    break
            kids = children_of(up.pid)
            victims = list(kids.values()) if target == "all" else [kids[target]] if target in kids else []
            if target not in ("none",) and not victims:
                raise RuntimeError(f"no process {target!r} among {kids}")
            end = time.monotonic() + 90 + walk_s
            next_pause = None
            walking0 = None
            judge_end = None         # walk_s of wall time from the first drain after the walk began
            judge_t0 = None

            def drain():
                nonlocal walking0
                for q, into in ((tq[1], truth), (oq[1], offsets), *((sq[1], l) for l, sq in traced.values())):
                    while True:
                        try:
                            key, payload, _z, recv = q.get_nowait()
                        except Exception:
                            break
                        m = bus.decode(key, payload)
                        m["_recv"] = recv
                        into.append(m)
                        if into is truth and walking0 is None and m["pose_index"] not in (None, -1):
                            walking0 = m["t"]

            while time.monotonic() < end:
                time.sleep(0.02)
                drain()
                if walking0 is not None and next_pause is None:
                    next_pause = time.monotonic() + rng.uniform(0.2, every_s)
                    judge_end = time.monotonic() + walk_s
                    judge_t0 = truth[-1]["t"]
                if next_pause is not None and time.monotonic() >= next_pause and victims:
                    for v in victims:
                        os.kill(v, signal.SIGSTOP)
                    time.sleep(pause_s)
                    for v in victims:
                        os.kill(v, signal.SIGCONT)
                    pauses += 1
                    next_pause = time.monotonic() + every_s * rng.uniform(0.7, 1.3)
                # the stages may still be starting when the board's walk begins (a loaded machine):
                # the run is judged over walk_s of wall time once the services are up and it walks
                if any(m.get("fallen") for m in truth) or (judge_end is not None and time.monotonic() >= judge_end):
                    break
            tq[0].undeclare()
            oq[0].undeclare()
            if trace_out:
                for _l, sq in traced.values():
                    sq[0].undeclare()
                with open(trace_out, "w") as f:
                    json.dump({"truth": truth, "offsets": offsets, **{k: l for k, (l, _q) in traced.items()}},
                              f, default=str)
    finally:
        for v in kids.values():                 # never leave a stopped child behind
            try:
                os.kill(v, signal.SIGCONT)
            except ProcessLookupError:
                pass
        try:
            os.killpg(up.pid, signal.SIGINT)
            up.wait(20)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()
        for v in kids.values():
            try:
                os.kill(v, signal.SIGKILL)
            except ProcessLookupError:
                pass
        log.close()
    walk = [m for m in truth if m["pose_index"] not in (None, -1)]
    fell = [m for m in truth if m.get("fallen")]
    # the largest change the robot is sent at once: each message against the last one sent more
    # than half a tick before it (normally the previous tick; after a pause, what preceded the
    # burst of catch-up ticks)
    steps, gaps = [0.0], [0.0]
    for i in range(1, len(offsets)):
        b = offsets[i]
        if not (walk and b["t"] >= walk[0]["t"] - 1.0):
            continue
        gaps.append(b["t"] - offsets[i - 1]["t"])
        j = i - 1
        while j > 0 and offsets[j]["t"] > b["t"] - 0.01:
            j -= 1
        a = offsets[j]
        steps.append(max(abs(b["offsets_deg"].get(k, 0.0) - v) for k, v in a["offsets_deg"].items())
                     if a["offsets_deg"] else 0.0)
    ready_walk_s = truth[-1]["t"] - judge_t0 if judge_t0 is not None and truth else 0.0
    return {"target": target, "pause_ms": round(pause_s * 1000), "seed": seed, "pauses": pauses,
            "fell": bool(fell), "fall_t_s": round(fell[0]["t"] - walk[0]["t"], 2) if fell and walk else None,
            "fall_roll_deg": round(fell[0]["torso_roll_deg"], 1) if fell else None,
            "fall_pitch_deg": round(fell[0]["torso_pitch_deg"], 1) if fell else None,
            "walked_s": round(walk[-1]["t"] - walk[0]["t"], 1) if walk else 0.0,
            "started_late_s": round(walk[-1]["t"] - walk[0]["t"] - ready_walk_s, 1) if walk else None,
            "max_offset_step_deg": round(max(steps), 2), "max_offsets_gap_s": round(max(gaps), 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--target", default="fusion")
    ap.add_argument("--pause-ms", type=float, default=300.0)
    ap.add_argument("--every-s", type=float, default=1.5)
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--seed0", type=int, default=0, help="first run's pause-jitter seed")
    ap.add_argument("--walk-s", type=float, default=20.0)
    ap.add_argument("--scenario", default="flat")
    ap.add_argument("--set", action="append", default=[], metavar="SERVICE:KEY=VALUE",
                    help="handed to robovie up --set (e.g. to switch a new bound off)")
    ap.add_argument("--json", help="append each run's result as a JSON line here")
    ap.add_argument("--trace", help="write run i's messages (truth, offsets, orient, imu/raw, slope) to TRACE.i.json")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.runs):
            r = one_run(a.target, a.pause_ms / 1000.0, a.every_s, a.walk_s, a.scenario, a.seed0 + i, Path(tmp),
                        a.set, f"{a.trace}.{i}.json" if a.trace else None)
            r.update(every_s=a.every_s, sets=a.set, load=round(os.getloadavg()[0], 1))
            print(json.dumps(r), flush=True)
            if a.json:
                with open(a.json, "a") as f:
                    f.write(json.dumps(r) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
