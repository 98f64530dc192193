"""Tilt EKF for a 2-axis gyro (mode ``tilt``): gravity direction + the missing z rate.

The inclination only depends on the gravity direction in the sensor frame, ``g`` ("up",
unit, the third row of ``quat_to_matrix(q)``), which moves as ``ġ = −ω × g``. The board has
no z gyro, but ω_z moves ``g`` by ``−ω_z (e_z × g) = ω_z (g_y, −g_x, 0)``: whenever the sensor
is tilted, the accelerometer sees the z rate, and where it does not (upright) ω_z does not
move the inclination either. This filter estimates both, as a small extended Kalman filter:

* state ``g`` on the unit sphere (error: a sensor-frame rotation vector δ, ``g_true = g + δ × g``;
  its component along ``g`` is meaningless and projected out of the covariance) and ``ω_z``
  (a first-order Gauss–Markov process: random walk ``wz_noise`` with decay ``wz_tau_s``);
* prediction with the measured x/y rates and the estimated ω_z; the x/y gyro error density is
  β/√¾ (Madgwick 2010 defines β = √¾·ω̃_β, the gyro measurement error), so β keeps its meaning:
  a larger β trusts the accelerometer more (the pipeline's standing/walking β switch, §6.2.5);
* measurement: the normalised accelerometer (optionally low-passed in the almost-inertial
  frame of a strapdown integration with the estimated ω_z, ``acc_lp_tau_s``), noise density
  ``acc_noise`` inflated by ``1 + acc_dev_gain·| |a|/g − 1 |`` (linear acceleration changes |a|).

The output quaternion is heading-free (a pure swing, as in ``projected``). Everything else
(per-sample Δt, gaps, input checks, rest detection with gyro-bias learning, the fast initial
gain ramp — here a factor on the accelerometer information) is the :class:`OrientationFilter`'s.
Pure core, no I/O.
"""
from __future__ import annotations

import math

import numpy as np

from robovie.fusion.madgwick import OrientationFilter, _gyro_rate, _normalise4, _rotate, _rotate_inv, _unit_acc

_SQRT_3_4 = math.sqrt(0.75)


def _swing_quat(g):
    """Heading-free quaternion whose gravity direction (sensor frame) is the unit ``g``."""
    gx, gy, gz = g
    w, x, y = 1.0 + gz, gy, -gx
    n = math.sqrt(w * w + x * x + y * y)
    if n < 1e-9:
        return (0.0, 1.0, 0.0, 0.0)
    return (w / n, x / n, y / n, 0.0)


def _rodrigues(wx, wy, wz, dt):
    """exp(−[ω dt]×) as a 3x3 list: how a sensor-frame vector fixed in the earth moves."""
    rx, ry, rz = -wx * dt, -wy * dt, -wz * dt
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-12:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return np.array([[1.0 - b * (ry * ry + rz * rz), -a * rz + b * rx * ry, a * ry + b * rx * rz],
                     [a * rz + b * rx * ry, 1.0 - b * (rx * rx + rz * rz), -a * rx + b * ry * rz],
                     [-a * ry + b * rx * rz, a * rx + b * ry * rz, 1.0 - b * (rx * rx + ry * ry)]])


