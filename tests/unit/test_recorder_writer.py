"""Recorder core: MCAP layout, round trips, invalid payloads, metadata, splitting,
time-based chunk flushing, and disk errors (no Zenoh)."""
import errno
import io
import json
import os

import msgpack
import pytest

from robovie import bus
from robovie.recorder import (McapRecorder, RecorderError, build_metadata, layout,
                              read_messages, rec_info)
from robovie.recorder.synth import sample_message, sample_payload

ALL_KEYS = list(bus.SCHEMAS) + [bus.event_key("fusion")]


def _fill(rec, n=20, keys=ALL_KEYS, t0=100.0, dt=0.005):
    for i in range(n):
        for k in keys:
            t = t0 + i * dt
            rec.record(k, sample_payload(k, i, t), int(t * 1e9) + 1000)


def test_round_trip_every_schema_json_equals_decoded_and_raw_is_exact(tmp_path):
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p, chunk_size=2048)
    _fill(rec, n=15)
    rec.close()
    res = read_messages(p)
    assert not res.cut_short and res.report.has_footer
    by_role = {}
    for m in res.messages:
        by_role.setdefault((m.key, m.role), []).append(m)
    for k in ALL_KEYS:
        js, raw = by_role[(k, "json")], by_role[(k, "raw")]
        assert len(js) == len(raw) == 15
        for i, (j, r) in enumerate(zip(js, raw)):
            assert r.data == sample_payload(k, i, 100.0 + i * 0.005)       # exact bytes
            assert json.loads(j.data) == bus.decode(k, r.data)             # JSON = decoded
            assert j.publish_time_ns == round((100.0 + i * 0.005) * 1e9)   # publish = t
            assert j.log_time_ns == int((100.0 + i * 0.005) * 1e9) + 1000  # log = receive
            assert j.sequence == i
            assert j.topic == k and r.topic == k + "/@msgpack"


def test_every_channel_has_a_jsonschema_schema_matching_the_bus(tmp_path):
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p)
    _fill(rec, n=2)
    rec.record(bus.ORIENT, b"\xc1junk", 5)
    rec.close()
    rep = read_messages(p).report
    schemas = {sid: s for (_, sid), s in rep.schemas.items()}
    assert len(rep.channels) == 2 * len(ALL_KEYS) + 1
    for (_, cid), ch in rep.channels.items():
        assert ch.schema_id in schemas, ch.topic
        s = schemas[ch.schema_id]
        assert s.encoding == "jsonschema"
        doc = json.loads(s.data)
        if ch.metadata["role"] == "invalid":
            assert s.name == layout.INVALID_SCHEMA_NAME and ch.message_encoding == "json"
        else:
            assert doc == bus.schema_for(ch.metadata["key"]).json_schema()
            assert ch.message_encoding == ("json" if ch.metadata["role"] == "json"
                                           else "msgpack")
    names = [s.name for s in schemas.values()]
    assert len(names) == len(set(names))  # json and msgpack channels use distinct names


def test_invalid_payloads_are_kept_exactly_and_counted(tmp_path):
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p)
    good = sample_payload(bus.ORIENT, 0, 1.0)
    bad = [b"\xc1garbage", msgpack.packb({"v": 1}), b"\x00" * (bus.MAX_PAYLOAD_BYTES + 5)]
    assert rec.record(bus.ORIENT, good, 1_000) is True
    for i, b in enumerate(bad):
        assert rec.record(bus.ORIENT, b, 2_000 + i) is False
    assert rec.record("robovie/unknown/key", good, 3_000) is False
    summary = rec.close()
    assert summary["invalid"] == 4 and summary["keys"][bus.ORIENT]["invalid"] == 3
    inv = [m for m in read_messages(p).messages if m.role == "invalid"]
    assert [bytes.fromhex(json.loads(m.data)["payload_hex"]) for m in inv] == bad + [good]
    assert "not msgpack" in json.loads(inv[0].data)["reason"]
    info = rec_info(p)
    assert info["invalid"] == 4 and info["keys"][bus.ORIENT]["count"] == 1


