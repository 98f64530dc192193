"""The simulated robot in the one stage event loop (:mod:`robovie.stages.pipeline`):
the board (:func:`robovie.sim.factory.build_board`) behind the bridge's real pyusb code
path (an in-process backend), and BridgeStage → FusionStage → SlopeStage → CorrectorStage
with the services' effective configs, bus hops and pose tracking, on a
:class:`robovie.sim.clock.ManualClock`.

:func:`sim_pipeline` builds it (the physics lockstep and ``robovie sim-run`` use it too);
:class:`ClosedLoop` steps it one bridge cycle at a time and returns one row per cycle, for
tests that judge the kinematic body sample by sample (a cycle may be made late: a USB
stall)::

    loop = ClosedLoop(scenario="fixed:pitch_deg=10", walk="standing")
    rows = loop.run(8.0)          # one row per IMU step: truth, estimate, offsets
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from robovie import bus
from robovie.frames import inclination_rad, quat_conjugate, quat_multiply, quat_normalize, remove_heading
from robovie.sim.clock import ManualClock
from robovie.stages.config import PIPELINE, pipeline_configs
from robovie.stages.pipeline import T0_S, Pipeline, make_stages


@dataclass
class Row:
    t: float                  # loop time (s since the start)
    torso_incl_deg: float     # truth: torso tilt from vertical
    torso_roll_deg: float
    torso_pitch_deg: float
    plane_pitch_deg: float
    plane_roll_deg: float
    est_roll_deg: float       # fusion
    est_pitch_deg: float
    slope_pitch_deg: float    # slope stage (nan until initialised)
    slope_roll_deg: float
    slope_ready: bool
    offsets_active: bool
    pose_index: int | None    # truth


def sim_pipeline(spec, overrides=(), *, corrections: bool = True, oracle: tuple = (), manual=(),
                 bus_delay_s: float | None = None, hop=None, stalls=None):
    """(pipeline, board) for a :class:`robovie.sim.factory.BoardSpec`: the services' stages
    on their effective configs (``SERVICE:section.key=value`` overrides; the stages get the
    board's walk, as ``robovie up --walk`` gives it), the bridge reaching the board through
    pyusb. ``corrections=False``: the corrector switched off (it publishes zero offsets).
    ``oracle`` (diagnosis only): ``"orientation"`` replaces fusion's quaternion with the
    true torso's at the sample's time, ``"slope"`` the slope estimate with the true plane.
    ``hop``: the bus's delivery time (:class:`robovie.stages.pipeline.Pipeline`), None = a
    fixed ``bus_delay_s``. ``stalls``: a :class:`robovie.stages.pipeline.StallPlan`, the
    stages' processes paused (a loaded machine)."""
    from robovie.sim.factory import build_board
    from robovie.sim.usb_backend import get_inprocess_backend

    clock = ManualClock()
    board = build_board(spec, clock)
    configs = pipeline_configs(overrides, services=PIPELINE, walk=spec.walk or "default")
    backend = get_inprocess_backend(board, configs["usb-bridge"]["usb"])
    # the stages' time source is the pipeline's now(), t0_s + clock.now_s(), read without the
    # two calls through the pipeline (issue 18 step 8: ~7 reads per bridge cycle)
    t0_s, now_s = float(T0_S), clock.now_s

    def stage_clock() -> float:
        return t0_s + now_s()
    stages = make_stages(configs, model=board.model, backend=backend, clock=stage_clock)
    p = Pipeline(stages, clock=clock, manual=manual, bus_delay_s=bus_delay_s, t0_s=t0_s,
                 bus_cfg={n: c["bus"] for n, c in configs.items()}, hop=hop, stalls=stalls)
    if not corrections:
        p.by_name["corrector"].set_enabled(False)
    if oracle:
        attach_oracle(p, board, oracle)
    return p, board


def attach_oracle(p: Pipeline, board, oracle) -> None:
    """Diagnosis: the true torso orientation (at the raw sample's time) for fusion's, and/or
    the true plane tilt as a ready slope estimate."""
    truth_at: dict = {}

    def on_publish(t, key, msg, payload):
        if key == bus.IMU_RAW:
            tr = board.truth()
            truth_at[msg["t"]] = (remove_heading(quat_normalize(tr["torso_quat"])),
                                  math.degrees(tr["plane_pitch_rad"]), math.degrees(tr["plane_roll_rad"]))
            if len(truth_at) > 400:
                del truth_at[next(iter(truth_at))]
    p.taps.insert(0, on_publish)
    if "orientation" in oracle:
        def orient(msg):
            tr = truth_at.get(msg["t"])
            return msg if tr is None else {**msg, "quat_wxyz": [float(x) for x in tr[0]]}
        p.rewrite[bus.ORIENT] = orient
    if "slope" in oracle:
        def slope(msg):
            tr = truth_at.get(msg["t"])
            return msg if tr is None else {**msg, "slope_pitch_deg": tr[1], "slope_roll_deg": tr[2],
                                           "var_pitch_deg2": 0.0, "var_roll_deg2": 0.0, "ready": True}
        p.rewrite[bus.SLOPE] = slope


class ClosedLoop:
    """The kinematic board in the pipeline, one bridge cycle per :meth:`step` (``dt`` after
    the previous one: set ``loop.dt`` for a late read)."""

    def __init__(self, scenario="flat", walk="standing", overrides=(), *, imu_hz=200.0, seed=0,
                 quirks_off=(), stand_s=None, corrections=True, truth_orientation=False, sim_overrides=()):
        from robovie.sim.factory import board_spec_from_config, sim_config
        s = sim_config(list(sim_overrides))["sim"]
        kw = dict(body="kinematic", scenario=scenario, seed=seed, imu_quirks_off=tuple(quirks_off), walk=walk)
        if stand_s is not None:
            kw["stand_s"] = stand_s
        self.pipeline, self.board = sim_pipeline(board_spec_from_config(s, **kw), overrides,
                                                 corrections=corrections, manual=("usb-bridge",),
                                                 oracle=("orientation",) if truth_orientation else ())
        self.model, self.clock = self.board.model, self.pipeline.clock
        st = self.pipeline.by_name
        self.bridge, self.fusion, self.slope, self.corrector = (st["usb-bridge"], st["fusion"],
                                                                st["slope-estimator"], st["corrector"])
        self.writer = self.bridge.core.writer
        self.dt = 1.0 / imu_hz
        self.fusion_err_deg: list[float] = []
        self.last_orient: dict | None = None
        self.last_offsets: dict | None = None
        self.offsets_log: list[tuple[float, dict]] = []
        self.pipeline.taps.append(self._observe)

    def _observe(self, t, key, msg, payload) -> None:
        if key == bus.ORIENT and self.pipeline.rewrite.get(bus.ORIENT) is None:
            tq = quat_normalize(self.board.truth()["torso_quat"])
            self.fusion_err_deg.append(math.degrees(inclination_rad(
                quat_multiply(quat_conjugate(remove_heading(tq)), remove_heading(msg["quat_wxyz"])))))
            self.last_orient = msg
        elif key == bus.ORIENT:
            self.last_orient = msg
        elif key == bus.OFFSETS:
            self.last_offsets = msg
            self.offsets_log.append((t, msg))

    def board_offsets_deg(self) -> dict:
        """What the board's offset variables hold now, degrees per joint."""
        return {n: self.board.var(j.offset_var) / j.servo_units_per_deg for n, j in self.model.joints.items()}

    def step(self) -> Row:
        t = self.pipeline.now() + self.dt
        self.pipeline.step_stage("usb-bridge", t)
        tr = self.board.truth()
        est = self.slope.last
        o = self.last_orient
        q = quat_normalize(tr["torso_quat"])
        return Row(t=self.clock.now_s(), torso_incl_deg=math.degrees(inclination_rad(q)),
                   torso_roll_deg=math.degrees(tr["torso_roll_rad"]),
                   torso_pitch_deg=math.degrees(tr["torso_pitch_rad"]),
                   plane_pitch_deg=math.degrees(tr["plane_pitch_rad"]),
                   plane_roll_deg=math.degrees(tr["plane_roll_rad"]),
                   est_roll_deg=o["roll_deg"] if o else math.nan,
                   est_pitch_deg=o["pitch_deg"] if o else math.nan,
                   slope_pitch_deg=est.slope_pitch_deg if est else math.nan,
                   slope_roll_deg=est.slope_roll_deg if est else math.nan,
                   slope_ready=bool(est and est.ready),
                   offsets_active=bool(self.last_offsets and self.last_offsets["active"]),
                   pose_index=tr.get("pose_index"))

    def run(self, seconds: float) -> list[Row]:
        return [self.step() for _ in range(int(round(seconds / self.dt)))]

    def set_scenario(self, spec: str) -> None:
        from robovie.sim.scenarios import make_scenario, parse_scenario
        self.board.body.scenario = make_scenario(parse_scenario(spec))


__all__ = ["Row", "ClosedLoop", "sim_pipeline", "attach_oracle", "T0_S"]
