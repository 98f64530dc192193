"""The reader breaks chunks up itself (``reader._chunk_records``) instead of through mcap's
``breakup_chunk``: the same messages, in the same order, with the same times, sequence numbers
and bytes, on whole files and on files cut at any byte (a crash, a full disk), and the same
``cut_short`` verdict."""
import pytest
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from robovie import bus
from robovie.recorder import McapRecorder, read_messages
from robovie.recorder.synth import sample_payload


def _stock(path):
    """What the reader yielded before: mcap's StreamReader breaking the chunks up, every role."""
    chans, out, cut = {}, [], False
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, validate_crcs=True, record_size_limit=1 << 30).records:
                if isinstance(rec, Channel):
                    chans[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append((chans[rec.channel_id], rec.log_time, rec.publish_time, rec.sequence,
                                bytes(rec.data)))
        except Exception:
            cut = True
    return out, cut


def _fast(path):
    res = read_messages(path)
    return [(m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in res.messages], \
        res.report.cut_short


def _recording(path, compression, chunk_size):
    rec = McapRecorder(path, compression=compression, chunk_size=chunk_size)
    for i in range(400):
        t = 10**18 + i * 5_000_000
        rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, i, t / 1e9), t)
        if i % 3 == 0:
            rec.record(bus.ORIENT, sample_payload(bus.ORIENT, i // 3, t / 1e9), t + 7)
        if i % 50 == 7:
            rec.record(bus.IMU_RAW, b"\x01not msgpack", t + 9)            # an invalid payload
        if i % 90 == 0:
            rec.flush()
    rec.close()
    return path.read_bytes()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_whole_and_cut_files_read_as_with_mcaps_breakup_chunk(tmp_path, compression):
    data = _recording(tmp_path / "full.mcap", compression, 4096)
    whole = _fast(tmp_path / "full.mcap")
    assert whole == _stock(tmp_path / "full.mcap") and not whole[1]
    assert {m[0] for m in whole[0]} >= {bus.IMU_RAW, bus.IMU_RAW + "/@msgpack", bus.IMU_RAW + "/@invalid",
                                       bus.ORIENT}
    cut = tmp_path / "cut.mcap"
    for n in list(range(0, len(data), max(1, len(data) // 60))) + [len(data) - 1]:
        cut.write_bytes(data[:n])
        stock = _stock(cut)
        assert stock[1] and _fast(cut) == stock, n


def test_a_corrupted_chunk_is_cut_short_before_any_of_its_messages(tmp_path):
    p = tmp_path / "c.mcap"
    data = bytearray(_recording(p, "none", 1 << 20))     # one chunk (and the flushes' ones)
    i = data.index(b'"acc_x_counts"', len(data) // 2)     # inside a chunk's JSON message
    data[i + 2] ^= 0x01                                   # the chunk's CRC no longer matches
    p.write_bytes(bytes(data))
    assert _fast(p) == _stock(p) and _fast(p)[1]
