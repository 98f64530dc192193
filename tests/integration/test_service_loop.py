"""The service loop on a real Zenoh session, in-process: the queue bound drops and counts,
queued samples reach the handler in order, and status and commands are answered while
samples stream without a pause (queries are served every poll_s, not after each sample)."""
import json
import threading
import time

import pytest
import zenoh

from robovie.bus.service import Service
from robovie.bus.session import free_port_base

IN = "robovie/test/in"


@pytest.fixture
def svc(monkeypatch):
    monkeypatch.setenv("ROBOVIE_ZENOH_PORT_BASE", str(free_port_base()))
    s = Service("looptest", None, "loop test")
    s.configure(["--set", "runtime.queue_max=5", "--log-level", "warning"])
    yield s
    if s.session is not None:
        s.session.close()


def _until(cond, bound_s=10.0):
    end = time.monotonic() + bound_s
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


def test_queue_bound_drops_and_counts_then_the_loop_delivers_the_rest_in_order(svc):
    got = []
    svc.subscribe(IN, lambda payload, meta: got.append((payload, meta.key)), raw=True)
    pub = svc.session.declare_publisher(IN)
    for i in range(20):          # the loop is not running: the queue fills to queue_max
        pub.put(bytes([i]))
    assert _until(lambda: svc.counters["dropped"] + svc._queue.qsize() == 20)
    assert svc._queue.qsize() == 5
    assert svc.drop_reasons["queue_full"] == 15 and svc.counters["dropped"] == 15
    svc.every(0.05, lambda now: svc.stop() if len(got) >= 5 else None)
    svc.run()                    # (signal handlers: the main thread's)
    assert got == [(bytes([i]), IN) for i in range(5)]
    assert svc.counters["received"] == 5


def test_status_and_commands_answered_while_samples_stream(svc):
    got = []
    svc.cfg["runtime"]["queue_max"] = 10**6
    svc.subscribe(IN, lambda payload, meta: got.append(payload), raw=True)
    svc.command("echo", lambda req: {"echo": req.get("x")})
    pub = svc.session.declare_publisher(IN)
    streaming = threading.Event()
    streaming.set()

    def stream():
        while streaming.is_set():
            pub.put(b"x")

    out = {}

    def ask():                   # a client beside the running loop
        try:
            assert _until(lambda: len(got) > 100)
            out["cmd"] = [json.loads(r.ok.payload.to_bytes()) for r in svc.session.get(
                "robovie/@cmd/looptest/echo", payload=json.dumps({"x": 7}), timeout=10.0) if r.ok is not None]
            out["status"] = [json.loads(r.ok.payload.to_bytes()) for r in svc.session.get(
                "robovie/@status/looptest", timeout=10.0) if r.ok is not None]
        finally:
            streaming.clear()
            svc.stop()

    feeder = threading.Thread(target=stream)
    asker = threading.Thread(target=ask)
    feeder.start()
    asker.start()
    svc.every(30.0, svc.stop)    # never hang the suite
    svc.run()
    feeder.join(10)
    asker.join(10)
    assert out["cmd"] == [{"ok": True, "echo": 7}]
    st = out["status"]
    assert len(st) == 1 and st[0]["counters"]["received"] > 100
    assert st[0]["inputs"][IN]["received"] > 100
