"""Issue 20 acceptance: `robovie up --foxglove` serves the live bus over the Foxglove
WebSocket protocol. A protocol client of the test's own (tests/foxglove_client.py, on
``websockets``, not the SDK the server uses) sees every pipeline key advertised with the
recorder's schema, receives the streams at their bus rates, sets a gain and sees the
corrector's status change, is refused an out-of-range one, and a client that stops reading
loses only its own samples (counted in robovie/@status/foxglove)."""
from __future__ import annotations

import base64
import json
import os
import socket
import statistics
import sys
import time

import pytest

from conftest import private_bus, wait_for
from foxglove_client import FoxgloveClient
from robovie import bus

pytestmark = pytest.mark.integration
STAGES = ("usb-bridge", "fusion", "slope-estimator", "corrector")
PIPELINE_KEYS = (bus.IMU_RAW, bus.ORIENT, bus.SLOPE, bus.OFFSETS, bus.SIM_TRUTH)


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fox")
    port = _free_tcp_port()
    with private_bus(tmp) as (procs, probe):
        up = procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--foxglove", "--foxglove-port", str(port),
                                "--sim-socket", str(tmp / "sim.sock"), "--without", "recorder",
                                "--status-every", "0"])   # no recorder: its CPU is the stages' on 2 shared cores
        wait_for(lambda: all(probe.status(s, 0.5) for s in (*STAGES, "foxglove")), 60, 0.2,
                 "every service's and the live view's status")
        client = FoxgloveClient(f"ws://127.0.0.1:{port}", keep_payloads=5000)
        try:
            wait_for(lambda: all(k in client.topics() for k in PIPELINE_KEYS), 30, 0.1, "every pipeline key advertised")
            yield procs, probe, up, client, port
        finally:
            client.close()


