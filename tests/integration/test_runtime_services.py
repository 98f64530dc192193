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
