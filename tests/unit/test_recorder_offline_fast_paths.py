"""replay-pipeline over the recorder's cheaper reading and writing (``reader._chunk_records``,
``writer._Writer``) gives the recording it gave over mcap's stock ones: every message of every
channel (topic, log time, publish time, sequence, bytes) and the report, on a walk with bad
input (dropouts, a gap, a restart of the publisher, a duplicate, samples out of order, future
and stale times, an undecodable payload), through the real fusion → slope → corrector stages."""
import os
import sys
from pathlib import Path

import pytest
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

import robovie.recorder.reader as R
import robovie.recorder.writer as W
from robovie import bus
from robovie.recorder import McapRecorder, replay_pipeline
from robovie.stages.pipeline import offline_pipeline

GOLDEN = Path(__file__).resolve().parents[1] / "golden"


def _stock_chunk_records(chunk):
    """The chunk's records as mcap's breakup_chunk gives them, in _chunk_records' shape."""
    from mcap.stream_reader import breakup_chunk
    out, blob, pos = [], bytearray(), 0
    for rec in breakup_chunk(chunk, validate_crc=True):
        if isinstance(rec, Message):
            data = bytes(rec.data)
            out.append((rec.channel_id, rec.sequence, rec.log_time, rec.publish_time, pos, pos + len(data)))
            blob += data
            pos += len(data)
        else:
            out.append(rec)
    out.append(bytes(blob))
    return out


def _awkward(path):
    sys.path.insert(0, str(GOLDEN))
    try:
        import traces
    finally:
        sys.path.remove(str(GOLDEN))
    msgs = [m for m in traces.load("sim_walk_tilt")["messages"] if m[1] == bus.IMU_RAW]
    rec = McapRecorder(path, chunk_size=8192)
    for i, (t, key, msg) in enumerate(msgs):
        if 200 <= i < 320 or (400 <= i < 700 and i % 23 == 0):     # a gap, dropouts
            continue
        msg = dict(msg)
        if i >= 900:                                                # the bridge restarted
            msg["seq"] = i - 900
            msg["pub_id"] = "00ff00ff00ff00ff"
        if i == 1000:
            msg["t"] = t + 1e6
        if i == 1100:
            msg["t"] = t - 5.0
        log = int(round(t * 1e9)) + 1_000_000
        if i == 1201:                                               # arrives before its predecessor
            log -= 6_000_000
        payload = bus.encode(key, msg)
        rec.record(key, payload, log)
        if i == 500:
            rec.record(key, payload, log + 1000)                    # a duplicate
        if i == 1300:
            rec.record(key, b"\x93garbage", log + 10)
    rec.close()
    return path


def _messages(path):
    chans, out = {}, []
    with open(path, "rb") as fh:
        for rec in StreamReader(fh, validate_crcs=True).records:
            if isinstance(rec, Channel):
                chans[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.append((chans[rec.channel_id], rec.log_time, rec.publish_time, rec.sequence, bytes(rec.data)))
    return out


@pytest.fixture()
def fixed_identity(monkeypatch):
    """The publisher id is drawn per process: fix it so two runs publish the same bytes."""
    monkeypatch.setattr(bus._IDENTITY, "_pid", os.getpid())
    monkeypatch.setattr(bus._IDENTITY, "_id", "0123456789abcdef")


def test_replay_output_is_the_same_over_the_fast_and_the_stock_recorder_paths(tmp_path, monkeypatch,
                                                                              fixed_identity):
    src = _awkward(tmp_path / "in.mcap")

    def run(out):
        rep = replay_pipeline(src, out, lambda **kw: offline_pipeline((), walk="default", **kw))
        for k in ("wall_s", "speed_x_realtime", "output"):
            rep.pop(k)
        return rep, _messages(out)

    fast = run(tmp_path / "fast.mcap")
    assert W.WRITER_CLASS is W._Writer            # the fast writer is in use with this mcap
    monkeypatch.setattr(W, "WRITER_CLASS", W._StockWriter)
    monkeypatch.setattr(R, "_chunk_records", _stock_chunk_records)
    stock = run(tmp_path / "stock.mcap")
    assert fast[0] == stock[0]
    assert fast[1] == stock[1]
    # the input was awkward enough: the gates refused samples, the undecodable one stayed out
    assert {"fusion second_publisher", "fusion stale", "fusion future"} <= set(fast[0]["dropped"])
    assert fast[0]["inputs"][bus.IMU_RAW] < 1600 and len(fast[1]) > 4 * fast[0]["inputs"][bus.IMU_RAW]
