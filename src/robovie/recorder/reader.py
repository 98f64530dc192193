"""Read robovie recordings robustly, also files cut short by a crash or a full disk.

Uses mcap's sequential :class:`~mcap.stream_reader.StreamReader` (no seeking, no need
for the summary section), so a file without footer is read up to its last complete
chunk; the truncation is reported as ``cut_short`` instead of raised.
"""
from __future__ import annotations

import json
import re
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Iterable, Iterator

import msgpack
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from . import layout as L

PathLike = str | Path


@dataclass(frozen=True)
class RecMessage:
    key: str            # bus key
    role: str           # json | raw | invalid
    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class ReadReport:
    """Filled in while reading; final once the iteration is over."""
    files: list = field(default_factory=list)
    cut_short: bool = False
    error: str | None = None          # why the (last) file ended early
    cut_files: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)      # name → dict (last one wins)
    attachments: dict = field(default_factory=dict)   # name → bytes
    schemas: dict = field(default_factory=dict)       # (file, schema id) → Schema
    channels: dict = field(default_factory=dict)      # (file, channel id) → Channel
    has_footer: bool = False


@dataclass
class ReadResult:
    messages: list
    report: ReadReport

    @property
    def cut_short(self) -> bool:
        return self.report.cut_short

    @property
    def metadata(self) -> dict:
        return self.report.metadata


def recording_files(path_or_paths) -> list[Path]:
    """The files of a recording: a file, a list of files, or a split set given by its
    base name (``run.mcap`` → ``run_000.mcap``, ``run_001.mcap``, ...)."""
    if isinstance(path_or_paths, (list, tuple)):
        out = [Path(p) for p in path_or_paths]
    else:
        p = Path(path_or_paths)
        if p.is_file():
            out = [p]
        elif p.is_dir():
            out = sorted(p.glob("*.mcap"))
        else:
            pat = re.compile(re.escape(p.stem) + r"_(\d{3,})" + re.escape(p.suffix or ".mcap"))
            out = sorted((c for c in p.parent.glob(f"{p.stem}_*") if pat.fullmatch(c.name)),
                         key=lambda c: int(pat.fullmatch(c.name).group(1)))
    if not out:
        raise FileNotFoundError(f"no recording at {path_or_paths}")
    for p in out:
        if not p.is_file():
            raise FileNotFoundError(f"no recording file {p}")
    return out


def iter_messages(path_or_paths, roles: Iterable[str] | None = None,
                  report: ReadReport | None = None) -> Iterator[RecMessage]:
    """Yield the messages of every file in order, filtered by channel role. A file that
    ends early (no footer, half-written chunk) ends its iteration quietly and sets
    ``report.cut_short``."""
    roles = set(roles) if roles is not None else set(L.ROLES)
    report = report if report is not None else ReadReport()
    for path in recording_files(path_or_paths):
        report.files.append(path)
        yield from _iter_file(path, roles, report)


_RECORD_HEAD = struct.Struct("<BQ")        # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")     # channel, sequence, log time, publish time


