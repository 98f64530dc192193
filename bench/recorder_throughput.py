"""Recorder throughput, in-process: how many 200 Hz-like robovie/imu/raw samples per
second McapRecorder writes (decode + JSON + msgpack channels + chunking/compression),
per compression, and how fast the files read back. Writes
bench/results/recorder_throughput.md.

    .venv/bin/python bench/recorder_throughput.py [N]
"""
from __future__ import annotations

import platform
import sys
import tempfile
import time
from pathlib import Path

from robovie import bus
from robovie.recorder import McapRecorder, rec_info, read_messages
from robovie.recorder.synth import sample_message

N = int(sys.argv[1]) if len(sys.argv) > 1 else 20_000


def payloads(n):
    out = []
    for i in range(n):
        m = sample_message(bus.IMU_RAW, i, 1e9 / 1e9 + i / 200)
        m.update(acc_x_counts=(i * 7) % 200 - 100, acc_y_counts=(i * 13) % 150 - 75,
                 acc_z_counts=1000 + (i % 11), gyro_x_counts=(i * 3) % 40 - 20,
                 gyro_y_counts=(i * 5) % 40 - 20, pose_status=(i // 50) % 8, source="usb")
        out.append(bus.encode(bus.IMU_RAW, m))
    return out


def bench_write(path, data, compression):
    rec = McapRecorder(path, compression=compression)
    t0 = time.perf_counter()
    base = 1_700_000_000 * 10**9
    for i, d in enumerate(data):
        rec.record(bus.IMU_RAW, d, base + i * 5_000_000)
    rec.close()
    return time.perf_counter() - t0


def main():
    data = payloads(N)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for comp in ("zstd", "lz4", "none"):
            try:
                p = Path(d) / f"{comp}.mcap"
                wall = bench_write(p, data, comp)
            except Exception as e:  # compression not installed
                rows.append((comp, None, None, None, None, str(e)))
                continue
            t0 = time.perf_counter()
            n = len(read_messages(p, roles=["raw"]).messages)
            read_wall = time.perf_counter() - t0
            t0 = time.perf_counter()
            info = rec_info(p)
            info_wall = time.perf_counter() - t0
            assert n == N and info["lost"] == 0
            rows.append((comp, N / wall, p.stat().st_size / N, N / read_wall,
                         N / info_wall, ""))
    lines = [
        "# Recorder throughput (in-process)",
        "",
        f"`bench/recorder_throughput.py {N}` — {N} robovie/imu/raw samples "
        f"(≈{len(data[0])} B msgpack each), written with `McapRecorder` (decode + "
        "JSON channel + exact msgpack channel, 256 KiB chunks, 1 s time flush), "
        f"on {platform.machine()} / Python {platform.python_version()}, shared 2-core VM "
        "(other jobs running: numbers are indicative).",
        "",
        "| compression | write samples/s | bytes/sample on disk | read samples/s "
        "| rec_info samples/s | CPU share at 200 Hz |",
        "|---|---|---|---|---|---|",
    ]
    for comp, w, b, r, inf, err in rows:
        if w is None:
            lines.append(f"| {comp} | n/a ({err}) | | | | |")
        else:
            lines.append(f"| {comp} | {w:,.0f} | {b:.1f} | {r:,.0f} | {inf:,.0f} "
                         f"| {200 / w * 100:.2f} % |")
    lines += ["", "Max is the write column; a live 200 Hz IMU stream (plus orient at 200 Hz "
              "and 50 Hz slope/offsets, ≈ 500 samples/s in all) needs a small fraction of "
              "one core."]
    out = Path(__file__).parent / "results" / "recorder_throughput.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