def test_metadata_records_and_summary_are_stored(tmp_path):
    p = tmp_path / "r.mcap"
    md = build_metadata({"fusion": {"beta": 0.2}, "corrector": '{"c": 0.1}'},
                        calibration_toml="[acc]\nx0 = 12\n")
    rec = McapRecorder(p, metadata=md)
    _fill(rec, n=3, keys=[bus.IMU_RAW])
    rec.close()
    rep = read_messages(p).report
    assert json.loads(rep.metadata["config/fusion"]["json"]) == {"beta": 0.2}
    assert rep.metadata["config/corrector"]["json"] == '{"c": 0.1}'
    assert rep.metadata["calibration"]["toml"] == "[acc]\nx0 = 12\n"
    import robovie
    assert rep.metadata["robovie"]["version"] == robovie.__version__
    assert rep.metadata["robovie"]["host"] and rep.metadata["robovie"]["start_time"]
    stored = json.loads(rep.metadata["summary"]["json"])
    assert stored["keys"][bus.IMU_RAW]["count"] == 3
    assert json.loads(rep.attachments["summary.json"]) == stored


@pytest.mark.parametrize("md", [{"robovie": "x"}, {"summary": {}}, {"a": {"k": 1}},
                                {"": "x"}])
def test_bad_metadata_is_refused_before_anything_is_written(tmp_path, md):
    with pytest.raises(ValueError):
        McapRecorder(tmp_path / "r.mcap", metadata=md)
    assert not (tmp_path / "r.mcap").exists()


def test_bad_config_json_is_refused():
    with pytest.raises(ValueError):
        build_metadata({"fusion": "{not json"})


def test_split_by_size_numbers_files_and_loses_nothing(tmp_path):
    base = tmp_path / "run.mcap"
    rec = McapRecorder(base, chunk_size=4096, split_bytes=16_384, compression="none")
    _fill(rec, n=600, keys=[bus.IMU_RAW])
    rec.close()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 3 and not base.exists()
    assert [f.name for f in files] == [f"run_{i:03d}.mcap" for i in range(len(files))]
    for f in files:
        assert f.stat().st_size < 16_384 + 3 * 4096  # one chunk + summary over the limit
        assert not read_messages(f).cut_short
    raw = [m for m in read_messages(base, roles=["raw"]).messages]
    assert [msgpack.unpackb(m.data)["seq"] for m in raw] == list(range(600))
    info = rec_info(base)  # the split set, by its base name
    assert info["lost"] == 0 and info["messages"] == 600 and len(info["files"]) == len(files)


def test_split_by_duration(tmp_path):
    base = tmp_path / "run.mcap"
    rec = McapRecorder(base, split_seconds=1.0)
    _fill(rec, n=500, keys=[bus.IMU_RAW], dt=0.01)  # 5 s of data
    rec.close()
    files = sorted(tmp_path.glob("run_*.mcap"))
    assert len(files) == 5
    for f in files:
        t = [m.log_time_ns for m in read_messages(f, roles=["raw"]).messages]
        assert len(t) == 100 and t[-1] - t[0] < 1e9


def test_chunks_reach_the_disk_within_flush_seconds_without_close(tmp_path):
    now = [0]
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p, chunk_size=10**7, clock=lambda: now[0])
    for i in range(10):                        # 0.0 .. 0.9 s: all still in memory
        now[0] = int(i * 0.1e9)
        rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, i, 1.0 + i), 10 + i)
    assert read_messages(p).messages == []
    now[0] = int(1.0e9)                        # the open chunk is now 1 s old
    rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, 10, 11.0), 20)
    res = read_messages(p, roles=["raw"])      # read while the writer is still open
    assert res.cut_short and len(res.messages) == 11
    now[0] = int(1.5e9)
    rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, 11, 12.0), 21)
    now[0] = int(2.6e9)
    rec.poll()                                 # quiet traffic: the timer flushes
    assert len(read_messages(p, roles=["raw"]).messages) == 12
    rec.close()


