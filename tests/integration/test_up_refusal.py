"""Issue 16 part B, point 3: what cannot run is refused at start, and the refusal leaves a
running pipeline alone.

A second `robovie up` on the port base of a running one, and `robovie up` with a bad
`--set`, each exit non-zero with one line on stderr, no traceback and nothing started,
while the first pipeline's corrector stays active (its offsets are watched all along)
and keeps its pid. A service whose listen port is taken exits with one line too."""
from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from conftest import REPO, StallWatch, private_bus, wait_for
from robovie import bus

pytestmark = pytest.mark.integration

# generous: "quickly" is a bound on a hang, not a timing assertion (the machine is shared)
REFUSAL_TIMEOUT_S = 60


def _robovie(*args: str, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robovie.cli", *args], capture_output=True, text=True,
                          timeout=REFUSAL_TIMEOUT_S, cwd=REPO, env=env or dict(os.environ))


def _one_line_refusal(r: subprocess.CompletedProcess, code: int) -> str:
    err = r.stderr.strip()
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    assert len(err.splitlines()) == 1, err
    assert "started" not in r.stdout + r.stderr      # the launcher started nothing
    return err


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("up1")
    with private_bus(tmp) as (procs, probe):
        procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--sim-socket", str(tmp / "sim.sock"),
                           "--status-every", "0"])
        wait_for(lambda: (st := probe.status("corrector", 0.5)) and st["state"] == "active", 60, 0.2,
                 "the first pipeline's corrector active")
        probe.listen(bus.OFFSETS)
        yield procs, probe, tmp


def _episodes(offsets, stalls) -> int:
    """How often the corrector went from active to inactive, leaving out the times the
    machine's own pause (StallWatch) explains: inputs older than 100 ms make any pipeline's
    corrector inactive on a pause."""
    n, was = 0, True
    for m in offsets:
        if was and not m["active"] and not stalls.explains(m["_recv"] - 0.3, m["_recv"]):
            n += 1
        was = m["active"]
    return n


def _watch(probe, action, min_s: float):
    """``action()`` while collecting the corrector's offsets for at least ``min_s``:
    (result, offsets, stall windows, seconds watched)."""
    import time
    probe.drain(bus.OFFSETS)
    t0 = time.monotonic()
    with StallWatch() as stalls:
        result = action()
        seen = probe.drain(bus.OFFSETS)
        # and a second after: a disturbance shows as stale inputs within 100 ms
        seen += probe.collect(bus.OFFSETS, 50, 15)
        while time.monotonic() - t0 < min_s:
            time.sleep(0.05)
        seen += probe.drain(bus.OFFSETS)
    return result, seen, stalls, time.monotonic() - t0


def _watch_while(probe, action):
    """Run ``action()`` while watching the running corrector; fail if it went inactive more
    often than it does, watched as long, without the action (on a quiet machine: never),
    or if it was restarted. Returns the action's result."""
    pid = probe.status("corrector")["pid"]
    result, offsets, stalls, dt = _watch(probe, action, 0.0)
    assert len(offsets) >= 20
    episodes = _episodes(offsets, stalls)
    if episodes:
        # On the shared machine under load (several sessions on 2 cores) the CPU a second
        # process takes to start makes a lone pipeline's corrector flap too (inputs 100 ms
        # old). That is sharing the CPU, not touching the pipeline: compare with as long a
        # watch while a process of the same cost runs (`robovie up --help`: the interpreter,
        # argparse and the command's imports, no bus, no port check).
        _, alone, alone_stalls, _ = _watch(probe, lambda: _robovie("up", "--help"), dt)
        baseline = _episodes(alone, alone_stalls)
        assert episodes <= 2 * baseline + 1, (f"corrector went inactive {episodes} time(s) during the refusal, "
                                              f"{baseline} in {dt:.1f} s beside `robovie up --help`",
                                              [m["reason"] for m in offsets if not m["active"]][:5])
    assert probe.status("corrector")["pid"] == pid, "the first pipeline's corrector was restarted"
    return result


def test_a_second_up_on_a_busy_port_base_is_refused_in_one_line(first):
    procs, probe, tmp = first
    r = _watch_while(probe, lambda: _robovie("up", "--sim-socket", str(tmp / "sim2.sock"), "--status-every", "0"))
    err = _one_line_refusal(r, 2)
    base = os.environ["ROBOVIE_ZENOH_PORT_BASE"]
    assert f"port base {base} is in use" in err
    assert "--port-base" in err and "ROBOVIE_ZENOH_PORT_BASE" in err    # how to choose another
    assert not os.path.exists(tmp / "sim2.sock")

@pytest.mark.parametrize("override, names", [
    ("nosuchservice:filter.beta=0.2", "nosuchservice"),
    ("fusion:filter.nonexistent=1", "filter.nonexistent"),
    ("fusion:filter.beta=abc", "filter.beta"),
    ("fusion:filter.beta=-1", "filter.beta"),
    ("beta=-1", "beta=-1"),
    ("slope-estimator:kalman.nosuchkey=1", "kalman"),
])
def test_a_bad_set_is_refused_in_one_line_and_starts_nothing(first, override, names):
    from robovie.bus.session import free_port_base
    procs, probe, tmp = first
    # on a free base beside the running pipeline (on its base the busy base is refused first)
    r = _watch_while(probe, lambda: _robovie("up", "--port-base", str(free_port_base()),
                                             "--sim-socket", str(tmp / "sim3.sock"), "--set", override))
    err = _one_line_refusal(r, 2)
    assert names in err and err.startswith("robovie up:")


def test_a_bad_set_is_refused_before_the_port_base_matters(port_base, tmp_path):
    """On a free port base too: the check needs no bus."""
    r = _robovie("up", "--sim-socket", str(tmp_path / "sim.sock"), "--set", "fusion:filter.beta=-1")
    assert "must be >= 0" in _one_line_refusal(r, 2)
    assert not (tmp_path / "sim.sock").exists()


def test_a_service_whose_port_is_taken_exits_with_one_line(port_base):
    from robovie.config import common_defaults
    z = common_defaults()["zenoh"]
    port = port_base + z["slots"]["fusion"]
    with socket.socket() as s:
        s.bind((z["host"], port))
        s.listen()
        r = subprocess.run([sys.executable, str(REPO / "services" / "fusion" / "main.py")], capture_output=True,
                           text=True, timeout=REFUSAL_TIMEOUT_S, cwd=REPO)
    assert r.returncode == 3, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"tcp/{z['host']}:{port}" in lines[0] and "in use" in lines[0], lines


def test_up_with_another_port_base_runs_beside(first, tmp_path):
    """The way the refusal names works: --port-base moves the second pipeline elsewhere."""
    from robovie.bus.session import free_port_base
    procs, probe, _tmp = first
    other = free_port_base()
    r = _robovie("up", "--port-base", str(other), "--sim-socket", str(tmp_path / "sim.sock"),
                 "--duration", "3", "--status-every", "0", "--start-timeout", "20")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "in use" not in r.stderr
    assert "started corrector" in r.stderr and "all stopped" in r.stderr
    assert probe.status("corrector") is not None    # the first pipeline still answers on its own base
