"""The simulated Robovie-X board (thesis §2.2, §4): 256 variables, the three packet
types, a walk played at the motor rate with per-motor offset variables added, and the
VS-IX001 converted at most at its maximum rate. Pure: packets in, packets out; time
from a ``Clock``; the body behind the ``Body`` interface.

Board behaviour the thesis implies but does not spell out (documented choices):
* a write (§4.2.1) gets no reply; a read (§4.2.2) and an IMU read (§4.2.3) get one;
* a malformed or unknown packet is dropped and counted (a real board would ignore it);
* ``status`` (pose index, §8.5) is set when a pose begins, as the walk program's
  operation block before each pose does;
* offsets are latched at each motor tick (``offset_latch = "tick"``), or only when a
  pose begins (``"pose"``: RobovieMaker variables change between poses, §2.2);
* the IMU converts on a free-running ``imu_max_rate_hz`` grid; a read within the
  same grid slot as the previous one repeats the last conversion.
"""
from __future__ import annotations

from types import MappingProxyType
from typing import Protocol

import numpy as np

from robovie import protocol as proto
from robovie.sim.clock import Clock, MonotonicClock

_NOT_READ = MappingProxyType({})     # the command a body that is not due to read it gets (_step_body)


class Motion(Protocol):
    """What the board plays: robovie.walk.Walk fits it."""
    def joints_deg_at(self, t_s: float) -> dict: ...
    def pose_at(self, t_s: float) -> tuple[int, float]: ...
    def status_of(self, pose_index: int) -> int: ...


class HeldPose:
    """A Motion that holds one pose forever (pose 0, status ``status``)."""

    def __init__(self, joints_deg: dict, status: int = 0):
        self.joints_deg = dict(joints_deg)
        self.status = status

    def joints_deg_at(self, t_s: float) -> dict:
        return dict(self.joints_deg)

    def pose_at(self, t_s: float) -> tuple[int, float]:
        return 0, t_s

    def status_of(self, pose_index: int) -> int:
        return self.status


class OffsetMap:
    """Which variable carries each motor's offset, and servo units per degree."""

    def __init__(self, var_of: dict[str, int], units_per_deg: dict[str, float]):
        if set(var_of) != set(units_per_deg):
            raise ValueError("offset map: var_of and units_per_deg must name the same joints")
        self.var_of = dict(var_of)
        self.units_per_deg = dict(units_per_deg)

    @classmethod
    def from_model(cls, model) -> "OffsetMap":
        return cls({n: j.offset_var for n, j in model.joints.items()},
                   {n: j.servo_units_per_deg for n, j in model.joints.items()})


