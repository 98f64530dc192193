"""First contact with a real Robovie-X (issue 21), rehearsed on `robovie sim`: `robovie usb
list`, `robovie doctor` and `robovie udev-rule` as processes, through the simulated
board's real pyusb backend, with the board's link faults injected in the sim
(``sim.usb_fault``) and a usb-bridge holding the board."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

from conftest import REPO, wait_for

pytestmark = pytest.mark.integration


def robovie(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "robovie.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO, env=dict(os.environ))


def start_sim(procs, tmp_path, *sets: str) -> str:
    sock = str(tmp_path / "board.sock")
    procs.robovie("sim", "sim", "--socket", sock, "--set", "sim.stand_s=0.5",
                  *[x for s in sets for x in ("--set", s)])
    wait_for(lambda: os.path.exists(sock), 15, what="the sim's socket")
    # the socket is served from the start, but the process is still busy starting: wait until
    # its status says running (Zenoh up), so the first packet is answered as the board would
    from conftest import BusProbe
    p = BusProbe()
    try:
        wait_for(lambda: (p.status("sim") or {}).get("state") == "running", 20, what="the sim running")
    finally:
        p.close()
    return sock


def lines_of(out: str) -> dict:
    """check name → (state, line) from the doctor's output."""
    res = {}
    for line in out.splitlines():
        if line.startswith("[") and "]" in line:
            state = line[1:line.index("]")].strip()
            name = line[line.index("]") + 1:].split(":")[0].strip()
            res[name] = (state, line)
    return res


def assert_clean(r: subprocess.CompletedProcess) -> None:
    assert "Traceback" not in r.stdout + r.stderr, r.stdout + r.stderr


# ---------------------------------------------------------------------------- usb list

def test_usb_list_marks_the_simulated_board_as_the_candidate(procs, tmp_path):
    sock = start_sim(procs, tmp_path)
    r = robovie("usb", "list", "--sim-socket", sock, "--json")
    assert r.returncode == 0, r.stderr
    devs = json.loads(r.stdout)
    assert len(devs) == 1
    d = devs[0]
    assert d["vid_pid"] == "1962:1000" and d["candidate"] and d["configured"]
    eps = d["interfaces"][0]["endpoints"]
    assert d["interfaces"][0]["interface_class"] == "0xff"
    assert {(e["direction"], e["max_packet_size"]) for e in eps} == {("in", 64), ("out", 64)}
    # other configured ids: still the candidate, no longer "configured"
    r = robovie("usb", "list", "--sim-socket", sock, "--set", "usb-bridge:usb.vendor_id=0x0abc")
    assert r.returncode == 0, r.stderr
    first = r.stdout.splitlines()[0]
    assert "CANDIDATE" in first and "configured ids" not in first
    assert "0x81 in interrupt 64 B" in r.stdout


def test_usb_list_without_a_device_is_an_empty_list(tmp_path):
    r = robovie("usb", "list", "--sim-socket", str(tmp_path / "nothing.sock"), "--json")
    assert r.returncode == 0 and json.loads(r.stdout) == []
    assert_clean(r)
    r = robovie("usb", "list")        # this machine's libusb (none on CI: an empty list and a note)
    assert r.returncode == 0
    assert_clean(r)


def test_usb_list_bad_config_is_one_line(tmp_path):
    r = robovie("usb", "list", "--set", "usb.no_such_key=1")
    assert r.returncode != 0 and "usb.no_such_key" in r.stderr
    assert_clean(r)


# ---------------------------------------------------------------------------- udev-rule

def test_udev_rule_for_the_configured_ids():
    r = robovie("udev-rule", "--bare", "--set", "usb-bridge:usb.vendor_id=0x0abc", "--set", "usb.product_id=0x00de")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ('SUBSYSTEM=="usb", ATTRS{idVendor}=="0abc", ATTRS{idProduct}=="00de", '
                                'MODE="0660", GROUP="plugdev"')
    r = robovie("udev-rule")
    assert "udevadm" in r.stdout and 'ATTRS{idVendor}=="1962"' in r.stdout


# ---------------------------------------------------------------------------- doctor

