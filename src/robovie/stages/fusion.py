"""FusionStage: bus-shaped messages in and out of :class:`FusionCore` (pure, no Zenoh).

The fusion service, the offline replay pipeline and lockstep simulation all call this,
so the three run the same code. Adds to the core what a stage needs: the bias-removal
mode chosen from the pose status (§8.2.2: walking needs the moving-average removal), and
the visual gyroscope (SPEC §1) when one publishes, and (``conditioning.walk_accel_comp``)
the walk's own torso acceleration at the phase the pose status gives (§8.5), for the core
to subtract from the accelerometer (robovie.fusion.walk_accel).
"""
from __future__ import annotations

import collections
import math
from robovie import bus
from robovie.calibration import default_calibration_path, load_calibration  # noqa: F401 (re-exported)
from robovie.fusion.pipeline import FusionCore, Quality
from robovie.fusion.vgyro import VisualGyroFilter


def load_calibration_or_default(path: str | None):
    """The calibration at `path`, or the simulated board's nominal one when none is given."""
    from robovie.calibration import load_calibration
    return load_calibration(path or default_calibration_path())


class FusionStage:
    name = "fusion"
    outputs = (bus.ORIENT,)
    tick_hz = None

    def __init__(self, cfg: dict):
        f = cfg["fusion"]
        self.cfg = f
        self.inputs = (bus.IMU_RAW, bus.VGYRO) if f["use_vgyro"] else (bus.IMU_RAW,)
        cal = load_calibration(f["calibration"] or default_calibration_path())
        self.core = FusionCore(cal, config=cfg)
        self.vgyro = VisualGyroFilter(self.core.filter) if f["use_vgyro"] else None
        if self.vgyro is not None:
            self.core.attach_vgyro(self.vgyro)
        self._last_status = None
        self._pose_changes: collections.deque = collections.deque()
        self._last_vgyro_recv = None
        self.counters = {"vgyro_used": 0, "vgyro_unusable": 0, "rejected": 0, "initialising": 0}
        if f["bias_mode"] != "auto":
            self.core.set_bias_mode(f["bias_mode"])
        self.walk_accel = self._walk_accel(cfg) if self.core.walk_accel_comp else None
        self._walk_accel_since = None

    @staticmethod
    def _walk_accel(cfg: dict):
        """(walk, pose tracker, prediction table, per-axis gain, ramp) for the walk the robot plays."""
        from robovie.fusion.walk_accel import WalkAccelTable
        from robovie.robot_model import load_robot_model
        from robovie.stages.pose import PoseTracker
        from robovie.walk import load_walk
        c = cfg["conditioning"]
        model = load_robot_model()
        walk = load_walk(cfg["walk"]["name"], model=model)
        table = WalkAccelTable(walk, model, n=int(c["walk_accel_table_samples"]),
                               double_support_m=float(c["walk_accel_double_support_m"]),
                               lag_s=float(c["walk_accel_lag_s"]))
        gain = tuple(float(v) for v in c["walk_accel_gain"])
        if len(gain) != 3:
            raise ValueError("conditioning.walk_accel_gain needs 3 values (torso x, y, z)")
        ramp_s = float(c["walk_accel_ramp_s"])
        if not ramp_s >= 0.0:
            raise ValueError("conditioning.walk_accel_ramp_s must be >= 0")
        # the status rides on the sample itself (the bridge reads both in one cycle): never stale here
        return walk, PoseTracker(walk, math.inf), table, gain, ramp_s

    def walk_accel_at(self, t: float, pose_status: int) -> tuple[float, float, float]:
        """The predicted torso acceleration (g, torso frame, gain applied) for a sample at ``t``
        with this pose status: zeros unless a walk pose plays and the core is in walking mode,
        ramped in linearly over ``walk_accel_ramp_s`` from the first walking sample (the
        table is the steady cycle's: the first steps start from rest, and standing β would
        take a wrong prediction straight into the estimate)."""
        walk, tracker, table, gain, ramp_s = self.walk_accel
        tracker.on_status(t, pose_status)
        pose = tracker.pose_at(t)
        if pose is None or self.core.bias_mode != "walking":
            self._walk_accel_since = None
            return 0.0, 0.0, 0.0
        if self._walk_accel_since is None:
            self._walk_accel_since = t
        k = 1.0 if ramp_s == 0.0 else min(1.0, max(0.0, (t - self._walk_accel_since) / ramp_s))
        a = table.at_g(walk.time_of(*pose))
        return a[0] * gain[0] * k, a[1] * gain[1] * k, a[2] * gain[2] * k

    def _choose_bias_mode(self, t: float, pose_status: int) -> None:
        """Walking = the pose status changed at least twice within walking_hold_s: one
        change alone is a held pose (the standing "walk") starting, not a gait."""
        if self.cfg["bias_mode"] != "auto":
            return
        if self._last_status is not None and pose_status != self._last_status:
            self._pose_changes.append(t)
        self._last_status = pose_status
        while self._pose_changes and t - self._pose_changes[0] > self.cfg["walking_hold_s"]:
            self._pose_changes.popleft()
        mode = "walking" if len(self._pose_changes) >= 2 else "standing"
        # set when it changes: set_bias_mode again with the core's own mode writes the values
        # it already holds (only set_bias_mode writes β, the roll ratio and the leak; issue 18 step 7)
        if mode != self.core.bias_mode:
            self.core.set_bias_mode(mode)

    # -- the stage protocol (robovie.stages.pipeline) ------------------------------------
    def on(self, key: str, msg: dict, now: float) -> list:
        if key == bus.IMU_RAW:
            out = self.on_raw(msg)
            if out is None:
                raise bus.Dropped("rejected_by_filter")
            return [(bus.ORIENT, out)]
        if key == bus.VGYRO:
            self.on_vgyro(msg, now)
        return []

    def state(self):
        return None

    def commands(self) -> dict:
        return {}

    def on_raw(self, msg: dict) -> dict | None:
        """A robovie/imu/raw message → a robovie/orient message (None: nothing usable)."""
        self._choose_bias_mode(msg["t"], msg["pose_status"])
        if self.walk_accel is not None:
            self.core.set_walk_accel(self.walk_accel_at(msg["t"], msg["pose_status"]))
        out = self.core.process(msg)
        q = out["quality"]
        if q == Quality.REJECTED:
            self.counters["rejected"] += 1
            return None
        if q == Quality.INITIALISING:
            self.counters["initialising"] += 1
        return dict(t=msg["t"], quat_wxyz=out["quat_wxyz"], roll_deg=out["roll_deg"],
                    pitch_deg=out["pitch_deg"], gyro_x_rad_s=out["gyro_x_rad_s"],
                    gyro_y_rad_s=out["gyro_y_rad_s"], quality=str(q),
                    mode=self.core.filter.mode, vgyro_used=self.vgyro_active(msg["t"]))

    def on_vgyro(self, msg: dict, recv_time: float) -> bool:
        if self.vgyro is None:
            return False
        ok = self.vgyro.visual_update(msg["t"], msg["quat_wxyz"])
        self.counters["vgyro_used" if ok else "vgyro_unusable"] += 1
        if ok:
            self._last_vgyro_recv = recv_time
        return ok

    def vgyro_active(self, now: float) -> bool:
        return (self._last_vgyro_recv is not None
                and now - self._last_vgyro_recv <= self.cfg["vgyro_timeout_s"])

    def status(self) -> dict:
        return {**self.counters, "bias_mode": self.core.bias_mode, "filter_mode": self.core.filter.mode,
                "drops_by_axis": dict(self.core.drops.counts),
                "vgyro_bias_rad_s": None if self.vgyro is None else [float(x) for x in self.vgyro.bias_rad_s]}
