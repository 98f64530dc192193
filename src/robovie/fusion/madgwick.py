"""Madgwick orientation filter core (SPEC §5, thesis §6.2), physical units, no bus.

Quaternions are ``[w, x, y, z]`` sensor → earth, earth z up (``robovie.frames``), which is
Madgwick's ``q1..q4`` convention: the gravity direction seen in the sensor frame is the
third row of ``quat_to_matrix(q)``.

Modes:

* ``thesis``    — the thesis' no-yaw constraint exactly as written (eq. 6.15–6.18): the
  estimate lives in ``q4 = 0``; ω_z is taken as zero (§6.2.3), the reduced f and J give the
  gradient over (q1, q2, q3), and after each step q4 is set back to 0 before normalising.
* ``projected`` — the standard gradient step, then the heading is removed by a swing–twist
  projection (``frames.remove_heading``), which keeps the inclination exactly (zeroing q4
  does not). Optionally (``gravity_rate_gain`` > 0) the rate about the sensor z axis that
  the 2-axis gyro misses is estimated from the gravity vector's measured motion.
* ``full``      — standard 6-axis Madgwick (x-io's published IMU update), for a Z gyro.

The step functions are pure (tuples of floats in, tuple out); :class:`OrientationFilter`
adds each sample's own Δt, re-initialisation on gaps and input checks; it is built from a
:class:`~robovie.fusion.settings.FilterSettings` by ``robovie.fusion.factory.make_filter``.
"""
from __future__ import annotations

import math

import numpy as np

from robovie.frames import remove_heading
from robovie.jit import njit, numba
from robovie.fusion.settings import FilterSettings

MODES = ("thesis", "projected", "full")


def _finite3(v) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


def _unit_acc(acc):
    """Normalised accelerometer vector, or None if zero-norm / non-finite (skip correction)."""
    ax, ay, az = float(acc[0]), float(acc[1]), float(acc[2])
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if not math.isfinite(n) or n == 0.0:
        return None
    return ax / n, ay / n, az / n


def quat_from_accel(acc):
    """Heading-free attitude whose gravity direction matches ``acc`` (sensor frame).

    The shortest rotation taking the measured "up" ``a`` onto earth z: axis a × z =
    (a_y, −a_x, 0), so q4 = 0 (a pure swing, no heading); half-angle form
    ``[1 + a_z, a_y, −a_x, 0]`` normalised; upside down (a = −z) picks π about x.
    """
    a = _unit_acc(acc)
    if a is None:
        raise ValueError(f"cannot initialise from accelerometer {acc!r}")
    return swing_from_up(a)


def swing_from_up(up):
    """The pure swing (no heading) whose gravity direction is the unit vector ``up``."""
    ax, ay, az = up
    w, x, y = 1.0 + az, ay, -ax
    n = math.sqrt(w * w + x * x + y * y)
    if n < 1e-9:
        return (0.0, 1.0, 0.0, 0.0)
    return (w / n, x / n, y / n, 0.0)


# The steps' arithmetic is compiled (robovie.jit: numba, at import, cached): the kernels
# below are the algorithm's only source; step_full / step_thesis adapt tuples and None.
_F8 = numba.float64
_Q = numba.types.UniTuple(_F8, 4)
_STEP_SIG = numba.types.Tuple((numba.boolean, _F8, _F8, _F8, _F8))(
    _F8, _F8, _F8, _F8, _F8, _F8, _F8, numba.boolean, _F8, _F8, _F8, _F8, _F8)


@njit(_Q(_F8, _F8, _F8, _F8, _F8, _F8, _F8))
def _gyro_rate_k(w, x, y, z, gx, gy, gz):
    """q̇_ω = ½ q ⊗ [0, ω] (eq. 6.5)."""
    return (0.5 * (-x * gx - y * gy - z * gz),
            0.5 * (w * gx + y * gz - z * gy),
            0.5 * (w * gy - x * gz + z * gx),
            0.5 * (w * gz + x * gy - y * gx))


