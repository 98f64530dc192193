"""Bridge reading the simulated board over the socket pyusb backend at 200 and 240 Hz:
achieved cycle rate and jitter. One cycle = IMU read + status read (+ due offset writes).

    .venv/bin/python bench/protocol_bridge_rate.py [--seconds 3]  → bench/results/protocol_bridge_rate.md
"""
import argparse
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from robovie.bridge import BridgeCore, OffsetWriter, UsbLink
from robovie.robot_model import load_robot_model
from robovie.sim.config import load_usb_config
from robovie.sim.factory import build_sim_board
from robovie.sim.server import SimServer
from robovie.sim.usb_backend import get_backend


def run(rate_hz, seconds, path, usb, model):
    board = build_sim_board(walk="default", scenario="hand_tilt", seed=0)
    server = SimServer(board, path).start()
    try:
        link = UsbLink(usb["usb"], backend=get_backend(path, usb["usb"]))
        core = BridgeCore(link, OffsetWriter(model, usb["bridge"]["offset_rate_hz"]), model.status_var,
                          usb["bridge"]["reconnect_interval_s"])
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


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    a = ap.parse_args()
    usb, model = load_usb_config(), load_robot_model()
    lines = ["# Bridge rate over the simulated board (socket pyusb backend)", "",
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
