"""The robot held in someone's hands (the calibration wizard's poses, §6.1.3)."""
from __future__ import annotations

import math

import numpy as np

from robovie.frames import quat_conjugate, quat_multiply, quat_normalize


class HeldBody:
    """The robot held in someone's hands (calibration, §6.1.3): wraps the board's body; once
    ``hold(t, quat, duration_s)`` is called, the torso turns from where it is to ``quat``
    (sensor → earth) along the shortest way over ``duration_s`` (smoothstep, so ω starts
    and ends at 0), then stays there, at a fixed position; the inner body keeps running
    underneath. ``release()`` hands back to it (an orientation jump: a tool, not a motion)."""

    def __init__(self, inner):
        self.inner = inner
        self._hold = None          # (t_start, q0, axis_body, angle_rad, duration_s)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __setattr__(self, name, value):
        # (slope/corrector owner) attributes other than our own go to the inner body, so
        # the `scenario` command (server.set_scenario sets body.scenario) still tilts it
        if name in ("inner", "_hold"):
            object.__setattr__(self, name, value)
        else:
            setattr(self.inner, name, value)

    def _state(self, t_s: float):
        t0, q0, k, th, T = self._hold
        x = min(1.0, max(0.0, (t_s - t0) / T)) if T > 0 else 1.0
        s, ds, dds = x * x * (3 - 2 * x), (6 * x - 6 * x * x) / T if T > 0 else 0.0, \
            (6 - 12 * x) / T ** 2 if 0 < x < 1 and T > 0 else 0.0
        a = th * s
        q = quat_multiply(q0, np.concatenate([[math.cos(a / 2)], math.sin(a / 2) * k]))
        return quat_normalize(q), k * th * ds, k * th * dds

    def hold(self, quat_wxyz, duration_s: float) -> None:
        t = self.inner.t_s
        q0 = quat_normalize(self._state(t)[0] if self._hold else self.inner.truth()["torso_quat"])
        e = quat_multiply(quat_conjugate(q0), quat_normalize(quat_wxyz))   # body-frame turn
        e = e if e[0] >= 0 else -e
        sn = float(np.linalg.norm(e[1:]))
        k = e[1:] / sn if sn > 1e-12 else np.array([1.0, 0.0, 0.0])
        self._hold = (t, q0, k, 2.0 * math.atan2(sn, e[0]), float(duration_s))

    def release(self) -> None:
        self._hold = None

    def step(self, t_s, joints):
        self.inner.step(t_s, joints)

    def imu_inputs(self):
        if self._hold is None:
            return self.inner.imu_inputs()
        from robovie.frames import GRAVITY_M_S2, quat_to_matrix
        q, _w, alpha = self._state(self.inner.t_s)
        return quat_to_matrix(q).T @ np.array([0.0, 0.0, GRAVITY_M_S2]), alpha

    def truth(self):
        tr = self.inner.truth()
        if self._hold is None:
            return tr
        from robovie.frames import roll_pitch_from_quat
        q, w, _a = self._state(self.inner.t_s)
        roll, pitch = roll_pitch_from_quat(q)
        return {**tr, "torso_quat": q.tolist(), "torso_roll_rad": roll, "torso_pitch_rad": pitch,
                "angular_velocity_rad_s": w.tolist(), "held": True}

