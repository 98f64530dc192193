"""The bus contract: every key name and every message schema, in one place.

Nothing else in the project spells a key or packs a message by hand: publishers call
:func:`encode`, subscribers :func:`decode`, tools list :data:`SCHEMAS`.

Wire format: a msgpack map (Zenoh encoding ``application/msgpack``). Every message has
``v`` (the schema version), ``seq`` (a per-publisher counter, +1 per put, so gaps are
visible), ``t`` (the *source* time in seconds: when the quantity was measured or
computed, on the publisher's clock — ``time.time()`` for live processes, the simulated
clock in lockstep runs) and, since version 2, the publisher's identity: ``pub`` (its
service or tool name) and ``pub_id`` (16 hex digits, random at process start), so
``seq`` is counted per publisher and a second publisher on a key is seen. Every other
field carries its unit in its name. Frames and angle conventions are stated once, in
:mod:`robovie.frames`.

Versions: this build writes :data:`SCHEMA_VERSION` and reads every version in
:data:`READ_VERSIONS` (version 1 = no ``pub``/``pub_id``: old recordings stay readable).

Decoding is strict: size, type, shape, range and finiteness are checked (joint names
against the robot's), and a bad payload raises :class:`DecodeError` with a short reason
and a ``kind`` to count it under, so a service can drop it, count it and keep running.
What decoding cannot know — the receiver's clock and who else publishes — is checked by
:class:`InputGate`, the one admission check every subscriber (the services' loop and the
in-process pipeline) runs before a stage sees a message. This module is pure (no Zenoh):
its modules (:mod:`robovie.bus.service`, ...) move bytes.
"""
from __future__ import annotations

import collections
import functools
import hashlib
import math
import os
import re
from dataclasses import dataclass, field
from typing import Any, Iterable

import msgpack

from robovie.joints import JOINT_NAMES

ENCODING = "application/msgpack"
PREFIX = "robovie"

# Data keys (all under robovie/**, so a recorder subscribed to robovie/** sees them).
IMU_RAW = "robovie/imu/raw"
ORIENT = "robovie/orient"
SLOPE = "robovie/slope"
OFFSETS = "robovie/offsets"
VGYRO = "robovie/vgyro"
SIM_TRUTH = "robovie/sim/truth"
BRIDGE_ARMING = "robovie/bridge/arming"   # the share of robovie/offsets the bridge writes (shadow mode)
EVENTS = "robovie/events"  # robovie/events/<service>: falls, resets, mode changes

# Control keys: chunks starting with '@' are matched only verbatim, so robovie/** never
# sees them and a recorder never replays a command.
ALIVE_PREFIX = "robovie/@alive"
STATUS_PREFIX = "robovie/@status"
CMD_PREFIX = "robovie/@cmd"
# robovie/@session/<zid>: a liveliness token every peer-mode session holds from its open
# (robovie.bus.session), so a session opening beside it can tell when it has its declarations
SESSION_PREFIX = "robovie/@session"

SERVICE_NAMES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder")
_NAME_RE = re.compile(r"^[a-z][a-z0-9-]{0,40}$")


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ValueError(f"bad service or command name {name!r}")
    return name


_ZID_RE = re.compile(r"^[0-9a-f]{1,32}$")


def session_key(zid: str) -> str:
    """The session token of the Zenoh session ``zid`` (hex, as ``str(session.zid())``)."""
    if not isinstance(zid, str) or not _ZID_RE.match(zid):
        raise ValueError(f"bad Zenoh id {zid!r}")
    return f"{SESSION_PREFIX}/{zid}"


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
    """A payload that does not satisfy its schema; ``reason`` is short and loggable,
    ``kind`` is what a service counts it under (``malformed``, ``unknown_joint``)."""

    def __init__(self, key: str, reason: str, kind: str = "malformed"):
        super().__init__(f"{key}: {reason}")
        self.key = key
        self.reason = reason
        self.kind = kind


class _UnknownJoint(ValueError):
    pass


class EncodeError(ValueError):
    pass


