"""In-process closed loop: the simulated board → protocol packets → FusionStage →
SlopeStage → CorrectorStage → offsets written back into the board's variables through
the bridge's :class:`robovie.bridge.OffsetWriter` and protocol write packets.

A fast, deterministic stand-in for the process pipeline (same stages, same packets, a
:class:`robovie.sim.clock.ManualClock`): the IMU loop at ``imu_hz`` (200 Hz, §7.1.3), the
corrector at ``motor_hz`` (50 Hz), writes coalesced at the bridge's offset rate. For tuning
signs, gains and timing before confirming with processes::

    loop = ClosedLoop(scenario="fixed:pitch_deg=10", walk="standing")
    rows = loop.run(8.0)          # one row per IMU step: truth, estimate, offsets
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from robovie import protocol as proto
from robovie.bridge import OffsetWriter
from robovie.frames import (inclination_rad, quat_conjugate, quat_multiply, quat_normalize,
                            remove_heading)
from robovie.sim.clock import ManualClock
from robovie.stages.common import stage_config
from robovie.stages.corrector import CorrectorStage
from robovie.stages.fusion import FusionStage
from robovie.stages.slope import SlopeStage

T0_S = 1000.0   # the stages' clock starts here (bus times must be > 0)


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


def build_sim_board(scenario="flat", walk="", clock=None, seed=0, quirks_off=(), walk_start_s=None,
                    sim_overrides=()):
    """``robovie.simproc.build_board`` on a given clock (the kinematic body)."""
    from robovie.config import layered, load_toml
    from robovie.simproc import DEFAULTS, DelayedStart, imu_quirks, parse_scenario
    from robovie.robot_model import load_robot_model
    from robovie.sim.config import load_board_config
    from robovie.sim.factory import build_sim_board as factory
    from robovie.walk import load_walk

    cfg = layered(load_toml(DEFAULTS), None, list(sim_overrides))
    s = dict(cfg["sim"])
    s.update(scenario=scenario, seed=seed, imu_quirks_off=list(quirks_off))
    if walk:
        s["walk"] = walk
    if walk_start_s is not None:
        s["walk_start_s"] = walk_start_s
    model = load_robot_model()
    w = load_walk(s["walk"] or load_board_config(s["board"])["board"]["walk"], model=model)
    if s["walk_start_s"] > 0:
        w = DelayedStart(w, model.erect_pose_deg, s["walk_start_s"], s["walk_blend_s"])
    board = factory(board=s["board"], walk=w, scenario=parse_scenario(s["scenario"]), seed=s["seed"],
                    model=model, quirks=imu_quirks(s), clock=clock)
    return board, model


class ClosedLoop:
    def __init__(self, scenario="flat", walk="standing", overrides=(), *, imu_hz=200.0, motor_hz=50.0,
                 seed=0, quirks_off=(), walk_start_s=None, corrections=True, offset_delay_steps=1,
                 truth_orientation=False):
        self.clock = ManualClock()
        self.board, self.model = build_sim_board(scenario, walk, self.clock, seed, quirks_off, walk_start_s)
        walk_name = walk or "default"
        ov = {"fusion": [], "slope-estimator": [], "corrector": []}
        for o in overrides:
            stage, _, kv = o.partition(":")
            ov[stage].append(kv)
        self.fusion = FusionStage(stage_config("fusion", ov["fusion"]))
        self.slope = SlopeStage(stage_config("slope-estimator", [f'walk.name="{walk_name}"',
                                                                 *ov["slope-estimator"]]), model=self.model)
        ccfg = stage_config("corrector", [f'walk.name="{walk_name}"', *ov["corrector"]])
        self.corrector = CorrectorStage(ccfg, model=self.model, walk=self.slope.walk)
        bcfg = stage_config("usb-bridge")
        self.writer = OffsetWriter(self.model, bcfg["bridge"]["offset_rate_hz"])
        self.dt = 1.0 / imu_hz
        self.motor_every = max(1, round(imu_hz / motor_hz))
        self.corrections = corrections
        if not corrections:   # "without corrections": the corrector is switched off (offsets 0)
            self.corrector.set_enabled(False)
        self.offset_delay_steps = offset_delay_steps
        # diagnostic only: the slope and corrector stages get the simulator's true torso
        # orientation instead of fusion's (fusion still runs, for its error)
        self.truth_orientation = truth_orientation
        self.fusion_err_deg: list[float] = []   # bus hop corrector → bridge, in IMU steps
        self._pending: list[tuple[int, dict]] = []
        self.k = 0
        self.last_offsets: dict | None = None
        self.offsets_log: list[tuple[float, dict]] = []

    # -- the bridge's side ---------------------------------------------------------------
    def _read(self, t: float) -> dict:
        ax, ay, az, gx, gy = proto.parse_imu_reply(self.board.handle(proto.read_imu_packet())[0])
        idx, status = proto.parse_var_reply(self.board.handle(proto.read_var_packet(self.model.status_var))[0])
        return dict(t=t, acc_x_counts=ax, acc_y_counts=ay, acc_z_counts=az, gyro_x_counts=gx,
                    gyro_y_counts=gy, pose_status=status, source="sim")

    def _write(self, now: float) -> None:
        writes = self.writer.due_writes(now)
        for var, units in writes:
            self.board.handle(proto.write_var_packet(var, units))
        self.writer.mark_written(writes, now)

    def board_offsets_deg(self) -> dict:
        """What the board's offset variables hold now, degrees per joint."""
        return {n: self.board.var(j.offset_var) / j.servo_units_per_deg for n, j in self.model.joints.items()}

    # -- one IMU step ----------------------------------------------------------------------
    def step(self) -> Row:
        self.clock.advance(self.dt)
        t = T0_S + self.clock.now_s()
        raw = self._read(t)
        self.slope.on_raw(raw)
        self.corrector.on_raw(raw)
        orient = self.fusion.on_raw(raw)
        if orient is not None:
            tq = quat_normalize(self.board.truth()["torso_quat"])
            self.fusion_err_deg.append(math.degrees(inclination_rad(
                quat_multiply(quat_conjugate(remove_heading(tq)), remove_heading(orient["quat_wxyz"])))))
            if self.truth_orientation:
                orient = {**orient, "quat_wxyz": [float(x) for x in remove_heading(tq)]}
            self.corrector.on_orient(orient)
            sl = self.slope.on_orient(orient, t)
            if sl is not None:
                self.corrector.on_slope(sl)
        if self.k % self.motor_every == 0:
            msg, _event = self.corrector.tick(t)
            self.slope.on_offsets(msg)
            self.last_offsets = msg
            self.offsets_log.append((t, msg))
            self._pending.append((self.k + self.offset_delay_steps, msg))
        while self._pending and self._pending[0][0] <= self.k:
            _, msg = self._pending.pop(0)
            self.writer.submit(msg["offsets_deg"], t)
        self._write(t)
        self.k += 1
        tr = self.board.truth()
        est = self.slope.last
        q = quat_normalize(tr["torso_quat"])
        return Row(t=self.clock.now_s(), torso_incl_deg=math.degrees(inclination_rad(q)),
                   torso_roll_deg=math.degrees(tr["torso_roll_rad"]),
                   torso_pitch_deg=math.degrees(tr["torso_pitch_rad"]),
                   plane_pitch_deg=math.degrees(tr["plane_pitch_rad"]),
                   plane_roll_deg=math.degrees(tr["plane_roll_rad"]),
                   est_roll_deg=orient["roll_deg"] if orient else math.nan,
                   est_pitch_deg=orient["pitch_deg"] if orient else math.nan,
                   slope_pitch_deg=est.slope_pitch_deg if est else math.nan,
                   slope_roll_deg=est.slope_roll_deg if est else math.nan,
                   slope_ready=bool(est and est.ready),
                   offsets_active=bool(self.last_offsets and self.last_offsets["active"]),
                   pose_index=tr.get("pose_index"))

    def run(self, seconds: float) -> list[Row]:
        return [self.step() for _ in range(int(round(seconds / self.dt)))]

    def set_scenario(self, spec: str) -> None:
        from robovie.simproc import parse_scenario
        from robovie.sim.scenarios import make_scenario
        self.board.body.scenario = make_scenario(parse_scenario(spec))
