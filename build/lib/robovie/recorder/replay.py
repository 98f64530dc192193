"""Replay core: which recorded messages to publish, and when (no Zenoh, no sleeping).

:class:`Player` yields ``(key, msgpack_bytes, due_s)`` from the recording's exact-bytes
channels (``<key>/@msgpack``; invalid payloads are never replayed). ``due_s`` is when the
message is due, in seconds after playback start: the recorded receive-time offsets
(``log_time``) divided by ``rate``. With ``max_speed`` every message is due at 0 (the
service publishes with Zenoh congestion control BLOCK, so it goes as fast as the
subscribers keep up and drops nothing). :func:`run` is the small driver that sleeps.
"""
from __future__ import annotations

import math
import re
import time
from typing import Callable, Iterable, Iterator

from . import layout as L
from .reader import ReadReport, iter_messages, recording_files


def _chunks(expr: str) -> list[str]:
    if not isinstance(expr, str) or not expr or expr.startswith("/") or expr.endswith("/"):
        raise ValueError(f"bad key expression {expr!r}")
    parts = expr.split("/")
    if any(p == "" for p in parts):
        raise ValueError(f"bad key expression {expr!r} (empty chunk)")
    for p in parts:
        if "**" in p and p != "**":
            raise ValueError(f"bad key expression {expr!r}: '**' must be a whole chunk")
    return parts


def _chunk_match(pat: str, chunk: str) -> bool:
    if chunk.startswith("@"):           # verbatim chunks match only themselves
        return pat == chunk
    if pat == "*":
        return True
    if "*" not in pat:
        return pat == chunk
    # a chunk with '*' inside ("imu*"): '*' matches any run of characters
    rx = ".*".join(re.escape(p) for p in pat.split("*"))
    return re.fullmatch(rx, chunk) is not None


def key_matches(expr: str, key: str) -> bool:
    """Zenoh-style key expression match: ``*`` = exactly one chunk, ``**`` = zero or
    more chunks, ``@...`` chunks only verbatim."""
    pats, ks = _chunks(expr), key.split("/")

    def m(i: int, j: int) -> bool:
        if i == len(pats):
            return j == len(ks)
        if pats[i] == "**":
            if m(i + 1, j):
                return True
            return j < len(ks) and not ks[j].startswith("@") and m(i, j + 1)
        return j < len(ks) and _chunk_match(pats[i], ks[j]) and m(i + 1, j + 1)

    return m(0, 0)


class KeyFilter:
    def __init__(self, patterns: Iterable[str] | None):
        self.patterns = None if patterns is None else list(patterns)
        if self.patterns is not None:
            if isinstance(patterns, str):
                raise TypeError("keys must be a list of key expressions, not a str")
            for p in self.patterns:
                _chunks(p)  # validate now
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        if self.patterns is None:
            return True
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = any(key_matches(p, key) for p in self.patterns)
        return hit


class Player:
    """Iterate a recording's messages with their due times.

    :param path_or_paths: a file, a list of files, or a split set's base name.
    :param rate: playback speed (2.0 = twice as fast). Ignored with ``max_speed``.
    :param max_speed: every message due immediately (publish with BLOCK congestion control).
    :param loop: start again after the last message, forever; the next pass starts one
        mean message interval after the last message, so the cadence continues.
    :param keys: key expressions to replay (``*``, ``**``); None = all.
    :param start_s, end_s: window in seconds from the recording's first message
        (``start_s`` inclusive, ``end_s`` exclusive); due times count from ``start_s``.
    """

    def __init__(self, path_or_paths, rate: float = 1.0, max_speed: bool = False,
                 loop: bool = False, keys: Iterable[str] | None = None,
                 start_s: float | None = None, end_s: float | None = None):
        if not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
            raise ValueError(f"rate must be a finite number > 0, got {rate!r}")
        for name, v in (("start_s", start_s), ("end_s", end_s)):
            if v is not None and (not math.isfinite(v) or v < 0):
                raise ValueError(f"{name} must be ≥ 0, got {v!r}")
        if start_s is not None and end_s is not None and end_s <= start_s:
            raise ValueError(f"end_s ({end_s}) must be after start_s ({start_s})")
        self.files = recording_files(path_or_paths)   # fails now if missing
        self.rate = float(rate)
        self.max_speed = bool(max_speed)
        self.loop = bool(loop)
        self.key_filter = KeyFilter(keys)
        self.start_s = start_s
        self.end_s = end_s
        self.report = ReadReport()
        self.passes = 0

    def _one_pass(self) -> Iterator[tuple[str, bytes, int]]:
        """(key, bytes, log offset from the recording's first message, ns)."""
        self.report = ReadReport()
        t0 = None
        lo = None if self.start_s is None else int(round(self.start_s * 1e9))
        hi = None if self.end_s is None else int(round(self.end_s * 1e9))
        for m in iter_messages(self.files, (L.ROLE_RAW,), self.report):
            if t0 is None:
                t0 = m.log_time_ns
            off = m.log_time_ns - t0
            if lo is not None and off < lo:
                continue
            if hi is not None and off >= hi:
                break
            if self.key_filter(m.key):
                yield m.key, m.data, off

    def __iter__(self) -> Iterator[tuple[str, bytes, float]]:
        base_ns = None if self.start_s is None else int(round(self.start_s * 1e9))
        shift_ns = 0  # accumulated duration of earlier passes (loop)
        while True:
            first = last = None
            n = 0
            for key, data, off in self._one_pass():
                if base_ns is None:
                    base_ns = off
                if first is None:
                    first = off
                last = off
                n += 1
                due = 0.0 if self.max_speed else (shift_ns + off - base_ns) / 1e9 / self.rate
                yield key, data, due
            self.passes += 1
            if not self.loop or n == 0:
                return
            period = (last - first) + ((last - first) // (n - 1) if n > 1 else 10**9)
            shift_ns += period

    @property
    def cut_short(self) -> bool:
        return self.report.cut_short


def prefetch(items: Iterable, depth: int = 20000) -> Iterator:
    """Iterate ``items`` from a background thread, up to ``depth`` ahead of the consumer.

    Reading a recording decompresses and parses a whole MCAP chunk at a time (tens to
    hundreds of ms for a 256 KiB chunk on a busy machine); without read-ahead that stall
    would delay every message due meanwhile. An exception in the reader is re-raised in
    the consumer; stopping early (``close()``/garbage collection) stops the reader."""
    import queue
    import threading

    if depth < 1:
        raise ValueError(f"depth must be ≥ 1, got {depth!r}")
    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def reader() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put((done, None))
        except BaseException as e:  # handed to the consumer
            q.put((done, e))

    t = threading.Thread(target=reader, name="replay-prefetch", daemon=True)
    t.start()
    try:
        while True:
            item = q.get()
            if isinstance(item, tuple) and len(item) == 2 and item[0] is done:
                if item[1] is not None:
                    raise item[1]
                return
            yield item
    finally:
        stop.set()


def run(player: Iterable[tuple[str, bytes, float]], publish: Callable[[str, bytes], None],
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        should_stop: Callable[[], bool] = lambda: False) -> int:
    """Publish each message when it is due; returns how many were published. A late
    message (the publisher fell behind) goes out at once, never dropped. The clock starts
    when the first message is available (reading up to a ``start_s`` window takes time),
    not when ``run`` is called."""
    start = None
    n = 0
    for key, data, due in player:
        if should_stop():
            break
        if start is None:
            start = clock() - due
        wait = start + due - clock()
        if wait > 0:
            sleep(wait)
        publish(key, data)
        n += 1
    return n
