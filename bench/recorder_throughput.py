"""Recorder throughput. Writes bench/results/recorder_throughput.md.

1. In-process: how many robovie/imu/raw samples per second McapRecorder writes (decode +
   JSON + msgpack channels + chunking/compression), per compression, and read-back speed.
2. Through the real service: a publisher *process* puts robovie/imu/raw on a private
   Zenoh bus at increasing rates (as the services do: congestion control DROP) and the
   recorder *service* records it; loss = samples published − samples in the file.
3. The offline pipeline (`replay_pipeline` with the service stages) on a recording of the
   simulated pipeline (`robovie up --duration`), as a multiple of real time.

    .venv/bin/python bench/recorder_throughput.py [N] [--quick]
"""
from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from robovie import bus
from robovie.recorder import McapRecorder, rec_info, read_messages
from robovie.recorder.synth import sample_message
from robovie.bus.session import free_port_base
_ARGS = [a for a in sys.argv[1:] if not a.startswith("--")]
N = int(_ARGS[0]) if _ARGS and _ARGS[0].isdigit() else 20_000
QUICK = "--quick" in sys.argv
HERE = Path(__file__).resolve().parent
REPO = HERE.parent
RATES = (200, 1000, 2000, 4000, 8000, 16000, 32000)
STEP_S = 3.0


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


# ------------------------------------------------------------------ through the service

def publisher_main(rate: float, seconds: float) -> None:
    """Child process: publish imu/raw at ``rate`` for ``seconds``; print JSON stats."""
    from robovie.bus.tools import raw_publisher
    from robovie.bus.session import tool_session
    data = payloads(2000)
    n_total = int(rate * seconds)
    with tool_session() as s:
        put = raw_publisher(s, bus.IMU_RAW)  # DROP, like every service's publisher
        time.sleep(1.5)  # connect to the recorder
        import msgpack
        t0 = time.perf_counter()
        for i in range(n_total):
            m = msgpack.unpackb(data[i % len(data)])
            m["seq"] = i
            put(msgpack.packb(m))
            ahead = t0 + (i + 1) / rate - time.perf_counter()
            if ahead > 0.002:
                time.sleep(ahead)
        wall = time.perf_counter() - t0
        time.sleep(0.5)
    print(json.dumps({"published": n_total, "wall_s": wall, "rate_hz": n_total / wall}), flush=True)


def _status(session, name):
    from robovie.bus.tools import query_json
    r = query_json(session, bus.status_key(name), timeout_s=1.0)
    return r[0] if r else None


def bench_service(tmp: Path) -> list[dict]:
    import os
    import signal
    import subprocess
    from robovie.bus.session import tool_session
    env = dict(os.environ, ROBOVIE_ZENOH_PORT_BASE=str(free_port_base()))
    os.environ["ROBOVIE_ZENOH_PORT_BASE"] = env["ROBOVIE_ZENOH_PORT_BASE"]
    rows = []
    for rate in RATES[:3] if QUICK else RATES:
        d = tmp / f"svc-{rate}"
        rec = subprocess.Popen([sys.executable, str(REPO / "services" / "recorder" / "main.py"),
                                "--set", f'recorder.directory="{d}"', "--set", "recorder.status_wait_s=0.1",
                                "--set", "recorder.config_poll_s=0", "--log-level", "warning"],
                               env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               start_new_session=True)
        try:
            with tool_session() as s:
                t_end = time.monotonic() + 20
                while time.monotonic() < t_end and not ((st := _status(s, "recorder")) and st["state"] == "recording"):
                    time.sleep(0.1)
                pub = subprocess.run([sys.executable, __file__, "--publisher", str(rate), str(STEP_S)], env=env,
                                     capture_output=True, text=True, timeout=STEP_S * 20 + 30)
                ps = json.loads(pub.stdout.strip().splitlines()[-1])
                # let the recorder drain its queue
                last, t_end = -1, time.monotonic() + 30
                while time.monotonic() < t_end:
                    st = _status(s, "recorder")
                    c = st["extra"]["keys"].get(bus.IMU_RAW, {}).get("count", 0) if st else -1
                    if c == last or c >= ps["published"]:
                        break
                    last = c
                    time.sleep(0.5)
                cpu = None
                try:
                    with open(f"/proc/{rec.pid}/stat") as fh:
                        f = fh.read().split(")")[-1].split()
                    cpu = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
                except OSError:
                    pass
                dropped = st["counters"]["dropped"] if st else None
        finally:
            os.killpg(rec.pid, signal.SIGTERM)
            rec.wait(30)
        files = sorted(d.glob("*.mcap"))
        info = rec_info(files[0])
        k = info["keys"].get(bus.IMU_RAW, {"count": 0, "lost": 0})
        rows.append(dict(target=rate, achieved=ps["rate_hz"], published=ps["published"], recorded=k["count"],
                         missing=ps["published"] - k["count"], gaps_lost=k["lost"], queue_dropped=dropped,
                         cpu_s=cpu, complete=not info["cut_short"]))
        print(rows[-1], flush=True)
        if rows[-1]["missing"] > 0 and rate >= 4000:
            break
    return rows