class SimBoard:
    def __init__(self, board_cfg: dict, imu, body, motion: Motion, offsets: OffsetMap,
                 status_var: int, clock: Clock | None = None, body_rate_hz: float | None = None):
        cfg = board_cfg
        self.memory_size = int(cfg["memory_size"])
        self.read_only = [tuple(r) for r in cfg.get("read_only", [])]
        self.motor_period_s = 1.0 / float(cfg["motor_rate_hz"])
        self.imu_min_interval_s = 1.0 / float(cfg["imu_max_rate_hz"])
        self.body_dt_s = 1.0 / float(body_rate_hz or cfg.get("body_rate_hz", cfg["imu_max_rate_hz"]))
        self.offset_latch = cfg.get("offset_latch", "tick")
        if self.offset_latch not in ("tick", "pose"):
            raise ValueError(f"offset_latch must be 'tick' or 'pose', got {self.offset_latch!r}")
        for name, var in offsets.var_of.items():
            if not proto.is_user_writable(var):
                raise ValueError(f"offset variable {var} of {name} is not a user variable")
        if not 1 <= status_var <= self.memory_size:
            raise ValueError(f"status variable {status_var} outside memory")
        self.imu, self.body, self.motion, self.offsets = imu, body, motion, offsets
        self.status_var = status_var
        self.clock = clock or MonotonicClock()
        self._mem = np.zeros(self.memory_size + 1, dtype=np.int16)   # index 0 unused (§4.2: 1..256)
        self._latched_deg = {n: 0.0 for n in offsets.var_of}
        self._t_body_s = None            # last body step time
        self._t_motor_s = None           # last motor tick time
        self._pose = None
        self._last_imu_slot = None
        self._last_imu = (0, 0, 0, 0, 0)
        self.counters = {"writes": 0, "reads": 0, "imu_reads": 0, "imu_conversions": 0,
                         "dropped_packets": 0, "refused_writes": 0, "motor_ticks": 0}
        self._t0_s = self.clock.now_s()
        self._settled_s = None           # the time update() last brought everything up to
        self.update()

    # --- memory -----------------------------------------------------------------------
    def is_read_only(self, index: int) -> bool:
        return any(a <= index <= b for a, b in self.read_only) or not proto.is_user_writable(index)

    def var(self, index: int) -> int:
        if not 1 <= index <= self.memory_size:
            raise proto.IndexOutOfRange(f"variable {index} outside 1..{self.memory_size}")
        return int(self._mem[index])

    def set_var(self, index: int, value: int) -> None:
        """Board-side write (the walk program's own operation blocks), no access check."""
        self.var(index)
        self._mem[index] = proto._check_value(value)

    # --- time ---------------------------------------------------------------------------
    def sim_time_s(self) -> float:
        return self.clock.now_s() - self._t0_s

    def update(self) -> None:
        """Advance status, motor ticks and the body up to now."""
        now = self.sim_time_s()
        if now == self._settled_s:       # nothing is due at a time already brought up to date
            return
        pose, _ = self.motion.pose_at(now)
        if pose != self._pose:
            self._pose = pose
            self._mem[self.status_var] = self.motion.status_of(pose)
            if self.offset_latch == "pose":
                self._latch()
        if self._t_motor_s is None or now - self._t_motor_s >= self.motor_period_s:
            ticks = 1 if self._t_motor_s is None else int((now - self._t_motor_s) / self.motor_period_s)
            self._t_motor_s = now if self._t_motor_s is None else self._t_motor_s + ticks * self.motor_period_s
            self.counters["motor_ticks"] += ticks
            if self.offset_latch == "tick":
                self._latch()
        if self._t_body_s is None:
            self._step_body(now)
        while self._t_body_s + self.body_dt_s <= now + 1e-12:
            self._step_body(self._t_body_s + self.body_dt_s)
        # a second update at this same time would find every test above false (the motion is a
        # function of time; a packet changes memory, not the clocks): the packets of one bridge
        # cycle skip it (issue 18 step 5). Not when the motor test would fire again (a rounding
        # of its remainder can leave it true: it latches again, as it always did).
        self._settled_s = now if now - self._t_motor_s < self.motor_period_s else None

    def _latch(self) -> None:
        for name, var in self.offsets.var_of.items():
            self._latched_deg[name] = int(self._mem[var]) / self.offsets.units_per_deg[name]

    def commanded_joints_deg(self, t_s: float) -> dict:
        """Walk command plus the latched offsets (§2.2: offset added to each motor)."""
        joints = dict(self.motion.joints_deg_at(t_s))
        for name, off in self._latched_deg.items():
            if name in joints:
                joints[name] += off
        return joints

    def _step_body(self, t_s: float) -> None:
        # a body that says when it reads its command (PhysicsBody.command_due: its servo update)
        # gets it built only then; an empty map otherwise, which it does not read
        due = getattr(self.body, "command_due", None)
        self.body.step(t_s, self.commanded_joints_deg(t_s) if due is None or due(t_s) else _NOT_READ)
        self._t_body_s = t_s

    def truth(self) -> dict:
        return {**self.body.truth(), "status": int(self._mem[self.status_var]), "pose_index": self._pose}

    # --- packets ------------------------------------------------------------------------
    def handle(self, packet: bytes) -> list[bytes]:
        """Process one PC→board packet; returns the board's reply packets (0 or 1)."""
        self.update()
        try:
            req = proto.parse_request(packet)
        except proto.ProtocolError:
            self.counters["dropped_packets"] += 1
            return []
        if req[0] == "write":
            _, index, value = req
            if self.is_read_only(index):
                self.counters["refused_writes"] += 1
                return []
            self._mem[index] = value
            self.counters["writes"] += 1
            return []
        if req[0] == "read":
            self.counters["reads"] += 1
            return [proto.var_reply_packet(req[1], int(self._mem[req[1]]))]
        self.counters["imu_reads"] += 1
        return [proto.imu_reply_packet(*self._imu_values(), packet_id=req[1])]

    def _imu_values(self) -> tuple[int, ...]:
        # the ADC free-runs at imu_max_rate_hz; a read returns the latest conversion, so
        # two reads within one conversion period see the same values
        slot = int(self.sim_time_s() / self.imu_min_interval_s)
        if self._last_imu_slot is None or slot != self._last_imu_slot:
            f, alpha = self.body.imu_inputs()
            self._last_imu = self.imu.convert(f, alpha)
            self._last_imu_slot = slot
            self.counters["imu_conversions"] += 1
            lo, hi = proto.VALUE_MIN, proto.VALUE_MAX       # §4.2: variables 129..133 mirror the IMU
            self._mem[proto.IMU_VAR_FIRST:proto.IMU_VAR_FIRST + len(self._last_imu)] = [
                max(lo, min(hi, v)) for v in self._last_imu]
        return self._last_imu
