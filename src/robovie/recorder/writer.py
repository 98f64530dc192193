"""MCAP recorder core: bus samples in, crash-safe chunked MCAP files out (no Zenoh).

Layout of the file: see :mod:`robovie.recorder.layout`.

Crash safety. Messages are buffered in an MCAP chunk in memory; a chunk is closed
(compressed, written with its message index, and handed to the OS with an unbuffered
write) when it exceeds ``chunk_size`` bytes or when it has been open ``flush_seconds``
(default 1 s). A process killed with SIGKILL therefore leaves a file whose complete
chunks :func:`robovie.recorder.reader.read_messages` reads back (it reports
``cut_short``), losing at most the last ``flush_seconds`` of data. The age check runs
on every :meth:`McapRecorder.record` call; a service whose traffic may stop should also
call :meth:`McapRecorder.poll` from a timer (e.g. every 0.25 s).

Disk errors. Any ``OSError`` while writing (``ENOSPC``, ``EIO``, ...) stops the
recording: the call raises :class:`RecorderError` naming the path and the OS error, the
file keeps every chunk written before, and every later call raises the same error.
"""
from __future__ import annotations

import datetime as _dt
import errno
import json
import os
import socket
import struct
import threading
import time
from itertools import chain
from pathlib import Path
from typing import BinaryIO, Callable, Mapping

import robovie
from mcap._chunk_builder import ChunkBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from robovie import bus

from . import layout as L
from .seqtrack import SeqTracker

try:  # zstd only if the optional 'zstandard' package is installed
    import zstandard as _zstd  # noqa: F401
    DEFAULT_COMPRESSION = "zstd"
except ImportError:  # pragma: no cover - depends on the environment
    try:
        import lz4.frame  # noqa: F401
        DEFAULT_COMPRESSION = "lz4"
    except ImportError:
        DEFAULT_COMPRESSION = "none"

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}
PROFILE = ""  # no well-known MCAP profile applies (json/msgpack, not ros1/ros2)
LIBRARY = f"robovie-stab/{robovie.__version__}"


class RecorderError(RuntimeError):
    """Recording stopped (or could not start). ``path`` and ``os_error`` say why."""

    def __init__(self, path, message: str, os_error: OSError | None = None):
        detail = ""
        if os_error is not None:
            name = errno.errorcode.get(os_error.errno or 0, "")
            detail = f": {name + ' ' if name else ''}{os_error.strerror or os_error}"
        super().__init__(f"recording to {path} stopped: {message}{detail}")
        self.path = Path(path)
        self.os_error = os_error


class _Stream:
    """An unbuffered, byte-counting file for mcap's Writer; every write reaches the OS
    before it returns (short writes are retried)."""

    def __init__(self, fh: BinaryIO):
        self._fh = fh
        self.bytes_written = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = self._fh.write(view)
            if n is None:  # a non-blocking raw file; not expected for regular files
                raise OSError(errno.EAGAIN, "write would block")
            view = view[n:]
            self.bytes_written += n
        return len(data)

    def tell(self) -> int:
        return self.bytes_written

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")     # opcode, record length, channel, sequence, log, publish
_INDEX_HEAD = struct.Struct("<BQHI")         # opcode, record length, channel, entries' bytes


class _MessageIndex(MessageIndex):
    """mcap's MessageIndex, written with two packs instead of two per entry: the same bytes."""

    def write(self, stream) -> None:
        recs = self.records
        n = 16 * len(recs)
        stream.write(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + n, self.channel_id, n))
        stream.write(struct.pack(f"<{2 * len(recs)}Q", *chain.from_iterable(recs)))


class _ChunkBuilder(ChunkBuilder):
    """mcap's ChunkBuilder with a message appended in one pack (no Message record object, no
    placeholder length written and patched): the same bytes, the same index entries."""

    def add_message(self, message) -> None:
        self.add(message.channel_id, message.log_time, message.data, message.publish_time,
                 message.sequence)

    def add(self, channel_id: int, log_time: int, data, publish_time: int, sequence: int) -> None:
        if self.num_messages == 0:
            self.message_start_time = log_time
        elif log_time < self.message_start_time:
            self.message_start_time = log_time
        if log_time > self.message_end_time:
            self.message_end_time = log_time
        buf = self.record_writer._buffer
        index = self.message_indices.get(channel_id)
        if index is None:
            index = self.message_indices[channel_id] = _MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, buf.tell()))
        self.num_messages += 1
        buf.write(_MESSAGE_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence,
                                     log_time, publish_time))
        buf.write(data)


