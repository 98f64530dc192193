"""How a robovie recording is laid out inside an MCAP file (one place, shared by the
writer, the reader and the player).

Per bus key ``K`` (e.g. ``robovie/imu/raw``) the file holds up to three channels:

=====================  ================  ===================================  ==============
topic                  message_encoding  schema (name / encoding)             content
=====================  ================  ===================================  ==============
``K``                  ``json``          ``robovie.ImuRaw`` / ``jsonschema``  decoded message
``K/@msgpack``         ``msgpack``       ``robovie.ImuRaw@msgpack`` / jsonsc. exact bus bytes
``K/@invalid``         ``json``          ``robovie.InvalidPayload`` / jsonsc. bad payloads
=====================  ================  ===================================  ==============

* The JSON channel is what Foxglove / Lichtblick / PlotJuggler show and plot.
* The msgpack channel keeps the original payload byte for byte; the player replays it.
  ``@`` chunks are Zenoh *verbatim* chunks, so such a topic can never be a data key that
  ``robovie/**`` matches: no clash with a real key is possible.
* Payloads that fail :func:`robovie.bus.decode` go to ``K/@invalid`` as JSON
  ``{"reason", "size", "payload_hex"}`` (the exact bytes, hex) and are counted; they are
  never replayed.
* Every channel carries metadata ``key`` (the bus key) and ``role`` (json/raw/invalid).
* Message ``log_time`` = receive time, ``publish_time`` = the sample's own ``t`` (ns),
  ``sequence`` = the sample's ``seq`` modulo 2**32.

Metadata records: ``robovie`` (version, start time, host, ...), ``config/<service>``,
``calibration``, and on clean close ``summary`` (plus attachment ``summary.json``).
"""
from __future__ import annotations

import json

from robovie import bus

ROLE_JSON = "json"
ROLE_RAW = "raw"
ROLE_INVALID = "invalid"
ROLES = (ROLE_JSON, ROLE_RAW, ROLE_INVALID)

RAW_SUFFIX = "/@msgpack"
INVALID_SUFFIX = "/@invalid"
RAW_SCHEMA_SUFFIX = "@msgpack"
INVALID_SCHEMA_NAME = "robovie.InvalidPayload"

META_ROBOVIE = "robovie"
META_SUMMARY = "summary"
META_CALIBRATION = "calibration"
META_CONFIG_PREFIX = "config/"
SUMMARY_ATTACHMENT = "summary.json"
RESERVED_METADATA = (META_ROBOVIE, META_SUMMARY)

INVALID_JSON_SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": INVALID_SCHEMA_NAME,
    "description": "A payload received on the bus that failed robovie.bus.decode, kept "
                   "for forensics (never replayed).",
    "type": "object",
    "properties": {
        "reason": {"type": "string", "description": "DecodeError reason"},
        "size": {"type": "integer", "description": "payload size, bytes"},
        "payload_hex": {"type": "string", "description": "the exact payload, hex"},
    },
    "required": ["reason", "size", "payload_hex"],
    "additionalProperties": False,
}


def topic_for(key: str, role: str) -> str:
    if role == ROLE_JSON:
        return key
    if role == ROLE_RAW:
        return key + RAW_SUFFIX
    if role == ROLE_INVALID:
        return key + INVALID_SUFFIX
    raise ValueError(f"unknown channel role {role!r}")


def json_channel_spec(key: str) -> tuple[str, str, bytes]:
    """``(topic, schema name, JSON Schema bytes)`` of a key's decoded (JSON) channel: what
    the recorder writes into MCAP and the live view (:mod:`robovie.liveview`) advertises
    over the Foxglove WebSocket protocol, so a layout made on a recording works live."""
    schema = bus.schema_for(key)
    return topic_for(key, ROLE_JSON), schema.name, dumps(schema.json_schema())


def key_role_of_topic(topic: str) -> tuple[str, str]:
    """Inverse of :func:`topic_for` (used when a channel lacks the metadata)."""
    if topic.endswith(RAW_SUFFIX):
        return topic[: -len(RAW_SUFFIX)], ROLE_RAW
    if topic.endswith(INVALID_SUFFIX):
        return topic[: -len(INVALID_SUFFIX)], ROLE_INVALID
    return topic, ROLE_JSON


# json.dumps with these arguments builds this same encoder on every call
_ENCODE = json.JSONEncoder(separators=(",", ":"), ensure_ascii=False).encode


def dumps(obj) -> bytes:
    return _ENCODE(obj).encode()
