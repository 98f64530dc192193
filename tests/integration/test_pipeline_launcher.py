"""Issue 2 acceptance: `robovie up` starts real processes on a real Zenoh bus; samples
cross processes on every key; a killed service is restarted; malformed payloads on every
key are counted in robovie/@status/... while the services keep running."""
from __future__ import annotations

import math
import os
import signal
import sys
import time

import msgpack
import pytest

from conftest import private_bus, wait_for
from robovie import bus
pytestmark = pytest.mark.integration
STAGES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder")


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("up")
    with private_bus(tmp) as (procs, probe):
        up = procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--sim-socket", str(tmp / "sim.sock"),
                                "--record-dir", str(tmp / "rec"), "--status-every", "0"])
        wait_for(lambda: all(probe.status(s, 0.5) for s in STAGES), 40, 0.2, "every service's status")
        yield procs, probe, up, tmp


def test_a_sample_crosses_processes_on_each_of_the_four_keys(pipeline):
    procs, probe, up, _tmp = pipeline
    raw = probe.collect(bus.IMU_RAW, 20, 15)
    orient = probe.collect(bus.ORIENT, 20, 15)
    slope = probe.collect(bus.SLOPE, 5, 15)
    offsets = probe.collect(bus.OFFSETS, 5, 15)
    assert {m["source"] for m in raw} == {"usb"}
    # each stage consumed what the previous one published, in another process
    fusion = probe.status("fusion")
    slope_st = probe.status("slope-estimator")
    corr = probe.status("corrector")
    bridge = probe.status("usb-bridge")
    assert fusion["inputs"][bus.IMU_RAW]["received"] > 0 and fusion["outputs"][bus.ORIENT]["published"] > 0
    assert slope_st["inputs"][bus.ORIENT]["received"] > 0 and slope_st["outputs"][bus.SLOPE]["published"] > 0
    assert corr["inputs"][bus.SLOPE]["received"] > 0 and corr["outputs"][bus.OFFSETS]["published"] > 0
    assert bridge["inputs"][bus.OFFSETS]["received"] > 0
    pids = {s: probe.status(s)["pid"] for s in STAGES}
    assert len(set(pids.values())) == len(STAGES) and os.getpid() not in pids.values()
    # an orientation carries the source time of the raw sample it was computed from
    later_raw_t = {m["t"] for m in probe.collect(bus.IMU_RAW, 50, 15)}
    later_orient = probe.collect(bus.ORIENT, 20, 15)
    assert sum(m["t"] in later_raw_t for m in later_orient) >= 10
    assert all(isinstance(m["ready"], bool) for m in slope) and all(len(m["offsets_deg"]) in (0, 17) for m in offsets)


def test_a_killed_service_is_restarted_by_the_launcher(pipeline):
    procs, probe, up, _tmp = pipeline
    old = probe.status("fusion")["pid"]
    os.kill(old, signal.SIGKILL)
    new = wait_for(lambda: (st := probe.status("fusion", 0.5)) and st["pid"] != old and st["pid"],
                   20, 0.2, "fusion restarted with a new pid")
    assert new != old
    wait_for(lambda: probe.status("fusion")["outputs"].get(bus.ORIENT, {}).get("published", 0) > 10,
             15, 0.2, "the restarted fusion publishing again")
    assert up.poll() is None


def _hostile_payloads(key: str) -> list[bytes]:
    good = {bus.IMU_RAW: dict(seq=0, t=time.time(), acc_x_counts=0, acc_y_counts=0, acc_z_counts=-1000,
                              gyro_x_counts=0, gyro_y_counts=0, pose_status=0),
            bus.ORIENT: dict(seq=0, t=time.time(), quat_wxyz=[1.0, 0, 0, 0], roll_deg=0.0, pitch_deg=0.0,
                             gyro_x_rad_s=0.0, gyro_y_rad_s=0.0, quality="ok"),
            bus.SLOPE: dict(seq=0, t=time.time(), slope_pitch_deg=0.0, slope_roll_deg=0.0, var_pitch_deg2=1.0,
                            var_roll_deg2=1.0, mode="standing", ready=True),
            bus.OFFSETS: dict(seq=0, t=time.time(), offsets_deg={"left_knee": 1.0}, active=True, reason="")}[key]
    first_num = next((k for k, v in good.items() if k not in ("seq", "t") and isinstance(v, (int, float))
                      and not isinstance(v, bool)), "t")
    return [
        b"\xc1\xc1 definitely not msgpack",
        msgpack.packb({**good, "v": 1, first_num: "a string"}),
        msgpack.packb({**good, "v": 1, first_num: math.nan}),
        msgpack.packb({**good, "v": 1, "huge": list(range(60))}),
        msgpack.packb(list(range(5000))),
        b"\x00" * (bus.MAX_PAYLOAD_BYTES + 10),
    ]


