"""The slope estimator's Python before its kernel (issue 18 step 4), kept here as the reference
the compiled path is compared with (tests/unit/test_slope_kernel.py), and nowhere else: the
estimator, its Kalman filter, rest initialiser and cycle mean, the §7.1.4 measurement, the leg
chain's FK and the frames helpers it used, as they were at commit 97d461a."""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from robovie import kinematics
from robovie.slope import load_slope_config
from robovie.slope.estimator import SlopeEstimate

def _four(q):
    """(w, x, y, z) as Python floats, or None for anything that is not 4 numbers."""
    if type(q) is np.ndarray:
        return q.tolist() if q.shape == (4,) and q.dtype.kind in "fiu" else None
    if type(q) in (list, tuple) and len(q) == 4:
        try:
            return [float(v) for v in q]
        except (TypeError, ValueError):
            return None
    return None


def _normalized4(q):
    """``quat_normalize(q)`` as four Python floats."""
    v = _four(q)
    if v is None:
        return quat_normalize(q).tolist()
    w, x, y, z = v
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise quaternion {np.asarray(q, dtype=float)!r}")
    return [w / n, x / n, y / n, z / n]


def quat_normalize(q):
    v = _four(q)
    if v is not None:
        return np.array(_normalized4(v))
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise quaternion {q!r}")
    return q / n


