"""`robovie foxglove`: the live bus over the Foxglove WebSocket protocol (``foxglove-sdk``).

A bus tool with a service's shape (:class:`robovie.bus.service.Service` named
``foxglove``: liveliness, ``robovie/@status/foxglove``, one loop):

* every ``robovie/**`` key becomes a channel when its first sample arrives, with the
  recorder's JSON channel (topic = the key, schema name and JSON Schema of the bus
  contract, :func:`robovie.recorder.layout.json_channel_spec`), message = the decoded
  sample as JSON, log time = its source time ``t``;
* ``/tf`` (``foxglove.FrameTransforms``) and ``/scene`` (``foxglove.SceneUpdate``) at
  ``scene.rate_hz``: torso (estimated, and true in the sim), ground tilt, the robot as
  boxes (:mod:`robovie.liveview.scene`); ``/corrector/state`` (JSON) from the corrector's
  status;
* parameters and services onto the corrector's and slope estimator's queryables
  (:mod:`robovie.liveview.control`).

A sample is decoded only when a client watches its channel, and the scene is built only
when a client watches ``/tf`` or ``/scene`` (from the latest samples, decoded at the
scene's rate; the walk's phase for the drawn pose therefore comes from the status variable
sampled at that rate, to within a scene period): with nobody connected the tool only
receives (on the loaded 2-core VM, 3–15 % of one core; with a client on every channel
10–30 %, bench/liveview_overhead.py).

Nothing blocks where it must not: the Zenoh subscriber only queues (the Service), the
protocol's callbacks only read caches and queue requests, the loop sends the commands as
asynchronous queries and serves their replies. The SDK keeps a bounded outbox per client
(``foxglove.backlog_messages``) and drops *that client's* oldest data when it is full, so a
slow client slows nothing else; the SDK reports each such episode (not each message) in its
log, and this tool counts the episodes per client in its status (``slow_client_drop_events``).
"""
from __future__ import annotations

import collections
import json
import logging
import queue
import re
import threading
import time
from concurrent.futures import Future
from pathlib import Path

from robovie import bus
from robovie.bus.service import Service
from robovie.config import ConfigError, load_toml, require
from robovie.liveview import TOOL_NAME, control, scene
from robovie.recorder import layout as L

DEFAULTS = Path(__file__).with_name("defaults.toml")
TF_TOPIC = "/tf"
SCENE_TOPIC = "/scene"
CORRECTOR_STATE_TOPIC = "/corrector/state"
_SLOW_RE = re.compile(r"outbox for client (\S+) full")
_SDK_SLOW_LOGGER = "foxglove.websocket.connected_client.send_lossy"
SCENE_INPUTS = (bus.IMU_RAW, bus.ORIENT, bus.SLOPE, bus.OFFSETS, bus.SIM_TRUTH)


class Refused(Exception):
    """A command the stage refused (the SDK sends its text as the service call's failure)."""


def defaults() -> dict:
    return load_toml(DEFAULTS)


def validate(cfg: dict) -> None:
    f, s, c = cfg["foxglove"], cfg["scene"], cfg["control"]
    require(cfg, "foxglove.port", 0 <= f["port"] <= 65535, "a TCP port (0: any free one)")
    require(cfg, "foxglove.backlog_messages", f["backlog_messages"] >= 1, "must be ≥ 1")
    require(cfg, "foxglove.nice", 0 <= f["nice"] <= 19, "a niceness increment in [0, 19]")
    require(cfg, "scene.rate_hz", 0 < s["rate_hz"] <= 100, "must be in (0, 100]")
    require(cfg, "control.status_poll_s", c["status_poll_s"] > 0, "must be > 0")
    require(cfg, "control.command_timeout_s", c["command_timeout_s"] > 0, "must be > 0")


# -- dicts in Foxglove's field names → the SDK's message objects -----------------------

