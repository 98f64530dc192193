"""Valid synthetic bus messages built from the schemas (for tests, benches and demos).

Built from :data:`robovie.bus.SCHEMAS` field by field, so a new field or key is covered
without editing this file.
"""
from __future__ import annotations

from robovie import bus


def _value(f: bus.Field, i: int):
    if f.kind == "int":
        lo = int(f.lo) if f.lo is not None else 0
        hi = int(f.hi) if f.hi is not None else lo + 1000
        return max(lo, min(hi, (i % 7) - 3 if lo < 0 else lo + i % 7))
    if f.kind == "float":
        lo = f.lo if f.lo is not None else -1e3
        hi = f.hi if f.hi is not None else 1e3
        return max(lo, min(hi, 0.25 * ((i % 9) - 4)))
    if f.kind == "bool":
        return i % 2 == 0
    if f.kind == "str":
        return f.choices[i % len(f.choices)] if f.choices else f"s{i % 10}"
    if f.kind == "vec":
        if f.length == 4:
            return [1.0, 0.0, 0.0, 0.0]
        return [0.0] * f.length
    if f.kind == "fmap":
        return {"left_ankle_pitch": 0.5 * (i % 5), "right_ankle_pitch": 0.0}
    raise AssertionError(f.kind)


def sample_message(key: str, seq: int, t: float) -> dict:
    """A valid message for ``key`` (every optional field filled in)."""
    schema = bus.schema_for(key)
    msg = {f.name: _value(f, seq) for f in schema.fields}
    msg.update(seq=seq, t=t)
    return msg


def sample_payload(key: str, seq: int, t: float) -> bytes:
    return bus.encode(key, sample_message(key, seq, t))