def test_doctor_passes_on_the_simulated_board(procs, tmp_path):
    sock = start_sim(procs, tmp_path)
    r = robovie("doctor", "--sim-socket", sock, "--imu-s", "1.5", "--write-test")
    assert_clean(r)
    checks = lines_of(r.stdout)
    for name in ("device present", "permission to open", "interface claimed", "read-variable round trip",
                 "status changes while the walk plays", "write/read round trip"):
        assert checks[name][0] == "pass", checks[name]
    assert checks["libusb found"][0] == "skipped"
    # The IMU read rate measures the PC as much as the board: the simulated board is a process
    # on this shared machine, and a loaded run read 125 Hz of 200 (the doctor rightly failed it,
    # "a busy PC"). So its verdict is judged against its own numbers, not the rate against the
    # wall clock (bench/protocol_bridge_rate.py measures that): every read answered, the sim's
    # dropouts within the limits, pass exactly when the rate reached 90 % of bridge.rate_hz,
    # and the exit status 0 exactly when every check passed.
    state, line = checks["IMU read rate"]
    m = re.search(r"([\d.]+) Hz over [\d.]+ s \((\d+) reads, (\d+) timeouts\); dropouts \(accel 0\) ([\d.]+)% "
                  r"\(limit (\d+)%\), rail .*? ([\d.]+)% \(limit (\d+)%\)", line)
    assert m, line
    hz, reads, timeouts = float(m[1]), int(m[2]), int(m[3])
    assert reads > 0 and timeouts == 0, line
    assert float(m[4]) <= float(m[5]) and float(m[6]) <= float(m[7]), line
    from robovie.cli.usb import bridge_config, doctor_defaults
    need = doctor_defaults()["doctor"]["min_rate_fraction"] * bridge_config(None, [])["bridge"]["rate_hz"]
    assert state == ("pass" if hz >= need else "fail"), (need, line)
    if state == "fail":
        assert "a busy PC" in r.stdout, r.stdout
        print(f"\n[doctor] IMU read rate {hz:.1f} Hz on this machine now: failed as a busy PC, rightly")
    assert (r.returncode == 0) == all(st in ("pass", "skipped") for st, _l in checks.values()), r.stdout
    # the write test restored what it wrote: the board's variable holds its old value again
    assert "restored 0" in checks["write/read round trip"][1]


def test_doctor_without_a_device(tmp_path):
    r = robovie("doctor", "--sim-socket", str(tmp_path / "nothing.sock"), "--imu-s", "0.5")
    assert_clean(r)
    assert r.returncode == 1
    checks = lines_of(r.stdout)
    assert checks["device present"][0] == "fail" and "no USB device 1962:1000" in checks["device present"][1]
    assert "fix:" in r.stdout
    assert checks["IMU read rate"][0] == "skipped"


@pytest.mark.parametrize("fault, check, message, fix", [
    ("permission", "permission to open", "no permission to open", "GROUP=\"plugdev\""),
    ("stall", "read-variable round trip", "no reply within", "power-cycle"),
    ("foreign", "read-variable round trip", "no reply to ours (foreign packets)", "robovie usb list"),
])
def test_doctor_names_each_fault(procs, tmp_path, fault, check, message, fix):
    sock = start_sim(procs, tmp_path, f'sim.usb_fault="{fault}"')
    r = robovie("doctor", "--sim-socket", sock, "--imu-s", "0.5", "--write-test")
    assert_clean(r)
    assert r.returncode == 1, r.stdout
    checks = lines_of(r.stdout)
    assert checks[check][0] == "fail" and message in checks[check][1], r.stdout
    assert fix in r.stdout
    assert checks["device present"][0] == "pass"
    assert all(s == "skipped" for n, (s, _l) in checks.items() if n in ("IMU read rate", "write/read round trip"))
    # each fault its own message
    for other in ("no permission to open", "no reply within", "foreign packets"):
        if other != message and other not in message:
            assert other not in r.stdout


def test_doctor_finds_the_candidate_when_the_ids_are_wrong(procs, tmp_path):
    sock = start_sim(procs, tmp_path)
    r = robovie("doctor", "--sim-socket", sock, "--imu-s", "0.5", "--set", "usb.vendor_id=0x0abc")
    assert_clean(r)
    assert r.returncode == 1
    checks = lines_of(r.stdout)
    assert checks["device present"][0] == "fail"
    assert "1962:1000 looks like the board" in r.stdout
    assert "--set usb-bridge:usb.vendor_id=0x1962" in r.stdout
    assert checks["read-variable round trip"][0] == "pass"     # it went on with the candidate


def test_doctor_on_a_board_a_bridge_holds(procs, tmp_path, probe):
    sock = start_sim(procs, tmp_path)
    procs.service("usb-bridge", "--set", 'usb.backend="sim"', "--set", f'usb.sim_socket="{sock}"')
    from robovie import bus
    probe.collect(bus.IMU_RAW, 3, timeout=15)
    r = robovie("doctor", "--sim-socket", sock, "--imu-s", "0.5")
    assert_clean(r)
    assert r.returncode == 1
    checks = lines_of(r.stdout)
    assert checks["interface claimed"][0] == "fail" and "in use by another program" in r.stdout
    assert "stop `robovie up`" in r.stdout


def test_doctor_bad_arguments(tmp_path):
    r = robovie("doctor", "--sim-socket", str(tmp_path / "x.sock"), "--imu-s", "0")
    assert r.returncode != 0 and "--imu-s" in r.stderr
    assert_clean(r)