def to_sdk(kind: str, d: dict):
    """A :mod:`robovie.liveview.scene` dict as the SDK's ``foxglove.messages.<kind>``."""
    from foxglove import messages as m
    nested = {"timestamp": m.Timestamp, "translation": m.Vector3, "rotation": m.Quaternion,
              "position": m.Vector3, "orientation": m.Quaternion, "size": m.Vector3, "color": m.Color,
              "pose": m.Pose}
    lists = {"transforms": m.FrameTransform, "entities": m.SceneEntity, "cubes": m.CubePrimitive,
             "arrows": m.ArrowPrimitive}

    def build(cls, obj):
        kw = {}
        for k, v in obj.items():
            if k in lists:
                kw[k] = [build(lists[k], x) for x in v]
            elif k in nested:
                kw[k] = nested[k](**v) if k == "timestamp" else build(nested[k], v)
            else:
                kw[k] = v
        return cls(**kw)

    return build(getattr(m, kind), d)


class _SlowClientCounter(logging.Handler):
    """Counts the SDK's "outbox for client ADDR full" reports (one per episode, throttled
    by the SDK) per client address. Runs in the SDK's thread: a dict increment only."""

    def __init__(self):
        super().__init__(logging.INFO)
        self.events: collections.Counter = collections.Counter()

    def emit(self, record):
        m = _SLOW_RE.search(record.getMessage())
        if m:
            self.events[m.group(1)] += 1


