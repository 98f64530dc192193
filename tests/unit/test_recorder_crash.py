"""A recorder process killed with SIGKILL leaves a readable file (≤ 1 s lost)."""
import os
import signal
import subprocess
import sys
import time

import msgpack

from robovie.recorder import read_messages, rec_info

CHILD = r"""
import sys, time
from robovie import bus
from robovie.recorder import McapRecorder
from robovie.recorder.synth import sample_payload
rec = McapRecorder(sys.argv[1], flush_seconds=1.0)
i = 0
while True:
    now = time.time_ns()
    rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, i, now / 1e9), now)
    if i == 0:
        print("ready", flush=True)
    i += 1
    time.sleep(0.005)
"""

SLACK_S = 0.3  # scheduling on a shared, loaded 2-core machine; the bound itself is 1 s


def test_sigkill_leaves_a_file_readable_up_to_the_last_second(tmp_path):
    p = tmp_path / "crash.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(p)], stdout=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == b"ready"
        time.sleep(2.2)
        kill_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    res = read_messages(p, roles=["raw"])
    assert res.cut_short
    seqs = [msgpack.unpackb(m.data)["seq"] for m in res.messages]
    assert seqs and seqs == list(range(len(seqs)))        # nothing missing before the cut
    print("lost window s:", (kill_ns - res.messages[-1].log_time_ns) / 1e9)
    assert res.messages[-1].log_time_ns >= kill_ns - (1.0 + SLACK_S) * 1e9
    info = rec_info(p)
    assert info["cut_short"] and info["lost"] == 0 and info["messages"] == len(seqs)
    assert "robovie" in info["metadata"]                  # header metadata survived
