"""What a CLI tool's session open costs beside a running pipeline (issue 18).

For each tree (``--tree LABEL=DIR``, a checkout: DIR/src and DIR/services) this starts that
tree's ``robovie up`` (kinematic sim, no recording, a private port base), waits until every
service and the simulator answer ``robovie status``, then, ``-n`` times:

* ``robovie status --json`` from exec to exit (wall and CPU, ``os.wait4``), and how many
  services replied (a faster status that missed a service would be no gain);
* the open alone: ``tool_session()`` timed inside a fresh interpreter, then how many status
  replies a query sent right after the open gets.

Rounds alternate between the trees (each round restarts that tree's pipeline), so machine
load hits them alike. A tree's tools are measured against its own pipeline: the new open
counts on its peers' session tokens, which an old pipeline does not hold.

    .venv/bin/python bench/tool_open.py --tree old=/tmp/base --tree new=. [-n 20] [--rounds 2] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from service_start import pct, report, tree_env   # bench/ is this script's sys.path[0]

REPO = Path(__file__).resolve().parents[1]
EXPECTED = {"usb-bridge", "fusion", "slope-estimator", "corrector", "sim"}

OPEN_ONLY = (
    "import json, sys, time\n"
    "from robovie.bus.session import tool_session\n"
    "from robovie.bus.tools import query_json\n"
    "t = time.monotonic(); s = tool_session(); dt = time.monotonic() - t\n"
    "n = len(query_json(s, 'robovie/@status/*', timeout_s=1.5)); s.close()\n"
    "print(json.dumps([dt, n]))\n")


def status(env: dict) -> tuple[float, float, int]:
    """(wall s, CPU s, services that replied) of one `robovie status --json`."""
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "robovie.cli", "status", "--json"], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    out = p.stdout.read()
    _, st, ru = os.wait4(p.pid, 0)
    wall = time.monotonic() - t0
    try:
        n = len(json.loads(out)["status"])
    except (ValueError, KeyError):
        n = 0
    return wall, ru.ru_utime + ru.ru_stime, n


def open_only(env: dict) -> tuple[float, int]:
    out = subprocess.run([sys.executable, "-c", OPEN_ONLY], env=env, capture_output=True, text=True,
                         check=True).stdout
    dt, n = json.loads(out.strip().splitlines()[-1])
    return dt, n


def start_up(env: dict, tmp: Path, log) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "robovie.cli", "up", "--sim-socket", str(tmp / "sim.sock"),
                          "--status-every", "0"], env=env, start_new_session=True, stdout=log, stderr=log)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        _w, _c, n = status(env)
        if n >= len(EXPECTED):
            return p
        time.sleep(0.5)
    stop(p)
    raise RuntimeError("robovie up did not come up")


def stop(p: subprocess.Popen) -> None:
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout=30)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", action="append", metavar="LABEL=DIR", help="a checkout to measure (repeatable)")
    ap.add_argument("-n", type=int, default=20, help="measurements per kind, tree and round (default 20)")
    ap.add_argument("--rounds", type=int, default=2, help="pipeline starts per tree (default 2)")
    ap.add_argument("--out", help="append the table to this markdown file")
    a = ap.parse_args()
    trees = [(lbl, Path(d).resolve()) for lbl, d in (t.split("=", 1) for t in (a.tree or [f"this={REPO}"]))]
    sys.path.insert(0, str(trees[-1][1] / "src"))
    from robovie.bus.session import free_port_base
    tmp = Path(tempfile.mkdtemp(prefix="toolopen-"))
    log = open(tmp / "up.log", "w")
    res: dict[tuple[str, str], list[tuple[float, ...]]] = {}
    for r in range(a.rounds):
        for lbl, tree in (trees if r % 2 == 0 else trees[::-1]):
            env = tree_env(tree, free_port_base())
            up = start_up(env, tmp, log)
            try:
                for _ in range(a.n):
                    res.setdefault((lbl, "status"), []).append(status(env))
                    res.setdefault((lbl, "open"), []).append(open_only(env))
            finally:
                stop(up)
            print(f"round {r + 1}/{a.rounds} {lbl} done", file=sys.stderr, flush=True)
    log.close()
    lbls = [t[0] for t in trees]
    rows = ["| measured | tree | wall median s | wall p90 s | CPU median s | services answering (min–max) |",
            "|---|---|---|---|---|---|"]
    for kind, what in (("status", "`robovie status --json`, exec to exit"),
                       ("open", "`tool_session()` open alone (in-process)")):
        for l in lbls:
            xs = res[(l, kind)]
            walls = [x[0] for x in xs]
            ns = [x[-1] for x in xs]
            cpu = f"{statistics.median([x[1] for x in xs]):.3f}" if kind == "status" else "-"
            rows.append(f"| {what} | {l} | {statistics.median(walls):.3f} | {pct(walls, 0.9):.3f} | {cpu} | "
                        f"{min(ns)}–{max(ns)} of {len(EXPECTED)} |")
    k = len(res[(lbls[0], "status")])
    text = "\n".join([
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, `bench/tool_open.py`, {k} of each per tree "
        f"({a.rounds} pipeline starts), load average at the end {os.getloadavg()[0]:.2f}; trees: "
        + ", ".join(f"{l} = `{d}`" for l, d in trees), ""] + rows) + "\n"
    report(text, a.out)


if __name__ == "__main__":
    main()
