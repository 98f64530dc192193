"""Soak (issue 9): the whole pipeline on the simulated robot for a long time at 240 Hz,
recording everything; reports lost samples per key (from the recording), memory growth of
each process (RSS from /proc, after warm-up vs at the end, and its trend) and the latency
bridge read → orientation arrival per minute (p50/p90/p99/max at this script's subscriber:
robovie/orient carries the read time of the IMU sample it was computed from).

    .venv/bin/python bench/soak.py                 # 30 min (CI never runs it)
    .venv/bin/python bench/soak.py --minutes 5     # shorter; writes bench/results/soak.md
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from robovie.bus.session import free_port_base
REPO = Path(__file__).resolve().parents[1]
SERVICES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder", "sim")


def rss_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def slope_per_hour(points: list[tuple[float, float]]) -> float:
    """Least-squares slope of (t_s, value) in value per hour."""
    if len(points) < 3:
        return float("nan")
    ts = [p[0] for p in points]
    vs = [p[1] for p in points]
    mt, mv = statistics.fmean(ts), statistics.fmean(vs)
    den = sum((t - mt) ** 2 for t in ts)
    return 3600.0 * sum((t - mt) * (v - mv) for t, v in zip(ts, vs)) / den if den else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--rate-hz", type=float, default=240.0, help="bridge.rate_hz")
    ap.add_argument("--warmup-s", type=float, default=60.0, help="RSS baseline taken after this long")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "soak.md"))
    ap.add_argument("--keep", action="store_true", help="keep the recording and logs (printed path)")
    args = ap.parse_args(argv)

    sys.path.insert(0, str(REPO / "src"))
    from robovie import bus
    from robovie.recorder import rec_info
    from robovie.bus.tools import query_json
    from robovie.bus.session import tool_session
    tmp = Path(tempfile.mkdtemp(prefix="robovie-soak-"))
    base = free_port_base()
    env = dict(os.environ, ROBOVIE_ZENOH_PORT_BASE=str(base))
    os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(base)
    log = (tmp / "up.log").open("wb")
    up = subprocess.Popen([sys.executable, "-m", "robovie.cli", "up", "--sim-socket", str(tmp / "sim.sock"),
                           "--record-dir", str(tmp / "rec"), "--status-every", "60",
                           "--set", f"usb-bridge:bridge.rate_hz={args.rate_hz}"],
                          env=env, stdout=log, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True)
    load0 = Path("/proc/loadavg").read_text().split()[:3]
    lat: dict[int, list[float]] = defaultdict(list)
    counts: dict[str, int] = defaultdict(int)
    t_start = [None]

    def on_orient(sample):
        now = time.time()
        counts[bus.ORIENT] += 1
        if t_start[0] is None:
            return
        try:
            m = bus.decode(bus.ORIENT, sample.payload.to_bytes())
        except bus.DecodeError:
            counts["orient_malformed"] += 1
            return
        lat[int((now - t_start[0]) // 60)].append(now - m["t"])

    def status_all(s) -> dict:
        return {d.get("service"): d for d in query_json(s, f"{bus.STATUS_PREFIX}/*", timeout_s=1.0)}

    rc = 0
    try:
        with tool_session() as s:
            sub = s.declare_subscriber(bus.ORIENT, on_orient)
            deadline = time.time() + 90
            while True:
                st = status_all(s)
                if all(n in st for n in SERVICES):
                    break
                if time.time() > deadline or up.poll() is not None:
                    raise SystemExit(f"the pipeline did not come up; see {tmp / 'up.log'}")
                time.sleep(0.5)
            pids = {n: st[n]["pid"] for n in SERVICES}
            pids["launcher"] = up.pid
            t_start[0] = time.time()
            end = t_start[0] + args.minutes * 60
            print(f"soak: {args.minutes} min at bridge {args.rate_hz} Hz, port base {base}, logs in {tmp}",
                  flush=True)
            rss: dict[str, list[tuple[float, int]]] = defaultdict(list)
            restarts: dict[str, list[int]] = defaultdict(list)
            next_sample = t_start[0]
            minute_done = -1
            while time.time() < end:
                now = time.time()
                if now >= next_sample:
                    next_sample += 10.0
                    st = status_all(s)
                    for n in SERVICES:
                        if n in st and st[n]["pid"] != pids[n]:
                            restarts[n].append(st[n]["pid"])
                            pids[n] = st[n]["pid"]
                    for n, pid in pids.items():
                        v = rss_kb(pid)
                        if v is not None:
                            rss[n].append((now - t_start[0], v))
                m = int((now - t_start[0]) // 60) - 1
                if m > minute_done and m >= 0:
                    minute_done = m
                    xs = lat.get(m, [])
                    print(f"  minute {m + 1}: orient {len(xs)} samples, latency p50 {pct(xs, .5) * 1e3:.1f} ms "
                          f"p99 {pct(xs, .99) * 1e3:.1f} ms max {max(xs, default=float('nan')) * 1e3:.1f} ms",
                          flush=True)
                if up.poll() is not None:
                    raise SystemExit(f"the launcher exited early ({up.returncode}); see {tmp / 'up.log'}")
                time.sleep(0.5)
            t_stop = time.time()
            final = status_all(s)
            sub.undeclare()
        run_s = t_stop - t_start[0]
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()
            rc = 1
        load1 = Path("/proc/loadavg").read_text().split()[:3]
        files = sorted((tmp / "rec").glob("*.mcap"))
        info = rec_info([str(f) for f in files])
        write_report(args, run_s, base, info, files, rss, restarts, lat, final, load0, load1, counts)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGTERM)
            try:
                up.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(up.pid, signal.SIGKILL)
        log.close()
        if args.keep:
            print(f"kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return rc


def write_report(args, run_s, base, info, files, rss, restarts, lat, final, load0, load1, counts) -> None:
    from robovie import bus
    L = []
    L.append("# Soak: the whole pipeline on the simulated robot (issue 9)\n")
    L.append(f"`.venv/bin/python bench/soak.py --minutes {args.minutes:g}` — ran **{run_s / 60:.1f} min** "
             f"({time.strftime('%Y-%m-%d %H:%M')}), `robovie up` (kinematic body, flat ground, default walk) with "
             f"`--set usb-bridge:bridge.rate_hz={args.rate_hz:g}`, recording everything (robovie/**, zstd). "
             f"Shared 2-core dev box: load average {' '.join(load0)} at the start, {' '.join(load1)} at the end "
             "(other engineers' jobs), which is most of what the latency tail shows.\n")
    L.append("## Lost samples per key (from the recording)\n")
    L.append(f"{len(files)} file(s), {info['messages']} messages over {info['duration_s']:.0f} s, "
             f"cut short: {info['cut_short']}; total lost **{info['lost']}**, gaps {info['gaps']}, "
             f"publisher restarts {info['restarts']}; {info['size_bytes'] / 2**20:.1f} MiB on disk "
             f"({info['size_bytes'] / 1024 / max(1.0, info['duration_s']):.0f} KiB/s).\n")
    L.append("| key | count | rate Hz | lost | gaps | restarts |\n|---|---:|---:|---:|---:|---:|")
    for k, v in sorted(info["keys"].items()):
        L.append(f"| `{k}` | {v['count']} | {v['rate_hz']:.1f} | {v['lost']} | {v['gaps']} | {v['restarts']} |")
    L.append("")
    L.append(f"## Memory (RSS from /proc, sampled every 10 s; baseline after {args.warmup_s:g} s of warm-up)\n")
    L.append("| process | RSS after warm-up MiB | RSS at end MiB | growth MiB | max MiB | trend after warm-up MiB/h | restarts |")
    L.append("|---|---:|---:|---:|---:|---:|---:|")
    for n, pts in rss.items():
        warm = [p for p in pts if p[0] >= min(args.warmup_s, run_s / 2)] or pts
        a, b = warm[0][1] / 1024, pts[-1][1] / 1024
        mx = max(v for _t, v in pts) / 1024
        tr = slope_per_hour([(t, v / 1024) for t, v in warm])
        L.append(f"| {n} | {a:.1f} | {b:.1f} | {b - a:+.1f} | {mx:.1f} | {tr:+.1f} | {len(restarts.get(n, []))} |")
    L.append("")
    L.append("## Latency: bridge read → robovie/orient at a subscriber (ms), per minute\n")
    L.append("| minute | samples | p50 | p90 | p99 | max |\n|---:|---:|---:|---:|---:|---:|")
    allx = []
    for m in sorted(lat):
        xs = lat[m]
        if (m + 1) * 60 > run_s + 1:   # a partial last bucket
            continue
        allx += xs
        L.append(f"| {m + 1} | {len(xs)} | {pct(xs, .5) * 1e3:.1f} | {pct(xs, .9) * 1e3:.1f} | "
                 f"{pct(xs, .99) * 1e3:.1f} | {max(xs) * 1e3:.1f} |")
    if allx:
        L.append(f"| all | {len(allx)} | {pct(allx, .5) * 1e3:.1f} | {pct(allx, .9) * 1e3:.1f} | "
                 f"{pct(allx, .99) * 1e3:.1f} | {max(allx) * 1e3:.1f} |")
    L.append("")
    bridge = final.get("usb-bridge", {})
    br = bridge.get("outputs", {}).get(bus.IMU_RAW, {})
    L.append("## End-of-run service counters\n")
    for n in ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder"):
        st = final.get(n)
        if st:
            L.append(f"* {n}: state {st['state']}, counters {st['counters']}, drop reasons {st['drop_reasons']}")
    L.append(f"\nBridge imu/raw rate at the end: {br.get('rate_hz', 'n/a')} Hz (configured {args.rate_hz:g}).")
    text = "\n".join(L) + "\n"
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
