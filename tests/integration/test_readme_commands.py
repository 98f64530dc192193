"""Issue 16 part B, point 6: every `robovie …` and `scripts/…` line of README.md's sh blocks
runs as written.

Each line is looked up in PLAN, which says how it runs here: to completion with a timeout
("short", expected exit status), for a few seconds and then SIGINT ("long", must exit 0),
or not at all, with the reason ("marked": root, a recursion into this suite). A README line
with no PLAN entry fails the test, so a new example cannot go untested silently. A line
fails on a traceback anywhere in its output or an unexpected exit status.

Everything runs in a scratch directory (run.mcap, recordings/, figs/ land there) on private
port bases: the `robovie up` lines one after another on one base, the bus tools against a
pipeline of their own on another; the lines that use no bus (the offline tools, the in-process
sim-run) with neither running. The lines run grouped that way (the `up` lines, then the tools',
then the offline ones, each group in the README's order), so the tools' pipeline starts once
and no pipeline runs beside the offline lines: every line still runs, as written, after the
lines whose files it reads. Options the README writes in ``[...]`` are optional: the line
runs once without them and once with all of them."""
from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import REPO, wait_for

pytestmark = pytest.mark.integration

README = REPO / "README.md"
ROBOVIE = str(Path(sys.executable).with_name("robovie"))      # the installed console script
SHORT_TIMEOUT_S = 180     # a hang, not a speed limit
READY_TIMEOUT_S = 90


