"""SlopeStage: robovie/orient (+ imu/raw pose status, + offsets in force) → robovie/slope.

What is in force on the robot (§6: the FK needs the commanded joints) when an orientation
was measured at ``t``: the newest robovie/offsets computed at or before
``t − offsets_delay_s`` (the bus hop, the bridge's 50 Hz writes, the board's motor-tick
latch and the servos' response lie between an offsets message and the body's motion;
using a newer message reads a move that has not happened yet as a change of slope). Once
the newest offsets are older than ``offsets_in_force_s`` the bridge's watchdog has taken
them back to zero, and before any arrive none were applied (the bridge starts from zero),
so ``{}`` is in force then.

And only what the bridge writes of them is (robovie/bridge/arming): in shadow mode nothing,
while arming a ramped share, with a first-run limit each one clamped. Taking the corrector's
offsets as in force there winds the estimate up: the FK turns the feet by offsets the board
never received, the estimate moves by them, the corrector follows it (a 5° plane read as 35°
in 10 s), and arming would then write those offsets.
"""
from __future__ import annotations

import bisect
import collections
import math
from types import SimpleNamespace

from robovie import bus
from robovie.robot_model import load_robot_model
from robovie.slope.estimator import SlopeEstimator
from robovie.stages.pose import PoseTracker
from robovie.walk import load_walk

VAR_CAP_DEG2 = 1e6  # the bus's range for an unknown variance


class SlopeStage:
    name = "slope-estimator"
    inputs = (bus.ORIENT, bus.IMU_RAW, bus.OFFSETS, bus.BRIDGE_ARMING)
    outputs = (bus.SLOPE, bus.event_key("slope-estimator"))
    tick_hz = None

    def __init__(self, cfg: dict, model=None, walk=None):
        s = cfg["stage"]
        self.cfg = s
        self.model = model or load_robot_model()
        self.walk = walk or load_walk(cfg["walk"]["name"], model=self.model)
        self.estimator = SlopeEstimator(self.model, self.walk, cfg)
        self.pose = PoseTracker(self.walk, s["pose_max_age_s"])
        self.offsets_deg: dict = {}
        self.offsets_t: float | None = None
        self.offsets_delay_s = float(s.get("offsets_delay_s", 0.0))
        self._hist: collections.deque = collections.deque(maxlen=64)   # (t, offsets), t increasing
        self._hist_t: collections.deque = collections.deque(maxlen=64)  # its times, for the bisect
        self.arming: dict | None = None       # the bridge's latest robovie/bridge/arming (None: writes all)
        self.last = None
        self.was_ready = False

    # -- the stage protocol (robovie.stages.pipeline) ------------------------------------
    def on(self, key: str, msg: dict, now: float) -> list:
        if key == bus.IMU_RAW:
            self.on_raw(msg)
        elif key == bus.OFFSETS:
            self.on_offsets(msg)
        elif key == bus.BRIDGE_ARMING:
            self.arming = msg
        elif key == bus.ORIENT:
            out = self.on_orient(msg, now)
            if out is None:
                return []
            outs = [(bus.SLOPE, out)]
            if self.ready_changed(out):
                outs.append((bus.event_key("slope-estimator"),
                             dict(t=out["t"], kind="ready" if out["ready"] else "not_ready",
                                  detail=self.status()["reason"] or "estimate initialised")))
            return outs
        return []

    def state(self):
        """The service's state line: one change per readiness change, not one per sample
        while the 200 rest samples are collected (the count is in the status)."""
        if self.last is None:
            return None
        reason = self.last.reason
        return ("running" if self.was_ready else "not_ready",
                "initialising" if reason.startswith("initialising") else reason)

    def commands(self) -> dict:
        return {"reset": lambda req: self.reset()}

    def on_raw(self, msg: dict) -> None:
        self.pose.on_status(msg["t"], msg["pose_status"])

    def on_offsets(self, msg: dict) -> None:
        t = msg["t"]
        if self._hist and t < self._hist[-1][0]:
            self._hist.clear()              # the corrector restarted with another clock
            self._hist_t.clear()
        self.offsets_deg, self.offsets_t = dict(msg["offsets_deg"]), t
        self._hist.append((t, self.offsets_deg))
        self._hist_t.append(t)

    def offsets_in_force(self, now: float, t_s: float | None = None) -> dict:
        """Offsets acting on the body at ``t_s`` (default ``now``), see the module docstring."""
        if self.offsets_t is None or now - self.offsets_t > self.cfg["offsets_in_force_s"]:
            return {}
        t = (now if t_s is None else t_s) - self.offsets_delay_s
        i = bisect.bisect_right(self._hist_t, t)       # the times kept beside, not a list per sample
        if i == 0:
            # nothing that old kept: the oldest known (or none yet applied if the first
            # offsets message is newer than the sample)
            off = {} if len(self._hist) < self._hist.maxlen else self._hist[0][1]
        else:
            off = self._hist[i - 1][1]
        a = self.arming
        if a is None or not off:
            return off
        if now - a["t"] > self.cfg["arming_max_age_s"]:
            self.arming = None                 # not repeated: the bridge writes them whole again
            return off
        return bus.arming_apply(off, bus.arming_gain(a, t), a["max_offset_deg"])

    def on_orient(self, msg: dict, now: float) -> dict | None:
        """The robovie/slope message for this orientation (None while fusion initialises)."""
        if msg["quality"] in ("initialising", "rejected"):
            return None
        est = self.estimator.update(msg["t"], msg["quat_wxyz"], now_s=now,
                                    pose=self.pose.pose_at(msg["t"]),
                                    offsets_deg=self.offsets_in_force(now, msg["t"]))
        self.last = est
        init = math.isfinite(est.slope_pitch_deg) and math.isfinite(est.slope_roll_deg)
        return dict(t=est.t_s if math.isfinite(est.t_s) else msg["t"],
                    slope_pitch_deg=est.slope_pitch_deg if init else 0.0,
                    slope_roll_deg=est.slope_roll_deg if init else 0.0,
                    var_pitch_deg2=min(est.var_pitch_deg2, VAR_CAP_DEG2) if init else VAR_CAP_DEG2,
                    var_roll_deg2=min(est.var_roll_deg2, VAR_CAP_DEG2) if init else VAR_CAP_DEG2,
                    mode=est.mode, ready=bool(est.ready and init))

    def ready_changed(self, msg: dict) -> bool:
        changed = msg["ready"] != self.was_ready
        self.was_ready = msg["ready"]
        return changed

    def reset(self) -> dict:
        self.estimator.reset()
        return {"reset": True, "samples_needed": self.estimator.init.samples}

    def status(self) -> dict:
        e = self.last
        return {"bad_inputs": dict(self.estimator.bad_counts), "mode": self.estimator.mode,
                "init_count": self.estimator.init.count,
                "reason": "" if e is None else e.reason,
                "pose": None if self.pose.pose_index is None else self.pose.pose_index,
                "offsets_known": self.offsets_t is not None,
                "offsets_written_share": None if self.arming is None else round(
                    bus.arming_gain(self.arming, self.arming["t"]), 3)}


def slope_estimate_view(msg: dict) -> SimpleNamespace:
    """A robovie/slope message as the attribute view the corrector core reads."""
    return SimpleNamespace(**msg)
