"""CPU per message of each service of a running ``robovie up`` (kinematic sim, default
stages): each process's utime+stime from /proc over a window, divided by the messages it
handled in that window (its status counters ``received`` / ``published``).

    .venv/bin/python bench/service_cpu.py [seconds] [--label NAME] [--out FILE]

Prints a table; with ``--out`` appends it to that markdown file (bench/results/service_cpu.md).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from robovie.bus.session import free_port_base

REPO = Path(__file__).resolve().parents[1]
TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / TCK     # utime, stime (fields 14, 15)


def status(env: dict) -> dict[str, dict]:
    out = subprocess.run([sys.executable, "-m", "robovie.cli", "status", "--json", "--timeout", "2"],
                         env=env, capture_output=True, text=True, timeout=30).stdout
    data = json.loads(out)["status"]
    return {s["service"]: s for s in data if isinstance(s, dict) and "pid" in s}


def snapshot(env: dict) -> tuple[float, dict[str, dict]]:
    st = status(env)
    t = time.monotonic()
    for s in st.values():
        try:
            s["_cpu"] = cpu_s(s["pid"])
        except OSError:
            s["_cpu"] = float("nan")
    return t, st


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("seconds", nargs="?", type=float, default=20.0)
    ap.add_argument("--warmup", type=float, default=10.0)
    ap.add_argument("--label", default="")
    ap.add_argument("--out")
    a = ap.parse_args()
    env = dict(os.environ, ROBOVIE_ZENOH_PORT_BASE=str(free_port_base()))
    tmp = tempfile.mkdtemp()
    up = subprocess.Popen([sys.executable, "-m", "robovie.cli", "up", "--sim-socket", f"{tmp}/sim.sock",
                           "--status-every", "0"], env=env, start_new_session=True,
                          stdout=subprocess.DEVNULL, stderr=open(f"{tmp}/up.log", "w"))
    pids: set[int] = set()
    try:
        need = {"sim", "usb-bridge", "fusion", "slope-estimator", "corrector"}
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:   # every stage up and fed, then the warm-up
            st = status(env)
            if need <= set(st) and all(st[n]["counters"]["received"] > 0 for n in need - {"sim"}):
                break
            time.sleep(1.0)
        else:
            raise SystemExit(f"pipeline not up: {sorted(st)}")
        time.sleep(a.warmup)
        t0, s0 = snapshot(env)
        pids |= {s["pid"] for s in s0.values()}
        time.sleep(a.seconds)
        t1, s1 = snapshot(env)
        pids |= {s["pid"] for s in s1.values()}
    finally:
        try:
            os.killpg(up.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            up.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
        for pid in pids:                 # every service by pid, whatever `up` did
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    dt = t1 - t0
    rows, tot = [], [0.0, 0, 0]
    for name in sorted(s1):
        if name not in s0:
            continue
        c = s1[name]["_cpu"] - s0[name]["_cpu"]
        rin = s1[name]["counters"]["received"] - s0[name]["counters"]["received"]
        rout = s1[name]["counters"]["published"] - s0[name]["counters"]["published"]
        ev = rin + rout
        tot[0] += c; tot[1] += rin; tot[2] += rout
        per = lambda n: f"{c / n * 1e6:.0f}" if n else "-"  # noqa: E731
        rows.append(f"| {name} | {100 * c / dt:.1f} | {rin / dt:.0f} | {rout / dt:.0f} | "
                    f"{per(rin)} | {per(ev)} |")
    rows.append(f"| **total** | {100 * tot[0] / dt:.1f} | {tot[1] / dt:.0f} | {tot[2] / dt:.0f} | "
                f"{tot[0] / tot[1] * 1e6 if tot[1] else 0:.0f} | {tot[0] / (tot[1] + tot[2]) * 1e6:.0f} |")
    head = [f"### {a.label or 'run'} ({dt:.0f} s window after {a.warmup:.0f} s warm-up, "
            f"load avg {os.getloadavg()[0]:.1f})", "",
            "| process | % core | in /s | out /s | µs CPU per msg in | µs CPU per msg (in+out) |",
            "|---|---|---|---|---|---|"]
    text = "\n".join(head + rows) + "\n"
    print(text)
    if a.out:
        with open(a.out, "a") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