class _NotPlain(Exception):
    """Raised by a schema's accepting path (:meth:`Schema.validate`) for anything it is not
    sure of: the full check then decides and says why."""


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
    key_names: tuple[str, ...] | None = None  # fmap: the only keys allowed (joint names)
    pattern: str | None = None     # str: a regular expression the whole value must match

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
            if self.pattern is not None and not re.fullmatch(self.pattern, value):
                raise ValueError(f"{self.name}={value!r} is not {self.doc or self.pattern}")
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
            if self.key_names is not None:
                unknown = [k for k in out if k not in self.key_names]
                if unknown:
                    raise _UnknownJoint(f"{self.name} names unknown joint(s) {unknown[:3]}")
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

    def plain_source(self, x: str, ns: dict) -> list[str]:
        """This field's check on the accepting path (see :meth:`Schema.validate`), as lines of
        Python that leave the normalised value in ``x`` for a plainly valid value (what
        :meth:`check` returns) and raise :class:`_NotPlain` for anything else, which the
        schema then hands to :meth:`check` for the verdict and its message. The constants go
        into ``ns`` (the generated function's globals): each schema's accepting path is one
        function, built once, with every field's test written out (issue 18 step 5: no call
        per field)."""
        k, lo, hi, tag = self.kind, self.lo, self.hi, f"_{self.name}"
        if k == "int":
            ns["ilo" + tag] = -math.inf if lo is None else lo
            ns["ihi" + tag] = math.inf if hi is None else hi
            return [f"if type({x}) is not int or not ilo{tag} <= {x} <= ihi{tag}: raise _NotPlain"]
        if k in ("float", "vec"):
            flo = -math.inf if lo is None else lo
            fhi = math.inf if hi is None else hi
            ns["flo" + tag], ns["fhi" + tag] = flo, fhi
            # finite bounds: the range test rejects nan and ±inf as check's isfinite does
            finite = "" if math.isfinite(flo) and math.isfinite(fhi) else f" or not _isfinite({x})"

            def num(x):
                return [f"if type({x}) is not float:",
                        f"    if type({x}) is not int: raise _NotPlain",
                        f"    {x} = float({x})",
                        f"if not flo{tag} <= {x} <= fhi{tag}{finite}: raise _NotPlain"]
            if k == "float":
                return num(x)
            n = self.length
            lines = [f"if (type({x}) is not list and type({x}) is not tuple) or len({x}) != {n}: raise _NotPlain",
                     f"{', '.join(f'{x}{i}' for i in range(n))}, = {x}"]
            for i in range(n):
                lines += num(f"{x}{i}")
            return lines + [f"{x} = [{', '.join(f'{x}{i}' for i in range(n))}]"]
        if k == "fmap":
            flo = -math.inf if lo is None else lo
            fhi = math.inf if hi is None else hi
            bounded = math.isfinite(flo) and math.isfinite(fhi)
            max_len, names = self.max_len, None if self.key_names is None else frozenset(self.key_names)
            match = _MAP_KEY_RE.match

            def fmap(x):
                if type(x) is not dict or len(x) > max_len:
                    raise _NotPlain
                out = {}
                for key, e in x.items():
                    if type(key) is not str or not match(key) or (names is not None and key not in names):
                        raise _NotPlain
                    t = type(e)
                    if t is not float:
                        if t is not int:
                            raise _NotPlain
                        e = float(e)
                    if not (flo <= e <= fhi and (bounded or math.isfinite(e))):
                        raise _NotPlain
                    out[key] = e
                return out
            ns["fmap" + tag] = fmap
            return [f"{x} = fmap{tag}({x})"]
        if k == "bool":
            return [f"if type({x}) is not bool: raise _NotPlain"]
        if k == "str":
            ns["choices" + tag] = self.choices
            lines = [f"if type({x}) is not str or len({x}) > {self.max_len}: raise _NotPlain"]
            if self.choices is not None:
                lines.append(f"if {x} not in choices{tag}: raise _NotPlain")
            if self.pattern is not None:
                # the strings already matched (a publisher's name and id, on every message): a
                # set lookup instead of the regular expression, bounded
                ns["full" + tag], ns["seen" + tag] = re.compile(self.pattern).fullmatch, set()
                lines += [f"if {x} not in seen{tag}:",
                          f"    if not full{tag}({x}): raise _NotPlain",
                          f"    if len(seen{tag}) < 256: seen{tag}.add({x})"]
            return lines
        raise AssertionError(f"unknown field kind {k}")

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
            if self.pattern:
                s["pattern"] = f"^{self.pattern}$"
        elif k == "vec":
            s = {"type": "array", "items": {"type": "number"}, "minItems": self.length,
                 "maxItems": self.length}
        else:
            s = {"type": "object", "additionalProperties": {"type": "number"},
                 "maxProperties": self.max_len}
            if self.key_names:
                s["propertyNames"] = {"enum": list(self.key_names)}
        if self.lo is not None and k in ("int", "float"):
            s["minimum"] = self.lo
        if self.hi is not None and k in ("int", "float"):
            s["maximum"] = self.hi
        if self.doc:
            s["description"] = self.doc
        return s


