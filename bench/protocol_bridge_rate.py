"""Bridge sample rate and jitter against the simulated board, at 200 and 240 Hz.

Main table: the real processes — `robovie sim` (the board on a Unix socket) and the
usb-bridge service (its pyusb code path through the sim's socket backend) on a Zenoh bus
of their own; this script is one more peer that publishes offsets at 50 Hz (as the
corrector does) and receives robovie/imu/raw. Rate and intervals from the samples' own
``t`` (the bridge's read time) and from their arrival here; seq gaps; the bridge's own
counters. Second table: the bridge core alone in this process (cycle cost).

    .venv/bin/python bench/protocol_bridge_rate.py [--seconds 5]  → bench/results/protocol_bridge_rate.md
"""
import argparse
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from robovie import bus

from robovie.bridge import BridgeCore, OffsetWriter, UsbLink
from robovie.robot_model import load_robot_model
from robovie.sim.config import load_usb_config
from robovie.stages.config import service_defaults
from robovie.sim.factory import build_board, default_spec
from robovie.sim.server import SimServer
from robovie.sim.usb_backend import get_backend
from robovie.bus.session import free_port_base
def run(rate_hz, seconds, path, usb, model):
    board = build_board(default_spec(walk="default", scenario="hand_tilt", seed=0))
    server = SimServer(board, path).start()
    try:
        link = UsbLink(usb["usb"], backend=get_backend(path, usb["usb"]))
        bridge = service_defaults("usb-bridge")["bridge"]   # the service's own settings
        core = BridgeCore(link, OffsetWriter(model, bridge["offset_rate_hz"]), model.status_var,
                          bridge["reconnect_interval_s"])
        period = 1.0 / rate_hz
        t_next = time.monotonic()
        stamps, cycle_us, errors = [], [], 0
        t_end = t_next + seconds
        k = 0
        while t_next < t_end:
            now = time.monotonic()
            if now < t_next:
                time.sleep(t_next - now)
            t0 = time.perf_counter()
            core.submit({"left_ankle_roll": 0.1 * (k % 20)})
            c = core.step()
            cycle_us.append((time.perf_counter() - t0) * 1e6)
            errors += c.error is not None
            if c.imu is not None:
                stamps.append(c.imu.t_s)
            t_next += period
            k += 1
        core.shutdown()
        conversions = board.counters["imu_conversions"]
    finally:
        server.stop()
    s = np.asarray(stamps)
    dt_ms = np.diff(s) * 1000
    return {"rate": (len(s) - 1) / (s[-1] - s[0]), "dt": np.percentile(dt_ms, [1, 50, 99]), "dtmax": dt_ms.max(),
            "cycle": np.percentile(cycle_us, [50, 99]), "errors": errors, "conv": conversions, "n": len(s)}


REPO = Path(__file__).resolve().parents[1]


