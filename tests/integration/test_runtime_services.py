"""The service runtime as each real service process uses it: --help, config refused at
start naming the key, status and liveliness on the bus, graceful stop within 1 s."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO, wait_for
from robovie import bus

pytestmark = pytest.mark.integration
SERVICES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder")


def _main(name):
    return [sys.executable, str(REPO / "services" / name / "main.py")]


@pytest.mark.parametrize("name", SERVICES)
def test_help_is_answered_without_starting(name):
    h = subprocess.run(_main(name) + ["--help"], capture_output=True, text=True, timeout=60)
    assert h.returncode == 0 and "--config" in h.stdout and "--set" in h.stdout and "--connect" in h.stdout


# The layering is the runtime's, shared by every service; these two also add validate hooks.
@pytest.mark.parametrize("name", ("usb-bridge", "corrector"))
def test_bad_config_is_refused_at_start_naming_the_key(name, tmp_path):
    bad = subprocess.run(_main(name) + ["--set", "zenoh.no_such_key=1"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "zenoh.no_such_key" in bad.stderr and "unknown key" in bad.stderr
    f = tmp_path / "c.toml"
    f.write_text("[log]\nlevel = 3\n")
    typed = subprocess.run(_main(name) + ["--config", str(f)], capture_output=True, text=True, timeout=60)
    assert typed.returncode == 2 and "log.level" in typed.stderr
    key = "bridge.rate_hz=500" if name == "usb-bridge" else "stage.rate_hz=0"
    ranged = subprocess.run(_main(name) + ["--set", key], capture_output=True, text=True, timeout=60)
    assert ranged.returncode == 2 and key.split("=")[0] in ranged.stderr
    pc = subprocess.run(_main(name) + ["--print-config", "--set", "log.rate_limit_s=9"], capture_output=True,
                        text=True, timeout=60)
    assert pc.returncode == 0 and '"rate_limit_s": 9.0' in pc.stdout


@pytest.mark.parametrize("name", SERVICES)
def test_status_liveliness_and_graceful_stop(name, procs, probe, tmp_path):
    from robovie.bus.tools import alive_services
    extra = ["--set", f'recorder.directory="{tmp_path}"', "--set", "recorder.status_wait_s=0.1"] if name == "recorder" else []
    if name == "usb-bridge":  # no robot: it must still run and say so
        extra = ["--set", 'usb.backend="sim"', "--set", f'usb.sim_socket="{tmp_path}/none.sock"']
    p = procs.service(name, *extra)
    st = wait_for(lambda: probe.status(name, 0.5), 30, 0.1, f"{name} status")
    assert st["service"] == name and st["pid"] == p.pid
    assert set(st["counters"]) >= {"received", "published", "dropped", "errors"}
    assert st["config"]["zenoh"]["mode"] == "peer" and "inputs" in st and "outputs" in st
    if name == "usb-bridge":
        wait_for(lambda: probe.status(name)["state"] == "disconnected", 10, 0.1, "bridge says disconnected")
        assert probe.status(name)["outputs"].get(bus.IMU_RAW, {}).get("published", 0) == 0
    assert name in alive_services(probe.session)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    rc = p.wait(timeout=10)
    stopped_in = time.monotonic() - t0
    assert rc == 0
    assert stopped_in < 1.0, f"{name} took {stopped_in:.2f} s to stop"
    wait_for(lambda: name not in alive_services(probe.session, 0.3), 5, 0.1, "liveliness token gone")



SLOW_STOP = """
import os, sys, time
fd = os.open(sys.argv[2], os.O_WRONLY | os.O_CREAT | os.O_APPEND)
os.dup2(fd, 2)                          # this process's stderr: where its stacks go
from robovie.bus.service import Service, exit_now
svc = Service("corrector", None, "a stop hook that takes HOLD_S", tool="slowstop")
svc.configure([])
svc.on_stop(lambda: time.sleep(float(sys.argv[1])))
exit_now(svc.run())
"""


@pytest.mark.parametrize("hold_s", (0.0, 30.0))
def test_a_child_that_does_not_stop_shows_where_it_waits_before_it_is_killed(hold_s, port_base, tmp_path):
    """`robovie up`'s stop: a child still running after the grace (a killed bridge leaves its
    offsets on the board) is asked for its stacks (SIGUSR1: every thread's, printed from C by
    the service runtime) and then killed; a child that stops in time is neither, and a running
    service asked for its stacks prints them and goes on."""
    from robovie.cli.up import Child, Launcher
    script, child_log = tmp_path / "slow_stop.py", tmp_path / "child.log"
    script.write_text(SLOW_STOP)
    c = Child("slowstop", [sys.executable, str(script), str(hold_s), str(child_log)], env=None)
    with open(tmp_path / "launcher.log", "w") as out:
        la = Launcher([c], out=out)
        la.start_all()
        try:
            wait_for(lambda: child_log.exists() and "state: running" in child_log.read_text(), 30, 0.05,
                     "the service running")
            if hold_s == 0.0:             # asked while running: it prints and goes on
                c.proc.send_signal(signal.SIGUSR1)
                wait_for(lambda: "(most recent call first)" in child_log.read_text(), 30, 0.05, "the stacks")
        finally:
            la.stop_all(grace_s=1.0)
    said, printed = (tmp_path / "launcher.log").read_text(), child_log.read_text()
    if hold_s == 0.0:
        assert c.proc.returncode == 0 and "did not stop" not in said and "stopped" in printed
        return
    assert "slowstop did not stop in 1.0 s" in said and c.proc.returncode == -signal.SIGKILL
    # the stop hook's sleep, called from the loop's stop, is where it waited
    assert "slow_stop.py" in printed and "in <lambda>" in printed and "in run" in printed