class LiveView:
    """The tool's state and loop work; ``svc`` runs it (subscriptions, ticks, status)."""

    def __init__(self, svc: Service, cfg: dict, model=None, walk=None):
        from robovie.robot_model import load_robot_model
        from robovie.stages.config import service_config
        from robovie.stages.corrector import LIVE_PARAMS
        from robovie.stages.pose import PoseTracker
        from robovie.walk import load_walk
        self.svc, self.cfg = svc, cfg
        self.live_params = LIVE_PARAMS
        ccfg = service_config("corrector", [])
        self.model = model or load_robot_model()
        self.walk = walk or load_walk(cfg["scene"]["walk"] or ccfg["walk"]["name"], model=self.model)
        self.pose = PoseTracker(self.walk, ccfg["stage"]["pose_max_age_s"])
        self.style = scene.SceneStyle.from_config(cfg["scene"])
        self.channels: dict = {}
        self.forwarded: collections.Counter = collections.Counter()
        self.latest: dict[str, tuple[float, bytes]] = {}    # scene input key → (recv time, payload)
        self.params: dict = {}                              # parameter name → value in force
        self.corrector_status: dict | None = None
        self.control_q: queue.Queue = queue.Queue()         # replies and requests for the loop
        self.commands = collections.Counter(sent=0, ok=0, refused=0, no_reply=0)
        self.subscriptions: collections.Counter = collections.Counter()   # client id → channels
        self.subscribed: collections.Counter = collections.Counter()      # channel id → clients
        self.scene_published = 0
        self.server = None
        self.slow = _SlowClientCounter()
        self._lock = threading.Lock()

    # -- the SDK server -------------------------------------------------------------------
    def start(self) -> None:
        import foxglove
        from foxglove import Capability, Service as FoxService
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
        sdk_log = logging.getLogger(_SDK_SLOW_LOGGER)
        sdk_log.setLevel(logging.INFO)
        sdk_log.addHandler(self.slow)
        logging.getLogger("foxglove").setLevel(logging.WARNING)   # its INFO lines are per client
        foxglove.set_log_level("INFO")
        f = self.cfg["foxglove"]
        services = [FoxService(name, schema=_json_service_schema(name), handler=self._service_handler(name))
                    for name in control.SERVICES]
        self.server = foxglove.start_server(
            name=f["server_name"], host=f["host"], port=f["port"],
            capabilities=[Capability.Parameters, Capability.Services], server_listener=_Listener(self),
            supported_encodings=["json"], services=services, message_backlog_size=f["backlog_messages"])
        self.tf = FrameTransformsChannel(TF_TOPIC)
        self.scene_ch = SceneUpdateChannel(SCENE_TOPIC)
        self.state_ch = foxglove.Channel(CORRECTOR_STATE_TOPIC, schema=control.CORRECTOR_STATE_SCHEMA)
        self.svc.log.info("Foxglove WebSocket server on ws://%s:%d (Open connection in Foxglove or Lichtblick)",
                          f["host"], self.server.port)
        self.svc.on_stop(self.server.stop)

    @property
    def url(self) -> str:
        return f"ws://{self.cfg['foxglove']['host']}:{self.server.port if self.server else self.cfg['foxglove']['port']}"

    # -- data: every robovie/** key ---------------------------------------------------------
    def on_sample(self, payload: bytes, meta) -> None:
        """Every robovie/** sample (raw bytes, in the loop). Decoded only when a client
        watches its channel; the scene's inputs are kept as bytes and decoded at the
        scene's rate."""
        key = meta.key
        ch = self.channels.get(key)
        if ch is None:
            try:
                ch = self.channels[key] = self._channel(key)
            except KeyError:                  # not in the contract: nothing to show it with
                self.svc.count_drop(key, "no_schema")
                return
        if key in SCENE_INPUTS:
            self.latest[key] = (meta.recv_time, payload)
        if ch.id() in self.subscribed:
            try:
                msg = bus.decode(key, payload)
            except bus.DecodeError as e:
                self.svc.count_drop(key, "malformed", str(e))
                return
            ch.log(L.dumps(msg), log_time=int(msg["t"] * 1e9))
            self.forwarded[key] += 1

    def _channel(self, key: str):
        import foxglove
        topic, name, data = L.json_channel_spec(key)
        return foxglove.Channel(topic, schema=foxglove.Schema(name=name, encoding="jsonschema", data=data),
                                message_encoding="json", metadata={"key": key, "role": L.ROLE_JSON})

    def _fresh(self, key: str, now: float, max_age_s: float | None) -> dict | None:
        got = self.latest.get(key)
        if got is None or (max_age_s is not None and now - got[0] > max_age_s):
            return None
        try:
            return bus.decode(key, got[1])
        except bus.DecodeError:
            return None                       # counted when forwarded; not drawn

    def scene_now(self, now: float) -> tuple[dict, dict]:
        s = self.cfg["scene"]
        raw = self._fresh(bus.IMU_RAW, now, None)
        if raw is not None:       # the walk's phase from the status variable, sampled at this rate
            self.pose.on_status(raw["t"], raw["pose_status"])
        truth = self._fresh(bus.SIM_TRUTH, now, s["truth_max_age_s"])
        if truth is not None:
            joints = truth["joints_deg"]       # the sim's commanded joints: walk + offsets
        else:
            offsets = self._fresh(bus.OFFSETS, now, s["offsets_max_age_s"])
            joints = scene.commanded_joints_deg(self.model, self.walk, self.pose.pose_at(now),
                                                offsets["offsets_deg"] if offsets else None)
        orient = self._fresh(bus.ORIENT, now, None)
        slope = self._fresh(bus.SLOPE, now, None)
        return (scene.frame_transforms(now, self.model, joints, orient, slope, truth),
                scene.scene_update(now, self.model, joints, slope, self.style))

    def publish_scene(self, now: float) -> None:
        if self.tf.id() not in self.subscribed and self.scene_ch.id() not in self.subscribed:
            return
        tf, su = self.scene_now(now)
        ns = int(now * 1e9)
        self.tf.log(to_sdk("FrameTransforms", tf), log_time=ns)
        self.scene_ch.log(to_sdk("SceneUpdate", su), log_time=ns)
        self.scene_published += 1

    # -- control: status polls and commands, all as asynchronous queries ------------------
    def poll_status(self, now: float) -> None:
        from robovie.bus.tools import query_json_async
        timeout = self.cfg["control"]["command_timeout_s"]
        self.svc.set_state("running", f"{self.url}, {len(self.subscriptions)} client(s) subscribed, "
                                      f"slow-client drop events {sum(self.slow.events.values())}")
        query_json_async(self.svc.session, bus.status_key(control.CORRECTOR), None, timeout,
                         lambda replies: self.control_q.put(("status", replies)))

    def send(self, req: control.Request, future: Future | None = None) -> None:
        from robovie.bus.tools import query_json_async
        self.commands["sent"] += 1
        query_json_async(self.svc.session, bus.cmd_key(req.service, req.command), req.payload,
                         self.cfg["control"]["command_timeout_s"],
                         lambda replies: self.control_q.put(("reply", req, future, replies)))

    def serve_control(self, now: float) -> None:
        """Everything the callbacks queued, handled in the loop."""
        while True:
            try:
                item = self.control_q.get_nowait()
            except queue.Empty:
                return
            kind = item[0]
            if kind == "status":
                self._on_status(now, item[1])
            elif kind == "set":
                self._on_set(item[1])
            elif kind == "call":
                self.send(item[1], item[2])
            elif kind == "reply":
                self._on_reply(*item[1:])

    def _on_status(self, now: float, replies: list[dict]) -> None:
        st = next((r for r in replies if r.get("service") == control.CORRECTOR), None)
        if st is None:
            return
        self.corrector_status = st
        self.state_ch.log(control.corrector_state(now, st), log_time=int(now * 1e9))
        params = control.parameters_from_status(st)
        if params != self.params:
            with self._lock:
                self.params = params
            self.publish_parameters()

    def _on_set(self, values: dict) -> None:
        try:
            reqs = control.plan_set(values, self.live_params)
        except ValueError as e:
            self.refused(str(e))
            return
        for r in reqs:
            self.send(r)

    def _on_reply(self, req: control.Request, future: Future | None, replies: list[dict]) -> None:
        what = f"{req.service} {req.command}" + (f" {json.dumps(req.payload)}" if req.payload else "")
        if not replies:
            self.commands["no_reply"] += 1
            rep = {"ok": False, "error": f"no reply from {req.service} (is it running?)"}
            self.refused(f"{what}: {rep['error']}")
        else:
            rep = {k: v for k, v in replies[0].items() if k != "_key"}
            if rep.get("ok"):
                self.commands["ok"] += 1
            else:
                self.commands["refused"] += 1
                self.refused(f"{what} refused: {rep.get('error', '?')}")
        if future is not None and not future.done():
            future.set_result(rep)
        self.poll_status(time.time())        # the values in force, to every client

    def refused(self, message: str) -> None:
        from foxglove import StatusLevel
        self.svc.log.warning("%s", message)
        if self.server is not None:
            self.server.publish_status(message, StatusLevel.Error)
            self.publish_parameters()        # the client's edit is undone: show what is in force

    def publish_parameters(self) -> None:
        if self.server is not None and self.params:
            self.server.publish_parameter_values(self.parameters())

    def parameters(self, names=None) -> list:
        from foxglove import Parameter, ParameterType
        with self._lock:
            items = list(self.params.items())
        out = []
        for name, v in items:
            if names and name not in names:
                continue
            if isinstance(v, float):
                out.append(Parameter(name, value=v, type=ParameterType.Float64))
            else:
                out.append(Parameter(name, value=v))
        return out

    def _service_handler(self, name: str):
        def handler(request):                # the SDK's thread: queue, then wait a bounded time
            req = control.service_request(name, request.payload)
            fut: Future = Future()
            self.control_q.put(("call", req, fut))
            rep = fut.result(timeout=self.cfg["control"]["command_timeout_s"] + 1.0)
            if not rep.get("ok"):
                raise Refused(rep.get("error", "refused"))
            return json.dumps(rep).encode()
        return handler

    # -- status ---------------------------------------------------------------------------
    def status(self) -> dict:
        slow = dict(self.slow.events)
        return {"url": self.url, "channels": {k: {"forwarded": self.forwarded[k]} for k in sorted(self.channels)},
                "clients": {str(c): {"subscriptions": n} for c, n in self.subscriptions.items()},
                "slow_client_drop_events": slow, "scene_published": self.scene_published,
                "commands": dict(self.commands), "parameters": len(self.params),
                "backlog_messages": self.cfg["foxglove"]["backlog_messages"]}


