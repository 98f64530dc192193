"""The bus contract: every key name and every message schema, in one place.

Nothing else in the project spells a key or packs a message by hand: publishers call
:func:`encode`, subscribers :func:`decode`, tools list :data:`SCHEMAS`.

Wire format: a msgpack map (Zenoh encoding ``application/msgpack``). Every message has
``v`` (the schema version), ``seq`` (a per-publisher counter, +1 per put, so gaps are
visible) and ``t`` (the *source* time in seconds: when the quantity was measured or
computed, on the publisher's clock — ``time.time()`` for live processes, the simulated
clock in lockstep runs). Every other field carries its unit in its name. Frames and angle
conventions are stated once, in :mod:`robovie.frames`.

Decoding is strict: size, type, shape, range and finiteness are checked and a bad
payload raises :class:`DecodeError` with a short reason, so a service can drop it, count
it and keep running. This module is pure (no Zenoh): its modules (:mod:`robovie.bus.service`, ...) move bytes.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Iterable

import msgpack

ENCODING = "application/msgpack"
PREFIX = "robovie"

# Data keys (all under robovie/**, so a recorder subscribed to robovie/** sees them).
IMU_RAW = "robovie/imu/raw"
ORIENT = "robovie/orient"
SLOPE = "robovie/slope"
OFFSETS = "robovie/offsets"
VGYRO = "robovie/vgyro"
SIM_TRUTH = "robovie/sim/truth"
EVENTS = "robovie/events"  # robovie/events/<service>: falls, resets, mode changes

# Control keys: chunks starting with '@' are matched only verbatim, so robovie/** never
# sees them and a recorder never replays a command.
ALIVE_PREFIX = "robovie/@alive"
STATUS_PREFIX = "robovie/@status"
CMD_PREFIX = "robovie/@cmd"

SERVICE_NAMES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder")
_NAME_RE = re.compile(r"^[a-z][a-z0-9-]{0,40}$")


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ValueError(f"bad service or command name {name!r}")
    return name


def alive_key(service: str) -> str:
    return f"{ALIVE_PREFIX}/{_check_name(service)}"


def status_key(service: str) -> str:
    return f"{STATUS_PREFIX}/{_check_name(service)}"


def cmd_key(service: str, command: str) -> str:
    return f"{CMD_PREFIX}/{_check_name(service)}/{_check_name(command)}"


def event_key(service: str) -> str:
    return f"{EVENTS}/{_check_name(service)}"


# Hard caps applied before and during unpacking, so a hostile payload costs little.
MAX_PAYLOAD_BYTES = 8192
_UNPACK_LIMITS = dict(max_str_len=1024, max_bin_len=0, max_array_len=64, max_map_len=64,
                      max_ext_len=0)


class DecodeError(ValueError):
    """A payload that does not satisfy its schema; ``reason`` is short and loggable."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason


class EncodeError(ValueError):
    pass


class Dropped(Exception):
    """A stage refuses a decodable message (stale offsets, an unknown joint, a sample its
    filter rejects): the service counts it under ``reason`` and goes on."""

    def __init__(self, reason: str, message: str = ""):
        super().__init__(message or reason)
        self.reason, self.message = reason, message or reason


