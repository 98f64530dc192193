"""What the live view (`robovie foxglove`, issue 20) costs the pipeline on this machine.

The pipeline (sim, usb-bridge at 200 Hz, fusion, slope-estimator, corrector) runs as
separate processes on a private bus; three conditions alternate, ``cycles`` times each so a
drifting machine load is shared between them:

* ``no tool``      — the pipeline alone;
* ``tool, idle``   — `robovie foxglove` running, nobody connected;
* ``tool, client`` — a protocol client (tests/foxglove_client.py) subscribed to every channel.

The tool runs at its configured niceness (``foxglove.nice``, 10): it yields the CPU to the
stages, so on a saturated machine the display lags (and drops its own samples, counted),
not the robot.

Per condition: robovie/imu/raw's rate at a Zenoh probe (ratio to ``no tool``), the tool's
CPU (share of one core), and with the client the share of the bus's imu/raw samples the
client received.

    .venv/bin/python bench/liveview_overhead.py [seconds_per_phase] [cycles]   # → bench/results/liveview_overhead.md
"""
from __future__ import annotations

import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        v = f.read().rsplit(")", 1)[1].split()
    return (int(v[11]) + int(v[12])) / os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(seconds: float = 6.0, cycles: int = 3) -> None:
    from foxglove_client import FoxgloveClient
    from robovie import bus
    from robovie.bus.session import free_port_base, tool_session
    from robovie.bus.tools import subscribe_queue
    base = free_port_base()
    os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(base)
    env = dict(os.environ)
    tmp = tempfile.mkdtemp()
    sock, py, port = f"{tmp}/sim.sock", sys.executable, _free_port()
    svc = lambda n, *a: [py, str(REPO / "services" / n / "main.py"), *a]  # noqa: E731
    ps: list[subprocess.Popen] = []

    def start(argv):
        p = subprocess.Popen(argv, env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        ps.append(p)
        return p

    rows: dict[str, list[dict]] = {"no tool": [], "tool, idle": [], "tool, client": []}
    s = tool_session()
    try:
        start([py, "-m", "robovie.cli", "sim", "--socket", sock])
        while not os.path.exists(sock):
            time.sleep(0.05)
        for c in (svc("usb-bridge", "--set", 'usb.backend="sim"', "--set", f'usb.sim_socket="{sock}"'),
                  svc("fusion"), svc("slope-estimator"), svc("corrector")):
            start(c)
        _sub, q = subscribe_queue(s, bus.IMU_RAW)
        deadline = time.monotonic() + 90                   # start-up: the bridge reading the board
        while time.monotonic() < deadline:
            while not q.empty():
                q.get_nowait()
            time.sleep(1.0)
            if q.qsize() > 100:
                break
        time.sleep(3.0)

        def measure(fox, client):
            while not q.empty():
                q.get_nowait()
            c0 = _cpu_s(fox.pid) if fox else 0.0
            t0 = time.time()
            time.sleep(seconds)
            t1 = time.time()
            seqs = set()
            while not q.empty():
                key, payload, _zts, recv = q.get_nowait()
                if recv < t1:
                    seqs.add(bus.decode(key, payload)["seq"])
            row = {"rate_hz": len(seqs) / (t1 - t0), "cpu": (_cpu_s(fox.pid) - c0) / (t1 - t0) if fox else None}
            if client:
                time.sleep(1.0)
                got = {m["seq"] for m in client.json_messages(bus.IMU_RAW)}
                row["client_share"] = len(seqs & got) / max(1, len(seqs))
            return row

        for _ in range(cycles):
            rows["no tool"].append(measure(None, None))
            fox = start([py, "-m", "robovie.cli", "foxglove", "--port", str(port)])
            client = None
            for _i in range(100):
                try:
                    client = FoxgloveClient(f"ws://127.0.0.1:{port}", keep_payloads=4000)
                    break
                except OSError:
                    time.sleep(0.2)
            time.sleep(3.0)                                # channels advertised
            client.close()                                 # idle: nobody connected
            time.sleep(1.0)
            rows["tool, idle"].append(measure(fox, None))
            client = FoxgloveClient(f"ws://127.0.0.1:{port}", keep_payloads=4000)
            time.sleep(2.0)
            client.subscribe(list(client.topics()))
            time.sleep(1.0)
            rows["tool, client"].append(measure(fox, client))
            client.close()
            fox.send_signal(signal.SIGTERM)
            fox.wait(10)
            time.sleep(1.0)
    finally:
        s.close()
        for p in reversed(ps):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in ps:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)

    ref = statistics.median(r["rate_hz"] for r in rows["no tool"])
    lines = ["# Live view overhead (`bench/liveview_overhead.py`)", "",
             f"Pipeline in separate processes, usb-bridge at 200 Hz; {cycles} cycles of {seconds:g} s per condition, "
             f"alternating; medians. Machine load average during the run: {os.getloadavg()[0]:.1f} "
             f"on {os.cpu_count()} cores (shared with other work).", "",
             "| condition | imu/raw at a Zenoh probe | ratio to no tool | tool CPU (one core) | client got |",
             "|---|---|---|---|---|"]
    for name, rs in rows.items():
        rate = statistics.median(r["rate_hz"] for r in rs)
        cpu = "-" if rs[0]["cpu"] is None else f"{100 * statistics.median(r['cpu'] for r in rs):.0f} %"
        share = f"{100 * statistics.median(r['client_share'] for r in rs):.1f} % of the bus's samples" \
            if "client_share" in rs[0] else "-"
        lines.append(f"| {name} | {rate:.1f} Hz | {rate / ref:.2f} | {cpu} | {share} |")
    out = REPO / "bench" / "results" / "liveview_overhead.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main(*(float(a) if i == 0 else int(a) for i, a in enumerate(sys.argv[1:])))
