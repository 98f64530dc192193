"""Bus tools in the spirit of `ros2 topic echo|hz` and `ros2 node info`:
`robovie echo KEY`, `robovie hz KEY`, `robovie status`."""
from __future__ import annotations

import json
import math
import queue
import statistics
import sys
import time

from robovie import bus


def _pattern(key: str) -> str:
    return key if key.startswith("robovie/") or key.startswith("@") else f"robovie/{key}"


def add_echo_arguments(p) -> None:
    p.add_argument("key", help="key or pattern, e.g. robovie/orient or orient or 'robovie/**'")
    p.add_argument("--count", "-n", type=int, default=0, help="stop after N samples")
    p.add_argument("--json", action="store_true", help="one JSON object per line")
    p.add_argument("--timeout", type=float, default=0.0, help="give up after this many seconds")


def run_echo(args) -> int:
    from robovie.bus.tools import subscribe_queue
    from robovie.bus.session import tool_session
    n = 0
    t_end = time.monotonic() + args.timeout if args.timeout else math.inf
    with tool_session(args) as s:
        _sub, q = subscribe_queue(s, _pattern(args.key))
        while (not args.count or n < args.count) and time.monotonic() < t_end:
            try:
                key, payload, _zts, _recv = q.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                msg = bus.decode(key, payload)
            except bus.DecodeError as e:
                print(f"# {key}: undecodable: {e.reason}", file=sys.stderr)
                continue
            n += 1
            if args.json:
                print(json.dumps({"key": key, **msg}), flush=True)
            else:
                body = "  ".join(f"{k}={_fmt(v)}" for k, v in msg.items())
                print(f"{key}: {body}", flush=True)
    return 0 if (not args.count or n >= args.count) else 1


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ",".join(_fmt(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ",".join(f"{k}:{_fmt(x)}" for k, x in v.items() if x) + "}"
    return str(v)


class HzStats:
    """Rate, jitter and gaps of one key from arrival times and ``seq`` (pure)."""

    def __init__(self):
        self.arrivals: list[float] = []
        self.last_seq: int | None = None
        self.gaps = 0
        self.lost = 0
        self.restarts = 0

    def add(self, recv_time: float, seq: int | None) -> None:
        self.arrivals.append(recv_time)
        if seq is not None:
            if self.last_seq is not None:
                if seq == self.last_seq + 1:
                    pass
                elif seq > self.last_seq + 1:
                    self.gaps += 1
                    self.lost += seq - self.last_seq - 1
                else:
                    self.restarts += 1  # a restarted publisher begins again at 0
            self.last_seq = seq

    def summary(self) -> dict:
        a = self.arrivals
        if len(a) < 2:
            return {"count": len(a), "rate_hz": 0.0}
        dts = [b - x for x, b in zip(a, a[1:])]
        mean = statistics.fmean(dts)
        return {"count": len(a), "rate_hz": 1.0 / mean if mean > 0 else math.inf,
                "jitter_ms": statistics.pstdev(dts) * 1e3, "min_ms": min(dts) * 1e3,
                "max_ms": max(dts) * 1e3, "gaps": self.gaps, "lost": self.lost,
                "restarts": self.restarts}


def add_hz_arguments(p) -> None:
    p.add_argument("key")
    p.add_argument("--window", type=float, default=2.0, help="seconds per report")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds")


def run_hz(args) -> int:
    from robovie.bus.tools import subscribe_queue
    from robovie.bus.session import tool_session
    t0 = time.monotonic()
    with tool_session(args) as s:
        _sub, q = subscribe_queue(s, _pattern(args.key))
        stats: dict[str, HzStats] = {}
        next_report = t0 + args.window
        while not args.duration or time.monotonic() - t0 < args.duration:
            try:
                key, payload, _zts, recv = q.get(timeout=0.05)
                try:
                    seq = bus.decode(key, payload)["seq"]
                except bus.DecodeError:
                    seq = None
                stats.setdefault(key, HzStats()).add(recv, seq)
            except queue.Empty:
                pass
            if time.monotonic() >= next_report:
                next_report += args.window
                for key, st in sorted(stats.items()):
                    d = st.summary()
                    if d["count"] < 2:
                        print(f"{key}: {d['count']} samples")
                        continue
                    print(f"{key}: {d['rate_hz']:.1f} Hz  jitter {d['jitter_ms']:.2f} ms  "
                          f"min {d['min_ms']:.2f} ms  max {d['max_ms']:.2f} ms  gaps {d['gaps']} "
                          f"lost {d['lost']}", flush=True)
                stats = {}
    return 0


def add_status_arguments(p) -> None:
    p.add_argument("service", nargs="?", default="*", help="one service (default: all)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--timeout", type=float, default=1.5)


def run_status(args) -> int:
    from robovie.bus.tools import alive_services, query_json
    from robovie.bus.session import tool_session
    with tool_session(args) as s:
        alive = alive_services(s, args.timeout)
        replies = query_json(s, f"{bus.STATUS_PREFIX}/{args.service}", timeout_s=args.timeout)
    if args.json:
        print(json.dumps({"alive": alive, "status": replies}, indent=2, default=str))
        return 0 if replies else 1
    if not replies and not alive:
        print("no robovie service answered")
        return 1
    for st in sorted(replies, key=lambda d: d.get("service", "")):
        c = st["counters"]
        print(f"{st['service']:<16} {st['state']:<12} pid {st['pid']:<7} up {st['uptime_s']:>8.1f} s  "
              f"in {c['received']} out {c['published']} dropped {c['dropped']} errors {c['errors']}"
              f"{'  (' + st['detail'] + ')' if st.get('detail') else ''}")
        for k, v in st["inputs"].items():
            age = "-" if v["age_s"] is None else f"{v['age_s'] * 1e3:.0f} ms"
            print(f"    < {k:<22} {v['rate_hz']:7.1f} Hz  age {age}  dropped {v['dropped']}")
        for k, v in st["outputs"].items():
            print(f"    > {k:<22} {v['rate_hz']:7.1f} Hz  seq {v['seq']}")
    missing = set(alive) - {d.get("service") for d in replies}
    for m in sorted(missing):
        print(f"{m:<16} alive, no status reply")
    return 0