def _gyro_rate(q, gx, gy, gz):
    """q̇_ω = ½ q ⊗ [0, ω] (eq. 6.5)."""
    return _gyro_rate_k(float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(gx), float(gy), float(gz))


def _rotate(q, v):
    """R(q) v (sensor → frame of q)."""
    w, x, y, z = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


def _rotate_inv(q, v):
    """R(q)ᵀ v."""
    return _rotate((q[0], -q[1], -q[2], -q[3]), v)


@njit(numba.types.Tuple((numba.boolean, _F8, _F8, _F8, _F8))(_F8, _F8, _F8, _F8))
def _normalise4_k(a, b, c, d):
    """(ok, the unit quaternion); not ok: zero or non-finite norm."""
    n = math.sqrt(a * a + b * b + c * c + d * d)
    if not math.isfinite(n) or n == 0.0:
        return False, a, b, c, d
    return True, a / n, b / n, c / n, d / n


def _normalise4(a, b, c, d):
    ok, a, b, c, d = _normalise4_k(float(a), float(b), float(c), float(d))
    if not ok:
        raise FloatingPointError("quaternion collapsed")
    return a, b, c, d


@njit(_STEP_SIG)
def _step_full_k(w, x, y, z, gx, gy, gz, has_a, ax, ay, az, beta, dt):
    """One standard Madgwick IMU step; (ax, ay, az) normalised accel if ``has_a``."""
    dw, dx, dy, dz = _gyro_rate_k(w, x, y, z, gx, gy, gz)
    if has_a:
        f1 = 2.0 * (x * z - w * y) - ax          # eq. 6.10
        f2 = 2.0 * (w * x + y * z) - ay
        f3 = 2.0 * (0.5 - x * x - y * y) - az
        s0 = -2.0 * y * f1 + 2.0 * x * f2        # J^T f with J of eq. 6.13
        s1 = 2.0 * z * f1 + 2.0 * w * f2 - 4.0 * x * f3
        s2 = -2.0 * w * f1 + 2.0 * z * f2 - 4.0 * y * f3
        s3 = 2.0 * x * f1 + 2.0 * y * f2
        n = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2 + s3 * s3)
        if n > 0.0:
            k = beta / n
            dw -= k * s0
            dx -= k * s1
            dy -= k * s2
            dz -= k * s3
    return _normalise4_k(w + dw * dt, x + dx * dt, y + dy * dt, z + dz * dt)


@njit(_STEP_SIG)
def _step_thesis_k(w, x, y, _z, gx, gy, _gz, has_a, ax, ay, az, beta, dt):
    """One step constrained to q4 = 0 (eq. 6.15–6.18), ω_z = 0 (§6.2.3)."""
    z = 0.0
    dw, dx, dy, _dz = _gyro_rate_k(w, x, y, z, gx, gy, 0.0)
    if has_a:
        f1 = -2.0 * w * y - ax                   # eq. 6.17
        f2 = 2.0 * w * x - ay
        f3 = 2.0 * (0.5 - x * x - y * y) - az
        # J (eq. 6.18) over (q1, q2, q3): [[-2q3, 0, -2q1], [2q2, 2q1, 0], [0, -4q2, -4q3]]
        s0 = -2.0 * y * f1 + 2.0 * x * f2
        s1 = 2.0 * w * f2 - 4.0 * x * f3
        s2 = -2.0 * w * f1 - 4.0 * y * f3
        n = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        if n > 0.0:
            k = beta / n
            dw -= k * s0
            dx -= k * s1
            dy -= k * s2
    # q4 stays 0 by construction (eq. 6.15): the gyro term's q4 part is dropped.
    return _normalise4_k(w + dw * dt, x + dx * dt, y + dy * dt, 0.0)


