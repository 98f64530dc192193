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
    # the torso's attitude while walking (robovie.frames: pitch + = forward, roll + = left side up):
    # signed mean (which way it leans) and largest magnitude
    torso_pitch_mean_deg: float = math.nan
    torso_pitch_max_deg: float = math.nan
    torso_roll_mean_deg: float = math.nan
    torso_roll_max_deg: float = math.nan
    body: str = "physics"          # physics (MuJoCo) | kinematic (feet on the plane: no fall, no progress)
    robot: dict = field(default_factory=dict)   # which robot: its kind, seed and every drawn value
                                                # (robovie.physics.randomisation.robot_report)
    wall_s: float = 0.0
    cpu_s: float = 0.0             # this process's CPU time over the run (a loaded machine's wall time is longer)
    build_s: float = 0.0           # the start within wall_s: kernels loaded, the MuJoCo model and the stages built
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)

    def success(self, min_progress_m: float) -> bool:
        return (not self.fell) and self.progress_m >= min_progress_m

    def fall_cause(self) -> str | None:
        """Which way it fell (the torso's attitude when the fall was declared), and whether
        standing erect before the walk; None if it did not fall."""
        if not self.fell:
            return None
        p, r = self.extra.get("fall_pitch_deg", 0.0), self.extra.get("fall_roll_deg", 0.0)
        if abs(p) >= abs(r):
            way = "forward" if p > 0 else "backward"
        else:                         # roll + = left side up: the torso's top goes to the right
            way = "to the right" if r > 0 else "to the left"
        when = "standing, before the walk" if (self.fall_t_s or 0.0) < 0.0 else "walking"
        return f"fell {way} ({when})"

    def sim_run_summary(self) -> dict:
        """``robovie sim-run``'s one summary (issue 18): ``rt_factor`` = simulated seconds
        (stand, blend and walk) per wall second, the board's and the stages' build included;
        ``build_s`` = that build (the process's first run also loads the compiled kernels
        here), ``loop_rt_factor`` = simulated seconds per wall second of the loop alone, what a
        sweep of many runs in one process gets."""
        sim_s = float(self.extra.get("sim_s", math.nan))
        build_s = self.build_s
        loop_s = self.wall_s - build_s
        return {"sim": self.body, "scenario": self.scenario, "seed": self.seed, "corrections": self.corrections,
                "fell": self.fell, "fall_cause": self.fall_cause(), "fall_t_s": self.fall_t_s,
                "progress_m": None if math.isnan(self.progress_m) else self.progress_m,
                "sim_s": sim_s, "wall_s": self.wall_s,
                "rt_factor": sim_s / self.wall_s if self.wall_s > 0 else math.inf,
                "build_s": build_s, "loop_rt_factor": sim_s / loop_s if loop_s > 0 else math.inf,
                "cpu_s": self.cpu_s,
                "torso_pitch_mean_deg": self.torso_pitch_mean_deg, "torso_pitch_max_deg": self.torso_pitch_max_deg,
                "torso_roll_mean_deg": self.torso_roll_mean_deg, "torso_roll_max_deg": self.torso_roll_max_deg,
                "robot": self.robot}


