"""The recorder's cheaper mcap Writer (``writer._Writer``: a message appended in one pack, a
sample's JSON and msgpack records in one call, the message index written in two) produces the stock ``mcap.writer.Writer``'s file byte for byte,
so the recorder's format, chunking, indexes and statistics are unchanged."""
import io
import random

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

import robovie.recorder.writer as W
from robovie.recorder.writer import _Writer


def _script(seed: int):
    """A writer session: schemas and channels registered between messages, log times that
    go backwards, empty and large payloads, flushes (the recorder's age-based chunk close),
    metadata and an attachment in the middle, sequence numbers up to 2**32 − 1."""
    rng = random.Random(seed)
    ops = [("schema", "s1", b'{"type":"object"}'), ("channel", "a", 1), ("channel", "a/@msgpack", 1)]
    t = 10**18
    n_channels = 2
    for i in range(3000):
        r = rng.random()
        if r < 0.002:
            ops.append(("flush",))
        elif r < 0.003:
            ops.append(("metadata", f"m{i}", {"k": str(i)}))
        elif r < 0.0035:
            ops.append(("attachment", f"a{i}", rng.randbytes(50)))
        elif r < 0.005:
            ops.append(("schema", f"s{i}", b"{}"))
            ops.append(("channel", f"c{i}", 2))
            n_channels += 1
        else:
            t += rng.randrange(-3_000_000, 10_000_000)         # log times may go back
            size = rng.choice((0, 1, 30, 200, 5000))
            ops.append(("message", rng.randrange(1, n_channels + 1), t, rng.randbytes(size),
                        t - rng.randrange(0, 10**6), rng.choice((0, 1, i, 2**32 - 1))))
            if rng.random() < 0.5:                 # the recorder's pair: a sample's JSON and msgpack
                ops.append(("pair", rng.randrange(1, n_channels + 1), rng.randbytes(rng.choice((3, 300))),
                            rng.randrange(1, n_channels + 1), rng.randbytes(rng.choice((2, 90))),
                            t + rng.randrange(-10**6, 10**6), t, rng.choice((0, i, 2**32 - 1))))
    return ops


def _run(writer, ops) -> None:
    writer.start(profile="", library="test")
    for op in ops:
        kind = op[0]
        if kind == "schema":
            writer.register_schema(op[1], "jsonschema", op[2])
        elif kind == "channel":
            writer.register_channel(op[1], "json", op[2], {"key": op[1]})
        elif kind == "message":
            writer.add_message(op[1], op[2], op[3], op[4], op[5])
        elif kind == "pair":
            _, ca, da, cb, db, log, pub, seq = op
            if isinstance(writer, _Writer):
                writer.add_pair(ca, da, cb, db, log, pub, seq)
            else:
                writer.add_message(ca, log, da, pub, seq)
                writer.add_message(cb, log, db, pub, seq)
        elif kind == "flush":
            writer.flush()
        elif kind == "metadata":
            writer.add_metadata(op[1], op[2])
        elif kind == "attachment":
            writer.add_attachment(1, 2, op[1], "application/octet-stream", op[2])
    writer.finish()


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4])
@pytest.mark.parametrize("chunk_size", [1, 4096, 256 * 1024])
def test_the_fast_writer_writes_the_stock_writers_bytes(compression, chunk_size):
    ops = _script(chunk_size)
    stock, fast = io.BytesIO(), io.BytesIO()
    _run(Writer(stock, chunk_size=chunk_size, compression=compression), ops)
    _run(_Writer(fast, chunk_size=chunk_size, compression=compression), ops)
    assert fast.getvalue() == stock.getvalue()
    # and mcap's own indexed reader finds every message through the chunk and message indexes
    n = sum({"message": 1, "pair": 2}.get(op[0], 0) for op in ops)
    reader = make_reader(io.BytesIO(fast.getvalue()))
    assert reader.get_summary().statistics.message_count == n
    assert sum(1 for _ in reader.iter_messages(log_time_order=False)) == n


def test_a_message_the_stock_writer_refuses_is_refused_too():
    for bad in (dict(channel_id=70000), dict(sequence=2**32), dict(log_time=-1)):
        args = dict(channel_id=1, log_time=5, data=b"x", publish_time=5, sequence=0) | bad
        for cls in (Writer, _Writer):
            w = cls(io.BytesIO(), chunk_size=1024, compression=CompressionType.NONE)
            w.start()
            with pytest.raises(Exception) as e:
                w.add_message(**args)
            assert type(e.value).__name__ == "error"        # struct.error from the same pack


def test_the_recorder_uses_the_fast_writer_only_where_it_writes_the_stock_bytes(monkeypatch):
    """It leans on mcap's private Writer attributes (mcap 1.x): another mcap whose internals differ
    (here: a pair written in the wrong order, or an attribute gone) gets the stock writer."""
    assert W.WRITER_CLASS is _Writer
    monkeypatch.setattr(_Writer, "add_pair", lambda self, ca, da, cb, db, log, pub, seq: (
        _Writer.add_message(self, cb, log, db, pub, seq), _Writer.add_message(self, ca, log, da, pub, seq)))
    assert W._writer_class() is W._StockWriter
    monkeypatch.undo()
    monkeypatch.setattr(_Writer, "__init__", lambda self, *a, **k: (_ for _ in ()).throw(AttributeError("gone")))
    assert W._writer_class() is W._StockWriter
