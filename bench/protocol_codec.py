"""Cost per packet of the Robovie-X codec (encode/parse), µs percentiles.

    .venv/bin/python bench/protocol_codec.py [--n 20000]   → bench/results/protocol_codec.md
"""
import argparse
import platform
import time
from pathlib import Path

import numpy as np

from robovie import protocol as p


def timed(fn, n):
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out[i] = time.perf_counter_ns() - t0
    return out / 1000.0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    a = ap.parse_args()
    var_reply = p.var_reply_packet(100, -123)
    imu_reply = p.imu_reply_packet(10, -20, -1000, 3, -4)
    cases = {
        "write_var_packet": lambda: p.write_var_packet(90, -321),
        "read_var_packet": lambda: p.read_var_packet(100),
        "read_imu_packet": p.read_imu_packet,
        "parse_var_reply": lambda: p.parse_var_reply(var_reply),
        "parse_imu_reply": lambda: p.parse_imu_reply(imu_reply),
        "parse_request (board side)": lambda: p.parse_request(p.read_imu_packet()),
    }
    lines = ["# Protocol codec cost per packet", "",
             f"{a.n} calls each, `time.perf_counter_ns` around each call (includes ~0.1 µs timer overhead).",
             f"Python {platform.python_version()}, {platform.machine()}, shared 2-core machine.", "",
             "| operation | p50 µs | p90 µs | p99 µs | max µs |", "|---|---|---|---|---|"]
    for name, fn in cases.items():
        timed(fn, 1000)
        us = timed(fn, a.n)
        q = np.percentile(us, [50, 90, 99])
        lines.append(f"| {name} | {q[0]:.2f} | {q[1]:.2f} | {q[2]:.2f} | {us.max():.1f} |")
    text = "\n".join(lines) + "\n"
    Path(__file__).parent.joinpath("results", "protocol_codec.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