def run_lockstep(scenario="flat", seed: int = 0, *, slope_deg: float | None = None, corrections: bool = True,
                 duration_s: float = 20.0, overrides=(), stand_s: float | None = None,
                 blend_s: float | None = None, walk: str = "", robot: str | None = None, oracle: tuple = (),
                 trace: bool = False, stop_on_fall: bool = True, on_tick=None,
                 bus_delay_s: float | None = None, sim_overrides=(), taps=(), body: str = "physics",
                 stalls: dict | None = None) -> RunSummary:
    """One deterministic run; see the module docstring. ``body``: ``physics`` (MuJoCo) or
    ``kinematic`` (robovie.sim.body: the stance foot flat on the plane, so no fall and no
    progress: ``progress_m`` is NaN). ``robot``: ``nominal`` | ``spread`` | ``randomised``
    (:mod:`robovie.physics.randomisation`; None = config/sim.toml's); the randomised robot's
    bus hops are jittered too (:class:`~robovie.physics.randomisation.BusJitter`), also with
    the kinematic body, whose robot is otherwise the model's. ``overrides``:
    ``SERVICE:section.key=value`` texts for the stages; ``sim_overrides``: ``sim.key=value``
    for the board (config/sim.toml). ``trace=True`` keeps a trace at the motor rate
    (truth, estimate, offsets) in ``summary.extra["trace"]``; ``on_tick(t_s, body)`` is
    called at every monitor tick (rendering); ``taps``: observers ``tap(t, key, msg, payload)``
    of every bus publication (golden traces). ``oracle``: see
    :func:`robovie.stages.loop.sim_pipeline` (diagnosis only). ``stalls``: the stages'
    processes paused as a loaded machine pauses them, the keywords of
    :class:`robovie.stages.pipeline.StallPlan` (``stages``, ``pause_s``, ``every_s``, ``seed``)
    with ``start_s`` counted from the walk's start (default 0: the pauses begin with the walk)."""
    import time as _time

    from robovie.sim.factory import board_spec_from_config, sim_config
    from robovie.stages.loop import sim_pipeline

    wall0, cpu0 = _time.perf_counter(), _time.process_time()
    s = sim_config(list(sim_overrides))["sim"]
    kw = {k: v for k, v in (("stand_s", stand_s), ("blend_s", blend_s)) if v is not None}
    spec = board_spec_from_config(s, body=body, scenario=scenario, seed=int(seed), slope_deg=slope_deg,
                                  robot=robot or s["robot"], walk=walk or s["walk"], **kw)
    hop = None
    if spec.robot == "randomised":
        from robovie.physics.randomisation import BusJitter, draw_robot, load_randomisation_config
        from robovie.stages.pipeline import pipeline_defaults
        r = draw_robot(load_randomisation_config(), spec.seed, (), ())
        hop = BusJitter(pipeline_defaults()["bus_delay_s"] if bus_delay_s is None else bus_delay_s,
                        r["bus_jitter_mean_s"], r["bus_jitter_max_s"], spec.seed)
    plan = None
    if stalls:
        from robovie.stages.pipeline import T0_S, StallPlan
        st = dict(stalls)
        st["start_s"] = T0_S + spec.stand_s + spec.blend_s + float(st.get("start_s", 0.0))
        plan = StallPlan(**st)
    p, board = sim_pipeline(spec, overrides, corrections=corrections, oracle=oracle, bus_delay_s=bus_delay_s,
                            hop=hop, stalls=plan)
    motion = board.walk_motion
    body = board.physics if body == "physics" else board.body
    corrector = p.by_name["corrector"]
    m = _Monitor(p, board, trace, stop_on_fall, on_tick)
    p.taps.extend(taps)
    p.every(1.0 / corrector.tick_hz, m.tick)
    t_end = p.t0_s + motion.walk_start_s + float(duration_s)
    built_s = _time.perf_counter() - wall0    # the start: kernels loaded, MuJoCo model built, stages made
    p.run_until(t_end)

    tr = body.truth()
    pitch, roll = np.asarray(m.pitches or [math.nan]), np.asarray(m.rolls or [math.nan])
    est = p.by_name["slope-estimator"].last
    ready = est is not None and est.ready and math.isfinite(est.slope_pitch_deg)
    arr = np.asarray(m.tilts) if m.tilts else np.zeros(1)
    fall_walk_t = None if m.fell_t is None else m.fell_t - motion.walk_start_s
    summary = RunSummary(
        scenario=dict(board.scenario), seed=int(seed), corrections=bool(corrections),
        duration_s=float(duration_s), fell=m.fell_t is not None, fall_t_s=fall_walk_t,
        progress_m=float(tr.get("progress_m", math.nan)), tilt_mean_deg=float(arr.mean()),
        tilt_rms_deg=float(np.sqrt(np.mean(arr ** 2))), tilt_max_deg=float(arr.max()),
        slope_err_pitch_deg=float(np.mean(m.err_p)) if m.err_p else math.nan,
        slope_err_roll_deg=float(np.mean(m.err_r)) if m.err_r else math.nan,
        slope_final_deg=((float(est.slope_pitch_deg), float(est.slope_roll_deg)) if ready
                         else (math.nan, math.nan)),
        slope_truth_deg=(math.degrees(tr["plane_pitch_rad"]), math.degrees(tr["plane_roll_rad"])),
        heading_final_deg=float(m.headings[-1]) if m.headings else 0.0,
        heading_max_deg=float(np.max(np.abs(m.headings))) if m.headings else 0.0,
        double_lift_share=m.lifted / m.walk_ticks if m.walk_ticks else 0.0,
        max_offset_deg=m.max_off, body=spec.body, robot=_robot_report(spec, board, hop),
        torso_pitch_mean_deg=float(pitch.mean()), torso_pitch_max_deg=float(np.abs(pitch).max()),
        torso_roll_mean_deg=float(roll.mean()), torso_roll_max_deg=float(np.abs(roll).max()))
    summary.wall_s = _time.perf_counter() - wall0
    summary.cpu_s = _time.process_time() - cpu0
    summary.extra["sim_s"] = p.now() - p.t0_s
    summary.build_s = built_s
    summary.extra["dropped"] = dict(p.dropped)
    if plan is not None:
        summary.extra["stalls"] = {"pauses": sum(1 for a, _b in plan.windows if a < p.now()), "deferred": dict(p.stalled)}
    if m.fall_pose is not None:       # torso attitude when the fall was declared: which way it went
        summary.extra["fall_pitch_deg"], summary.extra["fall_roll_deg"] = m.fall_pose
    if trace:
        summary.extra["trace"] = m.rows
    return summary