@dataclass(frozen=True)
class Field:
    """One typed field. ``kind``: int, float, bool, str, vec (fixed-length floats),
    fmap (str → float map)."""

    name: str
    kind: str
    doc: str = ""
    lo: float | None = None
    hi: float | None = None
    length: int | None = None      # vec
    choices: tuple[str, ...] | None = None  # str
    max_len: int = 200             # str length / fmap entries
    optional: bool = False

    def check(self, value: Any) -> Any:
        """Return the normalised value or raise ValueError naming the problem."""
        k = self.kind
        if k == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{self.name} must be an int, got {type(value).__name__}")
            self._range(value)
            return value
        if k == "float":
            return self._float(self.name, value)
        if k == "bool":
            if not isinstance(value, bool):
                raise ValueError(f"{self.name} must be a bool, got {type(value).__name__}")
            return value
        if k == "str":
            if not isinstance(value, str):
                raise ValueError(f"{self.name} must be a str, got {type(value).__name__}")
            if len(value) > self.max_len:
                raise ValueError(f"{self.name} longer than {self.max_len}")
            if self.choices is not None and value not in self.choices:
                raise ValueError(f"{self.name}={value!r} not one of {self.choices}")
            return value
        if k == "vec":
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"{self.name} must be an array, got {type(value).__name__}")
            if len(value) != self.length:
                raise ValueError(f"{self.name} must have {self.length} elements, has {len(value)}")
            return [self._float(f"{self.name}[{i}]", x) for i, x in enumerate(value)]
        if k == "fmap":
            if not isinstance(value, dict):
                raise ValueError(f"{self.name} must be a map, got {type(value).__name__}")
            if len(value) > self.max_len:
                raise ValueError(f"{self.name} has more than {self.max_len} entries")
            out = {}
            for key, x in value.items():
                if not isinstance(key, str) or not _MAP_KEY_RE.match(key):
                    raise ValueError(f"{self.name} has a bad key {key!r}")
                out[key] = self._float(f"{self.name}[{key}]", x)
            return out
        raise AssertionError(f"unknown field kind {k}")

    def _float(self, label: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{label} must be a number, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{label} is not finite")
        self._range(value, label)
        return value

    def _range(self, value: float, label: str | None = None) -> None:
        if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            raise ValueError(f"{label or self.name}={value!r} outside [{self.lo}, {self.hi}]")

    def json_schema(self) -> dict:
        k = self.kind
        if k == "int":
            s: dict = {"type": "integer"}
        elif k == "float":
            s = {"type": "number"}
        elif k == "bool":
            s = {"type": "boolean"}
        elif k == "str":
            s = {"type": "string", "maxLength": self.max_len}
            if self.choices:
                s["enum"] = list(self.choices)
        elif k == "vec":
            s = {"type": "array", "items": {"type": "number"}, "minItems": self.length,
                 "maxItems": self.length}
        else:
            s = {"type": "object", "additionalProperties": {"type": "number"},
                 "maxProperties": self.max_len}
        if self.lo is not None and k in ("int", "float"):
            s["minimum"] = self.lo
        if self.hi is not None and k in ("int", "float"):
            s["maximum"] = self.hi
        if self.doc:
            s["description"] = self.doc
        return s


_MAP_KEY_RE = re.compile(r"^[a-z][a-z0-9_]{0,40}$")
_HEADER = (
    Field("v", "int", "schema version", lo=1, hi=1000),
    Field("seq", "int", "per-publisher sequence number, +1 per put", lo=0, hi=2**63 - 1),
    Field("t", "float", "source time, s (publisher's clock)", lo=0.0, hi=1e11),
)
_COUNTS = dict(lo=-32768, hi=32767)
_ANGLE_DEG = dict(lo=-180.0, hi=180.0)
_UNIT = dict(lo=-1.0 - 1e-6, hi=1.0 + 1e-6)


@dataclass(frozen=True)
class Schema:
    key: str
    name: str
    version: int
    doc: str
    fields: tuple[Field, ...]
    unit_quat: tuple[str, ...] = ()  # vec fields that must be unit quaternions
    _by_name: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        self._by_name.update({f.name: f for f in _HEADER + self.fields})

    @property
    def all_fields(self) -> tuple[Field, ...]:
        return _HEADER + self.fields

    def validate(self, msg: Any) -> dict:
        if not isinstance(msg, dict):
            raise ValueError(f"payload must be a map, got {type(msg).__name__}")
        unknown = [k for k in msg if k not in self._by_name]
        if unknown:
            raise ValueError(f"unknown field(s) {unknown[:3]}")
        out = {}
        for f in self.all_fields:
            if f.name not in msg:
                if f.optional:
                    continue
                raise ValueError(f"missing field {f.name}")
            out[f.name] = f.check(msg[f.name])
        if out["v"] != self.version:
            raise ValueError(f"schema version {out['v']} (this build speaks {self.version})")
        for q in self.unit_quat:
            if q in out and abs(math.sqrt(sum(x * x for x in out[q])) - 1.0) > 1e-3:
                raise ValueError(f"{q} is not a unit quaternion")
        return out

    def json_schema(self) -> dict:
        """JSON Schema (draft 2020-12) of the message, for MCAP channels and docs."""
        fs = self.all_fields
        return {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": self.name,
            "description": self.doc,
            "type": "object",
            "properties": {f.name: f.json_schema() for f in fs},
            "required": [f.name for f in fs if not f.optional],
            "additionalProperties": False,
        }


def _s(key, name, doc, *fields, unit_quat=(), version=1):
    return Schema(key=key, name=name, version=version, doc=doc, fields=tuple(fields),
                  unit_quat=unit_quat)


_QUALITY = ("ok", "initialising", "reinitialised", "degraded", "dropped_sample")

SCHEMAS: dict[str, Schema] = {s.key: s for s in (
    _s(IMU_RAW, "robovie.ImuRaw",
       "One VS-IX001 read through the USB bridge (SPEC §2, §4): raw signed counts on the "
       "IMU's own axes, and the walk program's status variable (the pose now playing). "
       "t = read time.",
       Field("acc_x_counts", "int", "accelerometer X (IMU axes), counts", **_COUNTS),
       Field("acc_y_counts", "int", "accelerometer Y, counts", **_COUNTS),
       Field("acc_z_counts", "int", "accelerometer Z, counts", **_COUNTS),
       Field("gyro_x_counts", "int", "gyro X, counts ∝ angular acceleration", **_COUNTS),
       Field("gyro_y_counts", "int", "gyro Y, counts ∝ angular acceleration", **_COUNTS),
       Field("pose_status", "int", "status variable: pose index set by the walk program",
             **_COUNTS),
       Field("source", "str", "what produced it: usb, replay, sim, ...", max_len=40,
             optional=True)),
    _s(ORIENT, "robovie.Orientation",
       "Torso orientation (SPEC §5). quat_wxyz rotates torso-frame vectors into the earth "
       "frame; heading is unobservable on this robot. t = time of the IMU sample used.",
       Field("quat_wxyz", "vec", "torso → earth, [w, x, y, z]", length=4, **_UNIT),
       Field("roll_deg", "float", "about torso x, + = left side up", **_ANGLE_DEG),
       Field("pitch_deg", "float", "about torso y, + = falling forward", **_ANGLE_DEG),
       Field("gyro_x_rad_s", "float", "angular velocity about torso x", lo=-1e3, hi=1e3),
       Field("gyro_y_rad_s", "float", "angular velocity about torso y", lo=-1e3, hi=1e3),
       Field("quality", "str", "estimate quality", choices=_QUALITY),
       Field("mode", "str", "filter mode (thesis, projected, full)", max_len=20, optional=True),
       Field("vgyro_used", "bool", "a visual-gyroscope reference was fused", optional=True),
       unit_quat=("quat_wxyz",)),
    _s(SLOPE, "robovie.Slope",
       "Ground inclination under the robot (SPEC §6, §8.3): roll/pitch of a flat sole's "
       "frame. t = time of the orientation used. ready = false: do not act on it.",
       Field("slope_pitch_deg", "float", "+ = ground falls away ahead", lo=-90.0, hi=90.0),
       Field("slope_roll_deg", "float", "+ = left side higher", lo=-90.0, hi=90.0),
       Field("var_pitch_deg2", "float", "estimate variance", lo=0.0, hi=1e6),
       Field("var_roll_deg2", "float", "estimate variance", lo=0.0, hi=1e6),
       Field("mode", "str", "standing or walking", choices=("standing", "walking")),
       Field("ready", "bool", "initialised and fresh")),
    _s(OFFSETS, "robovie.Offsets",
       "Per-joint offsets added to the walk's commands (SPEC §6, §7), degrees, motor sign "
       "convention. t = compute time; orient_t = time of the newest orientation used.",
       Field("offsets_deg", "fmap", "joint name → offset, deg", max_len=32, lo=-180.0,
             hi=180.0),
       Field("active", "bool", "corrections are being applied"),
       Field("reason", "str", "why inactive or limited ('' when active)", max_len=200),
       Field("orient_t", "float", "time of the orientation used, s", lo=0.0, hi=1e11,
             optional=True)),
    _s(VGYRO, "robovie.VisualGyro",
       "Absolute torso orientation from a camera (SPEC §1, future work), < 20 Hz. "
       "t = capture time (not arrival time).",
       Field("quat_wxyz", "vec", "torso → earth, [w, x, y, z]", length=4, **_UNIT),
       Field("std_rad", "float", "1-σ angular accuracy", lo=0.0, hi=10.0, optional=True),
       Field("source", "str", "camera or simulator name", max_len=40, optional=True),
       unit_quat=("quat_wxyz",)),
    _s(SIM_TRUTH, "robovie.SimTruth",
       "Simulator ground truth at time t.",
       Field("torso_quat_wxyz", "vec", "torso → earth", length=4, **_UNIT),
       Field("torso_roll_deg", "float", "", **_ANGLE_DEG),
       Field("torso_pitch_deg", "float", "", **_ANGLE_DEG),
       Field("plane_pitch_deg", "float", "ground tilt, slope convention", **_ANGLE_DEG),
       Field("plane_roll_deg", "float", "ground tilt, slope convention", **_ANGLE_DEG),
       Field("joints_deg", "fmap", "commanded joints (walk + offsets), deg", max_len=32,
             lo=-360.0, hi=360.0),
       Field("pose_index", "int", "pose now playing (-1: the walk has not started)", lo=-1,
             hi=65535),
       Field("fallen", "bool", "the body is down (physics only)", optional=True),
       unit_quat=("torso_quat_wxyz",)),
)}

EVENT_SCHEMA = _s(EVENTS, "robovie.Event", "Something a service reports once: a fall, a "
                  "reset, a mode change. Published on robovie/events/<service>.",
                  Field("kind", "str", "event kind", max_len=40),
                  Field("detail", "str", "human-readable detail", max_len=400))


def schema_for(key: str) -> Schema:
    """The schema of a concrete key (robovie/events/<service> → the event schema)."""
    s = SCHEMAS.get(key)
    if s is not None:
        return s
    if key.startswith(EVENTS + "/"):
        return EVENT_SCHEMA
    raise KeyError(f"no schema for key {key!r}")


def encode(key: str, msg: dict) -> bytes:
    """Validate ``msg`` (``v`` is filled in) and pack it. Raises EncodeError."""
    schema = schema_for(key)
    msg = dict(msg)
    msg.setdefault("v", schema.version)
    try:
        clean = schema.validate(msg)
    except ValueError as e:
        raise EncodeError(f"{key}: {e}") from None
    return msgpack.packb(clean, use_bin_type=True)


def decode(key: str, payload: bytes) -> dict:
    """Unpack and validate; raises DecodeError with a short reason."""
    try:
        schema = schema_for(key)
    except KeyError:
        raise DecodeError(key, "no schema for this key") from None
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise DecodeError(key, f"payload of {len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, **_UNPACK_LIMITS)
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise DecodeError(key, f"not msgpack ({type(e).__name__})") from None
    try:
        return schema.validate(obj)
    except ValueError as e:
        raise DecodeError(key, str(e)) from None


def data_keys() -> Iterable[str]:
    return SCHEMAS.keys()