def _run_step(kernel, q, gyro, a, beta, dt):
    if a is None:
        has_a, ax, ay, az = False, 0.0, 0.0, 0.0
    else:
        has_a, ax, ay, az = True, float(a[0]), float(a[1]), float(a[2])
    ok, w, x, y, z = kernel(float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(gyro[0]), float(gyro[1]),
                            float(gyro[2]), has_a, ax, ay, az, float(beta), float(dt))
    if not ok:
        raise FloatingPointError("quaternion collapsed")
    return w, x, y, z


def step_full(q, gyro, a, beta, dt):
    """One standard Madgwick IMU step; ``a`` normalised accel or None (gyro only)."""
    return _run_step(_step_full_k, q, gyro, a, beta, dt)


def step_thesis(q, gyro, a, beta, dt):
    """One step constrained to q4 = 0 (eq. 6.15–6.18), ω_z = 0 (§6.2.3)."""
    return _run_step(_step_thesis_k, q, gyro, a, beta, dt)


def step_projected(q, gyro, a, beta, dt):
    """Standard step, then the swing–twist heading removal (inclination preserved)."""
    return tuple(remove_heading(step_full(q, gyro, a, beta, dt)).tolist())


_STEPS = {"thesis": step_thesis, "projected": step_projected, "full": step_full}