def _chunk_bytes(chunk: Chunk) -> bytes:
    """A chunk's records, decompressed and checked against its CRC, as mcap's
    ``stream_reader.get_chunk_data_stream`` does."""
    if chunk.compression == "zstd":
        import zstandard
        data = zstandard.decompress(chunk.data, chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame
        data = lz4.frame.decompress(chunk.data)
    else:                       # as mcap's: any other name is taken as uncompressed
        data = bytes(chunk.data)
    if chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    return data


def _chunk_records(chunk: Chunk) -> list:
    """The records of one chunk, parsed whole before any is used (a bad chunk yields nothing, as
    with mcap's ``breakup_chunk``): a message as ``(channel, sequence, log, publish, start,
    end)`` (its data is ``data[start:end]``, cut only if its role is read), a channel or schema
    as mcap's record; other records are skipped. A record running past the chunk's end raises."""
    data = _chunk_bytes(chunk)
    out, pos, end = [], 0, len(data)
    head, msg_head = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    while pos < end:
        if pos + 9 > end:
            raise EndOfFile()
        opcode, length = head(data, pos)
        pos += 9
        stop = pos + length
        if stop > end:
            raise EndOfFile()
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise EndOfFile()
            out.append((*msg_head(data, pos), pos + 22, stop))
        elif opcode == Opcode.CHANNEL:
            out.append(Channel.read(ReadDataStream(BytesIO(data[pos:stop]))))
        elif opcode == Opcode.SCHEMA:
            out.append(Schema.read(ReadDataStream(BytesIO(data[pos:stop]))))
        pos = stop
    out.append(data)
    return out


class _StreamReader(StreamReader):
    """mcap's StreamReader without parsing the message indexes (an entry per message, in
    Python), which this reader never used: their bytes are read past as the record's padding
    (still counted in the data section's CRC)."""

    def _read_record(self, opcode: int, length: int):
        if opcode == Opcode.MESSAGE_INDEX:
            return None
        return super()._read_record(opcode, length)


def _iter_file(path: Path, roles: set, report: ReadReport) -> Iterator[RecMessage]:
    """One file's messages. Chunks are read as whole records by mcap's StreamReader (CRCs
    checked) and broken up here (:func:`_chunk_records`): the same records as mcap's
    ``breakup_chunk``, without a Python object per message of a role not asked for."""
    footer = False
    chan_info: dict[int, tuple[str, str, str]] = {}

    def other(rec) -> None:
        nonlocal footer
        if isinstance(rec, Channel):
            key, role = L.key_role_of_topic(rec.topic)
            key = rec.metadata.get("key", key)
            role = rec.metadata.get("role", role)
            chan_info[rec.id] = (key, role, rec.topic)
            report.channels[(str(path), rec.id)] = rec
        elif isinstance(rec, Schema):
            report.schemas[(str(path), rec.id)] = rec
        elif isinstance(rec, Metadata):
            report.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            report.attachments[rec.name] = bytes(rec.data)
        elif isinstance(rec, Footer):
            footer = True

    with open(path, "rb") as fh:
        reader = _StreamReader(fh, validate_crcs=True, record_size_limit=1 << 30, emit_chunks=True)
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    entries = _chunk_records(rec)
                    data = entries.pop()
                    for e in entries:
                        if type(e) is tuple:
                            info = chan_info.get(e[0])
                            if info is None:
                                raise ValueError(f"message on unknown channel {e[0]}")
                            key, role, topic = info
                            if role in roles:
                                yield RecMessage(key, role, topic, e[2], e[3], e[1], data[e[4]:e[5]])
                        else:
                            other(e)
                elif isinstance(rec, Message):
                    info = chan_info.get(rec.channel_id)
                    if info is None:
                        raise ValueError(f"message on unknown channel {rec.channel_id}")
                    key, role, topic = info
                    if role in roles:
                        yield RecMessage(key, role, topic, rec.log_time, rec.publish_time,
                                         rec.sequence, bytes(rec.data))
                else:
                    other(rec)
        except Exception as e:  # truncation shows up as EndOfFile, struct/lz4/CRC errors
            if report.files == [path] and not chan_info and not report.metadata:
                # nothing readable at all: not a cut-short recording but a bad file
                if "magic" in str(e).lower():
                    raise ValueError(f"{path} is not an MCAP file ({e})") from None
            report.cut_short = True
            report.cut_files.append(path)
            report.error = f"{path.name}: {type(e).__name__}: {e}".rstrip(": ")
    report.has_footer = footer
    if not footer and path not in report.cut_files:
        report.cut_short = True
        report.cut_files.append(path)


def read_messages(path_or_paths, roles: Iterable[str] | None = None) -> ReadResult:
    """All messages (filtered by role) in memory, with the read report."""
    report = ReadReport()
    msgs = list(iter_messages(path_or_paths, roles, report))
    return ReadResult(msgs, report)


def iter_decoded(path_or_paths, keys: Iterable[str] | None = None,
                 report: ReadReport | None = None) -> Iterator[tuple[str, int, dict]]:
    """``(key, log_time_ns, message dict)`` from the raw (msgpack) channels."""
    keys = set(keys) if keys is not None else None
    for m in iter_messages(path_or_paths, (L.ROLE_RAW,), report):
        if keys is None or m.key in keys:
            yield m.key, m.log_time_ns, msgpack.unpackb(m.data, raw=False)


# ------------------------------------------------------------------ inspection
def rec_info(path_or_paths) -> dict:
    """Keys, counts, rates, duration, gaps, lost, cut_short and metadata names,
    recomputed from the messages themselves (so also for a cut-short file)."""
    from .seqtrack import SeqTracker
    report = ReadReport()
    tracker = SeqTracker()
    bytes_total = 0
    for m in iter_messages(path_or_paths, (L.ROLE_RAW, L.ROLE_INVALID), report):
        if m.role == L.ROLE_RAW:
            msg = msgpack.unpackb(m.data, raw=False)
            tracker.observe(m.key, msg["seq"], m.log_time_ns, msg.get("pub_id"), msg.get("pub"))
            bytes_total += len(m.data)
        else:
            tracker.observe_invalid(m.key, m.log_time_ns)
    s = tracker.summary()
    stored = report.metadata.get(L.META_SUMMARY)
    info = dict(
        files=[str(p) for p in report.files],
        size_bytes=sum(Path(p).stat().st_size for p in report.files),
        payload_bytes=bytes_total,
        keys=s["keys"], messages=s["messages"], invalid=s["invalid"], lost=s["lost"],
        gaps=s["gaps"], restarts=s["restarts"], duration_s=s["duration_s"],
        cut_short=report.cut_short, error=report.error,
        metadata=sorted(report.metadata), attachments=sorted(report.attachments),
        recorder=report.metadata.get(L.META_ROBOVIE, {}),
        stored_summary=json.loads(stored["json"]) if stored else None,
    )
    return info


def format_info(info: dict) -> str:
    from .seqtrack import format_summary
    r = info.get("recorder", {})
    head = [f"files:      {', '.join(Path(f).name for f in info['files'])} "
            f"({info['size_bytes'] / 1e6:.2f} MB)",
            f"recorded:   {r.get('start_time', '?')} on {r.get('host', '?')} "
            f"(robovie {r.get('version', '?')}, {r.get('compression', '?')})",
            f"duration:   {info['duration_s']:.2f} s",
            f"state:      " + ("CUT SHORT (" + str(info['error'] or 'no footer') + ")"
                               if info["cut_short"] else "complete"),
            f"metadata:   {', '.join(info['metadata']) or '-'}"]
    return "\n".join(head) + "\n" + format_summary(info)


# ------------------------------------------------------------------ export
def _columns(schema, rows: list[dict]) -> list[str]:
    cols = ["log_time_s"]
    for f in schema.all_fields:
        if f.kind == "vec":
            cols += [f"{f.name}_{i}" for i in range(f.length)]
        elif f.kind == "fmap":
            names = sorted({k for r in rows for k in (r.get(f.name) or {})})
            cols += [f"{f.name}.{k}" for k in names]
        else:
            cols.append(f.name)
    return cols


def _flatten(schema, log_time_s: float, msg: dict) -> dict:
    row = {"log_time_s": log_time_s}
    for f in schema.all_fields:
        v = msg.get(f.name)
        if f.kind == "vec":
            for i in range(f.length):
                row[f"{f.name}_{i}"] = None if v is None else v[i]
        elif f.kind == "fmap":
            for k, x in (v or {}).items():
                row[f"{f.name}.{k}"] = x
        else:
            row[f.name] = v
    return row


def key_file_stem(key: str) -> str:
    return key.replace("/", "_")


def export_csv(path_or_paths, out_dir, parquet: bool | None = None) -> list[Path]:
    """One CSV per key (``robovie_imu_raw.csv``), one column per field: ``log_time_s``
    first, vec fields as ``name_0..name_{n-1}``, fmap fields as ``name.<entry>``
    (empty when absent). With ``parquet`` (default: if pyarrow is installed) also a
    ``.parquet`` per key. Invalid payloads are not exported."""
    import csv

    from robovie import bus
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    per_key: dict[str, list] = {}
    for key, t_ns, msg in iter_decoded(path_or_paths):
        per_key.setdefault(key, []).append((t_ns / 1e9, msg))
    if parquet is None:
        try:
            import pyarrow  # noqa: F401
            parquet = True
        except ImportError:
            parquet = False
    written = []
    for key in sorted(per_key):
        schema = bus.schema_for(key)
        rows = [_flatten(schema, t, m) for t, m in per_key[key]]
        cols = _columns(schema, [m for _, m in per_key[key]])
        p = out_dir / f"{key_file_stem(key)}.csv"
        with open(p, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=cols, restval="")
            w.writeheader()
            w.writerows(rows)
        written.append(p)
        if parquet:
            import pyarrow as pa
            import pyarrow.parquet as pq
            table = pa.table({c: [r.get(c) for r in rows] for c in cols})
            pp = p.with_suffix(".parquet")
            pq.write_table(table, pp)
            written.append(pp)
    return written
