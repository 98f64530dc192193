"""Pipeline latency with every stage a separate process (sim, usb-bridge at 200 Hz, fusion,
slope-estimator, corrector at 50 Hz) on a real Zenoh bus, walking on a 10° plane:

* bridge read (a sample's ``t``) → arrival of its robovie/orient and robovie/slope at a probe;
* ``t − orient_t`` of each robovie/offsets: the age of the newest orientation it used.

    .venv/bin/python bench/pipeline_latency.py [seconds]   # → bench/results/pipeline_latency.md
"""
from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from robovie.bus.session import free_port_base
REPO = Path(__file__).resolve().parents[1]


def main(seconds: float = 10.0) -> None:
    from robovie import bus
    from robovie.bus.tools import subscribe_queue
    from robovie.bus.session import tool_session
    base = free_port_base()
    env = dict(os.environ, ROBOVIE_ZENOH_PORT_BASE=str(base))
    tmp = tempfile.mkdtemp()
    sock = f"{tmp}/sim.sock"
    py = sys.executable
    svc = lambda n, *a: [py, str(REPO / "services" / n / "main.py"), *a]  # noqa: E731
    cmds = [[py, "-m", "robovie.cli", "sim", "--socket", sock, "--scenario", "fixed:pitch_deg=10"],
            svc("usb-bridge", "--set", 'usb.backend="sim"', "--set", f'usb.sim_socket="{sock}"'),
            svc("fusion"), svc("slope-estimator"), svc("corrector")]
    ps = []
    try:
        ps.append(subprocess.Popen(cmds[0], env=env, start_new_session=True, stderr=subprocess.DEVNULL))
        while not os.path.exists(sock):
            time.sleep(0.05)
        ps += [subprocess.Popen(c, env=env, start_new_session=True, stderr=subprocess.DEVNULL) for c in cmds[1:]]
        os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(base)
        s = tool_session()
        subs = {k: subscribe_queue(s, k) for k in (bus.ORIENT, bus.SLOPE, bus.OFFSETS)}
        time.sleep(8.0)                    # start-up, fusion and slope initialisation, walk start
        for _sub, q in subs.values():
            while not q.empty():
                q.get_nowait()
        time.sleep(seconds)
        lat = {}
        for k, (_sub, q) in subs.items():
            rows = []
            while True:
                try:
                    key, payload, _z, recv = q.get_nowait()
                except queue.Empty:
                    break
                m = bus.decode(key, payload)
                rows.append((recv - m["t"]) if k != bus.OFFSETS else (m["t"] - m.get("orient_t", m["t"])))
            lat[k] = np.array(rows) * 1e3
        s.close()
    finally:
        for p in ps:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in ps:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
    lines = ["# Pipeline latency (every stage its own process, real Zenoh bus, loopback)", "",
             f"Walking on a 10° plane (kinematic sim), bridge at 200 Hz, corrector at 50 Hz; {seconds:.0f} s, "
             f"2 shared cores (other engineers' jobs running). ms.", "",
             "| quantity | n | p50 | p99 | max |", "|---|---|---|---|---|"]
    names = {bus.ORIENT: "bridge read `t` → robovie/orient arrival", bus.SLOPE: "bridge read `t` → robovie/slope arrival",
             bus.OFFSETS: "offsets `t − orient_t` (age of the orientation used)"}
    for k, v in lat.items():
        if not len(v):
            lines.append(f"| {names[k]} | 0 | - | - | - |")
            continue
        lines.append(f"| {names[k]} | {len(v)} | {np.percentile(v, 50):.1f} | {np.percentile(v, 99):.1f} | {v.max():.1f} |")
    lines += ["", "Per-update cost: bench/results/slope_cost.md, bench/results/corrector_cost.md."]
    print("\n".join(lines))
    (REPO / "bench" / "results" / "pipeline_latency.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main(float(sys.argv[1]) if len(sys.argv) > 1 else 10.0)
