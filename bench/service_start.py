"""CPU a process spends starting up (issue 18: the suite starts pipelines dozens of times).

Each pipeline service is started as `robovie up` starts it (its argv from the tree's own
``robovie.cli.up.build_children``, the launcher's environment, a private port base), N
times, and measured from exec to *ready*: the moment its liveliness token
``robovie/@alive/<name>`` appears on the bus, which is what the launcher waits for before
it starts the robot (``alive_services``). The simulated board (``robovie sim``) the same
way; CLI commands without a ready signal (``--help``, ``status``, ``up --print-config``) from
exec to exit. Then the whole ``robovie up`` (kinematic sim, no recording) from exec to every
service alive, summed over the launcher and all its children.

CPU is the process's utime + stime (all threads) from ``/proc/<pid>/stat`` at the moment
its token is seen (10 ms ticks), and from ``os.wait4`` for the CLI commands; each service is
alone with the bench's own peer on the bus (the usb-bridge with no board: it comes up
unplugged, as it does before the simulator starts under `robovie up`).

Several trees side by side (``--tree LABEL=DIR``, a checkout: DIR/src and DIR/services),
interleaved run by run so machine load hits them alike; one warm-up start per tree and
subject first (numba's cache is written beside the tree's sources: the first start of a
fresh tree compiles).

    .venv/bin/python bench/service_start.py --tree old=/tmp/base --tree new=. [-n 10] [--out FILE]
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
import threading
import time
from pathlib import Path

import zenoh

REPO = Path(__file__).resolve().parents[1]
TCK = os.sysconf("SC_CLK_TCK")
SERVICES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder")
UP_READY = {"sim", "usb-bridge", "fusion", "slope-estimator", "corrector"}


def proc_cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    return (int(parts[11]) + int(parts[12])) / TCK     # utime, stime (fields 14, 15)


def descendants(pid: int) -> list[int]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            kids.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += kids.get(p, [])
    return out


class AliveWatch:
    """The bench's own peer: a liveliness subscriber noting when each token appears."""

    def __init__(self, base: int, slots: dict[str, int]):
        c = zenoh.Config()
        c.insert_json5("mode", '"peer"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("listen/endpoints", "[]")
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{base + s}" for s in slots.values()]))
        c.insert_json5("connect/retry", json.dumps({"period_init_ms": 20, "period_max_ms": 100,
                                                    "period_increase_factor": 2}))
        self.session = zenoh.open(c)
        self.cond = threading.Condition()
        self.alive: dict[str, float] = {}
        self.sub = self.session.liveliness().declare_subscriber("robovie/@alive/*", self._on)

    def _on(self, sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive[name] = time.monotonic()
            else:
                self.alive.pop(name, None)
            self.cond.notify_all()

    def wait(self, names: set[str], timeout_s: float, on_each=None) -> bool:
        deadline = time.monotonic() + timeout_s
        seen: set[str] = set()
        with self.cond:
            while True:
                for n in names - seen:
                    if n in self.alive:
                        seen.add(n)
                        if on_each:
                            on_each(n)
                if seen >= names:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(min(left, 0.02))

    def wait_gone(self, names: set[str], timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while names & set(self.alive) and time.monotonic() < deadline:
                self.cond.wait(0.05)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def tree_env(tree: Path, base: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree / "src"), ROBOVIE_SERVICES_DIR=str(tree / "services"),
               ROBOVIE_ZENOH_PORT_BASE=str(base))
    env.pop("NUMBA_DISABLE_JIT", None)
    return env


def launcher_argvs(tree: Path, base: int, sock: str, rec_dir: str) -> tuple[dict[str, list[str]], dict]:
    """Each service's argv and env exactly as that tree's `robovie up` builds them."""
    code = (
        "import argparse, json, sys\n"
        "from robovie.cli import up\n"
        "p = argparse.ArgumentParser(); up.add_arguments(p)\n"
        "a = p.parse_args(sys.argv[1:])\n"
        "cs = up.build_children(a)\n"
        "print(json.dumps({'argv': {c.name: c.argv for c in cs}, 'env': {k: v for k, v in cs[0].env.items()\n"
        "      if k.startswith('ROBOVIE_')}}))\n")
    out = subprocess.run([sys.executable, "-c", code, "--sim-socket", sock, "--record-dir", rec_dir],
                         env=tree_env(tree, base), capture_output=True, text=True, check=True).stdout
    d = json.loads(out)
    return d["argv"], d["env"]


def start_to_ready(argv: list[str], env: dict, name: str, watch: AliveWatch, log) -> tuple[float, float]:
    """(CPU s, wall s) from exec to the service's token, then SIGTERM and reap."""
    t0 = time.monotonic()
    p = subprocess.Popen(argv, env=env, start_new_session=True, stdout=log, stderr=log)
    got: dict[str, float] = {}

    def at_ready(_n):
        got["cpu"] = proc_cpu_s(p.pid)
        got["wall"] = time.monotonic() - t0

    ok = watch.wait({name}, 120.0, at_ready)
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    watch.wait_gone({name})
    if not ok:
        raise RuntimeError(f"{name} did not come up: {argv}")
    return got["cpu"], got["wall"]


def run_to_exit(argv: list[str], env: dict, log) -> tuple[float, float]:
    t0 = time.monotonic()
    p = subprocess.Popen(argv, env=env, stdout=log, stderr=log)
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    return ru.ru_utime + ru.ru_stime, time.monotonic() - t0


def up_to_ready(env: dict, sock: str, watch: AliveWatch, log) -> tuple[float, float]:
    """`robovie up` from exec to every service and the simulator alive: the CPU of the
    launcher and all its children, summed."""
    t0 = time.monotonic()
    p = subprocess.Popen([sys.executable, "-m", "robovie.cli", "up", "--sim-socket", sock, "--status-every", "0"],
                         env=env, start_new_session=True, stdout=log, stderr=log)
    got: dict[str, float] = {}
    ok = watch.wait(UP_READY, 180.0)
    if ok:
        got["cpu"] = sum(proc_cpu_s(q) for q in descendants(p.pid) if os.path.exists(f"/proc/{q}"))
        got["wall"] = time.monotonic() - t0
    p.send_signal(signal.SIGTERM)
    try:
        p.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    watch.wait_gone(UP_READY)
    if not ok:
        raise RuntimeError("robovie up did not come up")
    return got["cpu"], got["wall"]


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    i = min(len(xs) - 1, max(0, round(q * (len(xs) - 1))))
    return xs[i]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tree", action="append", metavar="LABEL=DIR", help="a checkout to measure (repeatable)")
    ap.add_argument("-n", type=int, default=10, help="starts per subject and tree (default 10)")
    ap.add_argument("--up-n", type=int, default=None, help="`robovie up` starts per tree (default: n // 2)")
    ap.add_argument("--only", action="append", help="measure only these subjects")
    ap.add_argument("--out", help="append the table to this markdown file")
    ap.add_argument("--label", default="", help="a line above the table")
    a = ap.parse_args()
    trees = [(lbl, Path(d).resolve()) for lbl, d in (t.split("=", 1) for t in (a.tree or [f"this={REPO}"]))]
    sys.path.insert(0, str(trees[-1][1] / "src"))
    from robovie.bus.session import free_port_base
    from robovie.config import common_defaults
    slots = common_defaults()["zenoh"]["slots"]
    base = free_port_base()
    tmp = Path(tempfile.mkdtemp(prefix="svcstart-"))
    sock = str(tmp / "sim.sock")
    log = open(tmp / "children.log", "w")
    subjects: dict[str, tuple[str, ...]] = {}
    cmds: dict[str, dict[str, tuple]] = {}
    for lbl, tree in trees:
        argvs, up_env = launcher_argvs(tree, base, sock, str(tmp / "rec"))
        env = {**tree_env(tree, base), **up_env}
        py = [sys.executable, "-m", "robovie.cli"]
        c = {name: ("ready", argvs[name], env, name) for name in SERVICES}
        c["sim"] = ("ready", py + ["sim", "--socket", sock + ".b", "--body", "kinematic", "--scenario", "flat"],
                    env, "sim")
        c["robovie --help"] = ("exit", py + ["--help"], env, None)
        c["robovie status"] = ("exit", py + ["status", "--timeout", "0.3"], env, None)
        c["robovie up --print-config"] = ("exit", py + ["up", "--print-config"], env, None)
        c["robovie up"] = ("up", None, env, None)
        cmds[lbl] = c
    names = [n for n in cmds[trees[0][0]] if not a.only or n in a.only]
    watch = AliveWatch(base, slots)
    res: dict[tuple[str, str], list[tuple[float, float]]] = {}

    def one(lbl: str, n: str) -> tuple[float, float]:
        kind, argv, env, tok = cmds[lbl][n]
        if kind == "ready":
            return start_to_ready(argv, env, tok, watch, log)
        if kind == "exit":
            return run_to_exit(argv, env, log)
        return up_to_ready(env, sock, watch, log)

    try:
        for lbl, _ in trees:                       # warm-up: numba caches, page cache
            for n in names:
                one(lbl, n)
        up_n = a.up_n if a.up_n is not None else max(1, a.n // 2)
        for i in range(a.n):
            for n in names:
                if n == "robovie up" and i >= up_n:
                    continue
                for lbl, _ in (trees if i % 2 == 0 else trees[::-1]):
                    res.setdefault((lbl, n), []).append(one(lbl, n))
            print(f"run {i + 1}/{a.n} done", file=sys.stderr, flush=True)
    finally:
        watch.close()
        log.close()
    lbls = [t[0] for t in trees]
    head = ("| process | ready at | " + " | ".join(f"{l} CPU median s | {l} p90 s" for l in lbls)
            + (f" | {lbls[-1]} / {lbls[0]} (median) |" if len(lbls) > 1 else " |") + " " +
            " | ".join(f"{l} wall median s" for l in lbls) + " |")
    rows = [head, "|" + "---|" * (2 + 2 * len(lbls) + (1 if len(lbls) > 1 else 0) + len(lbls))]
    for n in names:
        kind = cmds[lbls[0]][n][0]
        cells = []
        meds = []
        for l in lbls:
            cpu = [x[0] for x in res[(l, n)]]
            meds.append(statistics.median(cpu))
            cells += [f"{meds[-1]:.2f}", f"{pct(cpu, 0.9):.2f}"]
        if len(lbls) > 1:
            cells.append(f"{meds[-1] / meds[0]:.2f}" if meds[0] else "-")
        walls = [f"{statistics.median([x[1] for x in res[(l, n)]]):.2f}" for l in lbls]
        at = {"ready": "token", "exit": "exit", "up": "all alive (sum)"}[kind]
        rows.append(f"| {n} | {at} | " + " | ".join(cells) + " | " + " | ".join(walls) + " |")
    k = len(res[(lbls[0], names[0])])
    text = "\n".join(([a.label, ""] if a.label else []) + [
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {k} starts per process and tree "
        f"(`robovie up`: {len(res.get((lbls[0], 'robovie up'), []))}), load average at the end "
        f"{os.getloadavg()[0]:.2f}; trees: " + ", ".join(f"{l} = `{d}`" for l, d in trees), ""] + rows) + "\n"
    report(text, a.out)


def report(text: str, out: str | None) -> None:
    """Print a result table and append it to ``out`` (a markdown file), if given."""
    print(text)
    if out:
        with open(out, "a") as f:
            f.write("\n" + text)


if __name__ == "__main__":
    main()