_MAP_KEY_RE = re.compile(r"^[a-z][a-z0-9_]{0,40}$")

# -- versions and the publisher's identity -----------------------------------------------
SCHEMA_VERSION = 2          # 2: every message carries pub and pub_id (issue 16)
READ_VERSIONS = (1, 2)      # 1: no publisher identity (recordings made before issue 16)
_PUB_ID_RE = r"[0-9a-f]{16}"
_PUB_FIELDS = ("pub", "pub_id")

_HEADER = (
    Field("v", "int", "schema version", lo=1, hi=1000),
    Field("seq", "int", "per-publisher sequence number, +1 per put", lo=0, hi=2**63 - 1),
    Field("t", "float", "source time, s (publisher's clock)", lo=0.0, hi=1e11),
    # required from version 2 on (Schema.validate), absent in version 1
    Field("pub", "str", "publisher: its service or tool name (v >= 2)", max_len=41,
          pattern=r"[a-z][a-z0-9-]{0,40}", optional=True),
    Field("pub_id", "str", "publisher instance id, random at process start (v >= 2)",
          pattern=_PUB_ID_RE, optional=True),
)


class _Identity:
    """This process's publisher identity: a name (the service's, or a tool's) and an id
    drawn at process start (a forked child draws its own)."""

    def __init__(self):
        self.name = "robovie"
        self._pid = None
        self._id = ""

    @property
    def id(self) -> str:
        # drawn once per process: a forked child's is forgotten at the fork (below), so the
        # in-process pipeline's publications do not ask the kernel for the pid each time
        if self._pid is None:
            self._pid, self._id = os.getpid(), os.urandom(8).hex()
        return self._id

    def _forked(self) -> None:
        self._pid = None


_IDENTITY = _Identity()
os.register_at_fork(after_in_child=_IDENTITY._forked)


def identify(name: str) -> None:
    """Name this process as a publisher (a Service calls it with its own name)."""
    _IDENTITY.name = _check_name(name)


def identity() -> tuple[str, str]:
    """``(pub, pub_id)`` this process writes into every message it encodes."""
    return _IDENTITY.name, _IDENTITY.id


@functools.lru_cache(maxsize=256)   # a pure function of text, called on every in-process publication
def publisher_name(text: str) -> str:
    """``text`` as a valid ``pub`` name (lower case, "-" for anything else, ≤ 41 characters)."""
    name = re.sub(r"[^a-z0-9-]", "-", str(text).lower())[:41]
    return name if _NAME_RE.fullmatch(name) else "pipeline"


def derived_id(name: str) -> str:
    """A publisher id for one of several publishers inside this process (the stages of the
    in-process pipeline): distinct per name, fixed for the process."""
    return _derived_id(_IDENTITY.id, name)


