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

from conftest import REPO, private_bus, wait_for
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


PIPELINE = ("usb-bridge", "fusion", "slope-estimator", "corrector")


def _watch_while(probe, action):
    """Run ``action()`` beside the running pipeline and check it touched nothing there: no
    service restarted (same pid), the corrector's offsets kept coming from the same publisher
    throughout and a second after (a second `up`'s corrector would publish under an id of its
    own), and no service saw a second publisher on any of its inputs. Returns the result.

    Whether the corrector stays *active* is not judged here: on the shared VM a lone
    pipeline's corrector goes inactive on a machine pause (inputs > 100 ms old) without any
    second process; that is timing, which bench/ measures, not what a refused start does."""
    before = {s: probe.status(s, 2.0) for s in PIPELINE}
    assert all(before.values()), {s: bool(v) for s, v in before.items()}
    probe.drain(bus.OFFSETS)
    result = action()
    seen = probe.drain(bus.OFFSETS) + probe.collect(bus.OFFSETS, 50, 15)
    assert len(seen) >= 20, len(seen)
    assert {m["pub_id"] for m in seen} == {before["corrector"]["publisher"]["pub_id"]}, \
        "offsets from a second publisher during the refused start"
    for s in PIPELINE:
        now = probe.status(s, 2.0)
        assert now and now["pid"] == before[s]["pid"], f"the first pipeline's {s} was restarted"
        assert not now.get("second_publishers"), (s, now.get("second_publishers"))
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