def test_every_pipeline_key_is_advertised_with_the_recorders_json_schema(live):
    _procs, _probe, up, c, _port = live
    assert c.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    topics = wait_for(lambda: (t := c.topics()) and all(k in t for k in PIPELINE_KEYS) and t, 30, 0.1,
                      "every pipeline key advertised")
    for key in PIPELINE_KEYS:
        ch, schema = topics[key], bus.schema_for(key)
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert ch["schemaName"] == schema.name
        assert json.loads(ch["schema"]) == schema.json_schema()
    # the 3D scene on Foxglove's well-known schemas
    assert topics["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert topics["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    assert topics["/tf"]["encoding"] == "protobuf" and base64.b64decode(topics["/scene"]["schema"])
    assert {"corrector/on", "corrector/off", "corrector/set", "slope-estimator/reset"} <= set(c.services)
    assert up.poll() is None


def test_a_key_that_appears_later_gets_its_channel_with_its_schema(live):
    _procs, probe, _up, c, _port = live
    key = bus.event_key("late-probe")
    assert key not in c.topics()
    put = probe.publisher(key)
    deadline = time.monotonic() + 20
    while key not in c.topics() and time.monotonic() < deadline:
        put(bus.encode(key, dict(seq=0, t=time.time(), kind="test", detail="a key nobody published before")))
        time.sleep(0.2)
    ch = c.topics()[key]
    assert ch["schemaName"] == bus.EVENT_SCHEMA.name and json.loads(ch["schema"]) == bus.EVENT_SCHEMA.json_schema()
    c.ensure_subscribed([key])
    seq = 1
    while not c.json_messages(key) and time.monotonic() < deadline + 10:
        put(bus.encode(key, dict(seq=seq, t=time.time(), kind="test", detail=f"sample {seq}")))
        seq += 1
        time.sleep(0.2)
    msg = c.json_messages(key)[0]
    assert msg["detail"] == f"sample {msg['seq']}" and msg["kind"] == "test" and msg["v"] == bus.EVENT_SCHEMA.version


def _window(c: FoxgloveClient, topic: str, t0: float, t1: float) -> list[dict]:
    with c.lock:
        items = [(now, p) for now, _lt, p in c.payloads[topic] if t0 <= now < t1]
    return [json.loads(p) for _now, p in items]


def test_streams_arrive_complete_at_their_stages_pace(live):
    _procs, probe, _up, c, _port = live
    keys = ((bus.IMU_RAW, 200.0), (bus.ORIENT, 200.0), (bus.OFFSETS, 50.0))
    c.ensure_subscribed([k for k, _ in keys])
    for k, _ in keys:
        probe.listen(k)                  # the bus itself, seen by a Zenoh peer of the test
    wait_for(lambda: all(c.received[k] > 50 for k, _ in keys), 20, 0.1, "the subscribed streams flowing")
    for k, _ in keys:
        probe.drain(k)
    t0 = time.time()
    time.sleep(8.0)
    t1 = time.time()
    time.sleep(1.0)                      # what was on the bus by t1 has reached the client too
    for key, nominal in keys:
        on_bus = [m for m in probe.drain(key) if m["_recv"] < t1]
        got = _window(c, key, t0 - 2.0, t1 + 1.0)
        # the live view carried what the bus carried (the machine's own hiccups aside)
        missing = {m["seq"] for m in on_bus} - {m["seq"] for m in got}
        assert len(missing) <= 0.03 * len(on_bus), (key, len(missing), len(on_bus))
        # at the stage's pace, as received: on the publisher's clock (``t``) between consecutive
        # samples the typical interval is the stage's period (the pacing, which machine stalls
        # do not move). How many the stage published in the window is the machine's (on a
        # saturated 2-core VM the whole pipeline ran at 45-160 Hz with or without the live
        # view): bench/liveview_overhead.py measures rates; here the client got what the bus had
        win = sorted(_window(c, key, t0, t1), key=lambda m: m["seq"])
        dt_ms = [1e3 * (b["t"] - a["t"]) for a, b in zip(win, win[1:]) if b["seq"] == a["seq"] + 1]
        period_ms, rate = statistics.median(dt_ms), len(win) / (t1 - t0)
        print(f"\n[{key}] {rate:.1f} Hz at the client, {len(on_bus) / (t1 - t0):.1f} Hz on the bus; "
              f"interval p50 {period_ms:.2f} ms (nominal {1e3 / nominal:.2f})")
        assert 0.8 * 1e3 / nominal <= period_ms <= 1.25 * 1e3 / nominal, (key, period_ms)
        assert rate <= 1.2 * nominal, (key, rate, len(on_bus) / (t1 - t0))     # nothing twice
        seqs = [m["seq"] for m in got]
        assert seqs == sorted(seqs)


def test_a_gain_set_over_the_protocol_changes_the_corrector_and_a_bad_one_is_refused(live):
    _procs, probe, _up, c, _port = live
    before = probe.status("corrector")["extra"]["params"]["c"]
    new = 0.07 if before != 0.07 else 0.08
    c.send_json({"op": "subscribeParameterUpdates", "parameterNames": ["corrector.c", "corrector.enabled"]})
    c.send_json({"op": "getParameters", "parameterNames": ["corrector.c"], "id": "get-1"})
    got = wait_for(lambda: [m for m in c.ops("parameterValues") if m.get("id") == "get-1"], 10, 0.05, "getParameters")
    assert got[0]["parameters"] == [{"name": "corrector.c", "type": "float64", "value": before}]

    c.send_json({"op": "setParameters", "parameters": [{"name": "corrector.c", "value": new}], "id": "set-1"})
    wait_for(lambda: probe.status("corrector")["extra"]["params"]["c"] == new, 10, 0.1, "the corrector's gain changed")
    wait_for(lambda: any(p == {"name": "corrector.c", "type": "float64", "value": new}
                         for m in c.ops("parameterValues") for p in m["parameters"]), 10, 0.05,
             "the new value published to the client")

    n_status = len(c.ops("status"))
    c.send_json({"op": "setParameters", "parameters": [{"name": "corrector.c", "value": 5.0}], "id": "set-2"})
    err = wait_for(lambda: c.ops("status")[n_status:], 10, 0.05, "an error status")
    assert err[0]["level"] == 2 and "outside" in err[0]["message"] and "c" in err[0]["message"]
    time.sleep(1.0)
    assert probe.status("corrector")["extra"]["params"]["c"] == new     # nothing changed

    # the same through the protocol's services: refused, then corrections off and on
    call = c.call_service("corrector/set", {"c": -1.0})
    rep = wait_for(lambda: c.service_replies.get(call), 10, 0.05, "the service's answer")
    assert rep[0] == "error" and "outside" in rep[1]
    call = c.call_service("corrector/off", {})
    assert wait_for(lambda: c.service_replies.get(call), 10, 0.05, "off")[1]["enabled"] is False
    wait_for(lambda: probe.status("corrector")["extra"]["enabled"] is False, 10, 0.1, "corrections off")
    c.send_json({"op": "setParameters", "parameters": [{"name": "corrector.enabled", "value": True}], "id": "set-3"})
    wait_for(lambda: probe.status("corrector")["extra"]["enabled"] is True, 10, 0.1, "corrections back on")
    call = c.call_service("slope-estimator/reset", {})
    assert wait_for(lambda: c.service_replies.get(call), 10, 0.05, "reset")[0] == "ok"
    st = probe.status("foxglove")["extra"]["commands"]
    assert st["refused"] >= 2 and st["ok"] >= 4


def _stalled_client(port: int, topic_ids: list[int]) -> socket.socket:
    """A client that does the WebSocket handshake, subscribes, and never reads again."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: foxglove.sdk.v1, foxglove.websocket.v1\r\n\r\n").encode())
    buf = b""
    while b"\r\n\r\n" not in buf:
        buf += s.recv(1)
    assert b" 101 " in buf.split(b"\r\n")[0], buf
    body = json.dumps({"op": "subscribe", "subscriptions": [{"id": i + 1, "channelId": cid}
                                                            for i, cid in enumerate(topic_ids)]}).encode()
    mask = os.urandom(4)
    header = bytes([0x81, 0x80 | 126]) + len(body).to_bytes(2, "big") if len(body) > 125 \
        else bytes([0x81, 0x80 | len(body)])
    s.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))
    return s


def test_a_client_that_stops_reading_loses_only_its_own_samples(live):
    _procs, probe, _up, c, port = live
    c.ensure_subscribed([bus.IMU_RAW])
    wait_for(lambda: c.received[bus.IMU_RAW] > 50, 20, 0.1, "imu/raw flowing")
    probe.listen(bus.IMU_RAW)
    probe.drain(bus.IMU_RAW)
    ids = [ch["id"] for t, ch in c.topics().items() if t.startswith("robovie/") or t in ("/tf", "/scene")]
    stalled = _stalled_client(port, ids)
    try:
        t0 = time.time()
        events = wait_for(lambda: probe.status("foxglove")["extra"]["slow_client_drop_events"], 90, 0.5,
                          "the live view reporting the stalled client's losses")
        t1 = time.time()
        local = stalled.getsockname()
        assert f"{local[0]}:{local[1]}" in events and len(events) == 1     # that client, and only it
        time.sleep(1.0)
        # meanwhile the reading client got every imu/raw sample the bus carried
        on_bus = [m for m in probe.drain(bus.IMU_RAW) if t0 <= m["_recv"] < t1]
        got = {m["seq"] for m in _window(c, bus.IMU_RAW, t0 - 2.0, t1 + 1.0)}
        missing = {m["seq"] for m in on_bus} - got
        assert on_bus and len(missing) <= 0.03 * len(on_bus), (len(missing), len(on_bus))
        assert probe.status("foxglove")["counters"]["dropped"] == 0    # the tool's own loop kept up
    finally:
        stalled.close()


def test_secure_live_view_is_a_client_with_its_own_identity_that_may_set_gains_not_arm_the_bridge(
        procs, port_base, tmp_path, monkeypatch):
    from robovie.bus import security
    from robovie.bus.session import tool_session
    from robovie.bus.tools import query_json
    sdir = tmp_path / "secrets"
    security.init_secrets(sdir)
    monkeypatch.setenv("ROBOVIE_ZENOH_SECURE", "1")
    monkeypatch.setenv("ROBOVIE_SECRETS_DIR", str(sdir))
    monkeypatch.delenv("ROBOVIE_ZENOH_CREDENTIALS", raising=False)
    port = _free_tcp_port()
    up = procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--secure", "--secrets-dir", str(sdir),
                            "--foxglove", "--foxglove-port", str(port), "--sim-socket", str(tmp_path / "sim.sock"),
                            "--without", "recorder", "--status-every", "0"])

    def status(session, name):
        r = query_json(session, bus.status_key(name), timeout_s=1.0)
        return r[0] if r else None

    observer = wait_for(lambda: _try_session(tool_session, "tools"), 30, 0.3, "the router")
    as_fox = tool_session(identity="foxglove")
    c = None
    try:
        wait_for(lambda: all(status(observer, s) for s in ("corrector", "slope-estimator", "usb-bridge", "foxglove")),
                 60, 0.3, "the pipeline and the live view through the router")
        slot = status(observer, "foxglove")["config"]["zenoh"]["slots"]["foxglove"]
        assert not _port_open(port_base + slot)          # a client of the router, no peer slot
        c = FoxgloveClient(f"ws://127.0.0.1:{port}")
        wait_for(lambda: bus.ORIENT in c.topics(), 30, 0.1, "orient advertised")
        before = status(observer, "corrector")["extra"]["params"]["c"]
        new = 0.09 if before != 0.09 else 0.08
        c.send_json({"op": "setParameters", "parameters": [{"name": "corrector.c", "value": new}], "id": "s"})
        wait_for(lambda: status(observer, "corrector")["extra"]["params"]["c"] == new, 15, 0.2,
                 "the gain set through the router under the live view's identity")
        # the access control, not the tool, decides: as `foxglove`, the corrector answers and
        # the bridge's arm command never arrives
        assert query_json(as_fox, bus.cmd_key("corrector", "on"), {}, timeout_s=2.0)[0]["ok"] is True
        assert query_json(as_fox, bus.cmd_key("usb-bridge", "arm"), {}, timeout_s=2.0) == []
        assert query_json(observer, bus.cmd_key("usb-bridge", "arm"), {}, timeout_s=2.0)[0]["ok"] is True  # the control
        assert up.poll() is None
    finally:
        if c is not None:
            c.close()
        as_fox.close()
        observer.close()


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _try_session(factory, identity):
    try:
        return factory(identity=identity)
    except Exception:
        return None
