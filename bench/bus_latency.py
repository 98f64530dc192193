"""Bus benchmark (issue 2): one publisher process, one subscriber process, 100-byte
samples over Zenoh on loopback, at 200 Hz and at the maximum rate. Reports one-way latency
percentiles, throughput and loss (from seq). Writes bench/results/bus_latency.md.

    .venv/bin/python bench/bus_latency.py [--seconds 5]
"""
from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
KEY = "robovie/bench/bus"
SIZE = 100


def _session(listen: list[str], connect: list[str]):
    from robovie.config import common_defaults
    from robovie.bus.session import open_session
    cfg = common_defaults()
    cfg["zenoh"].update(listen=listen, connect=connect)
    return open_session(cfg, None)


def publisher(port: int, rate_hz: float, seconds: float) -> None:
    from robovie.bus.tools import raw_publisher
    with _session([f"tcp/127.0.0.1:{port}"], []) as s:
        put = raw_publisher(s, KEY, block=True)
        time.sleep(1.0)  # let the subscriber connect
        n = int(rate_hz * seconds) if rate_hz > 0 else 10**9
        period = 1.0 / rate_hz if rate_hz > 0 else 0.0
        t0 = time.perf_counter()
        pad = b"\0" * (SIZE - 16)
        for seq in range(n):
            if period:
                due = t0 + seq * period
                while (d := due - time.perf_counter()) > 0:
                    time.sleep(d if d > 0.002 else 0)
            elif time.perf_counter() - t0 > seconds:
                break
            put(struct.pack("<qd", seq, time.time()) + pad)
        time.sleep(0.5)
        put(struct.pack("<qd", -1, time.time()) + pad)  # end marker
        time.sleep(0.5)


def subscriber(port: int, out: str) -> None:
    from robovie.bus.tools import subscribe_queue
    with _session([], [f"tcp/127.0.0.1:{port}"]) as s:
        _sub, q = subscribe_queue(s, KEY)
        seqs, lat = [], []
        first = last = None
        while True:
            try:
                _k, payload, _z, recv = q.get(timeout=20)
            except Exception:
                break
            seq, sent = struct.unpack_from("<qd", payload)
            if seq < 0:
                break
            seqs.append(seq)
            lat.append(recv - sent)
            first = first or recv
            last = recv
        Path(out).write_text(json.dumps({"seqs": seqs, "lat": lat, "first": first, "last": last}))


def run_case(rate_hz: float, seconds: float, port: int) -> dict:
    out = f"/tmp/robovie-bench-bus-{os.getpid()}-{port}.json"
    sub = subprocess.Popen([sys.executable, __file__, "--role", "sub", "--port", str(port), "--out", out])
    pub = subprocess.Popen([sys.executable, __file__, "--role", "pub", "--port", str(port),
                            "--rate", str(rate_hz), "--seconds", str(seconds)])
    pub.wait()
    sub.wait(timeout=60)
    d = json.loads(Path(out).read_text())
    os.unlink(out)
    seqs = np.array(d["seqs"])
    lat_ms = np.array(d["lat"]) * 1e3
    expected = int(seqs.max()) + 1 if len(seqs) else 0
    dur = (d["last"] - d["first"]) if d["first"] else 0
    return {"rate": "max" if rate_hz <= 0 else f"{rate_hz:g} Hz", "received": int(len(seqs)),
            "sent": expected, "lost": int(expected - len(np.unique(seqs))),
            "throughput_hz": round(len(seqs) / dur, 1) if dur > 0 else 0.0,
            "p50_ms": round(float(np.percentile(lat_ms, 50)), 3),
            "p99_ms": round(float(np.percentile(lat_ms, 99)), 3),
            "max_ms": round(float(lat_ms.max()), 3)}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--role", choices=("pub", "sub"))
    p.add_argument("--port", type=int, default=17390)
    p.add_argument("--rate", type=float, default=200)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--out")
    a = p.parse_args()
    if a.role == "pub":
        return publisher(a.port, a.rate, a.seconds)
    if a.role == "sub":
        return subscriber(a.port, a.out)
    rows = [run_case(200, a.seconds, a.port), run_case(0, a.seconds, a.port + 1)]
    import zenoh  # noqa: F401  (version for the report)
    from importlib.metadata import version
    lines = ["# Bus benchmark: one publisher process → one subscriber process, loopback",
             "", f"zenoh {version('eclipse-zenoh')}, {SIZE}-byte samples, {a.seconds:g} s per case, "
             "peer mode, express, congestion control BLOCK; latency = receive time − send time "
             "(same clock), measured in the subscriber's Python loop.", "",
             "| rate | sent | received | lost | throughput (samples/s) | p50 (ms) | p99 (ms) | max (ms) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['rate']} | {r['sent']} | {r['received']} | {r['lost']} | {r['throughput_hz']} | "
                     f"{r['p50_ms']} | {r['p99_ms']} | {r['max_ms']} |")
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "bus_latency.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
