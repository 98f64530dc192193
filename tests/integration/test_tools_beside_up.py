"""Issue 16 part B, points 4 and 5: tools join a running pipeline without taking a
service's port slot, any number at once, and `robovie up` records only when asked.

`robovie record -o run.mcap --duration 10` beside `robovie up` (two of them at once, with
echo, hz and status running too) records 10 s counted from its first sample, none of the
IMU's samples lost."""
from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import REPO, private_bus, wait_for
from robovie import bus

pytestmark = pytest.mark.integration

RECORD_S = 10


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("beside")
    with private_bus(tmp) as (procs, probe):
        up = procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--sim-socket", str(tmp / "sim.sock"),
                                "--status-every", "2"])
        wait_for(lambda: (st := probe.status("corrector", 0.5)) and st["state"] == "active", 60, 0.2,
                 "the corrector active")
        yield procs, probe, up, tmp


def test_up_records_only_when_asked(pipeline):
    procs, probe, up, _tmp = pipeline
    from robovie.bus.tools import alive_services
    alive = alive_services(probe.session, 1.0)
    assert "corrector" in alive and "recorder" not in alive
    assert "started recorder" not in procs.log_of("up")


def test_record_beside_up_records_ten_seconds_from_the_first_sample_with_no_loss(pipeline):
    from robovie.recorder import rec_info
    procs, probe, up, tmp = pipeline
    runs = [tmp / "run-a.mcap", tmp / "run-b.mcap"]
    recs = [procs.robovie(f"record-{i}", "record", "-o", str(p), "--duration", str(RECORD_S))
            for i, p in enumerate(runs)]
    # more tools at once, none taking a slot
    echo = procs.robovie("echo", "echo", "orient", "--count", "20", "--timeout", "60")
    hz = procs.robovie("hz", "hz", "imu/raw", "--window", "1", "--duration", "6")
    status = subprocess.run([sys.executable, "-m", "robovie.cli", "status", "--json"], capture_output=True,
                            text=True, timeout=60, cwd=REPO)
    assert status.returncode == 0 and '"corrector"' in status.stdout
    for p in (*recs, echo, hz):
        assert p.wait(timeout=90) == 0
    for name in ("record-0", "record-1", "echo", "hz"):
        log = procs.log_of(name)
        assert "Traceback" not in log and "in use" not in log, log[-2000:]
    assert procs.log_of("echo").count("robovie/orient:") == 20
    assert " Hz " in procs.log_of("hz")
    for path in runs:
        imu = rec_info(str(path))["keys"][bus.IMU_RAW]
        assert imu["lost"] == 0 and imu["gaps"] == 0 and imu["restarts"] == 0, imu
        assert imu["count"] == imu["last_seq"] - imu["first_seq"] + 1
        # the window is 10 s from the first sample by the publishers' timestamps; the file's
        # log times are arrival times, whose lag varies by up to a machine pause (~130 ms here;
        # 10.13 s measured at a load of 8), hence the half second either side. A recorder that
        # ignored --duration would run on; one that stopped early would miss it. How many
        # samples the bridge published in the window is the bridge's pace
        # (bench/protocol_bridge_rate.py); here every one of them is in the file (seq above)
        assert RECORD_S - 0.5 < imu["duration_s"] < RECORD_S + 0.5, (
            f"{imu['count']} IMU samples over {imu['duration_s']:.2f} s ({imu['rate_hz']:.1f} Hz published)")
    # the pipeline was not disturbed: the same services, never restarted by the launcher
    assert "restarted" not in procs.log_of("up")
    assert probe.status("corrector") is not None