class OrientationFilter:
    """Madgwick filter with per-sample Δt, gap re-initialisation and input checks.

    ``update(t_s, gyro_rad_s, acc)`` returns the new quaternion (numpy (4,)). ``status``
    tells what the last update did: ``initialising`` (no valid accelerometer yet),
    ``initialised`` / ``reinitialised`` (attitude taken from the accelerometer),
    ``ok``, ``no_correction`` (accelerometer unusable: gyro only), ``rejected`` (non-finite
    gyro or time: state unchanged).
    """

    def __init__(self, settings: FilterSettings):
        """Every parameter from ``settings`` (defaults.toml [filter]); build it with
        ``robovie.fusion.factory.make_filter``. Modes thesis / projected / full."""
        if settings.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {settings.mode!r}")
        # the strapdown frame of the accelerometer low-pass is only almost inertial with a z
        # gyro: full mode only (defaults.toml acc_lp_tau_s)
        self._configure(settings, settings.acc_lp_tau_s if settings.mode == "full" else 0.0)
        self._step = _STEPS[settings.mode]
        self.reset()

    def _configure(self, s: FilterSettings, acc_lp_tau_s: float) -> None:
        """The parameters every mode shares (the tilt EKF's too)."""
        if not s.beta >= 0.0:
            raise ValueError("beta must be finite and >= 0")
        if not s.max_gap_s > 0.0:
            raise ValueError("max_gap_s must be > 0")
        self.settings = s
        self.mode = s.mode
        self.beta = s.beta
        self.max_gap_s = s.max_gap_s
        self.gravity_rate_gain = s.gravity_rate_gain
        self.gravity_rate_tau_s = s.gravity_rate_tau_s
        # Madgwick 2010 §3.4 gyro bias drift compensation (ζ): b += ζ·(2 q* ⊗ Δq_ε)/Δt.
        # 0 = off, the plain update (the peer-matched one).
        self.bias_gain_zeta = s.bias_gain_zeta
        # fast initial / recovery convergence (x-io Fusion's initialisation gain): for
        # init_s after an (re)initialisation or a boost(), β ramps linearly from beta_init
        # down to beta. init_s = 0: off.
        self.beta_init = s.beta_init
        if not self.beta_init >= 0.0 or not s.init_s >= 0.0:
            raise ValueError("beta_init must be finite and >= 0, init_s >= 0")
        self.init_s = s.init_s
        self._boost_t0 = None
        # accelerometer-magnitude gate (0 = off): the correction gain is scaled by
        # max(0, 1 − dev / acc_norm_tol), dev = | |a| / g − 1 |: a translation's linear
        # acceleration changes |a|, gravity does not. g = gravity_norm (units of acc), or
        # (gravity_norm 0) |a| at initialisation (the filter starts at rest), refined at rest.
        self.acc_norm_tol = s.acc_norm_tol
        if s.gravity_norm < 0.0:
            raise ValueError("gravity_norm must be >= 0 (0 = |a| at initialisation)")
        self._g_fixed = s.gravity_norm > 0.0
        self.gravity_norm = s.gravity_norm if self._g_fixed else None
        # rest detection with gyro-bias learning (rest_gyro_rad_s = 0: off): rest when, for
        # rest_min_s, the low-passed (rest_tau_s) gyro minus the bias stays below
        # rest_gyro_rad_s and |a − low-passed a| below rest_acc_dev·g; at rest the bias
        # follows the gyro with time constant rest_bias_tau_s (the true rate is 0).
        self.rest_gyro_rad_s = s.rest_gyro_rad_s
        self.rest_acc_dev = s.rest_acc_dev
        self.rest_min_s = s.rest_min_s
        self.rest_tau_s = s.rest_tau_s
        self.rest_bias_tau_s = s.rest_bias_tau_s
        if self.acc_norm_tol < 0 or self.rest_gyro_rad_s < 0 or not self.rest_tau_s > 0 \
                or not self.rest_bias_tau_s > 0:
            raise ValueError("acc_norm_tol, rest_gyro_rad_s >= 0; rest_tau_s, rest_bias_tau_s > 0")
        # accelerometer low-pass in an almost-inertial frame (VQF, Laidig & Seel 2023; 0 = off):
        # each sample is rotated into the frame of a gyro-only strapdown integration, low-passed
        # there (first order, acc_lp_tau_s) and rotated back. Gravity is constant in that frame
        # (up to the gyro error over acc_lp_tau_s), linear accelerations average out; the
        # correction uses the low-passed direction instead of the raw sample.
        self.acc_lp_tau_s = float(acc_lp_tau_s)
        if not self.acc_lp_tau_s >= 0.0:
            raise ValueError("acc_lp_tau_s must be finite and >= 0")

    def boost(self) -> None:
        """Restart the fast-convergence gain ramp (from the next update's time)."""
        self._boost_t0 = None if self.init_s <= 0.0 else math.nan

    def beta_at(self, t_s: float) -> float:
        if self._boost_t0 is None:
            return self.beta
        if math.isnan(self._boost_t0):
            self._boost_t0 = t_s
        x = (t_s - self._boost_t0) / self.init_s
        if x >= 1.0:
            self._boost_t0 = None
            return self.beta
        return self.beta_init + (self.beta - self.beta_init) * max(0.0, x)

    def reset(self) -> None:
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.t_s = None
        self.initialised = False
        self.status = "initialising"
        self._boost_t0 = None
        self._a_lp = None          # low-passed unit accel (gravity-rate estimate)
        self._da_lp = (0.0, 0.0, 0.0)
        self.gyro_bias_rad_s = [0.0, 0.0, 0.0]
        self.rest_bias_rad_s = [0.0, 0.0, 0.0]
        self.at_rest = False
        self._rest_s = 0.0
        self._rg_lp = None
        self._ra_lp = None
        self._qi = (1.0, 0.0, 0.0, 0.0)   # strapdown (gyro-only) frame of the inertial low-pass
        self._ai_lp = None                # low-passed accelerometer in that frame
        if not self._g_fixed:
            self.gravity_norm = None

    @property
    def quat(self) -> np.ndarray:
        return np.array(self.q)

    def _update_rest(self, g, acc, dt):
        """Rest detector and gyro-bias learning (physical units, low-passed signals)."""
        ax, ay, az = float(acc[0]), float(acc[1]), float(acc[2])
        if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)) or (ax == ay == az == 0.0):
            self._rest_s = 0.0
            self.at_rest = False
            return
        k = dt / (self.rest_tau_s + dt)
        if self._rg_lp is None:
            self._rg_lp, self._ra_lp = list(g), [ax, ay, az]
        gl, al = self._rg_lp, self._ra_lp
        for i, v in enumerate(g):
            gl[i] += k * (v - gl[i])
        for i, v in enumerate((ax, ay, az)):
            al[i] += k * (v - al[i])
        b = self.rest_bias_rad_s
        dg = math.sqrt(sum((gl[i] - b[i]) ** 2 for i in range(3)))
        da = math.sqrt((ax - al[0]) ** 2 + (ay - al[1]) ** 2 + (az - al[2]) ** 2)
        gn = self.gravity_norm or math.sqrt(ax * ax + ay * ay + az * az)
        if dg <= self.rest_gyro_rad_s and da <= self.rest_acc_dev * gn:
            self._rest_s += dt
        else:
            self._rest_s = 0.0
        self.at_rest = self._rest_s >= self.rest_min_s
        if self.at_rest:
            kb = dt / (self.rest_bias_tau_s + dt)
            self.rest_bias_rad_s = [b[i] + kb * (gl[i] - b[i]) for i in range(3)]
            if not self._g_fixed:
                self.gravity_norm += kb * (math.sqrt(al[0] ** 2 + al[1] ** 2 + al[2] ** 2) - self.gravity_norm)

    def _acc_weight(self, acc) -> float:
        n = math.sqrt(float(acc[0]) ** 2 + float(acc[1]) ** 2 + float(acc[2]) ** 2)
        if not self.gravity_norm:
            return 1.0
        dev = abs(n / self.gravity_norm - 1.0)
        return max(0.0, 1.0 - dev / self.acc_norm_tol)

    def _init_from(self, a, t_s, status, acc=None):
        self.q = quat_from_accel(a)
        if acc is not None and self.gravity_norm is None:
            n = math.sqrt(float(acc[0]) ** 2 + float(acc[1]) ** 2 + float(acc[2]) ** 2)
            self.gravity_norm = n if math.isfinite(n) and n > 0 else None
        self.t_s = t_s
        self.initialised = True
        self.status = status
        self._a_lp = a
        self._da_lp = (0.0, 0.0, 0.0)
        self._qi = (1.0, 0.0, 0.0, 0.0)
        self._ai_lp = None
        self.boost()

    def _gravity_rate_z(self, a, dt, gx, gy):
        """Sensor-z rate that explains the gravity vector's measured motion.

        ġ = g × ω (sensor frame); ω_z moves g along (g_y, −g_x, 0). The low-passed
        accelerometer derivative minus the part the x/y gyro explains, projected on that
        direction, gives ω_z (least squares over the x, y components).
        """
        if a is None or self._a_lp is None:
            return 0.0
        alpha = dt / (self.gravity_rate_tau_s + dt)
        p = self._a_lp
        lp = (p[0] + alpha * (a[0] - p[0]), p[1] + alpha * (a[1] - p[1]), p[2] + alpha * (a[2] - p[2]))
        d = ((lp[0] - p[0]) / dt, (lp[1] - p[1]) / dt, (lp[2] - p[2]) / dt)
        self._a_lp = lp
        gx_s, gy_s, gz_s = lp
        h2 = gx_s * gx_s + gy_s * gy_s
        if h2 < 1e-4:      # sensor z near vertical: ω_z hardly moves g, nothing to learn
            return 0.0
        rx = d[0] + gz_s * gy          # ġ_x − (g × ω_xy)_x
        ry = d[1] - gz_s * gx          # ġ_y − (g × ω_xy)_y
        wz = (gy_s * rx - gx_s * ry) / h2
        return self.gravity_rate_gain * wz

    def _inertial_lowpass(self, g, acc, dt):
        """Unit accelerometer direction low-passed in the strapdown frame, or None."""
        w, x, y, z = self._qi
        dw, dx, dy, dz = _gyro_rate(self._qi, g[0], g[1], g[2])
        self._qi = qi = _normalise4(w + dw * dt, x + dx * dt, y + dy * dt, z + dz * dt)
        ax, ay, az = float(acc[0]), float(acc[1]), float(acc[2])
        if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)) or ax == ay == az == 0.0:
            return None
        ai = _rotate(qi, (ax, ay, az))
        lp = self._ai_lp
        if lp is None:
            self._ai_lp = lp = list(ai)
        else:
            k = dt / (self.acc_lp_tau_s + dt)
            for i in range(3):
                lp[i] += k * (ai[i] - lp[i])
        return _unit_acc(_rotate_inv(qi, lp))

    def _learn_bias(self, q_gyro_only, dt):
        # correction rotation between the gyro-only and the fused step, in the sensor frame
        w0, x0, y0, z0 = q_gyro_only
        w1, x1, y1, z1 = self.q
        # 2·(q_gyro* ⊗ q_fused) vector part / dt = the rate the accelerometer added
        ex = w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1
        ey = w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1
        ez = w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1
        k = 2.0 * self.bias_gain_zeta  # ζ in 1/s: b -= ζ·(correction rate)·Δt
        b = self.gyro_bias_rad_s
        lim = 0.2
        self.gyro_bias_rad_s = [min(lim, max(-lim, b[0] - k * ex)),
                                min(lim, max(-lim, b[1] - k * ey)),
                                min(lim, max(-lim, b[2] - k * ez if self.mode == "full" else 0.0))]

    def _advance(self, g, a, acc, beta, dt):
        """One filter step: gyro ``g`` (bias removed), unit accel ``a`` (or None), raw ``acc``."""
        return self._step(self.q, g, a, beta, dt)

    def update(self, t_s: float, gyro_rad_s, acc) -> np.ndarray:
        t_s = float(t_s)
        g = (float(gyro_rad_s[0]), float(gyro_rad_s[1]), float(gyro_rad_s[2]))
        if not math.isfinite(t_s) or not _finite3(g):
            self.status = "rejected"
            return self.quat
        a = _unit_acc(acc)
        if not self.initialised:
            if a is None:
                self.status = "initialising"
                self.t_s = t_s
                return self.quat
            self._init_from(a, t_s, "initialised", acc)
            return self.quat
        dt = t_s - self.t_s if self.t_s is not None else 0.0
        if dt <= 0.0 or dt > self.max_gap_s:
            if a is not None:
                self._init_from(a, t_s, "reinitialised")
                return self.quat
            # nothing to re-initialise from: hold the estimate, restart the clock
            self.t_s = t_s
            self.status = "no_correction"
            return self.quat
        if self.mode == "projected" and self.gravity_rate_gain > 0.0:
            g = (g[0], g[1], g[2] + self._gravity_rate_z(a, dt, g[0], g[1]))
        if self.rest_gyro_rad_s > 0.0:
            self._update_rest(g, acc, dt)
            b = self.rest_bias_rad_s
            g = (g[0] - b[0], g[1] - b[1], g[2] - b[2])
        if self.acc_lp_tau_s > 0.0:
            a_lp = self._inertial_lowpass(g, acc, dt)
            if a_lp is not None:
                a = a_lp
        beta = self.beta_at(t_s)
        if self.acc_norm_tol > 0.0 and a is not None:
            beta *= self._acc_weight(acc)
        zeta = self.bias_gain_zeta
        if zeta > 0.0:
            b = self.gyro_bias_rad_s
            g = (g[0] - b[0], g[1] - b[1], g[2] - b[2])
            q_gyro_only = self._step(self.q, g, None, 0.0, dt)
        try:
            self.q = self._advance(g, a, acc, beta, dt)
            if zeta > 0.0 and a is not None:
                self._learn_bias(q_gyro_only, dt)
        except FloatingPointError:
            if a is not None:
                self._init_from(a, t_s, "reinitialised")
                return self.quat
            self.q = (1.0, 0.0, 0.0, 0.0)
            self.initialised = False
        self.t_s = t_s
        self.status = "ok" if a is not None else "no_correction"
        return self.quat