@functools.lru_cache(maxsize=256)   # per (process id, name): the in-process pipeline asks per message
def _derived_id(process_id: str, name: str) -> str:
    return hashlib.blake2b(f"{process_id}/{name}".encode(), digest_size=8).hexdigest()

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
    read_versions: tuple[int, ...] = READ_VERSIONS
    _by_name: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        self._by_name.update({f.name: f for f in _HEADER + self.fields})
        # the accepting path, one generated function (instance attribute over the method below)
        object.__setattr__(self, "_validate_plain", self._build_plain())

    def _build_plain(self):
        """The accepting path as one function written out for this schema: the unknown-key
        and version tests, then each field's :meth:`Field.plain_source` in field order (the
        output's key order, so the packed bytes are as before), the version-1 rule and the
        unit-quaternion norms."""
        ns = {"_NotPlain": _NotPlain, "_isfinite": math.isfinite, "_sqrt": math.sqrt,
              "by_name": self._by_name, "read_versions": self.read_versions}
        body = ["if type(msg) is not dict: raise _NotPlain",
                "for k in msg:",
                "    if k not in by_name: raise _NotPlain",
                "v = msg.get('v')",
                "if type(v) is not int or v not in read_versions: raise _NotPlain",
                "out = {}"]
        for i, f in enumerate(self.all_fields):
            x = f"x{i}"
            body.append(f"if {f.name!r} in msg:")
            body.append(f"    {x} = msg[{f.name!r}]")
            body += ["    " + line for line in f.plain_source(x, ns)]
            body.append(f"    out[{f.name!r}] = {x}")
            if not f.optional:
                body.append("else: raise _NotPlain")
            elif f.name in _PUB_FIELDS:
                body.append("elif v >= 2: raise _NotPlain")
        body.append("if v < 2 and ('pub' in out or 'pub_id' in out): raise _NotPlain")
        for q in self.unit_quat:
            body += [f"if {q!r} in out:",
                     f"    a, b, c, d = out[{q!r}]",
                     "    if abs(_sqrt(a * a + b * b + c * c + d * d) - 1.0) > 1e-3: raise _NotPlain"]
        body.append("return out")
        src = "def _validate_plain(msg):\n" + "".join(f"    {line}\n" for line in body)
        exec(compile(src, f"<robovie.bus accepting path of {self.key}>", "exec"), ns)
        fn = ns["_validate_plain"]
        fn.source = src
        return fn

    @property
    def all_fields(self) -> tuple[Field, ...]:
        return _HEADER + self.fields

    def validate(self, msg: Any) -> dict:
        """The message checked and normalised (ints as floats where a float is due), or
        ValueError naming the first problem.

        Every message takes the accepting path first: per field one small function built
        once per schema (:meth:`Field.plain_source`, written out as one function) that only accepts what is plainly valid
        and returns what the full check would. Anything else — a wrong type, a value out of
        range, a non-finite number, an unknown key — goes to the full check, which gives
        the verdict and its message. So every message (a live subscriber's input, each
        in-process stage's output) is still checked field by field, at a fraction of the
        cost (issue 18: validation was a third of the in-process pipeline's own time), and
        what is refused, and why, is unchanged."""
        try:
            return self._validate_plain(msg)
        except _NotPlain:
            pass
        except Exception:      # e.g. an unhashable or odd value: the full check says what
            pass
        return self._validate_full(msg)

    def _validate_plain(self, msg: Any) -> dict:
        """The accepting path (replaced per schema by the function :meth:`_build_plain` writes)."""
        raise _NotPlain

    def _validate_full(self, msg: Any) -> dict:
        if not isinstance(msg, dict):
            raise ValueError(f"payload must be a map, got {type(msg).__name__}")
        unknown = [k for k in msg if k not in self._by_name]
        if unknown:
            raise ValueError(f"unknown field(s) {unknown[:3]}")
        v = msg.get("v")
        if isinstance(v, int) and not isinstance(v, bool) and v not in self.read_versions:
            raise ValueError(f"schema version {v} (this build reads "
                             f"{', '.join(map(str, self.read_versions))})")
        out = {}
        for f in self.all_fields:
            if f.name not in msg:
                if f.optional and not (f.name in _PUB_FIELDS and v is not None and v >= 2):
                    continue
                raise ValueError(f"missing field {f.name}")
            out[f.name] = f.check(msg[f.name])
        if out["v"] < 2 and any(k in out for k in _PUB_FIELDS):
            raise ValueError("pub/pub_id in a version-1 message")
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


def _s(key, name, doc, *fields, unit_quat=(), version=SCHEMA_VERSION):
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
             hi=180.0, key_names=JOINT_NAMES),
       Field("active", "bool", "corrections are being applied"),
       Field("reason", "str", "why inactive or limited ('' when active)", max_len=200),
       Field("orient_t", "float", "time of the orientation used, s", lo=0.0, hi=1e11,
             optional=True)),
    _s(BRIDGE_ARMING, "robovie.BridgeArming",
       "What the usb-bridge writes of robovie/offsets (issue 21's shadow mode and first-run "
       "limit): each offset clamped to ±max_offset_deg (0: no limit), times a gain that goes "
       "linearly from gain_from at ramp_start_t to gain_to at ramp_end_t (the bridge's clock). "
       "Published on every change and every bridge.arming_every_s while the bridge writes "
       "anything but the offsets as they are; never when it does (no message = all of them). "
       "t = the bridge's time of this state.",
       Field("gain_from", "float", "share written before the ramp", lo=0.0, hi=1.0),
       Field("gain_to", "float", "share written after the ramp", lo=0.0, hi=1.0),
       Field("ramp_start_t", "float", "the ramp's start, s", lo=0.0, hi=1e11),
       Field("ramp_end_t", "float", "the ramp's end, s (= its start: no ramp)", lo=0.0, hi=1e11),
       Field("max_offset_deg", "float", "first-run limit on every offset, deg (0: none)", lo=0.0,
             hi=180.0)),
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
             lo=-360.0, hi=360.0, key_names=JOINT_NAMES),
       Field("pose_index", "int", "pose now playing (-1: the walk has not started)", lo=-1,
             hi=65535),
       Field("fallen", "bool", "the body is down (physics only)", optional=True),
       unit_quat=("torso_quat_wxyz",)),
)}

