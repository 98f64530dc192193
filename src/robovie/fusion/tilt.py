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
  ``acc_noise`` inflated by ``1 + acc_dev_gain·| |a|/g − 1 |`` (linear acceleration changes |a|);
  with ``acc_vector_mean`` the residual is taken from a/g instead of the direction a/|a|, so
  each sample counts in proportion to |a|: the filter then converges to the direction of the
  mean specific force (gravity, when the linear acceleration averages out over a step), not
  to the mean of the directions, which is biased when |a| and direction are correlated (a
  heel strike's vertical spike comes with its fore-aft lobe).

The output quaternion is heading-free (a pure swing, as in ``projected``). Everything else
(per-sample Δt, gaps, input checks, rest detection with gyro-bias learning, the fast initial
gain ramp — here a factor on the accelerometer information) is the :class:`OrientationFilter`'s.
Pure core, no I/O.
"""
from __future__ import annotations

import math

import numpy as np

from robovie.jit import njit, numba
from robovie.fusion.madgwick import _STEPS, OrientationFilter, _unit_acc, swing_from_up
from robovie.fusion.settings import FilterSettings

_SQRT_3_4 = math.sqrt(0.75)


# The EKF's arithmetic is compiled (robovie.jit: numba, at import, cached); these functions
# are its only source. State: g (unit, sensor frame) as three floats, ω_z, P a 4x4 array.
_F8 = numba.float64
_V3 = numba.types.UniTuple(_F8, 3)
_M = numba.float64[:, ::1]


@njit(numba.types.UniTuple(_V3, 3)(_F8, _F8, _F8, _F8))
def _rodrigues(wx, wy, wz, dt):
    """exp(−[ω dt]×) as rows: how a sensor-frame vector fixed in the earth moves over dt."""
    rx, ry, rz = -wx * dt, -wy * dt, -wz * dt
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-12:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return ((1.0 - b * (ry * ry + rz * rz), -a * rz + b * rx * ry, a * ry + b * rx * rz),
            (a * rz + b * rx * ry, 1.0 - b * (rx * rx + rz * rz), -a * rx + b * ry * rz),
            (-a * ry + b * rx * rz, a * rx + b * ry * rz, 1.0 - b * (rx * rx + ry * ry)))


@njit(numba.types.UniTuple(_V3, 2)(_F8, _F8, _F8))
def _tangent_basis(gx, gy, gz):
    """Unit e1, e2 with (e1, e2, g) right-handed (e1 × e2 = g)."""
    # e1 = ref × g / |·|, ref the axis least aligned with g
    if abs(gx) <= abs(gy) and abs(gx) <= abs(gz):
        e = (0.0, -gz, gy)          # x × g
    elif abs(gy) <= abs(gz):
        e = (gz, 0.0, -gx)          # y × g
    else:
        e = (-gy, gx, 0.0)          # z × g
    n = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    e1 = (e[0] / n, e[1] / n, e[2] / n)
    e2 = (gy * e1[2] - gz * e1[1], gz * e1[0] - gx * e1[2], gx * e1[1] - gy * e1[0])   # g × e1
    return e1, e2


@njit(_M(_F8, _F8, _F8, _M))
def _project(g0, g1, g2, P):
    """Remove the (meaningless) rotation about g from the δ block of P (T P T, T = I − g gᵀ);
    a new array."""
    g = (g0, g1, g2)
    v = (P[0, 0] * g0 + P[0, 1] * g1 + P[0, 2] * g2,       # P_δδ g
         P[1, 0] * g0 + P[1, 1] * g1 + P[1, 2] * g2,
         P[2, 0] * g0 + P[2, 1] * g1 + P[2, 2] * g2)
    c = v[0] * g0 + v[1] * g1 + v[2] * g2
    gpw = g0 * P[0, 3] + g1 * P[1, 3] + g2 * P[2, 3]
    out = np.zeros((4, 4))
    for i in range(3):
        gi, vi = g[i], v[i]
        for j in range(i, 3):
            x = 0.5 * (P[i, j] + P[j, i]) - gi * v[j] - vi * g[j] + c * gi * g[j]
            out[i, j] = x
            out[j, i] = x
        x = P[i, 3] - gi * gpw
        out[i, 3] = x
        out[3, i] = x
    out[3, 3] = P[3, 3]
    return out


# what _advance_kernel's first result means (0: a good step)
_ERRORS = {1: "gravity estimate collapsed", 2: "tilt EKF innovation covariance", 3: "tilt EKF diverged"}


@njit(numba.types.Tuple((numba.int64, _F8, _F8, _F8, _F8, _M, numba.boolean))(
    _F8, _F8, _F8, _F8, _M, _F8, _F8, numba.boolean, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8,
    _F8, _F8, _F8, _F8, _F8, numba.boolean, _F8, _F8, _F8))
def _advance_kernel(g0x, g0y, g0z, wz, P, gx, gy, has_a, ax, ay, az, cx, cy, cz, beta, dt,
                    acc_noise, wz_noise, wz_tau_s, acc_dev_gain, acc_reject_dev, acc_vector_mean,
                    acc_lp_tau_s, gravity_norm, wz_max_rad_s):
    """One EKF step (TiltFilter._advance): (error, g, ω_z, P, accelerometer rejected).

    ``has_a``: (ax, ay, az) is the unit accelerometer direction to correct with and
    (cx, cy, cz) the raw sample; ``gravity_norm`` 0: not known yet. error ≠ 0 (_ERRORS):
    the step failed, the rest is to be ignored."""
    rejected = False
    # -- predict: g ← exp(−[ω dt]×) g, P ← F P Fᵀ + Q, F = [[Φ, −dt e_z], [0, λ]] --
    Phi = _rodrigues(gx, gy, wz, dt)
    p0, p1, p2 = Phi
    g = (p0[0] * g0x + p0[1] * g0y + p0[2] * g0z,
         p1[0] * g0x + p1[1] * g0y + p1[2] * g0z,
         p2[0] * g0x + p2[1] * g0y + p2[2] * g0z)
    n = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    if not (math.isfinite(n) and n > 0.0):
        return 1, g0x, g0y, g0z, wz, P, rejected
    g = (g[0] / n, g[1] / n, g[2] / n)
    lam = math.exp(-dt / wz_tau_s) if wz_tau_s > 0.0 else 1.0
    A = np.empty((4, 4))
    for i in range(3):
        Ph = Phi[i]
        for j in range(4):
            A[i, j] = Ph[0] * P[0, j] + Ph[1] * P[1, j] + Ph[2] * P[2, j]
    for j in range(4):
        A[2, j] = A[2, j] - dt * P[3, j]
        A[3, j] = lam * P[3, j]
    Pn = np.empty((4, 4))
    for i in range(4):
        for j in range(3):
            Ph = Phi[j]
            Pn[i, j] = A[i, 0] * Ph[0] + A[i, 1] * Ph[1] + A[i, 2] * Ph[2]
        Pn[i, 2] -= dt * A[i, 3]
        Pn[i, 3] = lam * A[i, 3]
    sg = max(beta, 0.0) / _SQRT_3_4
    sg2 = sg * sg * dt      # x/y gyro error (Madgwick's β)
    Pn[0, 0] += sg2
    Pn[1, 1] += sg2
    Pn[3, 3] += wz_noise * wz_noise * dt
    wz *= lam
    P = _project(g[0], g[1], g[2], Pn)
    # -- correct with the accelerometer direction (2-D, in the tangent plane at g) --
    dev = 0.0
    g_units = 0.0     # |a| / g of the raw sample (0: g not known yet)
    if has_a and gravity_norm != 0.0:
        g_units = math.sqrt(cx * cx + cy * cy + cz * cz) / gravity_norm
    if g_units != 0.0 and (acc_dev_gain > 0.0 or acc_reject_dev > 0.0):
        dev = abs(g_units - 1.0)
        if acc_reject_dev > 0.0 and dev > acc_reject_dev:
            has_a = False      # |a| far from 1 g: a failed read (zero-valued axis) or a shock
            rejected = True
    if has_a and g_units != 0.0 and acc_vector_mean and acc_lp_tau_s <= 0.0:
        # residual from a/g, not a/|a| (the low-passed direction is a vector mean already)
        ax, ay, az = ax * g_units, ay * g_units, az * g_units
    if has_a:
        sa = acc_noise * (1.0 + acc_dev_gain * dev)
        r = sa * sa / dt
        e1, e2 = _tangent_basis(g[0], g[1], g[2])
        # δ = α e1 + β' e2 moves g by δ × g = β' e1 − α e2: the residual's (e1, e2)
        # components measure (β', −α); H = [[0, 1, 0], [−1, 0, 0]] on (α, β', ω_z)
        d0, d1, d2 = ax - g[0], ay - g[1], az - g[2]
        y1 = d0 * e1[0] + d1 * e1[1] + d2 * e1[2]
        y2 = d0 * e2[0] + d1 * e2[1] + d2 * e2[2]
        Pe1 = (P[0, 0] * e1[0] + P[0, 1] * e1[1] + P[0, 2] * e1[2],
               P[1, 0] * e1[0] + P[1, 1] * e1[1] + P[1, 2] * e1[2],
               P[2, 0] * e1[0] + P[2, 1] * e1[1] + P[2, 2] * e1[2])
        Pe2 = (P[0, 0] * e2[0] + P[0, 1] * e2[1] + P[0, 2] * e2[2],
               P[1, 0] * e2[0] + P[1, 1] * e2[1] + P[1, 2] * e2[2],
               P[2, 0] * e2[0] + P[2, 1] * e2[1] + P[2, 2] * e2[2])
        paa = e1[0] * Pe1[0] + e1[1] * Pe1[1] + e1[2] * Pe1[2]
        pab = e1[0] * Pe2[0] + e1[1] * Pe2[1] + e1[2] * Pe2[2]
        pbb = e2[0] * Pe2[0] + e2[1] * Pe2[1] + e2[2] * Pe2[2]
        paw = e1[0] * P[0, 3] + e1[1] * P[1, 3] + e1[2] * P[2, 3]
        pbw = e2[0] * P[0, 3] + e2[1] * P[1, 3] + e2[2] * P[2, 3]
        pww = P[3, 3]
        s00, s01, s11 = pbb + r, -pab, paa + r
        det = s00 * s11 - s01 * s01
        if not (det > 0.0 and math.isfinite(det)):
            return 2, g[0], g[1], g[2], wz, P, rejected
        i00, i01, i11 = s11 / det, -s01 / det, s00 / det
        # M = P3 Hᵀ (3x2): columns (pab, pbb, pbw) and (−paa, −pab, −paw); K = M S⁻¹
        M = np.array([[pab, -paa], [pbb, -pab], [pbw, -paw]])
        K = np.empty((3, 2))
        for i in range(3):
            m0, m1 = M[i, 0], M[i, 1]
            K[i, 0] = m0 * i00 + m1 * i01
            K[i, 1] = m0 * i01 + m1 * i11
        da = K[0, 0] * y1 + K[0, 1] * y2
        db = K[1, 0] * y1 + K[1, 1] * y2
        dw = K[2, 0] * y1 + K[2, 1] * y2
        # P3 ← P3 − K Mᵀ
        P3 = np.array([[paa, pab, paw], [pab, pbb, pbw], [paw, pbw, pww]])
        for i in range(3):
            for j in range(3):
                P3[i, j] -= K[i, 0] * M[j, 0] + K[i, 1] * M[j, 1]
        for i in range(3):
            for j in range(3):
                P[i, j] = (e1[i] * (P3[0, 0] * e1[j] + P3[0, 1] * e2[j])
                           + e2[i] * (P3[1, 0] * e1[j] + P3[1, 1] * e2[j]))
            x = e1[i] * P3[0, 2] + e2[i] * P3[1, 2]
            P[i, 3] = x
            P[3, i] = x
        P[3, 3] = P3[2, 2]
        gn = (g[0] + db * e1[0] - da * e2[0], g[1] + db * e1[1] - da * e2[1], g[2] + db * e1[2] - da * e2[2])
        n = math.sqrt(gn[0] * gn[0] + gn[1] * gn[1] + gn[2] * gn[2])
        if not (math.isfinite(n) and n > 0.0):
            return 1, g[0], g[1], g[2], wz, P, rejected
        g = (gn[0] / n, gn[1] / n, gn[2] / n)
        wz += dw
        P = _project(g[0], g[1], g[2], P)
    total = 0.0
    for i in range(4):
        row = 0.0
        for j in range(4):
            row += P[i, j]
        total += row
    if not math.isfinite(wz + total):      # any inf/nan in P or ω_z
        return 3, g[0], g[1], g[2], wz, P, rejected
    return 0, g[0], g[1], g[2], max(-wz_max_rad_s, min(wz_max_rad_s, wz)), P, rejected


class TiltFilter(OrientationFilter):
    """EKF on (gravity direction, sensor-z rate) for a gyro without a z axis; mode ``tilt``.

    From the ``tilt_*`` settings: ``acc_noise`` (rad·√s): accelerometer direction noise density;
    ``wz_noise`` (rad/s/√s): ω_z random-walk density; ``wz_tau_s``: ω_z decays to 0 with this time
    constant where the accelerometer cannot see it (0 = pure random walk); ``acc_dev_gain``:
    measurement-noise inflation per unit of | |a|/g − 1 |; ``wz_max_rad_s``: bound on |ω_z|;
    ``acc_vector_mean``: weigh each accelerometer sample by |a|/g (module docstring). The gyro's
    z input is ignored (the board has none). The shared settings: :class:`OrientationFilter`.
    """

    def __init__(self, settings: FilterSettings):
        """Every parameter from ``settings`` (the ``tilt_*`` keys and the shared ones of
        defaults.toml [filter]); build it with ``robovie.fusion.factory.make_filter``."""
        s = settings
        if s.mode != "tilt":
            raise ValueError(f"TiltFilter is mode tilt, not {s.mode!r}")
        for k in ("gravity_rate_gain", "bias_gain_zeta"):      # the Madgwick modes' keys
            if getattr(s, k):
                raise ValueError(f"{k} is not used by the tilt mode")
        self.acc_noise = s.tilt_acc_noise
        self.wz_noise = s.tilt_wz_noise
        self.wz_tau_s = s.tilt_wz_tau_s
        self.acc_dev_gain = s.tilt_acc_dev_gain
        self.wz_max_rad_s = s.tilt_wz_max_rad_s
        self.acc_reject_dev = s.tilt_acc_reject_dev
        self.acc_vector_mean = s.tilt_acc_vector_mean
        if not self.acc_reject_dev >= 0.0:
            raise ValueError("acc_reject_dev must be finite and >= 0")
        if not (self.acc_noise > 0.0 and self.wz_noise >= 0.0 and self.wz_tau_s >= 0.0
                and self.acc_dev_gain >= 0.0 and self.wz_max_rad_s > 0.0):
            raise ValueError("acc_noise > 0; wz_noise, wz_tau_s, acc_dev_gain >= 0; wz_max_rad_s > 0 (finite)")
        self._configure(s, s.tilt_acc_lp_tau_s)
        self._step = _STEPS["projected"]      # the gyro-only step (ζ is refused above, so unused)
        self.reset()

    def beta_at(self, t_s: float) -> float:
        """The fast initial ramp only ever raises β (the tilt standing β may exceed beta_init)."""
        return max(self.beta, super().beta_at(t_s))

    # -- state: g (unit, sensor frame), ω_z, covariance P (4x4: δ, ω_z) --
    @property
    def q(self):
        return swing_from_up(self._g)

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
        """Covariance (4x4: δ_x, δ_y, δ_z, ω_z) after an initialisation from one sample."""
        return np.diag([1e-2, 1e-2, 1e-2, 1.0])

    def _init_from(self, a, t_s, status, acc=None):
        super()._init_from(a, t_s, status, acc)
        self._g = a
        self.wz = 0.0
        self._P = _project(float(a[0]), float(a[1]), float(a[2]), self._initial_cov())

    def _inertial_lowpass(self, g, acc, dt):
        # the strapdown frame turns with the estimated z rate as well
        return super()._inertial_lowpass((g[0], g[1], self.wz), acc, dt)

    def _advance(self, gyro, a, acc, beta, dt):
        has_a = a is not None
        ax, ay, az = (float(a[0]), float(a[1]), float(a[2])) if has_a else (0.0, 0.0, 0.0)
        cx, cy, cz = (float(acc[0]), float(acc[1]), float(acc[2])) if has_a else (0.0, 0.0, 0.0)
        g = self._g
        err, g0, g1, g2, wz, P, rejected = _advance_kernel(
            float(g[0]), float(g[1]), float(g[2]), float(self.wz), self._P, float(gyro[0]), float(gyro[1]),
            has_a, ax, ay, az, cx, cy, cz, float(beta), float(dt),
            float(self.acc_noise), float(self.wz_noise), float(self.wz_tau_s), float(self.acc_dev_gain),
            float(self.acc_reject_dev), bool(self.acc_vector_mean), float(self.acc_lp_tau_s),
            float(self.gravity_norm or 0.0), float(self.wz_max_rad_s))
        if rejected:
            self.acc_rejected += 1
        if err:
            raise FloatingPointError(_ERRORS[err])
        self._g = (g0, g1, g2)
        self.wz = wz
        self._P = P
        return self.q