def test_malformed_payloads_on_every_key_are_counted_and_services_keep_running(pipeline):
    procs, probe, up, _tmp = pipeline
    subscribers = {bus.IMU_RAW: ["fusion", "slope-estimator", "corrector"], bus.ORIENT: ["slope-estimator", "corrector"],
                   bus.SLOPE: ["corrector"], bus.OFFSETS: ["usb-bridge", "slope-estimator"]}
    before = {(s, k): probe.status(s)["inputs"].get(k, {}).get("dropped", 0)
              for k, subs in subscribers.items() for s in subs}
    for key in subscribers:
        put = probe.publisher(key)
        for p in _hostile_payloads(key):
            put(p)
            time.sleep(0.01)

    def counted():
        return all(probe.status(s)["inputs"].get(k, {}).get("dropped", 0) - before[(s, k)] >= 6
                   for k, subs in subscribers.items() for s in subs)

    wait_for(counted, 10, 0.2, "every hostile payload counted by every subscriber")
    for s in STAGES:
        st = probe.status(s)
        assert st is not None and st["state"] not in ("stopping", "failed"), st["state"]
    assert probe.status("fusion")["drop_reasons"].get("malformed", 0) >= 6
    # still working: fresh samples keep flowing on every key
    for k in (bus.IMU_RAW, bus.ORIENT, bus.SLOPE, bus.OFFSETS):
        probe.collect(k, 3, 10)
    assert up.poll() is None


def test_a_killed_launcher_takes_its_pipeline_with_it(procs, probe, tmp_path):
    """kill -9 of `robovie up` (or its crash): every process it started gets SIGTERM from the
    kernel (PR_SET_PDEATHSIG, robovie.bus.service.follow_launcher; its loop also sees its parent
    change, within poll_s, if that signal is lost) and stops as on Ctrl-C, the
    bridge zeroing the offsets, instead of running on without a supervisor, holding the robot
    and the port base (the next `robovie up` was refused: "port base in use")."""
    import re
    from robovie.bus.session import port_base, ports_in_use
    up = procs.robovie("up", "up", "--sim-socket", str(tmp_path / "sim.sock"), "--status-every", "0")
    wait_for(lambda: "started sim (pid" in procs.log_of("up"), 60, 0.1, "the simulated robot started")
    names = ("usb-bridge", "fusion", "slope-estimator", "corrector", "sim")
    wait_for(lambda: all(probe.status(n, 0.5) for n in names), 60, 0.2, "every process in its loop")
    wait_for(lambda: probe.status("usb-bridge", 0.5)["state"] == "running", 60, 0.2, "the bridge on the board")
    started = {name: int(pid) for name, pid in re.findall(r"started (\S+) \(pid (\d+)\)", procs.log_of("up"))}
    assert set(started) == set(names)
    os.kill(up.pid, signal.SIGKILL)
    up.wait()
    try:
        wait_for(lambda: all(_gone(p) for p in started.values()), 30, 0.1, "every child of the killed launcher gone")
    except AssertionError:
        left = [pid for pid in started.values() if not _gone(pid)]
        for pid in left:                  # where each survivor waits, into the log shown with the failure
            os.kill(pid, signal.SIGUSR1)
        time.sleep(0.5)
        for pid in left:                  # and no orphan running beside the next tests
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
        raise
    log = procs.log_of("up")
    assert log.count("stopped ") >= len(started) - 1, log[-3000:]          # graceful: each service's own stop line
    assert "offsets zeroed on exit" in log
    from robovie.config import common_defaults
    base, slots = port_base(), common_defaults()["zenoh"]["slots"]
    assert not ports_in_use("127.0.0.1", [base + s for s in slots.values()])  # free for the next `up`


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:                           # a zombie is gone too (its parent, the launcher, is dead: init reaps it)
        return open(f"/proc/{pid}/stat").read().split()[2] == "Z"
    except OSError:
        return True
