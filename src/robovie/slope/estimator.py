"""SlopeEstimator: §7.1.4 measurement + §8.3 Kalman filter, with modes and input checks."""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from robovie.slope import load_slope_config
from robovie.slope.kalman import RestInitializer, SlopeKalman
from robovie.slope.measure import measure_slope

MODES = ("standing", "walking")
BAD_REASONS = ("bad_time", "stale", "out_of_order", "nan_orientation", "missing_offsets",
               "nan_joints", "bad_pose", "kinematics")


@dataclass(frozen=True, slots=True)
class SlopeEstimate:
    slope_pitch_deg: float      # + = ground falls away ahead (robovie.frames)
    slope_roll_deg: float       # + = left side higher
    var_pitch_deg2: float
    var_roll_deg2: float
    mode: str                   # standing | walking
    ready: bool                 # initialised and a usable sample within ready_timeout_s
    t_s: float                  # time of the newest orientation used (nan if none yet)
    measured_pitch_deg: float   # this update's raw measurement (nan if rejected)
    measured_roll_deg: float
    rejected: str               # why this update's sample was not used ("" if used)
    reason: str                 # why not ready ("" if ready)
    init_count: int             # samples collected towards the rest initialisation
    bad_counts: dict = field(default_factory=dict)


class CycleMean:
    """Mean of the (roll, pitch) measurements of the last ``period_s`` (by their times):
    over one gait cycle the walk's periodic sway averages out (walking_cycle, issue 19)."""

    def __init__(self, period_s: float):
        self.period_s = float(period_s)
        self.reset()

    def reset(self) -> None:
        self._buf: deque = deque()
        self._sum = [0.0, 0.0]
        self._adds = 0

    def add(self, t_s: float, z) -> tuple[float, float]:
        buf, s = self._buf, self._sum
        buf.append((t_s, z[0], z[1]))
        s[0] += z[0]
        s[1] += z[1]
        while buf[0][0] <= t_s - self.period_s:
            _, a, b = buf.popleft()
            s[0] -= a
            s[1] -= b
        self._adds += 1
        if self._adds % 1024 == 0:    # exact again now and then: no drift of the running sums on a long walk
            s[0] = math.fsum(r[1] for r in buf)
            s[1] = math.fsum(r[2] for r in buf)
        n = len(buf)
        return (s[0] / n, s[1] / n)


def _finite_map(d) -> bool:
    return all(math.isfinite(float(v)) for v in d.values())