class _FullDisk(io.RawIOBase):
    """A file that takes ``room`` bytes and then fails with ENOSPC."""

    def __init__(self, path, room):
        self._fh = open(path, "wb", buffering=0)
        self.room = room

    def writable(self):
        return True

    def write(self, b):
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = min(len(b), self.room)
        self._fh.write(bytes(b[:n]))
        self.room -= n
        return n

    def close(self):
        self._fh.close()
        super().close()


def test_enospc_stops_with_a_clear_error_and_keeps_flushed_chunks(tmp_path):
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p, chunk_size=2048, compression="none",
                       opener=lambda path: _FullDisk(path, 40_000))
    written = 0
    with pytest.raises(RecorderError) as ei:
        for i in range(100_000):
            rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, i, 1.0 + i * 0.005),
                       10**9 + i * 5_000_000)
            written += 1
    err = ei.value
    assert str(p) in str(err) and "ENOSPC" in str(err) and err.os_error.errno == errno.ENOSPC
    with pytest.raises(RecorderError):             # stays stopped
        rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, 0, 1.0), 1)
    with pytest.raises(RecorderError):
        rec.close()
    assert p.stat().st_size == 40_000
    res = read_messages(p, roles=["raw"])
    seqs = [msgpack.unpackb(m.data)["seq"] for m in res.messages]
    assert res.cut_short and seqs == list(range(len(seqs)))
    assert written - 200 < len(seqs) <= written  # at most about one chunk is lost
    assert rec_info(p)["cut_short"] is True


def test_unwritable_path_raises_recorder_error_naming_the_path(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    bad = blocker / "sub" / "r.mcap"        # a path under a regular file (root too)
    with pytest.raises(RecorderError) as ei:
        McapRecorder(bad)
    assert str(bad) in str(ei.value) and ei.value.os_error is not None


def test_existing_file_is_never_overwritten(tmp_path):
    p = tmp_path / "r.mcap"
    p.write_bytes(b"precious")
    with pytest.raises(RecorderError, match="overwrite"):
        McapRecorder(p)
    assert p.read_bytes() == b"precious"


def test_bad_arguments_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        McapRecorder(tmp_path / "a.mcap", compression="gzip")
    rec = McapRecorder(tmp_path / "b.mcap")
    with pytest.raises(ValueError):
        rec.record("", b"", 0)
    with pytest.raises(ValueError):
        rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, 0, 1.0), -5)
    rec.close()
    with pytest.raises(RecorderError, match="closed"):
        rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, 0, 1.0), 5)


def test_garbage_file_is_not_mistaken_for_a_recording(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not an mcap file at all")
    with pytest.raises(ValueError, match="not an MCAP"):
        read_messages(p)


def test_complete_files_open_with_mcaps_own_indexed_reader(tmp_path):
    from mcap.reader import make_reader
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p, chunk_size=1024)
    _fill(rec, n=30)
    rec.close()
    with open(p, "rb") as fh:
        r = make_reader(fh)
        summary = r.get_summary()
        assert summary.statistics.message_count == 2 * 30 * len(ALL_KEYS)
        assert len(summary.chunk_indexes) > 1                    # really chunked
        assert {c.compression for c in summary.chunk_indexes} <= {"zstd", "lz4"}
        topics = {c.topic for c in summary.channels.values()}
        assert bus.IMU_RAW in topics and bus.IMU_RAW + "/@msgpack" in topics
        n = sum(1 for s, c, m in r.iter_messages(topics=[bus.ORIENT]))
        assert n == 30
        assert {m.name for m in r.iter_metadata()} >= {"robovie", "summary"}
        assert [a.name for a in r.iter_attachments()] == ["summary.json"]


def test_record_and_poll_from_two_threads_lose_nothing(tmp_path):
    import threading
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p, chunk_size=512, flush_seconds=0.001)
    stop = threading.Event()

    def timer():
        while not stop.is_set():
            rec.poll()

    th = threading.Thread(target=timer)
    th.start()
    try:
        _fill(rec, n=500, keys=[bus.IMU_RAW])
    finally:
        stop.set()
        th.join()
    rec.close()
    seqs = [msgpack.unpackb(m.data)["seq"] for m in read_messages(p, roles=["raw"]).messages]
    assert seqs == list(range(500))