# ------------------------------------------------------------------ offline pipeline

def bench_offline(tmp: Path) -> dict:
    import os
    import subprocess
    from robovie.recorder import replay_pipeline
    from robovie.stages.pipeline import offline_pipeline
    env = dict(os.environ, ROBOVIE_ZENOH_PORT_BASE=str(free_port_base()))
    seconds = 12 if QUICK else 25
    subprocess.run([sys.executable, "-m", "robovie.cli", "up", "--sim-socket", str(tmp / "sim.sock"),
                    "--record-dir", str(tmp / "up"), "--status-every", "0", "--duration", str(seconds)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   timeout=seconds + 60)
    src = sorted((tmp / "up").glob("*.mcap"))[0]
    if rec_info(src)["keys"].get(bus.IMU_RAW, {}).get("count", 0) < 100:
        raise RuntimeError(f"{src}: `robovie up` recorded no raw IMU stream")
    best = None
    for i in range(3):
        r = replay_pipeline(src, tmp / f"offline-{i}.mcap", offline_pipeline)
        if best is None or r["speed_x_realtime"] > best["speed_x_realtime"]:
            best = r
    return best


def bench_replay(src: Path) -> dict:
    """`robovie play` on the pipeline recording: --rate 1 timing into a listening peer, and
    --max through a fusion service (no loss; speed as a multiple of real time)."""
    import os
    import re
    import signal
    import subprocess

    import numpy as np

    from robovie.config import common_defaults
    from robovie.recorder import iter_decoded
    from robovie.bus.session import open_session, tool_session
    from robovie.bus.tools import subscribe_queue
    base = free_port_base()
    env = dict(os.environ, ROBOVIE_ZENOH_PORT_BASE=str(base))
    os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(base)
    out: dict = {}
    # --rate 1, a 10 s window
    rec = {}
    t_first = None
    for k, t, m in iter_decoded(src):
        t_first = t if t_first is None else t_first
        if 5e9 <= t - t_first < 15e9:
            rec[(k, m["seq"])] = t / 1e9
    with open_session(common_defaults(), "user-2") as s:
        _sub, q = subscribe_queue(s, "robovie/**")
        subprocess.run([sys.executable, "-m", "robovie.cli", "play", str(src), "--start", "5", "--end", "15"],
                       env=env, capture_output=True, timeout=60)
        time.sleep(0.3)
        got = {}
        while not q.empty():
            k, payload, _z, recv = q.get_nowait()
            got[(k, bus.decode(k, payload)["seq"])] = recv
    pairs = sorted((rec[x], got[x]) for x in rec if x in got)
    log = np.array([p[0] for p in pairs])
    arr = np.array([p[1] for p in pairs])
    err = (arr - arr[0]) - (log - log[0])
    err -= np.median(err)
    raw = sorted((rec[x], got[x]) for x in rec if x[0] == bus.IMU_RAW and x in got)
    iv = np.diff([a for _l, a in raw]) - np.diff([l for l, _a in raw])
    out.update(rate1_sent=len(rec), rate1_got=len(got), p50_due_ms=float(np.percentile(np.abs(err), 50) * 1e3),
               p99_due_ms=float(np.percentile(np.abs(err), 99) * 1e3),
               p99_interval_ms=float(np.percentile(np.abs(iv), 99) * 1e3))
    # --max through fusion
    fusion = subprocess.Popen([sys.executable, str(REPO / "services" / "fusion" / "main.py"), "--log-level", "warning"],
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        with tool_session() as s:
            t_end = time.monotonic() + 20
            while time.monotonic() < t_end and not _status(s, "fusion"):
                time.sleep(0.1)
            p = subprocess.run([sys.executable, "-m", "robovie.cli", "play", str(src), "--max", "--keys", bus.IMU_RAW],
                               env=env, capture_output=True, text=True, timeout=120)
            m = re.search(r"replayed (\d+) samples in ([\d.]+) s", p.stderr)
            n, wall = int(m.group(1)), float(m.group(2))
            t_end = time.monotonic() + 30
            while time.monotonic() < t_end:
                st = _status(s, "fusion")
                if st and st["outputs"].get(bus.ORIENT, {}).get("published", 0) >= n:
                    break
                time.sleep(0.2)
    finally:
        os.killpg(fusion.pid, signal.SIGTERM)
        fusion.wait(10)
    info = rec_info(src)
    out.update(max_n=n, max_wall_s=wall, max_published=st["outputs"].get(bus.ORIENT, {}).get("published", 0),
               max_dropped=st["counters"]["dropped"],
               max_speed=info["keys"][bus.IMU_RAW]["duration_s"] / wall)
    return out


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--publisher":
        publisher_main(float(sys.argv[2]), float(sys.argv[3]))
        return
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
    with tempfile.TemporaryDirectory() as d:
        svc = bench_service(Path(d))
        off = bench_offline(Path(d))
        rp = bench_replay(Path(off["input"]))
    lines += ["", "## Through the recorder service (real processes, Zenoh on loopback)", "",
              f"A publisher process puts robovie/imu/raw for {STEP_S:.0f} s per rate (Zenoh congestion control "
              "DROP, as the services do); the recorder service (default config: zstd, 256 KiB chunks) records "
              "it. *missing* = published − in the file (the publisher waits 1.5 s for the connection first, so "
              "nothing is lost to start-up).", "",
              "| target Hz | achieved Hz | published | in file | missing | recorder queue drops | recorder CPU s |",
              "|---|---|---|---|---|---|---|"]
    for r in svc:
        cpu = "" if r["cpu_s"] is None else f"{r['cpu_s']:.1f}"
        lines.append(f"| {r['target']:,} | {r['achieved']:,.0f} | {r['published']:,} | {r['recorded']:,} "
                     f"| {r['missing']:,} | {r['queue_dropped']} | {cpu} |")
    ok = [r["achieved"] for r in svc if r["missing"] == 0]
    lines += ["", (f"Highest rate recorded without loss: **{max(ok):,.0f} samples/s** for {STEP_S:.0f} s. The "
                   "service's queue (`runtime.queue_max` = 20000 samples) absorbs a burst, so for a sustained "
                   "stream the limit is the in-process write rate above; loss shows as queue drops in the "
                   "recorder's status and as gaps in the file.") if ok else "",
              "", "## Offline pipeline (`robovie replay-pipeline`)", "",
              f"fusion → slope-estimator → corrector in-process on a {off['duration_s']:.1f} s recording of "
              f"`robovie up` ({off['inputs'].get(bus.IMU_RAW, 0):,} raw IMU samples; output "
              f"{sum(off['outputs'].values()):,} messages written to MCAP): **{off['speed_x_realtime']:.1f}× real "
              f"time** ({off['wall_s']:.2f} s wall, best of 3).",
              "", "## Replay (`robovie play`) of the same recording", "",
              f"* `--rate 1 --start 5 --end 15` into a listening peer: {rp['rate1_got']:,} of {rp['rate1_sent']:,} "
              f"samples; |due − arrival| p50 {rp['p50_due_ms']:.2f} ms, **p99 {rp['p99_due_ms']:.1f} ms**; "
              f"imu/raw inter-sample interval error p99 {rp['p99_interval_ms']:.1f} ms.",
              f"* `--max --keys robovie/imu/raw` through the fusion service: {rp['max_n']:,} samples in "
              f"{rp['max_wall_s']:.2f} s = **{rp['max_speed']:.1f}× real time**; fusion published "
              f"{rp['max_published']:,} orientations, dropped {rp['max_dropped']}.",
              "", f"Load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (other "
              "engineers' jobs); every number above scales with it."]
    out = Path(__file__).parent / "results" / "recorder_throughput.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