class SlopeEstimator:
    """Ground slope under the robot.

    ``update(t_s, torso_quat, joints_deg=None, now_s=None, *, pose=None, offsets_deg=None)``

    * ``torso_quat``: torso → earth [w,x,y,z] measured at ``t_s``.
    * Joints for the FK, either ``joints_deg`` = the joints as commanded (walk + offsets
      already summed), or the walk value at ``pose = (pose_index, since_s)`` (the standing
      pose when ``pose`` is None) plus ``offsets_deg`` = the offset map in force. Pass ``{}``
      when it is known no offsets are applied; ``None`` means "unknown" and the sample is
      rejected (``missing_offsets``).
    * ``now_s``: the current time, for the age check (defaults to ``t_s``).

    ``measure`` may replace the FK measurement: ``measure(torso_quat, joints_deg) ->
    (slope_pitch_rad, slope_roll_rad)`` (tests, simulators).
    """

    def __init__(self, model=None, walk=None, config: dict | None = None, *, measure=None,
                 standing_pose_deg: dict | None = None):
        self.cfg = config if config is not None else load_slope_config()
        self.model = model
        self.walk = walk
        feet = self.cfg["measurement"]["feet"]
        if measure is None:
            if model is None:
                raise ValueError("SlopeEstimator needs a robot model or a measure function")
            measure = lambda q, j: measure_slope(model, q, j, feet)  # noqa: E731
        self._measure = measure
        if standing_pose_deg is None and model is not None:
            standing_pose_deg = dict(model.erect_pose_deg)
        self.standing_pose_deg = standing_pose_deg
        mode = self.cfg["mode"]["mode"]
        if mode not in ("auto",) + MODES:
            raise ValueError(f"mode.mode must be auto, standing or walking, got {mode!r}")
        self._mode_cfg = mode
        self._max_age_s = float(self.cfg["input"]["max_age_s"])
        self._ready_timeout_s = float(self.cfg["input"]["ready_timeout_s"])
        self._hold_s = float(self.cfg["mode"]["walking_hold_s"])
        ini = self.cfg["init"]
        self.init = RestInitializer(ini["samples"], ini["stillness_max_range_deg"],
                                    ini.get("variance_ddof", 1))
        self.mode = "standing" if mode == "auto" else mode
        wc = self.cfg["walking_cycle"]
        if float(wc["period_s"]) < 0.0:
            raise ValueError("walking_cycle.period_s must be >= 0 (0: the walk's period)")
        period = float(wc["period_s"]) or (float(walk.period_s) if walk is not None else 0.0)
        # no walk and no period (a stand-in measurement, a test): no gait cycle to average over,
        # so the thesis' per-sample walking filter
        self.cycle = CycleMean(period) if wc["enabled"] and period > 0.0 else None
        self.kf = SlopeKalman(**self._noise(self.mode))
        self.bad_counts = {r: 0 for r in BAD_REASONS}
        self._last_pose_index = None
        self._last_pose_change_t = None
        self._last_t = -math.inf
        self._last_good_t = None
        self.last = None

    def _noise(self, mode):
        c = self.cfg["walking_cycle" if mode == "walking" and self.cycle is not None else mode]
        return {"q_deg2": float(c["q_deg2"]), "r_deg2": float(c["r_deg2"])}

    def reset(self) -> None:
        """Re-run the rest initialisation (§7.1.2): the estimate is not ready until it ends."""
        self.init.reset()
        if self.cycle is not None:
            self.cycle.reset()
        self.kf = SlopeKalman(**self._noise(self.mode))
        self._last_good_t = None

    # -- helpers ---------------------------------------------------------------------------
    def _update_mode(self, t_s, pose):
        if pose is not None:
            idx = pose[0]
            if self._last_pose_index is not None and idx != self._last_pose_index:
                self._last_pose_change_t = t_s  # a changing pose index = walking
            self._last_pose_index = idx
        if self._mode_cfg != "auto":
            mode = self._mode_cfg
        else:
            ch = self._last_pose_change_t
            mode = "walking" if ch is not None and 0 <= t_s - ch <= self._hold_s else "standing"
        if mode != self.mode:
            self.mode = mode
            self.kf.set_noise(**self._noise(mode))

    def _joints(self, joints_deg, pose, offsets_deg):
        """(joints_deg, None) or (None, reason)."""
        if joints_deg is not None:
            return (joints_deg, None) if _finite_map(joints_deg) else (None, "nan_joints")
        if offsets_deg is None:
            return None, "missing_offsets"
        try:
            if pose is not None and self.walk is not None:
                cmd = self.walk.joints_deg_at(self.walk.time_of(pose[0], pose[1]))
            else:
                cmd = self.standing_pose_deg
            if cmd is None:
                return None, "bad_pose"
            j = {k: float(v) + float(offsets_deg.get(k, 0.0)) for k, v in cmd.items()}
        except (KeyError, IndexError, ValueError, TypeError):
            return None, "bad_pose"
        return (j, None) if _finite_map(j) else (None, "nan_joints")

    def _check(self, t_s, torso_quat, now_s):
        if not (math.isfinite(t_s) and math.isfinite(now_s)):
            return "bad_time"
        q = np.asarray(torso_quat, dtype=float).tolist() if torso_quat is not None else []
        if (type(q) is not list or len(q) != 4 or any(type(v) is not float for v in q)
                or not all(map(math.isfinite, q)) or not max(map(abs, q)) > 0):
            return "nan_orientation"
        if now_s - t_s > self._max_age_s or t_s - now_s > self._max_age_s:
            return "stale"
        if t_s < self._last_t:
            return "out_of_order"
        return None

    # -- main ------------------------------------------------------------------------------
    def update(self, t_s, torso_quat, joints_deg=None, now_s=None, *, pose=None,
               offsets_deg=None) -> SlopeEstimate:
        t_s = float(t_s)
        now_s = t_s if now_s is None else float(now_s)
        rejected = self._check(t_s, torso_quat, now_s)
        if rejected is None:
            self._update_mode(t_s, pose)
            joints, rejected = self._joints(joints_deg, pose, offsets_deg)
        z = None
        if rejected is None:
            try:
                q = np.asarray(torso_quat, dtype=float).tolist()
                m = max(map(abs, q))
                q = [v / m for v in q]  # pre-scale: huge values cannot overflow
                n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
                pitch_rad, roll_rad = self._measure(np.array([v / n for v in q]), joints)
                z = (math.degrees(roll_rad), math.degrees(pitch_rad))  # state order: X, Y
                if not (math.isfinite(z[0]) and math.isfinite(z[1])):
                    z, rejected = None, "kinematics"
            except Exception:  # noqa: BLE001 - unreachable/degenerate FK: not a measurement
                rejected = "kinematics"
        if rejected is not None:
            self.bad_counts[rejected] += 1
        else:
            self._last_t = t_s
            self._last_good_t = t_s

        if not self.kf.initialised:
            if z is not None:
                # A restart mid-walk must still converge: walking, the sway is the
                # measurement noise (§8.3), so the batch may move by the walking limit.
                limit = self.cfg["init"]["walking_max_range_deg"] if self.mode == "walking" else None
                done = self.init.add(*z, max_range_deg=limit)
                if done is not None:
                    self.kf.initialise(*done)
        elif z is not None:
            self.kf.predict()
            if self.cycle is not None:
                # the window runs in both modes (a standing sample measures the same plane);
                # walking, the filter takes its mean (walking_cycle)
                zc = self.cycle.add(t_s, z)
                if self.mode == "walking":
                    z = zc
            self.kf.update(z)
        else:
            self.kf.predict()  # no usable sample: keep the value, let the variance grow

        ready = bool(self.kf.initialised and self._last_good_t is not None
                     and math.isfinite(now_s) and now_s - self._last_good_t <= self._ready_timeout_s)
        if not self.kf.initialised:
            reason = f"initialising ({self.init.count}/{self.init.samples})"
        elif not ready:
            reason = "no usable sample recently" + (f" ({rejected})" if rejected else "")
        else:
            reason = ""
        if self.kf.initialised:
            x, var = self.kf.x, self.kf.var
        else:
            x, var = (math.nan, math.nan), (math.inf, math.inf)
        self.last = SlopeEstimate(
            slope_pitch_deg=float(x[1]), slope_roll_deg=float(x[0]),
            var_pitch_deg2=float(var[1]), var_roll_deg2=float(var[0]),
            mode=self.mode, ready=ready,
            t_s=self._last_good_t if self._last_good_t is not None else math.nan,
            measured_pitch_deg=z[1] if z else math.nan, measured_roll_deg=z[0] if z else math.nan,
            rejected=rejected or "", reason=reason, init_count=self.init.count,
            bad_counts=dict(self.bad_counts))
        return self.last
