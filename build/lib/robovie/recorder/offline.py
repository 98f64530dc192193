"""Offline pipeline: re-run the processing cores over a recording, faster than real time.

:func:`replay_pipeline` reads ``robovie/imu/raw`` (and ``robovie/sim/truth`` if present)
in recorded order, offers every sample to the caller's stages, and writes a new
recording with the original raw/truth samples (exact bytes, original times) plus the
recomputed messages. Orientation/slope/offsets already in the input are *not* copied:
the output holds only what the stages computed now.

A stage is ``stage(key, msg) -> list[(key, msg)]`` (a callable, e.g. a fusion core
wrapped by the caller). Per input sample the stages act like a tiny bus, in order:
stage *i* is offered the input sample and every message stages ``0..i-1`` produced from
it, so fusion → slope → corrector chains without wiring. A stage ignores keys it does
not handle by returning ``[]``. Output messages get ``seq`` (per key, from 0) and ``t``
(the input sample's ``t``) when they lack them, are validated with :func:`bus.encode`,
and are stamped with the input sample's log time.

A message the bus would refuse (out of range, not finite, ...) is handled as a live
service's publisher handles it: not written, not offered to later stages, counted in the
report's ``refused`` (per stage and key, with the first reason). ``strict=True`` makes it
a :class:`PipelineError` instead. A stage that raises always stops the run.
"""
from __future__ import annotations

import time
from typing import Callable, Iterable, Sequence

from robovie import bus

from . import layout as L
from .reader import ReadReport, iter_messages
from .writer import McapRecorder

Stage = Callable[[str, dict], Iterable[tuple[str, dict]]]
INPUT_KEYS = (bus.IMU_RAW, bus.SIM_TRUTH)


class PipelineError(RuntimeError):
    pass


def replay_pipeline(in_path, out_path, make_stages: Callable[[], Sequence[Stage]], *,
                    clock: Callable[[], float] = time.perf_counter,
                    compression: str | None = None, strict: bool = False) -> dict:
    """Run the stages over ``in_path``'s raw IMU samples into ``out_path``. Returns a
    report: inputs, outputs per key, recording duration, wall time and
    ``speed_x_realtime``, ``refused``. ``make_stages()`` is called once (fresh, stateful
    stages). A stage that raises (or, with ``strict``, returns a message the bus would
    refuse) stops the run with a :class:`PipelineError` naming the stage and the sample;
    the output file is closed properly either way."""
    stages = list(make_stages())
    if not all(callable(s) for s in stages):
        raise TypeError("make_stages() must return a list of callables")
    report = ReadReport()
    src = iter_messages(in_path, (L.ROLE_RAW,), report)
    first_meta = None
    counts_in: dict[str, int] = {}
    counts_out: dict[str, int] = {}
    seqs: dict[str, int] = {}
    refused: dict[str, dict] = {}
    t_first = t_last = None
    wall0 = clock()
    rec = None
    try:
        for m in src:
            if m.key not in INPUT_KEYS:
                continue
            if rec is None:  # open lazily so the input's metadata (read first) is copied
                first_meta = {k: v for k, v in report.metadata.items()
                              if k not in L.RESERVED_METADATA}
                first_meta["offline"] = {"source": ", ".join(str(f) for f in report.files),
                                         "stages": ", ".join(_name(s) for s in stages)}
                rec = McapRecorder(out_path, metadata=first_meta, compression=compression)
            msg = bus.decode(m.key, m.data)
            rec.record(m.key, m.data, m.log_time_ns, m.publish_time_ns, decoded=msg)
            counts_in[m.key] = counts_in.get(m.key, 0) + 1
            t_first = m.log_time_ns if t_first is None else t_first
            t_last = m.log_time_ns
            produced = _run_stages(stages, m.key, msg, seqs, refused, strict)
            for k, out, payload in produced:
                rec.record(k, payload, m.log_time_ns, decoded=msg_of(payload, k))
                counts_out[k] = counts_out.get(k, 0) + 1
        if rec is None:
            raise PipelineError(f"{in_path}: no {bus.IMU_RAW} or {bus.SIM_TRUTH} samples")
    finally:
        if rec is not None and rec.error is None:
            rec.close()
    wall = max(clock() - wall0, 1e-9)
    duration = (t_last - t_first) / 1e9 if t_first is not None else 0.0
    return dict(input=str(in_path), output=str(out_path), inputs=counts_in,
                outputs=counts_out, duration_s=duration, wall_s=wall,
                speed_x_realtime=duration / wall, input_cut_short=report.cut_short,
                refused=refused)


def _name(stage) -> str:
    return getattr(stage, "__name__", None) or type(stage).__name__


def msg_of(payload: bytes, key: str) -> dict:
    """The decoded form of a payload :func:`bus.encode` just produced (cheap: unpack only;
    the message was validated when it was encoded)."""
    import msgpack
    return msgpack.unpackb(payload, raw=False)


def _run_stages(stages, key, msg, seqs, refused=None, strict=True) -> list[tuple[str, dict, bytes]]:
    """(key, message, encoded bytes) of everything the stages produced from one input."""
    offered = [(key, msg)]
    produced: list[tuple[str, dict]] = []
    for i, stage in enumerate(stages):
        new = []
        for k, m in offered:
            try:
                outs = stage(k, dict(m)) or []
                for ok, om in outs:
                    om = dict(om)
                    if "seq" not in om:
                        om["seq"] = seqs.get(ok, 0)
                    om.setdefault("t", msg["t"])
                    try:
                        payload = bus.encode(ok, om)  # validate now, to name the culprit
                    except bus.EncodeError as e:
                        if strict or refused is None:
                            raise
                        r = refused.setdefault(f"{_name(stage)} {ok}", {"count": 0, "first": ""})
                        if not r["count"]:
                            r["first"] = f"seq={m.get('seq')} t={m.get('t')}: {e}"
                        r["count"] += 1
                        continue
                    seqs[ok] = om["seq"] + 1
                    new.append((ok, om, payload))
            except Exception as e:
                raise PipelineError(f"stage {i} ({_name(stage)}) failed on {k} "
                                    f"seq={m.get('seq')} t={m.get('t')}: {e}") from e
        offered += [(k, m) for k, m, _p in new]
        produced += new
    return produced
