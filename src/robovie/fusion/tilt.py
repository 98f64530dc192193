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

from robovie.fusion.madgwick import _STEPS, OrientationFilter, _unit_acc, swing_from_up
from robovie.fusion.settings import FilterSettings

_SQRT_3_4 = math.sqrt(0.75)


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


def _tangent_basis(g):
    """Unit e1, e2 with (e1, e2, g) right-handed (e1 × e2 = g)."""
    gx, gy, gz = g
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
        """Covariance (4x4 rows: δ_x, δ_y, δ_z, ω_z) after an initialisation from one sample."""
        return [[1e-2, 0.0, 0.0, 0.0], [0.0, 1e-2, 0.0, 0.0], [0.0, 0.0, 1e-2, 0.0], [0.0, 0.0, 0.0, 1.0]]

    def _init_from(self, a, t_s, status, acc=None):
        super()._init_from(a, t_s, status, acc)
        self._g = a
        self.wz = 0.0
        self._P = self._project(self._initial_cov())

    def _project(self, P):
        """Remove the (meaningless) rotation about g from the δ block of P (T P T, T = I − g gᵀ)."""
        g0, g1, g2 = g = self._g
        P0, P1, P2, P3 = P
        v = (P0[0] * g0 + P0[1] * g1 + P0[2] * g2,       # P_δδ g
             P1[0] * g0 + P1[1] * g1 + P1[2] * g2,
             P2[0] * g0 + P2[1] * g1 + P2[2] * g2)
        c = v[0] * g0 + v[1] * g1 + v[2] * g2
        gpw = g0 * P0[3] + g1 * P1[3] + g2 * P2[3]
        out = [[0.0] * 4 for _ in range(4)]
        for i in range(3):
            Pi, gi, vi, oi = P[i], g[i], v[i], out[i]
            for j in range(i, 3):
                x = 0.5 * (Pi[j] + P[j][i]) - gi * v[j] - vi * g[j] + c * gi * g[j]
                oi[j] = out[j][i] = x
            x = Pi[3] - gi * gpw
            oi[3] = out[3][i] = x
        out[3][3] = P3[3]
        return out

    def _inertial_lowpass(self, g, acc, dt):
        # the strapdown frame turns with the estimated z rate as well
        return super()._inertial_lowpass((g[0], g[1], self.wz), acc, dt)

    def _advance(self, gyro, a, acc, beta, dt):
        gx, gy = gyro[0], gyro[1]
        wz = self.wz
        P = self._P
        # -- predict: g ← exp(−[ω dt]×) g, P ← F P Fᵀ + Q, F = [[Φ, −dt e_z], [0, λ]] --
        Phi = _rodrigues(gx, gy, wz, dt)
        g0 = self._g
        g = [Phi[i][0] * g0[0] + Phi[i][1] * g0[1] + Phi[i][2] * g0[2] for i in range(3)]
        n = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
        if not (math.isfinite(n) and n > 0.0):
            raise FloatingPointError("gravity estimate collapsed")
        self._g = (g[0] / n, g[1] / n, g[2] / n)
        lam = math.exp(-dt / self.wz_tau_s) if self.wz_tau_s > 0.0 else 1.0
        A = [[Phi[i][0] * P[0][j] + Phi[i][1] * P[1][j] + Phi[i][2] * P[2][j] for j in range(4)] for i in range(3)]
        A[2] = [A[2][j] - dt * P[3][j] for j in range(4)]
        A.append([lam * P[3][j] for j in range(4)])
        Pn = [[0.0] * 4 for _ in range(4)]
        for i in range(4):
            Ai = A[i]
            for j in range(3):
                Pn[i][j] = Ai[0] * Phi[j][0] + Ai[1] * Phi[j][1] + Ai[2] * Phi[j][2]
            Pn[i][2] -= dt * Ai[3]
            Pn[i][3] = lam * Ai[3]
        sg2 = (max(beta, 0.0) / _SQRT_3_4) ** 2 * dt      # x/y gyro error (Madgwick's β)
        Pn[0][0] += sg2
        Pn[1][1] += sg2
        Pn[3][3] += self.wz_noise * self.wz_noise * dt
        wz *= lam
        P = self._project(Pn)
        # -- correct with the accelerometer direction (2-D, in the tangent plane at g) --
        dev = 0.0
        g_units = 0.0     # |a| / g of the raw sample (0: g not known yet)
        if a is not None and self.gravity_norm:
            g_units = math.sqrt(float(acc[0]) ** 2 + float(acc[1]) ** 2 + float(acc[2]) ** 2) / self.gravity_norm
        if g_units and (self.acc_dev_gain > 0.0 or self.acc_reject_dev > 0.0):
            dev = abs(g_units - 1.0)
            if self.acc_reject_dev > 0.0 and dev > self.acc_reject_dev:
                a = None      # |a| far from 1 g: a failed read (zero-valued axis) or a shock
                self.acc_rejected += 1
        if a is not None and g_units and self.acc_vector_mean and self.acc_lp_tau_s <= 0.0:
            # residual from a/g, not a/|a| (the low-passed direction is a vector mean already)
            a = (a[0] * g_units, a[1] * g_units, a[2] * g_units)
        if a is not None:
            g = self._g
            sa = self.acc_noise * (1.0 + self.acc_dev_gain * dev)
            r = sa * sa / dt
            e1, e2 = _tangent_basis(g)
            # δ = α e1 + β' e2 moves g by δ × g = β' e1 − α e2: the residual's (e1, e2)
            # components measure (β', −α); H = [[0, 1, 0], [−1, 0, 0]] on (α, β', ω_z)
            y1 = (a[0] - g[0]) * e1[0] + (a[1] - g[1]) * e1[1] + (a[2] - g[2]) * e1[2]
            y2 = (a[0] - g[0]) * e2[0] + (a[1] - g[1]) * e2[1] + (a[2] - g[2]) * e2[2]
            Pe1 = [P[i][0] * e1[0] + P[i][1] * e1[1] + P[i][2] * e1[2] for i in range(3)]
            Pe2 = [P[i][0] * e2[0] + P[i][1] * e2[1] + P[i][2] * e2[2] for i in range(3)]
            paa = e1[0] * Pe1[0] + e1[1] * Pe1[1] + e1[2] * Pe1[2]
            pab = e1[0] * Pe2[0] + e1[1] * Pe2[1] + e1[2] * Pe2[2]
            pbb = e2[0] * Pe2[0] + e2[1] * Pe2[1] + e2[2] * Pe2[2]
            paw = e1[0] * P[0][3] + e1[1] * P[1][3] + e1[2] * P[2][3]
            pbw = e2[0] * P[0][3] + e2[1] * P[1][3] + e2[2] * P[2][3]
            pww = P[3][3]
            s00, s01, s11 = pbb + r, -pab, paa + r
            det = s00 * s11 - s01 * s01
            if not (det > 0.0 and math.isfinite(det)):
                raise FloatingPointError("tilt EKF innovation covariance")
            i00, i01, i11 = s11 / det, -s01 / det, s00 / det
            # M = P3 Hᵀ (3x2): columns (pab, pbb, pbw) and (−paa, −pab, −paw); K = M S⁻¹
            M = ((pab, -paa), (pbb, -pab), (pbw, -paw))
            K = [(m0 * i00 + m1 * i01, m0 * i01 + m1 * i11) for m0, m1 in M]
            da = K[0][0] * y1 + K[0][1] * y2
            db = K[1][0] * y1 + K[1][1] * y2
            dw = K[2][0] * y1 + K[2][1] * y2
            # P3 ← P3 − K Mᵀ
            P3 = [[paa, pab, paw], [pab, pbb, pbw], [paw, pbw, pww]]
            for i in range(3):
                for j in range(3):
                    P3[i][j] -= K[i][0] * M[j][0] + K[i][1] * M[j][1]
            E = (e1, e2)
            for i in range(3):
                for j in range(3):
                    P[i][j] = (E[0][i] * (P3[0][0] * E[0][j] + P3[0][1] * E[1][j])
                               + E[1][i] * (P3[1][0] * E[0][j] + P3[1][1] * E[1][j]))
                P[i][3] = P[3][i] = E[0][i] * P3[0][2] + E[1][i] * P3[1][2]
            P[3][3] = P3[2][2]
            gn = [g[i] + db * e1[i] - da * e2[i] for i in range(3)]
            n = math.sqrt(gn[0] * gn[0] + gn[1] * gn[1] + gn[2] * gn[2])
            if not (math.isfinite(n) and n > 0.0):
                raise FloatingPointError("gravity estimate collapsed")
            self._g = (gn[0] / n, gn[1] / n, gn[2] / n)
            wz += dw
            P = self._project(P)
        if not math.isfinite(wz + sum(map(sum, P))):      # any inf/nan in P or ω_z
            raise FloatingPointError("tilt EKF diverged")
        self.wz = max(-self.wz_max_rad_s, min(self.wz_max_rad_s, wz))
        self._P = P
        return self.q