EVENT_SCHEMA = _s(EVENTS, "robovie.Event", "Something a service reports once: a fall, a "
                  "reset, a mode change. Published on robovie/events/<service>.",
                  Field("kind", "str", "event kind", max_len=40),
                  Field("detail", "str", "human-readable detail", max_len=400))


def arming_apply(offsets_deg: dict, gain: float, max_offset_deg: float) -> dict:
    """What the usb-bridge writes of ``offsets_deg`` (robovie/bridge/arming's meaning, for the
    bridge that writes them and the slope estimator that reads what is in force): each clamped
    to ±max_offset_deg (0: no limit), then times the gain."""
    m = max_offset_deg
    if m > 0:
        return {n: gain * max(-m, min(m, float(v))) for n, v in offsets_deg.items()}
    return {n: gain * float(v) for n, v in offsets_deg.items()}


def arming_gain(msg: dict | None, t: float) -> float:
    """The share of an offset a robovie/bridge/arming state writes at time ``t`` (1 without one);
    the bridge's own gain is this function of its state too."""
    if msg is None:
        return 1.0
    a, b = msg["ramp_start_t"], msg["ramp_end_t"]
    if t >= b:
        return msg["gain_to"]
    if t <= a:
        return msg["gain_from"]
    return msg["gain_from"] + (msg["gain_to"] - msg["gain_from"]) * (t - a) / (b - a)


def schema_for(key: str) -> Schema:
    """The schema of a concrete key (robovie/events/<service> → the event schema)."""
    s = SCHEMAS.get(key)
    if s is not None:
        return s
    if key.startswith(EVENTS + "/"):
        return EVENT_SCHEMA
    raise KeyError(f"no schema for key {key!r}")


def encode(key: str, msg: dict) -> bytes:
    """Validate ``msg`` and pack it at this build's version; ``v``, and ``pub``/``pub_id``
    when absent, are filled in (this process's :func:`identity`). Raises EncodeError."""
    return msgpack.packb(_publishable(key, msg), use_bin_type=True)


def check_publication(key: str, msg: dict) -> None:
    """What :func:`encode` checks, the same verdicts and errors, without packing the bytes:
    the in-process pipeline, where no one reads the payload (issue 18 step 7)."""
    _publishable(key, msg)


def _publishable(key: str, msg: dict) -> dict:
    """The message :func:`encode` packs (checked, normalised), or EncodeError."""
    schema = schema_for(key)
    msg = dict(msg)
    msg.setdefault("v", schema.version)
    if msg["v"] >= 2 and ("pub" not in msg or "pub_id" not in msg):
        name, pid = identity()
        msg.setdefault("pub", name)
        msg.setdefault("pub_id", pid)
    try:
        return schema.validate(msg)
    except ValueError as e:
        raise EncodeError(f"{key}: {e}") from None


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
    except _UnknownJoint as e:
        raise DecodeError(key, str(e), "unknown_joint") from None
    except ValueError as e:
        raise DecodeError(key, str(e)) from None


def data_keys() -> Iterable[str]:
    return SCHEMAS.keys()


# -- admission: what every subscriber checks before a stage sees a message ----------------

def key_class(key: str) -> str:
    """The name a key's bounds go by in ``[bus.stale_s]``: robovie/imu/raw → imu_raw,
    robovie/events/<service> → events."""
    if key.startswith(EVENTS + "/"):
        return "events"
    return key.removeprefix(PREFIX + "/").replace("/", "_")


def check_bus_config(cfg_bus: dict) -> None:
    """The ``[bus]`` section's ranges (every service's config loader runs this too)."""
    from robovie.config import ConfigError
    if cfg_bus["clock"] not in ("loop", "source"):
        raise ConfigError("bus.clock", f"{cfg_bus['clock']!r}: loop or source")
    for k in ("future_s", "owner_silence_s", "handover_s", "stale_default_s"):
        if not cfg_bus[k] > 0:
            raise ConfigError(f"bus.{k}", "must be > 0")
    for k, v in cfg_bus["stale_s"].items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0:
            raise ConfigError(f"bus.stale_s.{k}", "must be a number > 0")