def _json_service_schema(name: str):
    from foxglove import MessageSchema, Schema, ServiceSchema
    obj = Schema(name="robovie.CommandRequest", encoding="jsonschema",
                 data=json.dumps({"type": "object", "description": "JSON object; corrector/set: "
                                  "{PARAM: value, ...} (the corrector's live parameters)"}).encode())
    rep = Schema(name="robovie.CommandReply", encoding="jsonschema",
                 data=json.dumps({"type": "object", "properties": {"ok": {"type": "boolean"}}}).encode())
    return ServiceSchema(name, request=MessageSchema(encoding="json", schema=obj),
                         response=MessageSchema(encoding="json", schema=rep))


class _Listener:
    """The protocol's callbacks (the SDK's threads): read caches, queue work, return."""

    def __init__(self, view: LiveView):
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        self.view.subscriptions[client.id] += 1
        self.view.subscribed[channel.id] += 1

    def on_unsubscribe(self, client, channel) -> None:
        for counter, k in ((self.view.subscriptions, client.id), (self.view.subscribed, channel.id)):
            counter[k] -= 1
            if counter[k] <= 0:
                del counter[k]

    def on_get_parameters(self, client, param_names, request_id=None):
        return self.view.parameters(param_names)

    def on_set_parameters(self, client, parameters, request_id=None):
        values = {p.name: p.get_value() for p in parameters}
        self.view.control_q.put(("set", values))
        # the values in force until the corrector answers; then every client gets the new ones
        return self.view.parameters(list(values))