def run_service(rate_hz, seconds, tmp):
    """robovie sim + the usb-bridge service at ``rate_hz``; samples seen over ``seconds``."""
    from robovie.bus.tools import query_json, raw_publisher, subscribe_queue
    from robovie.bus.session import tool_session
    base = free_port_base()
    env = {**os.environ, "ROBOVIE_ZENOH_PORT_BASE": str(base)}
    sock = str(Path(tmp) / f"sim-{rate_hz:.0f}.sock")
    logs = [open(Path(tmp) / f"{n}-{rate_hz:.0f}.log", "wb") for n in ("sim", "bridge")]
    procs = [subprocess.Popen([sys.executable, "-m", "robovie.cli", "sim", "--socket", sock, "--scenario", "hand_tilt"],
                              stdout=logs[0], stderr=subprocess.STDOUT, env=env, cwd=REPO, start_new_session=True)]
    old = os.environ.get("ROBOVIE_ZENOH_PORT_BASE")
    os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(base)
    session = tool_session()
    try:
        deadline = time.monotonic() + 10
        while not os.path.exists(sock):
            if time.monotonic() > deadline:
                raise RuntimeError("the sim did not start")
            time.sleep(0.05)
        procs.append(subprocess.Popen(
            [sys.executable, str(REPO / "services/usb-bridge/main.py"), "--set", 'usb.backend="sim"',
             "--set", f'usb.sim_socket="{sock}"', "--set", f"bridge.rate_hz={rate_hz}"],
            stdout=logs[1], stderr=subprocess.STDOUT, env=env, cwd=REPO, start_new_session=True))
        _sub, q = subscribe_queue(session, bus.IMU_RAW)
        put = raw_publisher(session, bus.OFFSETS)
        q.get(timeout=15)                                  # samples flow
        time.sleep(1.0)                                    # settle
        while not q.empty():
            q.get_nowait()
        rows, k = [], 0
        t_end = time.monotonic() + seconds
        t_next = time.monotonic()
        while time.monotonic() < t_end:                    # offsets at 50 Hz, like the corrector
            put(bus.encode(bus.OFFSETS, dict(seq=k, t=time.time(), active=True, reason="",
                                             offsets_deg={"left_ankle_roll": 0.1 * (k % 20)})))
            k += 1
            t_next += 0.02
            while time.monotonic() < t_next:
                try:
                    key, payload, _z, recv = q.get(timeout=max(0.0, t_next - time.monotonic()))
                    m = bus.decode(key, payload)
                    rows.append((m["seq"], m["t"], recv, m["acc_x_counts"], m["acc_y_counts"], m["acc_z_counts"],
                                 m["gyro_x_counts"], m["gyro_y_counts"]))
                except Exception:
                    pass
        st = query_json(session, bus.status_key("usb-bridge"))[0]
    finally:
        session.close()
        if old is None:
            os.environ.pop("ROBOVIE_ZENOH_PORT_BASE", None)
        else:
            os.environ["ROBOVIE_ZENOH_PORT_BASE"] = old
        for p in reversed(procs):
            try:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(timeout=5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                os.killpg(p.pid, signal.SIGKILL)
        for f in logs:
            f.close()
    a = np.asarray(rows, dtype=float)
    seq, t, recv = a[:, 0], a[:, 1], a[:, 2]
    dt, dr = np.diff(t) * 1e3, np.diff(recv) * 1e3
    ex = st["extra"]
    return {"n": len(a), "rate_t": (len(t) - 1) / (t[-1] - t[0]), "rate_recv": (len(recv) - 1) / (recv[-1] - recv[0]),
            "dt": np.percentile(dt, [1, 50, 99]), "dtmax": dt.max(), "dr": np.percentile(dr, [50, 99]),
            "drmax": dr.max(), "gaps": int(np.sum(np.diff(seq) - 1)),
            "errs": ex["read_errors"] + ex["core"]["timeouts"], "writes": ex["core"]["writes"],
            "repeats": int(np.sum(np.all(np.diff(a[:, 3:], axis=0) == 0, axis=1)))}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    a = ap.parse_args()
    usb, model = load_usb_config(), load_robot_model()
    lines = ["# Bridge rate over the simulated board", "",
             "## The usb-bridge service process against `robovie sim` (real processes, real Zenoh bus)", "",
             f"{a.seconds:.0f} s per rate after 1 s of settling; `robovie sim --scenario hand_tilt` (default walk) and",
             "`services/usb-bridge/main.py --set usb.backend=\"sim\" --set bridge.rate_hz=R`; this script",
             "publishes robovie/offsets at 50 Hz (as the corrector does) and receives robovie/imu/raw.",
             "'by t': intervals of the samples' own read times (the bridge's clock); 'by arrival': here.",
             f"Python {platform.python_version()}, shared 2-core machine (other engineers' jobs running).", "",
             "| target Hz | samples | Hz by t | Hz by arrival | t p1 ms | t p50 ms | t p99 ms | t max ms "
             "| arrival p50 ms | arrival p99 ms | arrival max ms | seq gaps | read errors | offset writes | repeated readings |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as d:
        for rate in (200.0, 240.0):
            r = run_service(rate, a.seconds, d)
            lines.append(f"| {rate:.0f} | {r['n']} | {r['rate_t']:.1f} | {r['rate_recv']:.1f} | {r['dt'][0]:.2f} | "
                         f"{r['dt'][1]:.2f} | {r['dt'][2]:.2f} | {r['dtmax']:.2f} | {r['dr'][0]:.2f} | {r['dr'][1]:.2f} | "
                         f"{r['drmax']:.2f} | {r['gaps']} | {r['errs']} | {r['writes']} | {r['repeats']} |")
    lines += ["", "Repeated readings: a sample identical to the one before (the IMU converts on a free-running",
              "240 Hz grid and a read in the same slot repeats the last conversion; with noise on, otherwise rare)."]
    lines += ["", "## The bridge core alone (in this process, board in another thread)", "",
             f"{a.seconds:.0f} s per rate; board in another thread of this process (same GIL), real clock,",
             "walk 'default', scenario 'hand_tilt'. Cycle = IMU read + status read + due writes.",
             f"Python {platform.python_version()}, shared 2-core machine (other engineers' jobs running).", "",
             "| target Hz | achieved Hz | dt p1 ms | dt p50 ms | dt p99 ms | dt max ms | cycle p50 µs | cycle p99 µs | errors | board conversions |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as d:
        for rate in (200.0, 240.0):
            r = run(rate, a.seconds, str(Path(d) / "b.sock"), usb, model)
            lines.append(f"| {rate:.0f} | {r['rate']:.1f} | {r['dt'][0]:.2f} | {r['dt'][1]:.2f} | {r['dt'][2]:.2f} | "
                         f"{r['dtmax']:.2f} | {r['cycle'][0]:.0f} | {r['cycle'][1]:.0f} | {r['errors']} | {r['conv']} |")
    text = "\n".join(lines) + "\n"
    Path(__file__).parent.joinpath("results", "protocol_bridge_rate.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