class _StockWriter(Writer):
    """mcap's Writer as it is, with :meth:`add_pair`."""

    def add_pair(self, channel_a, data_a, channel_b, data_b, log_time, publish_time, sequence) -> None:
        """``add_message(channel_a, ...)`` then ``add_message(channel_b, ...)`` with the same times
        and sequence (a sample's JSON and msgpack records)."""
        self.add_message(channel_a, log_time, data_a, publish_time, sequence)
        self.add_message(channel_b, log_time, data_b, publish_time, sequence)


class _Writer(_StockWriter):
    """mcap's Writer (chunked) with a cheaper :meth:`add_message`: the statistics and the
    chunk's bytes are those of the stock writer, byte for byte
    (tests/unit/test_recorder_fast_writer.py writes the same calls through both); chunks are
    closed at the same sizes, compressed and indexed by the stock code."""

    def __init__(self, output, *, chunk_size: int, compression) -> None:
        super().__init__(output, chunk_size=chunk_size, compression=compression)
        self._cb = self._Writer__chunk_builder = _ChunkBuilder()
        self._stats = self._Writer__statistics
        self._limit = chunk_size

    def add_message(self, channel_id: int, log_time: int, data, publish_time: int,
                    sequence: int = 0) -> None:
        st = self._stats
        if st.message_count == 0:
            st.message_start_time = log_time
        elif log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = self._cb
        cb.add(channel_id, log_time, data, publish_time, sequence)
        if cb.record_writer._buffer.tell() > self._limit:
            self._Writer__finalize_chunk()


def _writer_class() -> type:
    """:class:`_Writer` where it writes what mcap's Writer writes (it leans on the Writer's private
    attributes, as in mcap 1.x); otherwise (another mcap) the stock writer. Checked once, at import,
    on a small session: chunks closing between the records of a pair, an index over two channels."""
    import io

    def session(cls) -> bytes:
        out = io.BytesIO()
        w = cls(out, chunk_size=64, compression=CompressionType.NONE)
        w.start(profile=PROFILE, library="check")
        s = w.register_schema("s", "jsonschema", b"{}")
        a, b = w.register_channel("a", "json", s, {}), w.register_channel("b", "msgpack", s, {})
        for i in range(6):
            w.add_pair(a, b"x" * (i * 7), b, b"y" * i, 10**18 - i * 3, 10**18 + i, 2**32 - 1 - i)
            w.add_message(b, 5 + i, b"z", 6, i)
        w.finish()
        return out.getvalue()
    try:
        return _Writer if session(_Writer) == session(_StockWriter) else _StockWriter
    except Exception:           # noqa: BLE001 - another mcap's internals: the stock writer
        return _StockWriter


WRITER_CLASS = _writer_class()


def _open_unbuffered(path: Path) -> BinaryIO:
    return open(path, "xb", buffering=0)


def build_metadata(configs: Mapping[str, object] | None = None,
                   calibration_toml: str | None = None) -> dict[str, dict[str, str]]:
    """Metadata records from effective service configs (dicts or JSON strings) and the
    robot's calibration TOML text: ``config/<service>`` → ``{"json": ...}``,
    ``calibration`` → ``{"toml": ...}``."""
    out: dict[str, dict[str, str]] = {}
    for service, cfg in (configs or {}).items():
        text = cfg if isinstance(cfg, str) else json.dumps(cfg, sort_keys=True)
        json.loads(text)  # a clear error now rather than an unreadable record later
        out[L.META_CONFIG_PREFIX + service] = {"json": text}
    if calibration_toml is not None:
        if not isinstance(calibration_toml, str):
            raise TypeError("calibration_toml must be the TOML text (str)")
        out[L.META_CALIBRATION] = {"toml": calibration_toml}
    return out


