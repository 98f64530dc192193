"""Lockstep: the services' stages against the physics, in one process, on a simulated clock.

The board (:func:`robovie.sim.factory.build_board`, MuJoCo body) and the pipeline's four
stages run in the one stage event loop (:func:`robovie.stages.loop.sim_pipeline`): the
bridge's pyusb cycle at its ``rate_hz`` (200 Hz: IMU read, status read, the due offset
writes), fusion, slope and corrector on their services' effective configs
(``SERVICE:section.key=value`` overrides), a bus hop between every two stages
(``config/pipeline.toml``), the corrector's motor tick (50 Hz), pose tracking from the
``status`` variable and fusion's own walking/standing choice (§8.2.2): what ``robovie up
--sim physics`` runs, without the processes.

A monitor samples the body's truth at the motor rate: falls, the torso's inclination
while walking, the slope estimate's error, progress. Deterministic per seed: events run in
(time, sequence) order; all randomness comes from the seed (IMU noise, robot spread).
``run_lockstep`` returns a :class:`RunSummary`.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from robovie import bus
from robovie.frames import inclination_rad, roll_pitch_from_quat


@dataclass
class RunSummary:
    scenario: dict
    seed: int
    corrections: bool
    duration_s: float              # walk time simulated (after the stand and blend)
    fell: bool
    fall_t_s: float | None         # walk time of the fall (None if it did not fall; < 0: fell standing, before the walk)
    progress_m: float              # forward progress along the ground since the start
    tilt_mean_deg: float           # torso inclination from vertical while walking
    tilt_rms_deg: float
    tilt_max_deg: float
    slope_err_pitch_deg: float     # mean |estimate − truth| while walking and ready
    slope_err_roll_deg: float
    slope_final_deg: tuple         # (pitch, roll) estimate at the end
    slope_truth_deg: tuple         # (pitch, roll) of the plane under the robot at the end
    heading_final_deg: float       # yaw spin over the run (started at 0)
    heading_max_deg: float
    double_lift_share: float       # share of walking ticks with no foot on the ground
    max_offset_deg: float          # largest |offset| the corrector sent
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)

    def success(self, min_progress_m: float) -> bool:
        return (not self.fell) and self.progress_m >= min_progress_m


def run_lockstep(scenario="flat", seed: int = 0, *, slope_deg: float | None = None, corrections: bool = True,
                 duration_s: float = 20.0, overrides=(), stand_s: float | None = None,
                 blend_s: float | None = None, walk: str = "", perturb: bool = True, oracle: tuple = (),
                 trace: bool = False, stop_on_fall: bool = True, on_tick=None,
                 bus_delay_s: float | None = None, sim_overrides=()) -> RunSummary:
    """One deterministic physics run; see the module docstring. ``overrides``:
    ``SERVICE:section.key=value`` texts for the stages; ``sim_overrides``: ``sim.key=value``
    for the board (config/sim.toml). ``trace=True`` keeps a trace at the motor rate
    (truth, estimate, offsets) in ``summary.extra["trace"]``; ``on_tick(t_s, body)`` is
    called at every monitor tick (rendering). ``oracle``: see
    :func:`robovie.stages.loop.sim_pipeline` (diagnosis only)."""
    import time as _time

    from robovie.sim.factory import board_spec_from_config, sim_config
    from robovie.stages.loop import sim_pipeline

    wall0 = _time.perf_counter()
    s = sim_config(list(sim_overrides))["sim"]
    kw = {k: v for k, v in (("stand_s", stand_s), ("blend_s", blend_s)) if v is not None}
    spec = board_spec_from_config(s, body="physics", scenario=scenario, seed=int(seed), slope_deg=slope_deg,
                                  perturb=perturb, walk=walk or s["walk"], **kw)
    p, board = sim_pipeline(spec, overrides, corrections=corrections, oracle=oracle, bus_delay_s=bus_delay_s)
    body, motion = board.physics, board.walk_motion
    corrector = p.by_name["corrector"]
    m = _Monitor(p, board, trace, stop_on_fall, on_tick)
    p.every(1.0 / corrector.tick_hz, m.tick)
    t_end = p.t0_s + motion.walk_start_s + float(duration_s)
    p.run_until(t_end)

    tr = body.truth()
    est = p.by_name["slope-estimator"].last
    ready = est is not None and est.ready and math.isfinite(est.slope_pitch_deg)
    arr = np.asarray(m.tilts) if m.tilts else np.zeros(1)
    fall_walk_t = None if m.fell_t is None else m.fell_t - motion.walk_start_s
    summary = RunSummary(
        scenario=dict(board.scenario), seed=int(seed), corrections=bool(corrections),
        duration_s=float(duration_s), fell=m.fell_t is not None, fall_t_s=fall_walk_t,
        progress_m=float(tr["progress_m"]), tilt_mean_deg=float(arr.mean()),
        tilt_rms_deg=float(np.sqrt(np.mean(arr ** 2))), tilt_max_deg=float(arr.max()),
        slope_err_pitch_deg=float(np.mean(m.err_p)) if m.err_p else math.nan,
        slope_err_roll_deg=float(np.mean(m.err_r)) if m.err_r else math.nan,
        slope_final_deg=((float(est.slope_pitch_deg), float(est.slope_roll_deg)) if ready
                         else (math.nan, math.nan)),
        slope_truth_deg=(math.degrees(tr["plane_pitch_rad"]), math.degrees(tr["plane_roll_rad"])),
        heading_final_deg=float(m.headings[-1]) if m.headings else 0.0,
        heading_max_deg=float(np.max(np.abs(m.headings))) if m.headings else 0.0,
        double_lift_share=m.lifted / m.walk_ticks if m.walk_ticks else 0.0,
        max_offset_deg=m.max_off)
    summary.wall_s = _time.perf_counter() - wall0
    summary.extra["sim_s"] = p.now() - p.t0_s
    summary.extra["dropped"] = dict(p.dropped)
    if m.fall_pose is not None:       # torso attitude when the fall was declared: which way it went
        summary.extra["fall_pitch_deg"], summary.extra["fall_roll_deg"] = m.fall_pose
    if trace:
        summary.extra["trace"] = m.rows
    return summary


class _Monitor:
    """The run's observer: the latest orientation, slope and offsets from the bus, the
    body's truth at the motor rate."""

    def __init__(self, p, board, trace: bool, stop_on_fall: bool, on_tick):
        self.p, self.board, self.body, self.motion = p, board, board.physics, board.walk_motion
        self.trace, self.stop_on_fall, self.on_tick = trace, stop_on_fall, on_tick
        self.orient = self.slope = None
        self.offsets: dict = {}
        self.tilts, self.err_p, self.err_r, self.headings, self.rows = [], [], [], [], []
        self.lifted = self.walk_ticks = 0
        self.max_off = 0.0
        self.fell_t = self.fall_pose = None
        p.taps.append(self._seen)

    def _seen(self, t, key, msg, payload) -> None:
        if key == bus.ORIENT:
            self.orient = msg
        elif key == bus.SLOPE:
            self.slope = msg
        elif key == bus.OFFSETS:
            self.offsets = msg["offsets_deg"]
            if self.offsets:
                self.max_off = max(self.max_off, max(abs(v) for v in self.offsets.values()))

    def tick(self, t: float):
        self.board.update()
        if self.on_tick is not None:
            self.on_tick(t, self.body)
        tr = self.body.truth()
        wt = self.motion.walk_time(t - self.p.t0_s)
        est = self.slope
        if wt is not None:
            self.tilts.append(math.degrees(inclination_rad(np.asarray(tr["torso_quat"]))))
            self.headings.append(math.degrees(tr["heading_rad"]))
            self.walk_ticks += 1
            if not any(tr["feet_in_contact"].values()):
                self.lifted += 1
            if est is not None and est["ready"]:
                self.err_p.append(abs(est["slope_pitch_deg"] - math.degrees(tr["plane_pitch_rad"])))
                self.err_r.append(abs(est["slope_roll_deg"] - math.degrees(tr["plane_roll_rad"])))
        if self.trace:
            fr, fp = (roll_pitch_from_quat(self.orient["quat_wxyz"]) if self.orient else (math.nan, math.nan))
            ready = est is not None and est["ready"]
            self.rows.append({
                "fusion_roll_deg": math.degrees(fr), "fusion_pitch_deg": math.degrees(fp),
                "t": t - self.p.t0_s, "walk_t": wt, "torso_pitch_deg": math.degrees(tr["torso_pitch_rad"]),
                "torso_roll_deg": math.degrees(tr["torso_roll_rad"]),
                "plane_pitch_deg": math.degrees(tr["plane_pitch_rad"]),
                "plane_roll_deg": math.degrees(tr["plane_roll_rad"]),
                "est_pitch_deg": est["slope_pitch_deg"] if ready else math.nan,
                "est_roll_deg": est["slope_roll_deg"] if ready else math.nan,
                "progress_m": tr["progress_m"], "heading_deg": math.degrees(tr["heading_rad"]),
                "feet": dict(tr["feet_in_contact"]), "pos": tr["torso_pos_m"],
                "offsets": dict(self.offsets)})
        if self.body.fallen and self.fell_t is None:
            self.fell_t = self.body.fall_t_s
            self.fall_pose = (math.degrees(tr["torso_pitch_rad"]), math.degrees(tr["torso_roll_rad"]))
            if self.stop_on_fall:
                return StopIteration
        return None
