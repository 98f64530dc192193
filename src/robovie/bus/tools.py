"""Helpers for CLI tools and tests on the bus: JSON queries (status, commands), a
subscriber into a queue, the live services, a bare publisher of raw bytes."""
from __future__ import annotations

import json
import queue
import time
from typing import Any

import zenoh

from robovie import bus


def query_json(session: zenoh.Session, selector: str, payload: dict | None = None,
               timeout_s: float = 2.0) -> list[dict]:
    """All JSON replies to a query (status, commands), each with its ``_key``."""
    kw = {"timeout": timeout_s}
    if payload is not None:
        kw["payload"] = json.dumps(payload)
    out = []
    kw["target"] = zenoh.QueryTarget.ALL  # every service answers, not the nearest one
    for rep in session.get(selector, **kw):
        if rep.ok is not None:
            try:
                d = json.loads(rep.ok.payload.to_bytes())
            except ValueError:
                continue
            d["_key"] = str(rep.ok.key_expr)
            out.append(d)
    return out


def subscribe_queue(session: zenoh.Session, pattern: str) -> tuple[Any, queue.Queue]:
    """Subscriber handing (key, payload, zenoh_time_s, recv_time) to a queue (for tools)."""
    q: queue.Queue = queue.Queue()

    def on_sample(sample):
        q.put_nowait((str(sample.key_expr), sample.payload.to_bytes(), sample.timestamp,
                      time.time()))

    return session.declare_subscriber(pattern, on_sample), q


def alive_services(session: zenoh.Session, timeout_s: float = 1.0) -> list[str]:
    names = []
    for rep in session.liveliness().get(f"{bus.ALIVE_PREFIX}/*", timeout=timeout_s):
        if rep.ok is not None:
            names.append(str(rep.ok.key_expr).rsplit("/", 1)[-1])
    return sorted(names)


def raw_publisher(session: zenoh.Session, key: str, block: bool = False):
    """A bare publisher for tools and tests that must put arbitrary bytes (fuzzing,
    replay): ``put(payload)`` with the bus encoding and a Zenoh timestamp."""
    cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    pub = session.declare_publisher(key, encoding=zenoh.Encoding(bus.ENCODING),
                                    congestion_control=cc)

    def put(payload: bytes) -> None:
        pub.put(payload, timestamp=session.new_timestamp())

    return put

