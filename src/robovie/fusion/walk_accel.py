"""The walk's own torso acceleration, predicted from the commanded joints (pure, no I/O).

While walking the accelerometer reads the specific force ``f = R^T (a + g ẑ)``: besides
gravity it sees the torso's own linear acceleration ``a``, mostly the gait's lateral sway
over the stance foot (the default walk: 24 mm at 1 Hz, ~0.9 m/s² peak, ~5° of the
accelerometer's direction). The walk is a fixed keyframe cycle (robovie.walk), so that
acceleration is predictable: with the stance foot taken as fixed on the ground, the
torso origin (the IMU) in the stance sole's frame is ``r(t) = −R_st(t)^T p_st(t)``, where
``(R_st, p_st)`` is the sole in the torso frame from the leg's forward kinematics
(robovie.kinematics.sole_in_torso) for the commanded joints at walk time ``t``; its second
derivative, rotated into the torso frame, ``a_T(t) = R_st(t) r''(t)``, is the prediction.
A constant ground tilt rotates the sole frame only, which cancels.

Which foot is the stance foot: the lower one in the torso frame (the swing foot is lifted);
within ``double_support_m`` of each other both are on the ground and the two predictions
are blended linearly by the height difference (they agree when the feet do not slide).

:class:`WalkAccelTable` precomputes ``a_T`` over one cycle at load (the walk is fixed) and
interpolates it linearly; ``lag_s`` shifts the prediction later (the servos reach the
command late).
"""
from __future__ import annotations

import math

import numpy as np

from robovie import kinematics
from robovie.frames import GRAVITY_M_S2


def torso_in_sole(model, side: str, joints_deg: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(R_st, r)``: the sole → torso rotation and the torso origin (the IMU) in that
    side's sole frame (m), for a full joints dict in degrees."""
    R, p = kinematics.sole_in_torso(model, side, kinematics.leg_joints_rad(model, side, joints_deg))
    return R, -R.T @ p


def walk_accel_samples(walk, model, n: int, double_support_m: float) -> dict:
    """The prediction over one cycle at ``n`` equally spaced walk times ``t_k = k T / n``:
    ``{"t_s" (n,), "acc_torso_m_s2" (n, 3), "stance_left" (n,) weight of the left foot,
    "acc_left", "acc_right" (n, 3) each foot's own prediction}``."""
    if n < 8:
        raise ValueError("the table needs at least 8 samples per cycle")
    if not double_support_m > 0.0:
        raise ValueError("double_support_m must be > 0")
    T = float(walk.period_s)
    h = T / n
    t = np.arange(n) * h
    R = {s: np.empty((n, 3, 3)) for s in kinematics.SIDES}
    r = {s: np.empty((n, 3)) for s in kinematics.SIDES}
    z = {s: np.empty(n) for s in kinematics.SIDES}       # sole height below the torso (torso frame)
    for k in range(n):
        joints = walk.joints_deg_at(float(t[k]))
        for s in kinematics.SIDES:
            Rk, rk = torso_in_sole(model, s, joints)
            R[s][k], r[s][k] = Rk, rk
            z[s][k] = float((-Rk @ rk)[2])      # the sole in the torso frame, z (< 0: below)
    acc = {}
    for s in kinematics.SIDES:
        # periodic central second difference (the spline is C², the cycle closes)
        rdd = (np.roll(r[s], -1, axis=0) - 2.0 * r[s] + np.roll(r[s], 1, axis=0)) / (h * h)
        acc[s] = np.einsum("kij,kj->ki", R[s], rdd)
    # the lower sole (more negative z in the torso frame) carries the body
    dz = z["right"] - z["left"]          # > 0: the right sole is higher, the left one stands
    w_left = np.clip(0.5 + dz / (2.0 * double_support_m), 0.0, 1.0)
    a = w_left[:, None] * acc["left"] + (1.0 - w_left)[:, None] * acc["right"]
    return {"t_s": t, "acc_torso_m_s2": a, "stance_left": w_left, "acc_left": acc["left"],
            "acc_right": acc["right"]}


class WalkAccelTable:
    """The predicted torso acceleration (torso frame) at any walk time: a table over one
    cycle (:func:`walk_accel_samples`), linearly interpolated, periodic.

    ``at_g(walk_t_s)`` gives it in g (the accelerometer's unit after conditioning),
    ``at_m_s2`` in m/s²; both at ``walk_t_s − lag_s``."""

    def __init__(self, walk, model, n: int = 400, double_support_m: float = 0.002, lag_s: float = 0.0,
                 gravity_m_s2: float = GRAVITY_M_S2):
        samples = walk_accel_samples(walk, model, int(n), float(double_support_m))
        self.period_s = float(walk.period_s)
        self.n = int(n)
        self.lag_s = float(lag_s)
        self._h = self.period_s / self.n
        a = samples["acc_torso_m_s2"]
        self.table_m_s2 = np.ascontiguousarray(a)
        self.gravity_m_s2 = float(gravity_m_s2)
        self._rows = [tuple(row) for row in (a / self.gravity_m_s2).tolist()]   # plain floats, per sample

    def at_g(self, walk_t_s: float) -> tuple[float, float, float]:
        x = (float(walk_t_s) - self.lag_s) / self._h
        x = math.fmod(x, self.n)
        if x < 0.0:
            x += self.n
        i = int(x)
        u = x - i
        if i >= self.n:          # fmod rounding
            i, u = 0, 0.0
        a0, a1 = self._rows[i], self._rows[(i + 1) % self.n]
        return (a0[0] + u * (a1[0] - a0[0]), a0[1] + u * (a1[1] - a0[1]), a0[2] + u * (a1[2] - a0[2]))

    def at_m_s2(self, walk_t_s: float) -> np.ndarray:
        return np.asarray(self.at_g(walk_t_s)) * self.gravity_m_s2