class TiltFilter(OrientationFilter):
    """EKF on (gravity direction, sensor-z rate) for a gyro without a z axis; mode ``tilt``.

    ``acc_noise`` (rad·√s): accelerometer direction noise density; ``wz_noise`` (rad/s/√s):
    ω_z random-walk density; ``wz_tau_s``: ω_z decays to 0 with this time constant where the
    accelerometer cannot see it (0 = pure random walk); ``acc_dev_gain``: measurement-noise
    inflation per unit of | |a|/g − 1 |; ``wz_max_rad_s``: bound on |ω_z|. The gyro's z input
    is ignored (the board has none). Other keywords: :class:`OrientationFilter`.
    """

    def __init__(self, beta: float = 0.05, max_gap_s: float = 0.1, acc_noise: float = 0.05,
                 wz_noise: float = 1.0, wz_tau_s: float = 1.0, acc_dev_gain: float = 0.0,
                 wz_max_rad_s: float = 10.0, innovation_clip: float = 0.0,
                 acc_reject_dev: float = 0.0, **kw):
        for k in ("gravity_rate_gain", "bias_gain_zeta"):
            if kw.pop(k, 0.0):
                raise ValueError(f"{k} is not used by the tilt mode")
        kw.pop("mode", None)
        self.acc_noise = float(acc_noise)
        self.wz_noise = float(wz_noise)
        self.wz_tau_s = float(wz_tau_s)
        self.acc_dev_gain = float(acc_dev_gain)
        self.wz_max_rad_s = float(wz_max_rad_s)
        self.innovation_clip = float(innovation_clip)
        self.acc_reject_dev = float(acc_reject_dev)
        if not (self.acc_reject_dev >= 0.0 and math.isfinite(self.acc_reject_dev)):
            raise ValueError("acc_reject_dev must be finite and >= 0")
        if not (self.innovation_clip >= 0.0 and math.isfinite(self.innovation_clip)):
            raise ValueError("innovation_clip must be finite and >= 0")
        if not (self.acc_noise > 0.0 and self.wz_noise >= 0.0 and self.wz_tau_s >= 0.0
                and self.acc_dev_gain >= 0.0 and self.wz_max_rad_s > 0.0) or not all(
                math.isfinite(v) for v in (self.acc_noise, self.wz_noise, self.wz_tau_s, self.acc_dev_gain,
                                           self.wz_max_rad_s)):
            raise ValueError("acc_noise > 0; wz_noise, wz_tau_s, acc_dev_gain >= 0; wz_max_rad_s > 0 (finite)")
        super().__init__(mode="projected", beta=beta, max_gap_s=max_gap_s, **kw)
        self.mode = "tilt"

    # -- state: g (unit, sensor frame), ω_z, covariance P (4x4: δ, ω_z) --
    @property
    def q(self):
        return _swing_quat(self._g)

    @q.setter
    def q(self, value):
        w, x, y, z = (float(v) for v in value)
        g = (2.0 * (x * z - w * y), 2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        u = _unit_acc(g)
        self._g = (0.0, 0.0, 1.0) if u is None else u

    @property
    def gravity(self) -> np.ndarray:
        """Estimated up direction in the sensor frame (unit)."""
        return np.array(self._g)

    def reset(self) -> None:
        self._g = (0.0, 0.0, 1.0)
        self.wz = 0.0
        self._P = self._initial_cov()
        self.acc_rejected = 0
        super().reset()

    def _initial_cov(self):
        return np.diag([0.0, 0.0, 0.0, 0.0]) + np.diag([1e-2, 1e-2, 0.0, 1.0])

    def _init_from(self, a, t_s, status, acc=None):
        super()._init_from(a, t_s, status, acc)
        self._g = a
        self.wz = 0.0
        P = self._initial_cov()
        self._P = self._project(P)

    def _project(self, P):
        """Remove the (meaningless) rotation about g from the δ block of P."""
        g = np.array(self._g)
        T = np.eye(4)
        T[:3, :3] -= np.outer(g, g)
        P = T @ P @ T.T
        return 0.5 * (P + P.T)

    def _inertial_lowpass(self, g, acc, dt):
        # the strapdown frame turns with the estimated z rate as well
        return super()._inertial_lowpass((g[0], g[1], self.wz), acc, dt)

    def _advance(self, gyro, a, acc, beta, dt):
        gx, gy = gyro[0], gyro[1]
        wz = self.wz
        # -- predict --
        Phi = _rodrigues(gx, gy, wz, dt)
        g = Phi @ np.array(self._g)
        n = float(np.linalg.norm(g))
        if not (math.isfinite(n) and n > 0.0):
            raise FloatingPointError("gravity estimate collapsed")
        g /= n
        lam = math.exp(-dt / self.wz_tau_s) if self.wz_tau_s > 0.0 else 1.0
        F = np.zeros((4, 4))
        F[:3, :3] = Phi
        F[2, 3] = -dt
        F[3, 3] = lam
        sg2 = (max(beta, 0.0) / _SQRT_3_4) ** 2 * dt
        Q = np.diag([sg2, sg2, 0.0, self.wz_noise ** 2 * dt])
        P = F @ self._P @ F.T + Q
        wz *= lam
        self._g = (float(g[0]), float(g[1]), float(g[2]))
        P = self._project(P)
        # -- correct --
        dev = 0.0
        if a is not None and self.gravity_norm and (self.acc_dev_gain > 0.0 or self.acc_reject_dev > 0.0):
            nr = math.sqrt(float(acc[0]) ** 2 + float(acc[1]) ** 2 + float(acc[2]) ** 2)
            dev = abs(nr / self.gravity_norm - 1.0)
            if self.acc_reject_dev > 0.0 and dev > self.acc_reject_dev:
                a = None      # |a| far from 1 g: a failed read (zero-valued axis) or a shock
                self.acc_rejected += 1
        if a is not None:
            sa = self.acc_noise * (1.0 + self.acc_dev_gain * dev)
            r = sa * sa / dt
            z = np.array(a)
            y = z - g
            y -= float(y @ g) * g
            H = np.zeros((3, 4))
            H[0, 1], H[0, 2] = g[2], -g[1]          # −[g]×
            H[1, 0], H[1, 2] = -g[2], g[0]
            H[2, 0], H[2, 1] = g[1], -g[0]
            PHt = P @ H.T
            S = H @ PHt + r * np.eye(3)
            K = np.linalg.solve(S, PHt.T).T
            if self.innovation_clip > 0.0:
                # Huber: an innovation beyond innovation_clip standard deviations (Mahalanobis)
                # counts only up to it (a single outlier sample moves the estimate a bounded step)
                m = math.sqrt(max(0.0, float(y @ np.linalg.solve(S, y))))
                if m > self.innovation_clip:
                    y = y * (self.innovation_clip / m)
            dx = K @ y
            d = dx[:3]
            g = g + np.cross(d, g)
            n = float(np.linalg.norm(g))
            if not (math.isfinite(n) and n > 0.0):
                raise FloatingPointError("gravity estimate collapsed")
            g /= n
            wz += float(dx[3])
            P = P - K @ PHt.T
            self._g = (float(g[0]), float(g[1]), float(g[2]))
            P = self._project(P)
        if not (math.isfinite(wz) and np.all(np.isfinite(P))):
            raise FloatingPointError("tilt EKF diverged")
        self.wz = max(-self.wz_max_rad_s, min(self.wz_max_rad_s, wz))
        self._P = P
        return self.q