def add_arguments(p) -> None:
    p.add_argument("--host", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, help="TCP port (default 8765)")
    p.add_argument("--walk", help="the walk the robot plays, for the drawn pose (default: the corrector's)")
    p.add_argument("--config", help="TOML file layered over the tool's defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key, e.g. --set scene.rate_hz=10")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    from robovie.bus.session import add_zenoh_arguments
    add_zenoh_arguments(p)


def run(args) -> int:
    svc = Service(TOOL_NAME, defaults(), __doc__, validate=validate)
    argv = []
    for flag, key in (("host", "foxglove.host"), ("port", "foxglove.port"), ("walk", "scene.walk")):
        v = getattr(args, flag, None)
        if v is not None:
            argv += ["--set", f"{key}={json.dumps(v)}"]
    from robovie.bus.service import service_argv
    argv += service_argv(args)
    try:
        cfg = svc.configure(argv)
    except ConfigError as e:
        raise SystemExit(f"robovie foxglove: {e}") from None
    if cfg["foxglove"]["nice"]:
        import os
        os.nice(cfg["foxglove"]["nice"])   # best effort for the display; the stages come first
    view = LiveView(svc, cfg)
    try:
        view.start()
    except RuntimeError as e:     # the port is taken, ...
        raise SystemExit(f"robovie foxglove: cannot serve on {cfg['foxglove']['host']}:"
                         f"{cfg['foxglove']['port']}: {e}") from None
    from robovie.bus.security import SecretsError
    try:
        svc.subscribe(f"{bus.PREFIX}/**", view.on_sample, raw=True)   # opens the session
    except SecretsError as e:        # --secure with a secrets directory older than this tool
        view.server.stop()
        raise SystemExit(f"robovie foxglove: {e}") from None
    svc.every(1.0 / cfg["scene"]["rate_hz"], view.publish_scene)
    svc.every(cfg["control"]["status_poll_s"], view.poll_status)
    svc.every(0.02, view.serve_control)
    svc.status_extra = view.status
    return svc.run()
