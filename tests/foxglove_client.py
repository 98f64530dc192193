"""A minimal Foxglove WebSocket protocol client for the tests (``websockets``), written
from the protocol's specification, independent of the SDK the server is built on.

Speaks ``foxglove.sdk.v1`` or ``foxglove.websocket.v1`` (whichever the server picks):
advertise / subscribe / binary message data (opcode 1: subscription id u32, log time u64,
payload), parameters (get/set/subscribe), status, and service calls (client opcode 2,
server opcode 3, ``serviceCallFailure``)."""
from __future__ import annotations

import collections
import json
import struct
import threading
import time

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class FoxgloveClient:
    def __init__(self, url: str, keep_payloads: int = 200):
        from websockets.sync.client import connect
        self.ws = connect(url, subprotocols=SUBPROTOCOLS, max_size=None, open_timeout=10)
        self.subprotocol = self.ws.subprotocol
        self.lock = threading.Lock()
        self.channels: dict[int, dict] = {}          # channel id → advertised channel
        self.services: dict[str, dict] = {}          # name → advertised service
        self.server_info: dict | None = None
        self.subs: dict[int, int] = {}               # subscription id → channel id
        self.received: collections.Counter = collections.Counter()   # topic → messages
        self.payloads: dict[str, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=keep_payloads))
        self.json_ops: list[dict] = []               # every JSON message but advertise
        self.service_replies: dict[int, tuple[str, object]] = {}     # call id → (ok|error, body)
        self._next_sub = 1
        self._next_call = 1
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # -- receiving -----------------------------------------------------------------------
    def _run(self):
        while not self._stop:
            try:
                m = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:
                return
            now = time.time()
            if isinstance(m, str):
                self._on_json(json.loads(m))
            else:
                self._on_binary(m, now)

    def _on_json(self, msg: dict):
        with self.lock:
            op = msg.get("op")
            if op == "serverInfo":
                self.server_info = msg
            elif op == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
            elif op == "unadvertise":
                for cid in msg["channelIds"]:
                    self.channels.pop(cid, None)
            elif op == "advertiseServices":
                for s in msg["services"]:
                    self.services[s["name"]] = s
            elif op == "serviceCallFailure":
                self.service_replies[msg["callId"]] = ("error", msg.get("message", ""))
                self.json_ops.append(msg)
            else:
                self.json_ops.append(msg)

    def _on_binary(self, data: bytes, now: float):
        op = data[0]
        if op == 1:
            sub_id, log_time_ns = struct.unpack_from("<IQ", data, 1)
            payload = data[13:]
            with self.lock:
                cid = self.subs.get(sub_id)
                ch = self.channels.get(cid)
                if ch is None:
                    return
                topic = ch["topic"]
                self.received[topic] += 1
                self.payloads[topic].append((now, log_time_ns, payload))
        elif op == 3:
            service_id, call_id, enc_len = struct.unpack_from("<III", data, 1)
            enc = data[13:13 + enc_len].decode()
            body = data[13 + enc_len:]
            with self.lock:
                self.service_replies[call_id] = ("ok", json.loads(body) if enc == "json" else body)

    # -- sending -------------------------------------------------------------------------
    def send_json(self, obj: dict):
        self.ws.send(json.dumps(obj))

    def topics(self) -> dict[str, dict]:
        with self.lock:
            return {ch["topic"]: ch for ch in self.channels.values()}

    def subscribe(self, topics) -> None:
        by_topic = self.topics()
        subs = []
        with self.lock:
            for t in topics:
                sid = self._next_sub
                self._next_sub += 1
                self.subs[sid] = by_topic[t]["id"]
                subs.append({"id": sid, "channelId": by_topic[t]["id"]})
        self.send_json({"op": "subscribe", "subscriptions": subs})

    def ensure_subscribed(self, topics) -> None:
        with self.lock:
            have = {self.channels[cid]["topic"] for cid in self.subs.values() if cid in self.channels}
        missing = [t for t in topics if t not in have]
        if missing:
            self.subscribe(missing)

    def json_messages(self, topic: str) -> list[dict]:
        with self.lock:
            return [json.loads(p) for _now, _lt, p in self.payloads[topic]]

    def ops(self, op: str) -> list[dict]:
        with self.lock:
            return [m for m in self.json_ops if m.get("op") == op]

    def call_service(self, name: str, request: dict) -> int:
        with self.lock:
            svc = self.services[name]
            call_id = self._next_call
            self._next_call += 1
        enc = b"json"
        self.ws.send(struct.pack("<BIII", 2, svc["id"], call_id, len(enc)) + enc + json.dumps(request).encode())
        return call_id

    def close(self):
        self._stop = True
        try:
            self.ws.close()
        except Exception:
            pass
        self._thread.join(timeout=2)