MAX_PUBLISHERS_TRACKED = 16   # per key; a flood of made-up ids costs a bounded table


@dataclass
class PublisherSeen:
    """One publisher of one key, as a subscriber saw it."""

    name: str
    first_recv: float
    last_recv: float
    received: int = 0
    refused: int = 0
    last_seq: int | None = None
    warned: bool = False

    def as_dict(self, now: float) -> dict:
        return {"pub": self.name, "received": self.received, "refused": self.refused,
                "last_seq": self.last_seq, "age_s": round(now - self.last_recv, 4)}


class InputGate:
    """The one admission check of decoded messages, run by every subscriber before its
    stage sees them: :meth:`robovie.bus.service.Service.serve` (``now`` = the loop's
    receive time) and :class:`robovie.stages.pipeline.Pipeline` (``now`` = the simulated
    or recorded clock), so live, replayed and simulated runs refuse the same samples.

    * **time**: ``t`` more than ``future_s`` ahead of ``now`` is refused as ``future``;
      older than the key's ``stale_s`` bound as ``stale`` (a broken clock, a replay onto a
      live bus, a forged sample: none of them describe the robot now). With
      ``clock = "source"`` (feeding a service a recording with ``robovie play``, as ROS's
      use_sim_time) ``now`` is the newest ``t`` accepted from the key's publisher instead
      of the receive time, reset when that publisher starts again (``seq`` back); a jump
      ahead that the next sample continues (a gap in the recording) moves it on, a lone
      outlier is refused;
    * **publisher**: the first publisher heard on a key owns it; samples from another
      publisher are refused as ``second_publisher`` and the first of each such publisher is
      reported once (:attr:`notices`, a service logs them as warnings). A new id under the
      owner's ``pub`` name (the service restarted) takes the key over once the owner has
      been silent for ``owner_silence_s``; a publisher of another name only after
      ``handover_s`` (a stray program must not win the key through a pause of the machine).

    :meth:`observe` does the same bookkeeping without refusing (the recorder keeps what it
    received and counts what it would have refused). Pure: no clock of its own."""

    def __init__(self, cfg_bus: dict, name: str = ""):
        check_bus_config(cfg_bus)
        self.name = name
        self.future_s = float(cfg_bus["future_s"])
        self.stale_s = {k: float(v) for k, v in cfg_bus["stale_s"].items()}
        self.default_stale_s = float(cfg_bus["stale_default_s"])
        self._stale_by_key: dict[str, float] = {}
        self.owner_silence_s = float(cfg_bus["owner_silence_s"])
        self.handover_s = float(cfg_bus["handover_s"])
        self.source_clock = cfg_bus["clock"] == "source"
        self.publishers: dict[str, dict[Any, PublisherSeen]] = {}
        self.owner: dict[str, Any] = {}
        self._source_now: dict[str, float] = {}
        self._source_jump: dict = {}          # source clock: a jump ahead waiting for a second sample
        self.counts: collections.Counter = collections.Counter()   # reason → samples
        self.notices: list[tuple[str, str]] = []                   # (level, message), drained by the caller
        self.last_ref = 0.0

    def stale_bound(self, key: str) -> float:
        b = self._stale_by_key.get(key)
        if b is None:
            b = self._stale_by_key[key] = self.stale_s.get(key_class(key), self.default_stale_s)
        return b

    def _add_publisher(self, key: str, table: dict, pid, msg: dict, now: float) -> PublisherSeen:
        """A publisher new to ``key``'s table; a full table forgets its longest silent one, never the owner."""
        others = [k for k in table if k != self.owner.get(key, _NOBODY)]
        if len(table) >= MAX_PUBLISHERS_TRACKED and others:
            gone = min(others, key=lambda k: table[k].last_recv)
            del table[gone]
            self._source_now.pop((key, gone), None)
        p = table[pid] = PublisherSeen(msg.get("pub", "?") if pid is not None else "(v1)", now, now)
        return p

    def check(self, key: str, msg: dict, now: float) -> str | None:
        """The reason ``msg`` (decoded, on ``key``, received at ``now``) is refused, or
        None; the bookkeeping (publishers, owner, counts) is done either way."""
        pid = msg.get("pub_id")                 # None: a version-1 publisher
        table = self.publishers.get(key)
        if table is None:
            table = self.publishers[key] = {}
        p = table.get(pid)
        if p is None:
            p = self._add_publisher(key, table, pid, msg, now)
        p.received += 1
        p.last_recv = now
        seq, t = msg["seq"], msg["t"]
        restarted = p.last_seq is not None and seq < p.last_seq
        p.last_seq = seq
        ref = now
        if self.source_clock:
            sk = (key, pid)
            if restarted or sk not in self._source_now:
                self._source_now[sk] = t
            ref = self._source_now[sk]
        self.last_ref = ref
        reason = None
        if t - ref > self.future_s:
            reason = "future"
            if self.source_clock:
                # a replay's own gap (the recorded stream paused) is a jump that the next
                # sample continues; a lone outlier is not: re-anchor on the second one
                sk = (key, pid)
                cand = self._source_jump.get(sk)
                if cand is not None and 0.0 <= t - cand <= self.future_s:
                    self._source_now[sk] = t
                    reason = None
                self._source_jump[sk] = t
        elif ref - t > (self._stale_by_key.get(key) or self.stale_bound(key)):   # stale_bound, memoised
            reason = "stale"
        else:
            owner = self.owner.get(key, _NOBODY)
            if owner is _NOBODY or owner == pid:
                self.owner[key] = pid
            else:
                op = self.publishers[key].get(owner)
                # the owner's service under a new id (it restarted) takes over after a short
                # silence; a publisher of another name only after a long one, so a stray
                # program never wins the key through a pause of the machine or the owner
                wait = self.owner_silence_s if op is None or op.name == p.name else self.handover_s
                if op is None or now - op.last_recv > wait:
                    self.owner[key] = pid
                    if owner is not _NOBODY:
                        self.notices.append(("info" if op is None or op.name == p.name else "warning",
                                             f"{key}: publisher {p.name} {pid} took over from "
                                             f"{op.name if op else '?'} {owner} (silent > {wait:g} s)"))
                else:
                    reason = "second_publisher"
            if reason is None and self.source_clock:
                self._source_now[(key, pid)] = max(self._source_now[(key, pid)], t)
                if self._source_jump.get((key, pid)) != t:
                    self._source_jump.pop((key, pid), None)
        if pid != self.owner.get(key, pid) and not p.warned:
            p.warned = True
            op = self.publishers[key].get(self.owner[key])
            self.notices.append(("warning", f"{key}: a second publisher, {p.name} {pid}, beside "
                                            f"{op.name if op else '?'} {self.owner[key]}; its samples "
                                            f"are refused while {op.name if op else 'the first'} publishes"))
        if reason is not None:
            p.refused += 1
            self.counts[reason] += 1
        return reason

    def admit(self, key: str, msg: dict, now: float) -> None:
        """Raise :class:`Dropped` if the message is refused (see :meth:`check`)."""
        reason = self.check(key, msg, now)
        if reason is not None:
            raise Dropped(reason, _why(reason, key, msg, now, self))

    observe = check   # the recorder: the same bookkeeping, the sample kept whatever it says

    def take_notices(self) -> list[tuple[str, str]]:
        out, self.notices = self.notices, []
        return out

    def status(self, now: float) -> dict:
        """``{key: {"owner": id, "publishers": {id: {...}}}}`` (JSON-able: a v1
        publisher's id is shown as "v1")."""
        return {k: {"owner": _pid_text(self.owner.get(k)),
                    "publishers": {_pid_text(pid): p.as_dict(now) for pid, p in table.items()}}
                for k, table in self.publishers.items()}


_NOBODY = object()


def _pid_text(pid) -> str:
    return "v1" if pid is None else str(pid)


def _why(reason: str, key: str, msg: dict, now: float, gate: InputGate) -> str:
    now = gate.last_ref
    if reason == "future":
        return f"t={msg['t']:.3f} is {msg['t'] - now:.3f} s ahead of now (bound {gate.future_s:g} s)"
    if reason == "stale":
        return f"t={msg['t']:.3f} is {now - msg['t']:.3f} s old (bound {gate.stale_bound(key):g} s)"
    return (f"from {msg.get('pub', '?')} {_pid_text(msg.get('pub_id'))} while "
            f"{_pid_text(gate.owner.get(key))} publishes")
