"""Bad input to the recorder's commands: one clear line on stderr, exit code 2, no
traceback, nothing written over."""
import subprocess
import sys

import pytest

from robovie import bus
from robovie.recorder import McapRecorder
from robovie.recorder.synth import sample_payload


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "robovie.cli", *args], capture_output=True, text=True,
                          timeout=60)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    (d / "garbage.mcap").write_bytes(b"not an mcap file at all")
    rec = McapRecorder(d / "orient_only.mcap")
    rec.record(bus.ORIENT, sample_payload(bus.ORIENT, 0, 1.0), 1)
    rec.close()
    rec = McapRecorder(d / "raw.mcap")
    for i in range(20):
        rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, i, 1.0 + i / 200), 1 + i * 5_000_000)
    rec.close()
    (d / "exists.mcap").write_bytes(b"keep me")
    return d


@pytest.mark.parametrize("args, expect", [
    (("rec", "info", "{d}/missing.mcap"), "no recording at"),
    (("rec", "info", "{d}/garbage.mcap"), "is not an MCAP file"),
    (("rec", "export", "{d}/missing.mcap", "--csv", "{d}/csv"), "no recording at"),
    (("play", "{d}/orient_only.mcap", "--rate", "0"), "rate must be a finite number > 0"),
    (("play", "{d}/orient_only.mcap", "--start", "5", "--end", "2"), "must be after start_s"),
    (("plot", "{d}/garbage.mcap", "-o", "{d}/plots"), "is not an MCAP file"),
    (("replay-pipeline", "{d}/orient_only.mcap", "-o", "{d}/out.mcap"), "no robovie/imu/raw"),
    (("replay-pipeline", "{d}/orient_only.mcap", "-o", "{d}/x.mcap", "--set", "nostage:a=1"), "unknown service"),
])
def test_bad_input_is_one_clear_line_and_exit_2(files, args, expect):
    r = _cli(*[a.format(d=files) for a in args])
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    assert expect in r.stderr and r.stderr.startswith(f"robovie {args[0]}: error:"), r.stderr


def test_an_existing_output_is_not_overwritten(files):
    r = _cli("replay-pipeline", str(files / "raw.mcap"), "-o", str(files / "exists.mcap"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "will not overwrite an existing file" in r.stderr
    assert (files / "exists.mcap").read_bytes() == b"keep me"
