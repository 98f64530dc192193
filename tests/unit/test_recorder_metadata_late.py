"""Configs of services that come up after the recorder: McapRecorder.add_metadata and the
service loop's ConfigCapture (fake bus)."""
import json
import logging

import pytest

from robovie import bus
from robovie.recorder import McapRecorder, RecorderError, read_messages, recording_files
from robovie.recorder.synth import sample_payload
from robovie.stages.recorder import ConfigCapture


def test_metadata_added_while_recording_is_read_back_and_repeated_in_later_split_files(tmp_path):
    rec = McapRecorder(tmp_path / "r.mcap", split_seconds=1.0)
    rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, 0, 1.0), 1_000_000_000)
    rec.add_metadata("config/fusion", {"json": '{"beta": 0.1}'})
    rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, 1, 1.5), 1_500_000_000)
    rec.add_metadata("config/fusion", {"json": '{"beta": 0.2}'})  # a newer version wins
    rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, 2, 2.5), 2_500_000_000)  # → file 001
    rec.close()
    files = recording_files(tmp_path / "r.mcap")
    assert len(files) == 2
    assert json.loads(read_messages(files[0]).metadata["config/fusion"]["json"]) == {"beta": 0.2}
    assert json.loads(read_messages(files[1]).metadata["config/fusion"]["json"]) == {"beta": 0.2}
    assert len(read_messages(files).messages) == 3 * 2  # json + raw per sample


def test_add_metadata_refuses_bad_values_and_a_closed_recorder(tmp_path):
    rec = McapRecorder(tmp_path / "r.mcap")
    with pytest.raises(ValueError):
        rec.add_metadata("config/x", {"json": 3})
    with pytest.raises(ValueError, match="reserved"):
        rec.add_metadata("summary", "x")
    rec.close()
    with pytest.raises(RecorderError, match="closed"):
        rec.add_metadata("config/x", "y")


class FakeRec:
    def __init__(self):
        self.md = []

    def add_metadata(self, name, value):
        self.md.append((name, value))


def test_config_capture_records_new_and_changed_configs_once_and_skips_itself():
    statuses = {"fusion": {"service": "fusion", "pid": 10, "version": "0.1.0", "config": {"a": 1}},
                "recorder": {"service": "recorder", "pid": 11, "config": {"r": 1}}}
    alive = ["fusion", "recorder"]
    rec = FakeRec()
    cap = ConfigCapture(None, rec, "recorder", 1.0, logging.getLogger("t"),
                        query=lambda _s, key, timeout_s: [statuses[key.rsplit("/", 1)[-1]]],
                        alive=lambda _s, _t: list(alive))
    cap.sweep()
    cap.sweep()
    assert [n for n, _ in rec.md] == ["config/fusion"]
    assert json.loads(rec.md[0][1]["json"]) == {"a": 1} and rec.md[0][1]["pid"] == "10"
    # a late starter, and a restart with a different config
    statuses["corrector"] = {"service": "corrector", "pid": 12, "config": {"c": 1}}
    alive.append("corrector")
    statuses["fusion"] = {"service": "fusion", "pid": 13, "config": {"a": 2}}
    cap.sweep()
    assert [n for n, _ in rec.md] == ["config/fusion", "config/fusion", "config/corrector"]
    assert [json.loads(v["json"]) for _n, v in rec.md] == [{"a": 1}, {"a": 2}, {"c": 1}]
    cap.sweep()  # nothing new
    assert len(rec.md) == 3