def _robot_report(spec, board, hop) -> dict:
    """The run's robot: the physics body's draw, or (kinematic) the kind and seed; with the
    bus hop it ran on."""
    from robovie.physics.randomisation import robot_report
    phys = getattr(board, "physics", None)
    out = dict(phys.robot_params) if phys is not None else robot_report(spec.robot, spec.seed, None)
    if phys is None and spec.robot != "nominal":
        out["applied"] = "bus jitter only (the kinematic body has no masses, friction or servos)" \
            if spec.robot == "randomised" else "none (the kinematic body)"
    if hop is not None:
        out.update(bus_jitter_mean_s=hop.mean_s, bus_jitter_max_s=hop.max_s,
                   bus_jitter_extra_max_s=hop.extra_max_s, bus_deliveries=hop.n)
    return out


class _Monitor:
    """The run's observer: the latest orientation, slope and offsets from the bus, the
    body's truth at the motor rate."""

    def __init__(self, p, board, trace: bool, stop_on_fall: bool, on_tick):
        self.p, self.board, self.motion = p, board, board.walk_motion
        self.body = getattr(board, "physics", None) or board.body
        self.trace, self.stop_on_fall, self.on_tick = trace, stop_on_fall, on_tick
        self.orient = self.slope = None
        self.offsets: dict = {}
        self.tilts, self.err_p, self.err_r, self.headings, self.rows = [], [], [], [], []
        self.pitches, self.rolls = [], []
        self.lifted = self.walk_ticks = 0
        self.max_off = 0.0
        self.fell_t = self.fall_pose = None
        # what a tick reads of the body's truth: its attitude (the torso, the plane, heading and
        # contacts) where the body has one, the whole truth while tracing (issue 18 step 8)
        self._attitude = self.body.truth if trace else getattr(self.body, "attitude", self.body.truth)
        p.observers.append(self._seen)       # before any tap, as the first tap it was

    def _seen(self, t, key, msg) -> None:
        if key == bus.ORIENT:
            self.orient = msg
        elif key == bus.SLOPE:
            self.slope = msg
        elif key == bus.OFFSETS:
            self.offsets = msg["offsets_deg"]
            if self.offsets:
                self.max_off = max(self.max_off, max(map(abs, self.offsets.values())))

    def tick(self, t: float):
        self.board.update()
        if self.on_tick is not None:
            self.on_tick(t, self.body)
        wt = self.motion.walk_time(t - self.p.t0_s)
        # the truth is read only when something reads it: walking, tracing, or at the fall
        tr = self._attitude() if wt is not None or self.trace else None
        est = self.slope
        if wt is not None:
            self.tilts.append(math.degrees(inclination_rad(np.asarray(tr["torso_quat"]))))
            self.pitches.append(math.degrees(tr["torso_pitch_rad"]))
            self.rolls.append(math.degrees(tr["torso_roll_rad"]))
            self.walk_ticks += 1
            if "heading_rad" in tr:           # physics only: the kinematic body has its feet on the plane
                self.headings.append(math.degrees(tr["heading_rad"]))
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
                "progress_m": tr.get("progress_m", math.nan),
                "heading_deg": math.degrees(tr.get("heading_rad", math.nan)),
                "feet": dict(tr.get("feet_in_contact", {})), "pos": tr["torso_pos_m"],
                "offsets": dict(self.offsets)})
        if getattr(self.body, "fallen", False) and self.fell_t is None:
            if tr is None:
                tr = self._attitude()
            self.fell_t = self.body.fall_t_s
            self.fall_pose = (math.degrees(tr["torso_pitch_rad"]), math.degrees(tr["torso_roll_rad"]))
            if self.stop_on_fall:
                return StopIteration
        return None