def quat_multiply(a, b):
    """Hamilton product a ⊗ b of [w, x, y, z] quaternions."""
    aw, ax, ay, az = a.tolist() if type(a) is np.ndarray else a
    bw, bx, by, bz = b.tolist() if type(b) is np.ndarray else b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def matrix_to_quat(R):
    """Inverse of :func:`quat_to_matrix` (Shepperd's method), with w ≥ 0."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"a rotation matrix is 3x3, not {R.shape}")
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s]
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        q = [(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s]
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        q = [(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s]
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2
        q = [(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s]
    q = _normalized4(q)
    return np.array(q) if q[0] >= 0 else -np.array(q)


def roll_pitch_from_quat(q):
    """(roll_rad, pitch_rad) of a sensor → earth quaternion, yaw discarded (ZYX)."""
    w, x, y, z = _normalized4(q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sinp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return roll, math.asin(sinp)


def _leg_chain(model, side: str, joints_rad: Mapping[str, float]) -> list[tuple[tuple, list]]:
    """The leg's points from the torso down as plain floats ``[(R, p), ...]``: the hip-roll
    joint, the hip-pitch joint, the knee, the ankle and the sole point G, each with the
    rotation of the link below it (the last: sole -> torso)."""
    # plain float math on 3x3 tuples (issue 18: numpy dispatch on 3x3 costs µs per product)
    g = kinematics._geometric(side, joints_rad)
    geom = model.leg
    R = _rx(g["hip_roll"])
    p = np.asarray(model.hip_roll_position_m(side), dtype=float).tolist()
    chain = [(R, p)]
    h = -geom.hip_roll_to_pitch_m           # R @ (link · down) = −link · R[:, 2]
    p = [p[0] + R[0][2] * h, p[1] + R[1][2] * h, p[2] + R[2][2] * h]
    for joint, link_m in (("hip_pitch", geom.thigh_m), ("knee", geom.shank_m),
                          ("ankle_pitch", geom.ankle_to_sole_m)):
        R = _ry_after(R, g[joint])
        chain.append((R, p))
        d = -link_m
        p = [p[0] + R[0][2] * d, p[1] + R[1][2] * d, p[2] + R[2][2] * d]
    chain.append((_rx_after(R, g["ankle_roll"]), p))
    return chain


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))


def _ry_after(R, a):
    """R @ rot_y(a)."""
    c, s = math.cos(a), math.sin(a)
    return tuple((r[0] * c - r[2] * s, r[1], r[0] * s + r[2] * c) for r in R)


def _rx_after(R, a):
    """R @ rot_x(a)."""
    c, s = math.cos(a), math.sin(a)
    return tuple((r[0], r[1] * c + r[2] * s, -r[1] * s + r[2] * c) for r in R)


def sole_in_torso(model, side, joints_rad):
    R, p = _leg_chain(model, side, joints_rad)[-1]
    return np.array(R), np.array(p)


SIDES = ("left", "right")


def sole_quats_in_torso(model, joints_deg, feet: str = "both"):
    """Sole → torso quaternions [w,x,y,z] of the requested feet from FK (robovie.kinematics)."""
    sides = SIDES if feet == "both" else (feet,)
    if feet not in ("both", "left", "right"):
        raise ValueError(f"feet must be both, left or right, got {feet!r}")
    out = []
    for side in sides:
        q_rad = kinematics.leg_joints_rad(model, side, joints_deg)
        R, _p = sole_in_torso(model, side, q_rad)
        out.append(matrix_to_quat(R))
    return out


def average_quats(quats) -> np.ndarray:
    """Normalised sum in one hemisphere: exact for equal inputs, fine for nearby ones."""
    ref = np.asarray(quats[0], dtype=float).tolist()
    acc = [0.0, 0.0, 0.0, 0.0]
    for q in quats:
        q = np.asarray(q, dtype=float).tolist()
        sign = 1.0 if q[0] * ref[0] + q[1] * ref[1] + q[2] * ref[2] + q[3] * ref[3] >= 0 else -1.0
        acc = [acc[i] + sign * q[i] for i in range(4)]
    return quat_normalize(acc)


def measure_slope(model, torso_quat, joints_deg, feet: str = "both") -> tuple[float, float]:
    """(slope_pitch_rad, slope_roll_rad) of the plane under the chosen feet (§7.1.4).

    ``torso_quat``: torso → earth [w,x,y,z]; ``joints_deg``: commanded joints incl. offsets,
    motor convention. q_sole→earth = q_torso→earth ⊗ q_sole→torso; roll/pitch as in
    :mod:`robovie.frames` (slope pitch + = ground falls away ahead, roll + = left higher).
    """
    q_st = average_quats(sole_quats_in_torso(model, joints_deg, feet))
    q_se = quat_multiply(quat_normalize(torso_quat), q_st)
    roll, pitch = roll_pitch_from_quat(q_se)
    if not (math.isfinite(roll) and math.isfinite(pitch)):
        raise ValueError("non-finite slope")
    return pitch, roll


class RestInitializer:
    """Collects ``samples`` measurements at rest; §8.3 state = mean, P0 = diag(variances).

    A batch whose central 95 % range on either axis exceeds ``max_range_deg`` is rejected
    (the robot moved) and collection starts again; ``rejections`` counts those.
    """

    def __init__(self, samples: int, max_range_deg: float, ddof: int = 1):
        if samples < 2:
            raise ValueError("init.samples must be ≥ 2 (a variance needs two samples)")
        self.samples = int(samples)
        self.max_range_deg = float(max_range_deg)
        self.ddof = int(ddof)
        self.rejections = 0
        self._buf: list[tuple[float, float]] = []

    def reset(self) -> None:
        self._buf.clear()

    @property
    def count(self) -> int:
        return len(self._buf)

    def add(self, roll_deg: float, pitch_deg: float, max_range_deg: float | None = None):
        """Add one sample; returns (mean[2], var[2]) when a still batch is complete, else None.
        ``max_range_deg`` overrides the stillness limit for this batch (walking)."""
        self._buf.append((roll_deg, pitch_deg))
        if len(self._buf) < self.samples:
            return None
        a = np.asarray(self._buf)
        self._buf.clear()
        limit = self.max_range_deg if max_range_deg is None else float(max_range_deg)
        # The central 95 % of the batch, not its extremes: a USB stall makes the orientation
        # filter jump for a sample or two, which is not the robot moving.
        lo, hi = np.percentile(a, [2.5, 97.5], axis=0)
        if np.any(hi - lo > limit):
            self.rejections += 1  # moved during the capture: restart (§8.3 "a robot immobile")
            return None
        return a.mean(axis=0), a.var(axis=0, ddof=self.ddof)


class SlopeKalman:
    """§8.3 eq. 8.1 with A = C = I₂ and Q, R diagonal (the same value on both axes): two
    independent scalar filters, in plain float math (issue 18: a general matrix Kalman filter
    on 2×2 numpy arrays cost ~40 µs per update). Each step is written as filterpy's
    ``KalmanFilter`` evaluates it (tests/unit/test_slope_kalman.py compares the two):
    predict ``P ← 1·P + Q``; update ``S = P + R``, ``K = P·(1/S)``, ``x ← x + K (z − x)``,
    ``P ← (1 − K) P (1 − K) + K R K`` (Joseph form)."""

    def __init__(self, q_deg2: float, r_deg2: float):
        self._x = [0.0, 0.0]
        self._p = [1.0, 1.0]
        self.set_noise(q_deg2, r_deg2)
        self.initialised = False

    def set_noise(self, q_deg2: float, r_deg2: float) -> None:
        for k, v in (("q_deg2", q_deg2), ("r_deg2", r_deg2)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be finite and > 0, got {v!r}")
        self._q, self._r = float(q_deg2), float(r_deg2)

    def initialise(self, mean_deg, var_deg2) -> None:
        x = np.asarray(mean_deg, dtype=float).reshape(2).tolist()
        p = np.asarray(var_deg2, dtype=float).reshape(2).tolist()   # §8.3 eq. 8.2: P0 = diag(variances)
        self._x, self._p = x, p
        self.initialised = True

    def predict(self) -> None:
        q = self._q
        self._p = [1.0 * p + q for p in self._p]

    def update(self, z_deg) -> None:
        z0, z1 = (float(v) for v in z_deg)
        r = self._r
        x, p = [], []
        for zi, xi, pi in ((z0, self._x[0], self._p[0]), (z1, self._x[1], self._p[1])):
            k = pi * (1.0 / (pi + r))
            x.append(xi + k * (zi - xi))
            ik = 1.0 - k
            p.append(ik * pi * ik + k * r * k)
        self._x, self._p = x, p

    @property
    def x(self) -> np.ndarray:
        return np.array(self._x)

    @property
    def var(self) -> np.ndarray:
        return np.array(self._p)

    @property
    def P(self) -> np.ndarray:
        """The 2×2 covariance (diagonal: the axes never couple)."""
        return np.diag(self._p)

    @property
    def Q(self) -> np.ndarray:
        return np.eye(2) * self._q

    @property
    def R(self) -> np.ndarray:
        return np.eye(2) * self._r


MODES = ("standing", "walking")
BAD_REASONS = ("bad_time", "stale", "out_of_order", "nan_orientation", "missing_offsets",
               "nan_joints", "bad_pose", "kinematics")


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