def _check_metadata(metadata: Mapping) -> dict[str, dict[str, str]]:
    out = {}
    for name, value in (metadata or {}).items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"metadata name must be a non-empty str, got {name!r}")
        if name in L.RESERVED_METADATA:
            raise ValueError(f"metadata name {name!r} is reserved for the recorder")
        if isinstance(value, str):
            value = {"text": value}
        if not isinstance(value, Mapping) or not all(
                isinstance(k, str) and isinstance(v, str) for k, v in value.items()):
            raise ValueError(f"metadata {name!r} must be a str or a dict of str → str")
        out[name] = dict(value)
    return out


def split_name(path: Path, index: int) -> Path:
    """``run.mcap``, 3 → ``run_003.mcap``."""
    return path.with_name(f"{path.stem}_{index:03d}{path.suffix or '.mcap'}")


class McapRecorder:
    """Record bus samples into MCAP file(s).

    :param path: output file. With ``split_bytes`` or ``split_seconds`` the files are
        ``<stem>_000.mcap``, ``<stem>_001.mcap``, ... beside it. Existing files are
        never overwritten (:class:`RecorderError`).
    :param chunk_size: close a chunk above this many (uncompressed) bytes.
    :param compression: ``zstd``, ``lz4`` or ``none`` (default: zstd if installed).
    :param split_bytes: start a new file once this many bytes are written (checked at
        chunk boundaries, so a file may exceed it by about one chunk).
    :param split_seconds: start a new file when a message's log time is this far past
        the file's first message.
    :param metadata: extra metadata records, name → str or dict of str (see
        :func:`build_metadata` for ``config/<service>`` and ``calibration``); written
        into every file.
    :param flush_seconds: the longest a message stays in memory (crash loss bound).
    :param clock: monotonic clock in ns (injectable for tests).
    :param opener: ``path -> binary file`` (injectable for tests); must not buffer.
    """

    def __init__(self, path, *, chunk_size: int = 256 * 1024,
                 compression: str | None = None, split_bytes: int | None = None,
                 split_seconds: float | None = None, metadata: Mapping | None = None,
                 flush_seconds: float = 1.0,
                 clock: Callable[[], int] = time.monotonic_ns,
                 opener: Callable[[Path], BinaryIO] = _open_unbuffered):
        compression = DEFAULT_COMPRESSION if compression is None else compression
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, "
                             f"got {compression!r}")
        if not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
        if split_bytes is not None and split_bytes < 1024:
            raise ValueError(f"split_bytes must be ≥ 1024, got {split_bytes!r}")
        if split_seconds is not None and not split_seconds > 0:
            raise ValueError(f"split_seconds must be > 0, got {split_seconds!r}")
        if not 0 < flush_seconds <= 60:
            raise ValueError(f"flush_seconds must be in (0, 60], got {flush_seconds!r}")
        self.base_path = Path(path)
        self.compression = compression
        self.chunk_size = chunk_size
        self.split_bytes = split_bytes
        self.split_seconds = split_seconds
        self.flush_ns = int(flush_seconds * 1e9)
        self._metadata = _check_metadata(metadata or {})
        self._clock = clock
        self._opener = opener
        self._splitting = split_bytes is not None or split_seconds is not None
        self.tracker = SeqTracker()
        self.paths: list[Path] = []
        self.stored = 0    # decoded messages written (JSON + raw)
        self.invalid = 0   # payloads that failed to decode, stored raw
        self.error: RecorderError | None = None
        self._closed = False
        self._start = _dt.datetime.now(_dt.timezone.utc)
        self._writer: Writer | None = None
        self._lock = threading.RLock()  # record() from Zenoh threads, poll() from a timer
        self._open_next()

    # ---------------------------------------------------------------- files
    @property
    def path(self) -> Path:
        """The file being written now."""
        return self.paths[-1]

    def _open_next(self) -> None:
        index = len(self.paths)
        path = split_name(self.base_path, index) if self._splitting else self.base_path
        self.paths.append(path)
        try:
            self._stream = _Stream(self._opener(path))
        except FileExistsError as e:
            raise self._fail("will not overwrite an existing file", e)
        except OSError as e:
            raise self._fail("cannot open the file", e)
        self._channels: dict[tuple[str, str], int] = {}
        self._key_channels: dict[str, tuple[int, int]] = {}     # key → (json, raw) channel ids
        self._schemas: dict[str, int] = {}
        self._file_first_ns: int | None = None
        self._chunk_open_ns: int | None = None
        with self._guard():
            w = WRITER_CLASS(self._stream, chunk_size=self.chunk_size,
                             compression=_COMPRESSION[self.compression])
            w.start(profile=PROFILE, library=LIBRARY)
            self._writer = w
            w.add_metadata(L.META_ROBOVIE, {
                "version": robovie.__version__,
                "start_time": self._start.isoformat(),
                "start_time_ns": str(int(self._start.timestamp() * 1e9)),
                "host": socket.gethostname(),
                "pid": str(os.getpid()),
                "file_index": str(index),
                "compression": self.compression,
                "layout": "robovie-recorder/1: <key> json, <key>/@msgpack raw, "
                          "<key>/@invalid bad payloads",
            })
            for name, data in self._metadata.items():
                w.add_metadata(name, data)

    def _fail(self, message: str, os_error: OSError | None) -> RecorderError:
        self.error = RecorderError(self.paths[-1] if self.paths else self.base_path,
                                   message, os_error)
        try:
            if getattr(self, "_stream", None) is not None:
                self._stream.close()
        except OSError:
            pass
        self._writer = None
        return self.error

    class _GuardCtx:
        def __init__(self, rec):
            self.rec = rec

        def __enter__(self):
            return self

        def __exit__(self, et, ev, tb):
            if et is not None and issubclass(et, OSError):
                raise self.rec._fail("write failed", ev) from ev
            return False

    def _guard(self):
        return McapRecorder._GuardCtx(self)

    def _check_usable(self) -> None:
        if self.error is not None:
            raise self.error
        if self._closed:
            raise RecorderError(self.path, "the recorder is closed")

    def _channel(self, key: str, role: str, schema) -> int:
        cid = self._channels.get((key, role))
        if cid is not None:
            return cid
        w = self._writer
        if role == L.ROLE_INVALID:
            sname, sbytes = L.INVALID_SCHEMA_NAME, L.dumps(L.INVALID_JSON_SCHEMA)
        elif role == L.ROLE_JSON:
            _topic, sname, sbytes = L.json_channel_spec(key)
        else:
            sname = schema.name + L.RAW_SCHEMA_SUFFIX
            sbytes = L.dumps(schema.json_schema())
        sid = self._schemas.get(sname)
        if sid is None:
            sid = self._schemas[sname] = w.register_schema(sname, "jsonschema", sbytes)
        meta = {"key": key, "role": role}
        if schema is not None and role != L.ROLE_INVALID:
            meta["schema_version"] = str(schema.version)
        if role == L.ROLE_RAW:
            meta["bus_encoding"] = bus.ENCODING
        cid = self._channels[(key, role)] = w.register_channel(
            L.topic_for(key, role), "msgpack" if role == L.ROLE_RAW else "json", sid, meta)
        return cid

    def add_metadata(self, name: str, value) -> None:
        """Write one more metadata record now (e.g. the config of a service that came up
        after recording started) and into every later split file. A name written again
        is a newer version: readers keep the last one. Raises RecorderError, ValueError
        for a bad name or value. Thread-safe."""
        data = _check_metadata({name: value})[name]
        with self._lock:
            self._check_usable()
            with self._guard():
                self._writer.add_metadata(name, data)
            self._metadata[name] = data

    # ---------------------------------------------------------------- recording
    def record(self, key: str, payload: bytes, log_time_ns: int,
               publish_time_ns: int | None = None, decoded: dict | None = None) -> bool:
        """Store one received sample. Returns True if it decoded (stored as JSON and
        msgpack), False if it did not (stored on ``<key>/@invalid`` and counted).
        ``publish_time_ns`` defaults to the sample's ``t``. ``decoded``: the caller's own
        ``bus.decode``/``bus.encode``-validated form of ``payload``, to skip decoding it
        again (offline pipelines). Raises RecorderError. Thread-safe."""
        with self._lock:
            return self._record(key, payload, log_time_ns, publish_time_ns, decoded)

    def _record(self, key, payload, log_time_ns, publish_time_ns, decoded=None) -> bool:
        self._check_usable()
        if not isinstance(key, str) or not key:
            raise ValueError(f"key must be a non-empty str, got {key!r}")
        payload = bytes(payload)
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise ValueError(f"log_time_ns must be ≥ 0, got {log_time_ns}")
        if self.split_seconds is not None:
            self._maybe_split(log_time_ns)
        if decoded is not None:
            msg = decoded
        else:
            try:
                msg = bus.decode(key, payload)
            except bus.DecodeError as e:
                msg, reason = None, e.reason
        try:                # an OSError stops the recording, naming it (as _guard())
            w = self._writer
            if msg is None:
                cid = self._channel(key, L.ROLE_INVALID, None)
                data = L.dumps({"reason": reason, "size": len(payload),
                                "payload_hex": payload.hex()})
                w.add_message(cid, log_time_ns, data,
                              log_time_ns if publish_time_ns is None else publish_time_ns)
                self.tracker.observe_invalid(key, log_time_ns)
                self.invalid += 1
            else:
                cids = self._key_channels.get(key)
                if cids is None:
                    schema = bus.schema_for(key)
                    cids = self._key_channels[key] = (self._channel(key, L.ROLE_JSON, schema),
                                                      self._channel(key, L.ROLE_RAW, schema))
                pub = int(round(msg["t"] * 1e9)) if publish_time_ns is None \
                    else int(publish_time_ns)
                seq32 = msg["seq"] & 0xFFFFFFFF
                w.add_pair(cids[0], L.dumps(msg), cids[1], payload, log_time_ns, pub, seq32)
                self.tracker.observe(key, msg["seq"], log_time_ns, msg.get("pub_id"), msg.get("pub"))
                self.stored += 1
            if self._file_first_ns is None:
                self._file_first_ns = log_time_ns
            self._poll_locked()
            if self.split_bytes is not None and self._stream.bytes_written >= self.split_bytes:
                self._rotate()
        except OSError as e:
            raise self._fail("write failed", e) from e
        return msg is not None

    def poll(self) -> None:
        """Close the open chunk if it is older than ``flush_seconds``. Call from a timer
        when traffic may stop; :meth:`record` does it too."""
        with self._lock:
            self._check_usable()
            with self._guard():
                self._poll_locked()

    def _poll_locked(self) -> None:
        now = self._clock()
        if self._chunk_open_ns is None:
            self._chunk_open_ns = now
        elif now - self._chunk_open_ns >= self.flush_ns:
            self._writer.flush()
            self._chunk_open_ns = None

    def flush(self) -> None:
        """Close the open chunk now."""
        with self._lock:
            self._check_usable()
            with self._guard():
                self._writer.flush()
                self._chunk_open_ns = None

    def _maybe_split(self, log_time_ns: int) -> None:
        if (self.split_seconds is not None and self._file_first_ns is not None
                and log_time_ns - self._file_first_ns >= self.split_seconds * 1e9):
            with self._guard():
                self._rotate()

    def _rotate(self) -> None:
        self._finish_file()
        self._open_next()

    def _finish_file(self) -> None:
        w = self._writer
        summary = self.tracker.summary()
        summary["files"] = [p.name for p in self.paths]
        text = json.dumps(summary, sort_keys=True)
        w.add_metadata(L.META_SUMMARY, {"json": text})
        now = time.time_ns()
        w.add_attachment(now, now, L.SUMMARY_ATTACHMENT, "application/json", text.encode())
        w.finish()
        self._stream.flush()
        self._stream.close()
        self._writer = None

    def summary(self) -> dict:
        s = self.tracker.summary()
        s["files"] = [str(p) for p in self.paths]
        return s

    def close(self) -> dict:
        """Finish the file (indexes, summary) and return the summary. After an error,
        only closes the file (what was flushed stays readable) and re-raises."""
        with self._lock:
            return self._close()

    def _close(self) -> dict:
        if self._closed:
            return self.summary()
        if self.error is not None:
            self._closed = True
            raise self.error
        with self._guard():
            self._finish_file()
        self._closed = True
        return self.summary()

    def __enter__(self):
        return self

    def __exit__(self, et, ev, tb):
        if self.error is not None and et is not None:
            return False
        self.close()
        return False
