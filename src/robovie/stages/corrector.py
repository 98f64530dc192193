"""CorrectorStage: robovie/orient + robovie/slope (+ imu/raw pose status) → robovie/offsets,
on the motor loop's clock (§7.1.3: 50 Hz, independent of the 200 Hz IMU loop; the two
share only the latest orientation and slope)."""
from __future__ import annotations

from types import SimpleNamespace

from robovie import bus
from robovie.corrector.corrector import NUMERIC_PARAMS, Corrector
from robovie.robot_model import load_robot_model
from robovie.stages.pose import PoseTracker
from robovie.walk import load_walk

# run-time parameters a lab may change (corrector set KEY=VALUE): the core's numeric parameters
# but its tick (the motor loop's clock, fixed at start), and its two modes; bounds live in the core
LIVE_PARAMS = tuple(k for k in NUMERIC_PARAMS if k != "tick_s") + ("arm_input", "before_slope_ready")


class CorrectorStage:
    name = "corrector"
    inputs = (bus.ORIENT, bus.SLOPE, bus.IMU_RAW)
    outputs = (bus.OFFSETS, bus.event_key("corrector"))

    def __init__(self, cfg: dict, model=None, walk=None):
        self.tick_hz = float(cfg["stage"]["rate_hz"])   # the motor loop, §7.1.3
        self.model = model or load_robot_model()
        self.walk = walk or load_walk(cfg["walk"]["name"], model=self.model)
        self.core = Corrector(self.model, self.walk, cfg)
        if not cfg["stage"].get("enabled", True):   # started switched off (stage.enabled = false)
            self.core.set_enabled(False)
        self.pose = PoseTracker(self.walk, cfg["stage"]["pose_max_age_s"])
        self.orient = None      # (quat, t, (gyro_x_rad_s, gyro_y_rad_s)): the newest orientation and the
                                # torso's rates averaged over the orientations since the last motor tick
        self._rate_sum, self._rate_n = [0.0, 0.0], 0
        # the gyro damping's rates are left out for rate_holdoff_s after a gap in the orientations
        # longer than rate_gap_s (the IMU reads stalled: fusion's rate, integrated from angular
        # accelerations, missed part of its integral; see the defaults)
        self.rate_gap_s = float(cfg["stage"]["rate_gap_s"])
        self.rate_holdoff_s = float(cfg["stage"]["rate_holdoff_s"])
        self._last_orient_t: float | None = None
        self._rates_from_t = -float("inf")     # orientations at or after this carry usable rates
        self.rates_withheld = 0
        self.slope = None       # (view, t)
        self.last = None
        self.falls = 0

    # -- the stage protocol (robovie.stages.pipeline) ------------------------------------
    def on(self, key: str, msg: dict, now: float) -> list:
        if key == bus.ORIENT:
            self.on_orient(msg)
        elif key == bus.SLOPE:
            self.on_slope(msg)
        elif key == bus.IMU_RAW:
            self.on_raw(msg)
        return []

    def tick(self, now: float) -> list:
        msg, event = self.step(now)
        return [(bus.OFFSETS, msg)] if event is None else [(bus.OFFSETS, msg), (bus.event_key("corrector"), event)]

    def state(self):
        o = self.last
        if o is None:
            return None
        return ("active" if o.active and o.envelope > 0 else "inactive", o.reason[:200])

    def commands(self) -> dict:
        return {"on": lambda req: self.set_enabled(True), "off": lambda req: self.set_enabled(False),
                "set": self.set_params}

    def on_raw(self, msg: dict) -> None:
        self.pose.on_status(msg["t"], msg["pose_status"])

    def on_orient(self, msg: dict) -> None:
        if msg["quality"] not in ("initialising", "rejected"):
            # The rates are averaged over the motor tick (4 orientations at 200 Hz per 50 Hz tick): the
            # walk's ω has most of its power above 20 Hz (impacts, servo ringing; fusion/README.md), which
            # one sample per tick would alias into the gyro damping terms.
            gx, gy = msg.get("gyro_x_rad_s"), msg.get("gyro_y_rad_s")
            t = msg["t"]
            last, self._last_orient_t = self._last_orient_t, t
            if self.rate_gap_s > 0.0 and last is not None and t - last > self.rate_gap_s:
                self._rates_from_t = t + self.rate_holdoff_s
            if t < self._rates_from_t:            # after a gap: the rate is not known well enough to damp with
                self.rates_withheld += 1
                gx = gy = None
            if gx is None or gy is None:          # no rates: the damping terms stay off (the core's check)
                self.orient = (msg["quat_wxyz"], msg["t"], None)
                return
            self._rate_sum[0] += gx
            self._rate_sum[1] += gy
            self._rate_n += 1
            n = self._rate_n
            self.orient = (msg["quat_wxyz"], msg["t"], (self._rate_sum[0] / n, self._rate_sum[1] / n))

    def on_slope(self, msg: dict) -> None:
        self.slope = (SimpleNamespace(**msg), msg["t"])  # the attribute view the core reads

    def step(self, now: float) -> tuple[dict, dict | None]:
        """(the robovie/offsets message, a fall event message or None)."""
        out = self.core.tick(now, self.orient, self.slope, self.pose.pose_at(now))
        self._rate_sum, self._rate_n = [0.0, 0.0], 0   # the next tick averages the orientations after this one
        self.last = out
        msg = dict(t=now, offsets_deg=out.offsets_deg, active=bool(out.active and out.envelope > 0),
                   reason=out.reason[:200])
        if self.orient is not None:
            msg["orient_t"] = self.orient[1]
        event = None
        if out.fall_event:
            self.falls += 1
            event = dict(t=now, kind="fall", detail=f"torso tilt {out.tilt_deg:.1f} deg: corrections stopped")
        return msg, event

    # -- commands -----------------------------------------------------------------------
    def set_enabled(self, on: bool) -> dict:
        self.core.set_enabled(on)
        return {"enabled": self.core.enabled}

    def set_params(self, req: dict) -> dict:
        unknown = [k for k in req if k not in LIVE_PARAMS]
        if unknown:
            raise ValueError(f"not a run-time parameter: {unknown}; allowed: {list(LIVE_PARAMS)}")
        self.core.set_params(**req)
        return {"params": {k: self.core.params[k] for k in LIVE_PARAMS}}

    def status(self) -> dict:
        o = self.last
        return {"enabled": self.core.enabled, "falls": self.falls, "rates_withheld": self.rates_withheld,
                "params": {k: self.core.params[k] for k in LIVE_PARAMS},
                **({} if o is None else {"active": o.active, "reason": o.reason, "envelope": round(o.envelope, 3),
                                         "fall": o.fall, "mode": o.mode, "raised_side": o.raised_side,
                                         "limited": list(o.limited)})}
