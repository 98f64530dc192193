"""The pipeline in-process on a recording's raw IMU (the same stages the services run):
fusion → slope-estimator → corrector, with the corrector ticking on the recording's own
clock at its configured rate and its offsets fed back to the slope estimator as on the bus.
Time is the samples' source time, so staleness checks behave as they did live."""
from __future__ import annotations

from robovie import bus
from robovie.stages.common import stage_config
from robovie.stages.corrector import CorrectorStage
from robovie.stages.fusion import FusionStage
from robovie.stages.slope import SlopeStage

STAGES = ("fusion", "slope-estimator", "corrector")


def split_overrides(overrides) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {s: [] for s in STAGES}
    for o in overrides or ():
        stage, sep, kv = o.partition(":")
        if not sep or stage not in out:
            raise ValueError(f"override {o!r} must be STAGE:KEY=VALUE with STAGE one of {STAGES}")
        out[stage].append(kv)
    return out


def make_offline_stages(walk: str = "default", overrides=()) -> list:
    ov = split_overrides(overrides)
    fusion = FusionStage(stage_config("fusion", ov["fusion"]))
    slope = SlopeStage(stage_config("slope-estimator", [f'walk.name="{walk}"', *ov["slope-estimator"]]))
    ccfg = stage_config("corrector", [f'walk.name="{walk}"', *ov["corrector"]])
    corrector = CorrectorStage(ccfg, model=slope.model, walk=slope.walk)
    period = 1.0 / ccfg["stage"]["rate_hz"]
    next_tick = {"t": None}

    def fusion_stage(key, msg):
        if key != bus.IMU_RAW:
            return []
        out = fusion.on_raw(msg)
        return [] if out is None else [(bus.ORIENT, out)]

    def slope_stage(key, msg):
        if key == bus.IMU_RAW:
            slope.on_raw(msg)
        elif key == bus.ORIENT:
            out = slope.on_orient(msg, msg["t"])
            return [] if out is None else [(bus.SLOPE, out)]
        return []

    def corrector_stage(key, msg):
        if key == bus.ORIENT:
            corrector.on_orient(msg)
        elif key == bus.SLOPE:
            corrector.on_slope(msg)
        elif key == bus.IMU_RAW:
            corrector.on_raw(msg)
            t = msg["t"]
            if next_tick["t"] is None:
                next_tick["t"] = t
            if t >= next_tick["t"]:
                next_tick["t"] += period * max(1, int((t - next_tick["t"]) / period) + 1)
                offsets, event = corrector.tick(t)
                slope.on_offsets(offsets)
                out = [(bus.OFFSETS, offsets)]
                if event is not None:
                    out.append((bus.event_key("corrector"), event))
                return out
        return []

    fusion_stage.__name__, slope_stage.__name__, corrector_stage.__name__ = STAGES[0], "slope", "corrector"
    return [fusion_stage, slope_stage, corrector_stage]
