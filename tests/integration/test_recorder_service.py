"""Issue 7: the recorder *service process* under failure, on a real Zenoh bus.

* SIGKILL of the recorder service: the file says it was cut short (`robovie rec info`) and
  reads back, without gaps, up to at most ~1 s before the kill;
* a full disk (a 200 KiB tmpfs the test mounts; needs root, skipped otherwise): a clear
  ENOSPC error in the service's log, the service exits on its own (code 4) and what was
  written is still readable, without gaps.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from conftest import wait_for
from robovie import bus

pytestmark = pytest.mark.integration


class Feeder:
    """The test's own publisher of robovie/imu/raw at ``rate_hz`` (seq from 0), noting when
    each seq was sent."""

    def __init__(self, probe, rate_hz: float):
        self.put = probe.publisher(bus.IMU_RAW)
        self.period = 1.0 / rate_hz
        self.sent: list[float] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        next_t = time.monotonic()
        seq = 0
        while not self._stop.is_set():
            now = time.time()
            self.put(bus.encode(bus.IMU_RAW, dict(seq=seq, t=now, acc_x_counts=seq % 100, acc_y_counts=0,
                                                  acc_z_counts=-1000, gyro_x_counts=0, gyro_y_counts=0,
                                                  pose_status=seq // 200, source="sim")))
            self.sent.append(now)
            seq += 1
            next_t += self.period
            time.sleep(max(0.0, next_t - time.monotonic()))

    def __enter__(self):
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join(5)


def _recorder(procs, probe, directory, *sets):
    p = procs.service("recorder", "--set", f'recorder.directory="{directory}"', "--set", "recorder.status_wait_s=0.1",
                      "--set", "recorder.config_poll_s=0", *[x for s in sets for x in ("--set", s)])
    wait_for(lambda: (st := probe.status("recorder", 0.5)) and st["state"] == "recording", 20, 0.2,
             "the recorder recording")
    return p


def _seqs(path):
    from robovie.recorder import iter_decoded, ReadReport
    rep = ReadReport()
    out = [(t_ns / 1e9, m["seq"]) for _k, t_ns, m in iter_decoded(path, [bus.IMU_RAW], rep)]
    return out, rep


def test_sigkill_of_the_recorder_service_leaves_a_cut_short_file_readable_to_the_last_second(
        procs, probe, tmp_path):
    rec = _recorder(procs, probe, tmp_path / "rec")
    with Feeder(probe, 200.0) as feed:
        wait_for(lambda: probe.status("recorder")["extra"]["keys"].get(bus.IMU_RAW, {}).get("count", 0) > 600,
                 20, 0.2, "3 s recorded")
        time.sleep(0.37)  # not aligned with the 1 s flush
        t_kill = time.time()
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(5)
        sent = list(feed.sent)
    assert rec.returncode == -signal.SIGKILL
    files = sorted((tmp_path / "rec").glob("*.mcap"))
    assert len(files) == 1
    r = subprocess.run([sys.executable, "-m", "robovie.cli", "rec", "info", str(files[0])], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "CUT SHORT" in r.stdout
    info = json.loads(subprocess.run([sys.executable, "-m", "robovie.cli", "rec", "info", str(files[0]), "--json"],
                                     capture_output=True, text=True, timeout=30).stdout)
    assert info["cut_short"] and info["lost"] == 0 and info["gaps"] == 0
    got, rep = _seqs(files[0])
    assert rep.cut_short and len(got) > 400
    seqs = [s for _t, s in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # nothing missing inside
    last_log, last_seq = got[-1]
    behind_log = t_kill - last_log          # recorder's receive clock
    behind_sent = t_kill - sent[last_seq]   # when that sample was published
    print(f"\nSIGKILL: file ends {behind_log * 1e3:.0f} ms (receive time) / {behind_sent * 1e3:.0f} ms "
          f"(publish time) before the kill; {len(got)} samples read back")
    assert 0 <= behind_log <= 1.05
    assert behind_sent <= 1.5


@pytest.fixture
def small_disk(tmp_path):
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    d = tmp_path / "disk"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)


def test_full_disk_stops_the_recorder_service_cleanly_with_a_clear_error_and_keeps_what_was_written(
        procs, probe, small_disk, tmp_path):
    rec = _recorder(procs, probe, small_disk, 'recorder.compression="none"', "recorder.chunk_size_bytes=16384")
    states = []
    with Feeder(probe, 500.0):
        def exited():
            st = probe.status("recorder", 0.3)
            if st is not None:
                states.append((st["state"], st["detail"], st.get("extra", {}).get("error")))
            return rec.poll() is not None
        wait_for(exited, 30, 0.05, "the recorder to stop on the full disk")
    log = procs.log_of("recorder")
    assert rec.returncode == 4, log[-2000:]
    assert "No space left on device" in log and "ENOSPC" in log, log[-2000:]
    assert "stopped" in log and "Traceback" not in log
    st = os.statvfs(small_disk)
    assert st.f_bavail * st.f_frsize < 32 * 1024  # the disk really was full
    files = sorted(small_disk.glob("*.mcap"))
    assert len(files) == 1
    got, rep = _seqs(files[0])
    assert rep.cut_short and len(got) > 50
    seqs = [s for _t, s in got]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    r = subprocess.run([sys.executable, "-m", "robovie.cli", "rec", "info", str(files[0])], capture_output=True,
                       text=True, timeout=30)
    assert r.returncode == 0 and "CUT SHORT" in r.stdout, r.stdout + r.stderr
    failed = [s for s in states if s[0] == "failed"]
    print(f"\nfull disk: {len(got)} samples readable; recorder exit 4; "
          f"status seen: {sorted({s[0] for s in states})}; log: "
          + next(line for line in log.splitlines() if "ENOSPC" in line)[:200])
    if failed:  # caught the status between the error and the exit
        assert "ENOSPC" in failed[0][1] and failed[0][2]


def test_sigterm_closes_the_file_complete_with_every_sample_and_the_summary(procs, probe, tmp_path):
    rec = _recorder(procs, probe, tmp_path / "rec")
    with Feeder(probe, 200.0) as feed:
        time.sleep(2.0)
    n_sent = len(feed.sent)
    wait_for(lambda: probe.status("recorder")["extra"]["keys"].get(bus.IMU_RAW, {}).get("count", 0) >= n_sent,
             10, 0.1, "every sample received")
    os.killpg(rec.pid, signal.SIGTERM)
    assert rec.wait(10) == 0, procs.log_of("recorder")[-2000:]
    out = procs.log_of("recorder")
    assert "nothing lost" in out  # the summary printed at the end
    from robovie.recorder import rec_info
    info = rec_info(sorted((tmp_path / "rec").glob("*.mcap"))[0])
    k = info["keys"][bus.IMU_RAW]
    assert not info["cut_short"] and info["stored_summary"] is not None
    assert k["count"] == n_sent and k["first_seq"] == 0 and k["lost"] == 0
