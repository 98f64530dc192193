"""Live control over the Foxglove WebSocket protocol, mapped onto the queryables the
stages already serve (the same ones `robovie corrector ...` and `robovie slope reset` use):

=============================  ==============================================================
protocol                       robovie/@cmd/...
=============================  ==============================================================
parameter ``corrector.<p>``    ``corrector/set {p: value}`` for each run-time parameter
                               (:data:`robovie.stages.corrector.LIVE_PARAMS`), range-checked by
                               the corrector itself, as from the command line
parameter ``corrector.enabled`` ``corrector/on`` / ``corrector/off``
service ``corrector/on|off``   ``corrector/on`` / ``corrector/off``
service ``corrector/set``      ``corrector/set`` with the request's JSON object
service ``slope-estimator/reset`` ``slope-estimator/reset``
=============================  ==============================================================

Pure: requests are planned here and sent by the tool's loop (:mod:`.server`), never from
a protocol or Zenoh callback. A refused value comes back from the stage as ``{"ok":
false, "error": ...}``; the tool shows it to the clients as an error status and
re-publishes the values in force.
"""
from __future__ import annotations

from dataclasses import dataclass

CORRECTOR = "corrector"
SLOPE = "slope-estimator"
PREFIX = "corrector."
ENABLED = "corrector.enabled"

# Foxglove service name → (service, command); requests and responses are JSON objects
SERVICES = {
    "corrector/on": (CORRECTOR, "on"),
    "corrector/off": (CORRECTOR, "off"),
    "corrector/set": (CORRECTOR, "set"),
    "slope-estimator/reset": (SLOPE, "reset"),
}


@dataclass(frozen=True)
class Request:
    service: str
    command: str
    payload: dict


def parameter_names(live_params) -> list[str]:
    return [ENABLED, *(PREFIX + p for p in live_params)]


def plan_set(values: dict, live_params) -> list[Request]:
    """The commands that set ``values`` (parameter name → value). ValueError on a name that
    is not a live parameter or a non-bool ``enabled``; the ranges are the corrector's to
    check (one place, as for `robovie corrector set`)."""
    gains, out = {}, []
    for name, value in values.items():
        if name == ENABLED:
            if not isinstance(value, bool):
                raise ValueError(f"{ENABLED} must be true or false, got {value!r}")
            out.append(Request(CORRECTOR, "on" if value else "off", {}))
        elif name.startswith(PREFIX) and name[len(PREFIX):] in live_params:
            gains[name[len(PREFIX):]] = value
        else:
            raise ValueError(f"{name!r} is not a live parameter; these are: {parameter_names(live_params)}")
    if gains:
        out.insert(0, Request(CORRECTOR, "set", gains))
    return out


def parameters_from_status(status: dict | None) -> dict:
    """Parameter name → value from the corrector's robovie/@status reply ({} without one)."""
    extra = (status or {}).get("extra") or {}
    if "params" not in extra:
        return {}
    out = {PREFIX + k: v for k, v in extra["params"].items()}
    if "enabled" in extra:
        out[ENABLED] = bool(extra["enabled"])
    return out


def service_request(name: str, payload: bytes) -> Request:
    """The command a Foxglove service call maps onto; ValueError on a bad request."""
    import json
    if name not in SERVICES:
        raise ValueError(f"unknown service {name!r}")
    service, command = SERVICES[name]
    req = json.loads(payload) if payload else {}
    if not isinstance(req, dict):
        raise ValueError("the request must be a JSON object")
    if command != "set" and req:
        raise ValueError(f"{name} takes no arguments")
    return Request(service, command, req)


CORRECTOR_STATE_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "robovie.CorrectorState",
    "description": "The corrector's state from its robovie/@status reply, polled by the live view.",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "poll time, s"},
        "state": {"type": "string", "description": "service state (active, inactive, ...)"},
        "detail": {"type": "string"},
        "enabled": {"type": "boolean", "description": "corrections switched on"},
        "active": {"type": "boolean", "description": "offsets being applied"},
        "reason": {"type": "string", "description": "why inactive or limited"},
        "envelope": {"type": "number", "description": "ramp-in/out envelope 0..1"},
        "fall": {"type": "boolean"},
        "falls": {"type": "integer"},
        "mode": {"type": "string"},
        "params": {"type": "object", "description": "the live parameters in force"},
    },
}


def corrector_state(t_s: float, status: dict) -> dict:
    """The /corrector/state message from a corrector status reply."""
    extra = status.get("extra") or {}
    out = {"t": t_s, "state": str(status.get("state", "")), "detail": str(status.get("detail", ""))}
    for k in ("enabled", "active", "reason", "envelope", "fall", "falls", "mode", "params"):
        if k in extra:
            out[k] = extra[k]
    return out