def readme_lines() -> list[str]:
    """The README's sh-block lines that run `robovie` or `scripts/`, comments stripped."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", README.read_text(), re.S):
        for line in block.splitlines():
            tokens = shlex.split(line, comments=True)
            if tokens and (tokens[0] == "robovie" or tokens[0].startswith("scripts/")):
                out.append(" ".join(tokens))
    return out


@dataclass
class Run:
    """One concrete command. kind: short | long. ``ready``: text in its output after which a
    long command has run for ``then_s`` more and gets SIGINT. ``bus``: "up" (a base with
    nothing on it: the line starts the pipeline), "pipeline" (the tools' running one) or
    "none" (the line uses no bus: run with no pipeline anywhere, on the empty base)."""
    cmd: str
    kind: str = "short"
    codes: tuple = (0,)
    ready: str = ""
    then_s: float = 3.0
    bus: str = "pipeline"
    expect: str = ""           # text the output must hold
    fresh: str = ""            # a file of an earlier line's run, removed first (outputs are never overwritten)


def up(cmd: str, ready: str = "simulated Robovie-X", then_s: float = 3.0, expect: str = "") -> Run:
    return Run(cmd, "long", ready=ready, then_s=then_s, bus="up", expect=expect)


# README line → how it runs here (a list of Runs), or the reason it does not run
PLAN: dict[str, list[Run] | str] = {
    "scripts/up": [up("scripts/up")],
    "scripts/test": "runs this very test suite (it would recurse); CI runs it as .ci/run",
    "robovie up": [up("robovie up")],
    "robovie up --scenario incline_uphill:slope_deg=6": [up("robovie up --scenario incline_uphill:slope_deg=6",
                                                            expect="scenario incline_uphill:slope_deg=6")],
    "robovie up --sim physics": [up("robovie up --sim physics", expect="physics body")],
    # no robot here: the bridge says it finds none and keeps retrying, the rest runs
    "robovie up --robot": [up("robovie up --robot", ready="started corrector", then_s=5.0)],
    "robovie up --without fusion": [up("robovie up --without fusion")],
    # the test provides my_fusion.py (the shipped fusion shell); its real health is on the health line
    "robovie up --replace fusion=python my_fusion.py": [
        up('robovie up --status-every 2 --replace fusion="python my_fusion.py"', ready="fusion: ",
           then_s=0.5, expect="[replaced: python my_fusion.py]")],
    "robovie up --set corrector:gains.c_walking=0.02": [up("robovie up --set corrector:gains.c_walking=0.02")],
    "robovie echo orient --count 5": [Run("robovie echo orient --count 5", expect="robovie/orient:")],
    "robovie hz imu/raw": [Run("robovie hz imu/raw", "long", ready=" Hz ", then_s=1.0)],
    "robovie status": [Run("robovie status", expect="corrector")],
    "robovie udev-rule --config robot/usb-bridge.toml | sudo tee /etc/udev/rules.d/99-robovie-x.rules": [
        # the robovie half, with the README's own robot/usb-bridge.toml; `sudo tee` needs root
        Run("robovie udev-rule --config robot/usb-bridge.toml", bus="none", expect='ATTRS{idVendor}=="1234", ATTRS{idProduct}=="5678"')],
    "robovie up --record-dir recordings": [up("robovie up --record-dir recordings", then_s=5.0)],
    # 12 s of it (the play line below starts at 10 s), then Ctrl-C
    "robovie record -o run.mcap --duration 60": [Run("robovie record -o run.mcap --duration 60", "long",
                                                     ready="first sample", then_s=12.0)],
    "robovie rec info run.mcap": [Run("robovie rec info run.mcap", bus="none", expect="robovie/imu/raw")],
    "robovie rec export run.mcap --csv out/": [Run("robovie rec export run.mcap --csv out/", bus="none", expect=".csv")],
    "robovie plot run.mcap -o figs/": [Run("robovie plot run.mcap -o figs/", bus="none", expect="orientation.png")],
    "robovie play run.mcap [--rate 2] [--start 10 --end 40] [--keys robovie/imu/raw] [--loop]": [
        Run("robovie play run.mcap", expect="replayed"),
        Run("robovie play run.mcap --rate 2 --start 10 --end 40 --keys robovie/imu/raw --loop", "long",
            ready="playing run.mcap", then_s=4.0)],
    "robovie play run.mcap --max --keys robovie/imu/raw": [
        Run("robovie play run.mcap --max --keys robovie/imu/raw", expect="replayed")],
    "robovie replay-pipeline run.mcap -o redo.mcap [--set fusion:filter.tilt_beta_walking=0.2]": [
        Run("robovie replay-pipeline run.mcap -o redo.mcap", bus="none", expect="refused"),
        Run("robovie replay-pipeline run.mcap -o redo.mcap --set fusion:filter.tilt_beta_walking=0.2",
            bus="none", expect="refused", fresh="redo.mcap")],
    # the Docker section's host-side tools: they need the compose stack, which
    # scripts/compose-check (CI's step after this suite) starts and runs them against
    "robovie rec info ./lab-recordings/robovie-<time>.mcap":
        "needs the compose stack's recordings volume: scripts/compose-check copies it out and runs rec info",
    "robovie status --connect tcp/HOST:7447":
        "needs the compose stack's router: scripts/compose-check runs status through its port",
    "robovie hz robovie/orient --connect tcp/HOST:7447":
        "needs the compose stack's router: scripts/compose-check runs hz through its port",
    # the live view: the tool beside the tools' pipeline, and as a child of `robovie up`
    "robovie foxglove": [Run("robovie foxglove", "long", ready="Foxglove WebSocket server", then_s=2.0)],
    "robovie foxglove --port 8765": [Run("robovie foxglove --port 8765", "long", ready="ws://127.0.0.1:8765",
                                         then_s=1.0)],
    "robovie up --foxglove": [up("robovie up --foxglove", expect="Foxglove WebSocket server")],
    # the in-process closed loop: runs to its end and prints its summary
    "robovie sim-run --sim physics --scenario incline_uphill --slope 6 --seed 0 --corrections on --duration 10 --json": [
        Run("robovie sim-run --sim physics --scenario incline_uphill --slope 6 --seed 0 --corrections on "
            "--duration 10 --json", bus="none", expect='"rt_factor"')],
    "robovie sim-run --sim kinematic --scenario hand_tilt --corrections off --duration 5": [
        Run("robovie sim-run --sim kinematic --scenario hand_tilt --corrections off --duration 5", bus="none",
            expect="simulated in")],
    "robovie sim-run --scenario flat --set corrector:gains.c_walking=0.02": [
        Run("robovie sim-run --scenario flat --set corrector:gains.c_walking=0.02", bus="none",
            expect="simulated in")],
    # issue 19's tuner: a real study is hours of physics; test_tune.py runs the command, resumes
    # it, cuts it off, and applies its result with sim-run --tuned, on a tiny budget
    "robovie tune --study runs/tune.journal --trials 60":
        "hours of physics: tests/integration/test_tune.py runs robovie tune on a tiny budget",
    "robovie sim-run --scenario hand_tilt --slope 10 --tuned runs/tune.toml":
        "needs a tune result: tests/integration/test_tune.py makes one and runs sim-run --tuned on it",
}


def test_every_readme_line_has_a_plan():
    lines = readme_lines()
    assert len(lines) >= 15, lines
    missing = [ln for ln in lines if ln not in PLAN]
    assert not missing, f"README lines with no entry in PLAN (say how they run, or why not): {missing}"
    stale = [k for k in PLAN if k not in lines]
    assert not stale, f"PLAN entries for lines no longer in the README: {stale}"


def _argv(cmd: str) -> list[str]:
    argv = shlex.split(cmd)
    if argv[0] == "robovie":
        argv[0] = ROBOVIE
    elif argv[0].startswith("scripts/"):
        argv[0] = str(REPO / argv[0])
    return argv


def _run(r: Run, cwd: Path, env: dict) -> tuple[int, str]:
    if r.fresh:
        (cwd / r.fresh).unlink(missing_ok=True)
    log = cwd / f"cmd-{abs(hash(r.cmd))}.log"
    with log.open("wb") as f:
        p = subprocess.Popen(_argv(r.cmd), cwd=cwd, env=env, stdout=f, stderr=subprocess.STDOUT,
                             start_new_session=True)
        try:
            if r.kind == "short":
                rc = p.wait(timeout=SHORT_TIMEOUT_S)
            else:
                if r.ready:
                    wait_for(lambda: r.ready in log.read_text(errors="replace") or p.poll() is not None,
                             READY_TIMEOUT_S, 0.2, f"{r.ready!r} from {r.cmd}")
                assert p.poll() is None, f"{r.cmd} ended before its Ctrl-C:\n{log.read_text()[-3000:]}"
                time.sleep(r.then_s)
                p.send_signal(signal.SIGINT)                      # Ctrl-C, to the command itself
                rc = p.wait(timeout=60)
        finally:
            if p.poll() is None:      # a failed wait: Ctrl-C first, so `up` stops its own children
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
    return rc, log.read_text(errors="replace")


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """The scratch directory the README's commands run in, with the files the README
    assumes: robot/usb-bridge.toml (as step 2 writes it) and a `my_fusion.py`."""
    d = tmp_path_factory.mktemp("readme")
    (d / "robot").mkdir()
    (d / "robot" / "usb-bridge.toml").write_text("[usb]\nvendor_id = 0x1234\nproduct_id = 0x5678\n")
    # "your program in fusion's place": here the shipped fusion shell, run as the user's file
    (d / "my_fusion.py").write_text(f"import runpy\nrunpy.run_path({str(REPO / 'services/fusion/main.py')!r}, "
                                    "run_name='__main__')\n")
    return d


class Buses:
    """Two private port bases: ``up`` stays empty (the `robovie up` lines start their own
    pipeline there), ``pipeline`` gets a running pipeline (`robovie up` itself, on the
    simulated robot) for the bus tools' lines. Only one pipeline runs at a time: the tools'
    is stopped while an `up` line runs (two on the shared 2-core machine starve each other)."""

    def __init__(self, scratch: Path):
        from robovie.bus.session import free_port_base
        self.scratch = scratch
        base_up = free_port_base()
        base_tools = free_port_base()
        while abs(base_tools - base_up) < 16:
            base_tools = free_port_base()
        # as in a shell with the project's .venv active (how `robovie` is on PATH): `python` in
        # the README's --replace example is that interpreter
        env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
        env.pop("ROBOVIE_ZENOH_PORT_BASE", None)
        self.envs = {"up": {**env, "ROBOVIE_ZENOH_PORT_BASE": str(base_up),
                            "ROBOVIE_SIM_SOCKET": str(scratch / "up.sock")},
                     "pipeline": {**env, "ROBOVIE_ZENOH_PORT_BASE": str(base_tools),
                                  "ROBOVIE_SIM_SOCKET": str(scratch / "tools.sock")}}
        self.pipe: subprocess.Popen | None = None
        self.n = 0

    def env_for(self, r: Run) -> dict:
        if r.bus == "pipeline":
            self.start()
        else:
            self.stop()
        return self.envs["up" if r.bus == "none" else r.bus]

    def start(self) -> None:
        if self.pipe is not None and self.pipe.poll() is None:
            return
        self.n += 1
        log = self.scratch / f"pipeline-{self.n}.log"
        with log.open("wb") as f:
            self.pipe = subprocess.Popen([ROBOVIE, "up", "--status-every", "0"], cwd=self.scratch,
                                         env=self.envs["pipeline"], stdout=f, stderr=subprocess.STDOUT,
                                         start_new_session=True)
        wait_for(lambda: "simulated Robovie-X" in log.read_text() or self.pipe.poll() is not None,
                 READY_TIMEOUT_S, 0.2, "the tools' pipeline")
        assert self.pipe.poll() is None, log.read_text()[-3000:]
        # samples flowing from the robot through the bridge (what the tools' lines show)
        r = subprocess.run([ROBOVIE, "echo", "imu/raw", "--count", "1", "--timeout", "60"], cwd=self.scratch,
                           env=self.envs["pipeline"], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, (r.stderr, log.read_text()[-3000:])

    def stop(self) -> None:
        if self.pipe is None:
            return
        if self.pipe.poll() is None:
            self.pipe.send_signal(signal.SIGINT)
            try:
                self.pipe.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(self.pipe.pid, signal.SIGKILL)
                self.pipe.wait()
        self.pipe = None


@pytest.fixture(scope="module")
def buses(scratch):
    b = Buses(scratch)
    try:
        yield b
    finally:
        b.stop()


# the `up` lines, the tools' lines, the offline lines, each group in the README's order (sorted
# is stable): `rec info` and the rest read what `record` wrote, and run after it
GROUP = {"up": 0, "pipeline": 1, "none": 2}
RUNNABLE = sorted([(line, i, r) for line, plan in PLAN.items() if not isinstance(plan, str)
                   for i, r in enumerate(plan)], key=lambda x: GROUP[x[2].bus])


@pytest.mark.parametrize("line, i, r", RUNNABLE, ids=[f"{r.cmd}" for _l, _i, r in RUNNABLE])
def test_readme_line_runs(line, i, r: Run, scratch, buses):
    if line == "robovie up --record-dir recordings":
        # `robovie up` records only when asked: none of the earlier `up` lines wrote anything
        assert not (scratch / "recordings").exists()
    rc, out = _run(r, scratch, buses.env_for(r))
    assert "Traceback" not in out, out[-4000:]
    assert rc in r.codes, f"{r.cmd}: exit status {rc}\n{out[-3000:]}"
    if r.expect:
        assert r.expect in out, f"{r.expect!r} not in the output of {r.cmd}:\n{out[-3000:]}"
    if line == "robovie up --record-dir recordings":
        assert list((scratch / "recordings").glob("robovie-*.mcap"))
    if "--replace" in r.cmd:
        health = [ln for ln in out.splitlines() if ln.startswith("[robovie up] ") and "fusion: " in ln]
        assert health and "fusion: DOWN" not in health[-1], health[-1:]


def test_the_marked_lines_say_why():
    for line, plan in PLAN.items():
        if isinstance(plan, str):
            assert len(plan) > 20, line
