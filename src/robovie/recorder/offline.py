"""Offline pipeline: re-run the pipeline's stages over a recording, faster than real time.

:func:`replay_pipeline` reads ``robovie/imu/raw`` (and ``robovie/sim/truth`` and the bridge's
``robovie/bridge/arming``, what it wrote of the offsets in shadow mode, if present) in
recorded order and injects every sample, at its recorded source time, into the one stage
event loop (:class:`robovie.stages.pipeline.Pipeline`, built by the caller: for
``robovie replay-pipeline`` fusion → slope-estimator → corrector with the services'
configs, bus hops and the corrector's own tick on the recording's clock). It writes a new
recording with the original raw/truth/arming samples (exact bytes, original times) plus every
message the stages published. Orientation/slope/offsets already in the input are *not*
copied: the output holds only what the stages computed now.

The loop's clock follows the samples' source times, as the services' clocks followed
them live, except where a sample's ``t`` runs ahead of when it was recorded (its log
time, on the source clock) by more than the bus's ``future_s``: a forged or broken clock
(``t = now + 1e6 s``) must not move the replay a million seconds on. Such a sample, and
one older than the loop's clock, is delivered at the loop's clock, where the stages'
input gates refuse it as ``future`` or ``stale`` (counted in ``dropped``) as the live
services did.

A message the bus would refuse (out of range, not finite, ...) is handled as a live
service's publisher handles it: not written, not delivered, counted in the report's
``refused`` (per stage and key, with the first reason). ``strict=True`` makes it a
:class:`PipelineError` instead. A stage that raises always stops the run.
"""
from __future__ import annotations

import time
from typing import Callable

from robovie import bus
from robovie.stages.pipeline import PipelineError

from . import layout as L
from .reader import ReadReport, iter_messages
from .writer import McapRecorder

INPUT_KEYS = (bus.IMU_RAW, bus.SIM_TRUTH, bus.BRIDGE_ARMING)


def replay_pipeline(in_path, out_path, make_pipeline: Callable[..., object], *,
                    clock: Callable[[], float] = time.perf_counter,
                    compression: str | None = None, strict: bool = False) -> dict:
    """Run a pipeline over ``in_path``'s raw IMU samples into ``out_path``. Returns a
    report: inputs, outputs per key, recording duration, wall time and
    ``speed_x_realtime``, ``refused``. ``make_pipeline(t0_s=..., strict=...)`` is called
    once, at the first sample (its time is the pipeline's start). A stage that raises (or,
    with ``strict``, publishes a message the bus would refuse) stops the run with a
    :class:`PipelineError` naming the stage and the sample; the output file is closed
    properly either way."""
    report = ReadReport()
    src = iter_messages(in_path, (L.ROLE_RAW,), report)
    counts_in: dict[str, int] = {}
    t_first = t_last = None
    wall0 = clock()
    rec = pipe = None
    offset_ns = [0]              # log time − source time of the latest input: the outputs' log times
    latency_ns = None            # the least log time − source time of the inputs the clock followed

    def write(t, key, msg, payload):
        rec.record(key, payload if payload is not None else bus.encode(key, msg),
                   int(round(t * 1e9)) + offset_ns[0], decoded=msg)

    try:
        for m in src:
            if m.key not in INPUT_KEYS:
                continue
            msg = bus.decode(m.key, m.data)
            if rec is None:  # open lazily so the input's metadata (read first) is copied
                pipe = make_pipeline(t0_s=float(msg["t"]), strict=strict)
                first_meta = {k: v for k, v in report.metadata.items() if k not in L.RESERVED_METADATA}
                first_meta["offline"] = {"source": ", ".join(str(f) for f in report.files),
                                         "stages": ", ".join(st.name for st in pipe.stages)}
                rec = McapRecorder(out_path, metadata=first_meta, compression=compression)
                pipe.taps.append(write)
            t = float(msg["t"])
            lag_ns = m.log_time_ns - int(round(t * 1e9))
            if latency_ns is None:
                latency_ns = lag_ns
                future_s = min(g.future_s for g in pipe.gates.values())
            if (latency_ns - lag_ns) / 1e9 > future_s:     # t ahead of its own log time: not followed
                t_at = max(pipe.now(), (m.log_time_ns - latency_ns) / 1e9)
            else:
                t_at = max(pipe.now(), t)       # an older sample is judged at the loop's clock
                latency_ns = min(latency_ns, lag_ns)
                offset_ns[0] = lag_ns
            pipe.run_until(t_at)
            rec.record(m.key, m.data, m.log_time_ns, m.publish_time_ns, decoded=msg)
            counts_in[m.key] = counts_in.get(m.key, 0) + 1
            t_first = m.log_time_ns if t_first is None else t_first
            t_last = m.log_time_ns
            pipe.inject(m.key, msg, t_at)
        if rec is None:
            raise PipelineError(f"{in_path}: no {bus.IMU_RAW} or {bus.SIM_TRUTH} samples")
        pipe.run_until(pipe.now() + 4 * pipe.bus_delay_s)      # what the last samples still cause
    finally:
        if rec is not None and rec.error is None:
            rec.close()
    wall = max(clock() - wall0, 1e-9)
    duration = (t_last - t_first) / 1e9 if t_first is not None else 0.0
    return dict(input=str(in_path), output=str(out_path), inputs=counts_in,
                outputs=dict(pipe.published), duration_s=duration, wall_s=wall,
                speed_x_realtime=duration / wall, input_cut_short=report.cut_short,
                refused=dict(pipe.refused), dropped=dict(pipe.dropped))
