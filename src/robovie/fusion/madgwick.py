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

from robovie.jit import njit, numba
from robovie.kinematics_kernel import normalized4_k
from robovie.fusion.settings import FilterSettings
from robovie.fusion.tilt_ekf import _advance_kernel, _project_into

MODES = ("thesis", "projected", "full")


def _unit_acc(acc):
    """Normalised accelerometer vector, or None if zero-norm / non-finite (skip correction)."""
    ok, ax, ay, az = _unit3_k(float(acc[0]), float(acc[1]), float(acc[2]))
    return (ax, ay, az) if ok else None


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
    return _swing_k(float(up[0]), float(up[1]), float(up[2]))


# The steps' arithmetic is compiled (robovie.jit: numba, declared signature, cached): the kernels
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


# (ok, the unit quaternion); not ok: zero or non-finite norm. The compiled quaternion helpers' one copy.
_normalise4_k = normalized4_k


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
    return _remove_heading_k(*step_full(q, gyro, a, beta, dt))


_STEPS = {"thesis": step_thesis, "projected": step_projected, "full": step_full}



# -- the whole filter update, compiled (issue 18) ---------------------------------------------
# One compiled function runs an update of every mode (the Madgwick steps above, the tilt EKF
# of tilt_ekf.py) with its bookkeeping: Δt, gaps, initialisation, the fast initial gain ramp,
# rest detection with bias learning, the strapdown low-pass, ζ bias learning. It is the only
# source of that logic: OrientationFilter (below) is a view over its state arrays, and
# FusionCore's kernel (robovie.fusion.core_kernel) calls it inside its own loop. The state is
# one float array (the F_* indices), the parameters another (the P_* indices), the tilt EKF's
# covariance a 4x4 array.
F_Q, F_T, F_HAS_T, F_INIT, F_STATUS = 0, 4, 5, 6, 7     # q (4: Madgwick modes), t_s, initialised, status
F_BOOST, F_BOOST_T0 = 8, 9                              # gain ramp: 0 off, 1 from the next update, 2 running
F_HAS_ALP, F_ALP = 10, 11                               # low-passed unit accel (gravity-rate estimate, 3)
F_GB, F_RB = 14, 17                                     # ζ gyro bias (3), rest bias (3)
F_AT_REST, F_REST_S, F_HAS_RLP, F_RG, F_RA = 20, 21, 22, 23, 26   # rest detector: low-passed gyro, accel (3 each)
F_QI, F_HAS_AILP, F_AILP = 29, 33, 34                   # strapdown frame (4), low-passed accel in it (3)
F_GN, F_HAS_GN = 37, 38                                 # gravity_norm (None: F_HAS_GN 0)
F_G, F_WZ, F_ACC_REJ = 39, 42, 43                       # tilt: g (3), ω_z, rejected accelerometer samples
F_SIZE = 44
P_MODE, P_BETA, P_MAX_GAP, P_GRG, P_GRT, P_ZETA, P_BINIT, P_INIT_S = 0, 1, 2, 3, 4, 5, 6, 7
P_ACC_TOL, P_G_FIXED, P_REST_G, P_REST_A, P_REST_MIN, P_REST_TAU, P_REST_BTAU, P_ACC_LP = 8, 9, 10, 11, 12, 13, 14, 15
P_T_ACCN, P_T_WZN, P_T_WZTAU, P_T_DEVG, P_T_WZMAX, P_T_REJ, P_T_VMEAN = 16, 17, 18, 19, 20, 21, 22
P_TWO = 23        # 2.0, read at run time: x ** 2 in Python is libm's pow(x, 2.0), which differs from x * x
                  # in the last bit for ~0.1 % of x; math.pow with a constant 2.0 would be folded into x * x
P_T_ROLL = 24     # tilt: the x (roll) axis' gyro-error density as a share of β's (1: isotropic)
P_SIZE = 25
MODE_CODES = {"thesis": 0, "projected": 1, "full": 2, "tilt": 3}
STATUS_NAMES = ("initialising", "initialised", "reinitialised", "ok", "no_correction", "rejected")
S_INITIALISING, S_INITIALISED, S_REINITIALISED, S_OK, S_NO_CORRECTION, S_REJECTED = range(6)
_THESIS, _PROJECTED, _FULL, _TILT = 0, 1, 2, 3

_A1 = numba.float64[:]
_A2 = numba.float64[:, :]
_M44 = numba.float64[:, :, ::1]     # P[0]: the tilt EKF's covariance, P[1:8] its step's scratch
_V3 = numba.types.UniTuple(_F8, 3)


@njit(numba.types.Tuple((numba.boolean, _F8, _F8, _F8))(_F8, _F8, _F8))
def _unit3_k(x, y, z):
    """(ok, x/n, y/n, z/n); not ok: zero or non-finite norm."""
    n = math.sqrt(x * x + y * y + z * z)
    if not math.isfinite(n) or n == 0.0:
        return False, x, y, z
    return True, x / n, y / n, z / n


@njit(_Q(_F8, _F8, _F8))
def _swing_k(ax, ay, az):
    """The pure swing (no heading) whose gravity direction is the unit vector (ax, ay, az)."""
    w, x, y = 1.0 + az, ay, -ax
    n = math.sqrt(w * w + x * x + y * y)
    if n < 1e-9:
        return (0.0, 1.0, 0.0, 0.0)
    return (w / n, x / n, y / n, 0.0)


@njit(_F8(_F8, _F8))
def _hypot2_k(a, b):
    """CPython's ``math.hypot(a, b)`` (3.11 vector_norm: lossless scaling, Dekker squaring,
    one differential correction) compiled, so a kernel rounds as the Python path does:
    libm's hypot differs in the last bit for ~1 % of arguments."""
    a = abs(a)
    b = abs(b)
    mx = max(a, b)
    if math.isinf(mx):
        return mx
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if mx == 0.0:
        return mx
    _m, max_e = math.frexp(mx)
    scale = math.ldexp(1.0, -max_e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for x in (a, b):
        x *= scale
        t = x * 134217729.0               # Veltkamp split, 2**27 + 1
        hi = t - (t - x)
        lo = x - hi
        p = hi * hi
        q = hi * lo + lo * hi
        z = p + q
        zz = p - z + q + lo * lo
        s = csum + z
        frac2 += (csum - s) + z
        csum = s
        frac1 += zz
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    x = -h
    t = x * 134217729.0
    xh = t - (t - x)
    xl = x - xh
    t = h * 134217729.0
    yh = t - (t - h)
    yl = h - yh
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    zz = p - z + q + xl * yl
    s = csum + z
    frac2 += (csum - s) + z
    csum = s
    frac1 += zz
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@njit(_Q(_F8, _F8, _F8, _F8))
def _remove_heading_unit_k(qw, qx, qy, qz):
    """frames.remove_heading of a unit quaternion, compiled for the projected step. A second
    spelling of that helper: robovie.frames stays free of numba (importing it costs every
    service seconds of start), so tests/unit/test_fusion_kernel.py holds the two equal bit
    for bit."""
    n = _hypot2_k(qw, qz)
    if n < 1e-12:  # 180° swing: any twist; pick none
        if qw >= 0:
            return qw, qx, qy, qz
        return -qw, -qx, -qy, -qz
    # conj(twist) ⊗ q, twist = [w/n, 0, 0, z/n] (quat_multiply's formula with its zeros)
    tw, tz = qw / n, -(qz / n)
    sw = tw * qw - 0.0 * qx - 0.0 * qy - tz * qz
    sx = tw * qx + 0.0 * qw + 0.0 * qz - tz * qy
    sy = tw * qy - 0.0 * qz + 0.0 * qw + tz * qx
    sz = tw * qz + 0.0 * qy - 0.0 * qx + tz * qw
    m = math.sqrt(sw * sw + sx * sx + sy * sy + sz * sz)
    sw, sx, sy, sz = sw / m, sx / m, sy / m, sz / m
    if sw >= 0:
        return sw, sx, sy, sz
    return -sw, -sx, -sy, -sz


@njit(_Q(_F8, _F8, _F8, _F8))
def _remove_heading_k(w, x, y, z):
    """frames.remove_heading (normalises first, as it does)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return _remove_heading_unit_k(w / n, x / n, y / n, z / n)


@njit(_V3(_F8, _F8, _F8, _F8, _F8, _F8, _F8))
def _rotate_k(w, x, y, z, vx, vy, vz):
    """R(q) v (sensor → frame of q)."""
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


@njit(_F8(_F8, _A1))
def _pow2(x, FP):
    return math.pow(x, FP[P_TWO])


@njit(_STEP_SIG.return_type(numba.int64, _F8, _F8, _F8, _F8, _F8, _F8, _F8, numba.boolean, _F8, _F8, _F8,
                            _F8, _F8))
def _step_k(mode, w, x, y, z, gx, gy, gz, has_a, ax, ay, az, beta, dt):
    """The mode's step (the tilt filter's gyro-only step is projected's): (ok, q)."""
    if mode == _THESIS:
        return _step_thesis_k(w, x, y, z, gx, gy, gz, has_a, ax, ay, az, beta, dt)
    ok, w, x, y, z = _step_full_k(w, x, y, z, gx, gy, gz, has_a, ax, ay, az, beta, dt)
    if ok and mode != _FULL:
        w, x, y, z = _remove_heading_k(w, x, y, z)
    return ok, w, x, y, z


@njit(_Q(_A1, _A1))
def filter_quat(F, FP):
    """The estimate (sensor → earth): q, or the tilt filter's swing of its g."""
    if FP[P_MODE] == _TILT:
        return _swing_k(F[F_G], F[F_G + 1], F[F_G + 2])
    return F[F_Q], F[F_Q + 1], F[F_Q + 2], F[F_Q + 3]


@njit(numba.void(_A1, _A1, _F8, _F8, _F8, _F8))
def filter_set_quat(F, FP, w, x, y, z):
    """``filter.q = q``: the tilt filter keeps the gravity direction of q (identity if none)."""
    if FP[P_MODE] == _TILT:
        ok, gx, gy, gz = _unit3_k(2.0 * (x * z - w * y), 2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        if ok:
            F[F_G], F[F_G + 1], F[F_G + 2] = gx, gy, gz
        else:
            F[F_G], F[F_G + 1], F[F_G + 2] = 0.0, 0.0, 1.0
    else:
        F[F_Q], F[F_Q + 1], F[F_Q + 2], F[F_Q + 3] = w, x, y, z


@njit(numba.void(_A1, _A1))
def filter_boost(F, FP):
    """Restart the fast-convergence gain ramp (from the next update's time)."""
    F[F_BOOST] = 0.0 if FP[P_INIT_S] <= 0.0 else 1.0


@njit(_F8(_A1, _A1, _F8))
def filter_beta_at(F, FP, t_s):
    """β at t_s (the ramp after an initialisation or a boost); starts a pending ramp."""
    beta = FP[P_BETA]
    b = beta
    if F[F_BOOST] != 0.0:
        if F[F_BOOST] == 1.0:
            F[F_BOOST] = 2.0
            F[F_BOOST_T0] = t_s
        x = (t_s - F[F_BOOST_T0]) / FP[P_INIT_S]
        if x >= 1.0:
            F[F_BOOST] = 0.0
        else:
            b = FP[P_BINIT] + (beta - FP[P_BINIT]) * max(0.0, x)
    if FP[P_MODE] == _TILT:      # the fast ramp only ever raises β (the standing β may exceed beta_init)
        return max(beta, b)
    return b


@njit(numba.void(_A1, _A1, _M44))
def filter_reset(F, FP, P):
    F[:] = 0.0
    F[F_Q] = 1.0
    F[F_QI] = 1.0
    F[F_G + 2] = 1.0
    if FP[P_G_FIXED] != 0.0:
        F[F_HAS_GN] = 1.0
        F[F_GN] = FP[P_G_FIXED]
    P[:, :, :] = 0.0
    P[0, 0, 0] = P[0, 1, 1] = P[0, 2, 2] = 1e-2
    P[0, 3, 3] = 1.0


@njit(numba.void(_A1, _A1, _M44, _F8, _F8, _F8, _F8, numba.int64, numba.boolean, _F8, _F8, _F8))
def _init_from(F, FP, P, ax, ay, az, t_s, status, with_acc, cx, cy, cz):
    """Attitude from the unit accelerometer a; |acc| is the gravity norm when none is known."""
    ok, ux, uy, uz = _unit3_k(ax, ay, az)          # quat_from_accel normalises again
    w, x, y, z = _swing_k(ux, uy, uz)
    filter_set_quat(F, FP, w, x, y, z)
    if with_acc and F[F_HAS_GN] == 0.0:
        n = math.sqrt(_pow2(cx, FP) + _pow2(cy, FP) + _pow2(cz, FP))
        if math.isfinite(n) and n > 0:
            F[F_GN] = n
            F[F_HAS_GN] = 1.0
    F[F_T] = t_s
    F[F_HAS_T] = 1.0
    F[F_INIT] = 1.0
    F[F_STATUS] = status
    F[F_HAS_ALP] = 1.0
    F[F_ALP], F[F_ALP + 1], F[F_ALP + 2] = ax, ay, az
    F[F_QI], F[F_QI + 1], F[F_QI + 2], F[F_QI + 3] = 1.0, 0.0, 0.0, 0.0
    F[F_HAS_AILP] = 0.0
    filter_boost(F, FP)
    if FP[P_MODE] == _TILT:
        F[F_G], F[F_G + 1], F[F_G + 2] = ax, ay, az
        F[F_WZ] = 0.0
        P0 = np.zeros((4, 4))
        P0[0, 0] = P0[1, 1] = P0[2, 2] = 1e-2
        P0[3, 3] = 1.0
        _project_into(ax, ay, az, P0, P[0])


@njit(_F8(_A1, _A1, numba.boolean, _F8, _F8, _F8, _F8, _F8, _F8))
def _gravity_rate_z(F, FP, has_a, ax, ay, az, dt, gx, gy):
    """Sensor-z rate that explains the gravity vector's measured motion (projected mode).

    ġ = g × ω (sensor frame); ω_z moves g along (g_y, −g_x, 0). The low-passed
    accelerometer derivative minus the part the x/y gyro explains, projected on that
    direction, gives ω_z (least squares over the x, y components)."""
    if not has_a or F[F_HAS_ALP] == 0.0:
        return 0.0
    alpha = dt / (FP[P_GRT] + dt)
    p0, p1, p2 = F[F_ALP], F[F_ALP + 1], F[F_ALP + 2]
    l0, l1, l2 = p0 + alpha * (ax - p0), p1 + alpha * (ay - p1), p2 + alpha * (az - p2)
    d0, d1 = (l0 - p0) / dt, (l1 - p1) / dt
    F[F_ALP], F[F_ALP + 1], F[F_ALP + 2] = l0, l1, l2
    h2 = l0 * l0 + l1 * l1
    if h2 < 1e-4:      # sensor z near vertical: ω_z hardly moves g, nothing to learn
        return 0.0
    rx = d0 + l2 * gy          # ġ_x − (g × ω_xy)_x
    ry = d1 - l2 * gx          # ġ_y − (g × ω_xy)_y
    return FP[P_GRG] * ((l1 * rx - l0 * ry) / h2)


@njit(numba.void(_A1, _A1, _F8, _F8, _F8, _F8, _F8, _F8, _F8))
def _update_rest(F, FP, g0, g1, g2, ax, ay, az, dt):
    """Rest detector and gyro-bias learning (physical units, low-passed signals)."""
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)) or (ax == ay == az == 0.0):
        F[F_REST_S] = 0.0
        F[F_AT_REST] = 0.0
        return
    k = dt / (FP[P_REST_TAU] + dt)
    if F[F_HAS_RLP] == 0.0:
        F[F_HAS_RLP] = 1.0
        F[F_RG], F[F_RG + 1], F[F_RG + 2] = g0, g1, g2
        F[F_RA], F[F_RA + 1], F[F_RA + 2] = ax, ay, az
    F[F_RG] += k * (g0 - F[F_RG])
    F[F_RG + 1] += k * (g1 - F[F_RG + 1])
    F[F_RG + 2] += k * (g2 - F[F_RG + 2])
    F[F_RA] += k * (ax - F[F_RA])
    F[F_RA + 1] += k * (ay - F[F_RA + 1])
    F[F_RA + 2] += k * (az - F[F_RA + 2])
    dg = math.sqrt(((0.0 + _pow2(F[F_RG] - F[F_RB], FP)) + _pow2(F[F_RG + 1] - F[F_RB + 1], FP))
                   + _pow2(F[F_RG + 2] - F[F_RB + 2], FP))
    da = math.sqrt(_pow2(ax - F[F_RA], FP) + _pow2(ay - F[F_RA + 1], FP) + _pow2(az - F[F_RA + 2], FP))
    gn = F[F_GN] if (F[F_HAS_GN] != 0.0 and F[F_GN] != 0.0) else math.sqrt(ax * ax + ay * ay + az * az)
    if dg <= FP[P_REST_G] and da <= FP[P_REST_A] * gn:
        F[F_REST_S] += dt
    else:
        F[F_REST_S] = 0.0
    F[F_AT_REST] = 1.0 if F[F_REST_S] >= FP[P_REST_MIN] else 0.0
    if F[F_AT_REST] != 0.0:
        kb = dt / (FP[P_REST_BTAU] + dt)
        for i in range(3):
            F[F_RB + i] = F[F_RB + i] + kb * (F[F_RG + i] - F[F_RB + i])
        if FP[P_G_FIXED] == 0.0:
            F[F_GN] += kb * (math.sqrt(_pow2(F[F_RA], FP) + _pow2(F[F_RA + 1], FP) + _pow2(F[F_RA + 2], FP))
                             - F[F_GN])


@njit(numba.types.Tuple((numba.int64, _F8, _F8, _F8))(_A1, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8))
def _inertial_lowpass(F, g0, g1, g2, ax, ay, az, dt, tau):
    """Unit accelerometer direction low-passed in the strapdown frame: (0, a), (1: none), (2: collapsed)."""
    w, x, y, z = F[F_QI], F[F_QI + 1], F[F_QI + 2], F[F_QI + 3]
    dw, dx, dy, dz = _gyro_rate_k(w, x, y, z, g0, g1, g2)
    ok, w, x, y, z = _normalise4_k(w + dw * dt, x + dx * dt, y + dy * dt, z + dz * dt)
    if not ok:
        return 2, 0.0, 0.0, 0.0
    F[F_QI], F[F_QI + 1], F[F_QI + 2], F[F_QI + 3] = w, x, y, z
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)) or ax == ay == az == 0.0:
        return 1, 0.0, 0.0, 0.0
    i0, i1, i2 = _rotate_k(w, x, y, z, ax, ay, az)
    if F[F_HAS_AILP] == 0.0:
        F[F_HAS_AILP] = 1.0
        F[F_AILP], F[F_AILP + 1], F[F_AILP + 2] = i0, i1, i2
    else:
        k = dt / (tau + dt)
        F[F_AILP] += k * (i0 - F[F_AILP])
        F[F_AILP + 1] += k * (i1 - F[F_AILP + 1])
        F[F_AILP + 2] += k * (i2 - F[F_AILP + 2])
    r0, r1, r2 = _rotate_k(w, -x, -y, -z, F[F_AILP], F[F_AILP + 1], F[F_AILP + 2])
    ok, u0, u1, u2 = _unit3_k(r0, r1, r2)
    return (0 if ok else 1), u0, u1, u2


@njit(numba.void(_A1, _A1, _F8, _F8, _F8, _F8))
def _learn_bias(F, FP, w0, x0, y0, z0):
    """ζ bias learning from the correction between the gyro-only (q0) and the fused step."""
    w1, x1, y1, z1 = F[F_Q], F[F_Q + 1], F[F_Q + 2], F[F_Q + 3]
    # 2·(q_gyro* ⊗ q_fused) vector part / dt = the rate the accelerometer added
    ex = w0 * x1 - x0 * w1 - y0 * z1 + z0 * y1
    ey = w0 * y1 + x0 * z1 - y0 * w1 - z0 * x1
    ez = w0 * z1 - x0 * y1 + y0 * x1 - z0 * w1
    k = 2.0 * FP[P_ZETA]  # ζ in 1/s: b -= ζ·(correction rate)·Δt
    lim = 0.2
    F[F_GB] = min(lim, max(-lim, F[F_GB] - k * ex))
    F[F_GB + 1] = min(lim, max(-lim, F[F_GB + 1] - k * ey))
    F[F_GB + 2] = min(lim, max(-lim, F[F_GB + 2] - k * ez if FP[P_MODE] == _FULL else 0.0))


@njit(numba.boolean(_A1, _A1, _M44, _F8, _F8, _F8, numba.boolean, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8))
def _advance(F, FP, P, g0, g1, g2, has_a, ax, ay, az, cx, cy, cz, beta, dt):
    """One step of the mode; False: it failed (FloatingPointError in the Python of old)."""
    mode = int(FP[P_MODE])
    if mode != _TILT:
        ok, w, x, y, z = _step_k(mode, F[F_Q], F[F_Q + 1], F[F_Q + 2], F[F_Q + 3], g0, g1, g2, has_a, ax, ay,
                                 az, beta, dt)
        if ok:
            F[F_Q], F[F_Q + 1], F[F_Q + 2], F[F_Q + 3] = w, x, y, z
        return ok
    if not has_a:
        ax = ay = az = cx = cy = cz = 0.0
    gn = F[F_GN] if F[F_HAS_GN] != 0.0 else 0.0
    err, n0, n1, n2, wz, Pn, rejected = _advance_kernel(
        F[F_G], F[F_G + 1], F[F_G + 2], F[F_WZ], P[0], g0, g1, has_a, ax, ay, az, cx, cy, cz, beta,
        FP[P_T_ROLL], dt, FP[P_T_ACCN], FP[P_T_WZN], FP[P_T_WZTAU], FP[P_T_DEVG], FP[P_T_REJ], FP[P_T_VMEAN] != 0.0,
        FP[P_ACC_LP], gn, FP[P_T_WZMAX], P)
    if rejected:
        F[F_ACC_REJ] += 1.0
    if err != 0:
        return False
    F[F_G], F[F_G + 1], F[F_G + 2] = n0, n1, n2
    F[F_WZ] = wz
    P[0, :, :] = Pn
    # the estimate goes through its quaternion and back, as the Python filter's q property did
    w, x, y, z = _swing_k(n0, n1, n2)
    filter_set_quat(F, FP, w, x, y, z)
    return True


@njit(numba.void(_A1, _A1, _M44, _F8, _F8, _F8, _F8, _F8, _F8, _F8))
def filter_update(F, FP, P, t_s, g0, g1, g2, cx, cy, cz):
    """One sample: time t_s, gyro (rad/s, bias removed by the caller if any), accelerometer c
    (any unit; zero or non-finite: no correction). The status is F[F_STATUS] (STATUS_NAMES)."""
    if not (math.isfinite(t_s) and math.isfinite(g0) and math.isfinite(g1) and math.isfinite(g2)):
        F[F_STATUS] = S_REJECTED
        return
    has_a, ax, ay, az = _unit3_k(cx, cy, cz)
    if F[F_INIT] == 0.0:
        if not has_a:
            F[F_STATUS] = S_INITIALISING
            F[F_T] = t_s
            F[F_HAS_T] = 1.0
            return
        _init_from(F, FP, P, ax, ay, az, t_s, S_INITIALISED, True, cx, cy, cz)
        return
    dt = t_s - F[F_T] if F[F_HAS_T] != 0.0 else 0.0
    if dt <= 0.0 or dt > FP[P_MAX_GAP]:
        if has_a:
            _init_from(F, FP, P, ax, ay, az, t_s, S_REINITIALISED, False, cx, cy, cz)
            return
        # nothing to re-initialise from: hold the estimate, restart the clock
        F[F_T] = t_s
        F[F_STATUS] = S_NO_CORRECTION
        return
    mode = int(FP[P_MODE])
    if mode == _PROJECTED and FP[P_GRG] > 0.0:
        g2 = g2 + _gravity_rate_z(F, FP, has_a, ax, ay, az, dt, g0, g1)
    if FP[P_REST_G] > 0.0:
        _update_rest(F, FP, g0, g1, g2, cx, cy, cz, dt)
        g0, g1, g2 = g0 - F[F_RB], g1 - F[F_RB + 1], g2 - F[F_RB + 2]
    ok = True
    if FP[P_ACC_LP] > 0.0:
        # the strapdown frame turns with the tilt filter's estimated z rate as well
        lp_st, l0, l1, l2 = _inertial_lowpass(F, g0, g1, F[F_WZ] if mode == _TILT else g2, cx, cy, cz, dt,
                                              FP[P_ACC_LP])
        if lp_st == 0:
            has_a, ax, ay, az = True, l0, l1, l2
        elif lp_st == 2:
            ok = False
    beta = filter_beta_at(F, FP, t_s)
    if FP[P_ACC_TOL] > 0.0 and has_a:
        # the correction gain falls off with | |a| / g − 1 | (a translation changes |a|)
        n = math.sqrt(_pow2(cx, FP) + _pow2(cy, FP) + _pow2(cz, FP))
        if F[F_HAS_GN] != 0.0 and F[F_GN] != 0.0:
            beta *= max(0.0, 1.0 - abs(n / F[F_GN] - 1.0) / FP[P_ACC_TOL])
    zeta = FP[P_ZETA]
    qg = (0.0, 0.0, 0.0, 0.0)
    if ok and zeta > 0.0:
        g0, g1, g2 = g0 - F[F_GB], g1 - F[F_GB + 1], g2 - F[F_GB + 2]
        okg, w, x, y, z = _step_k(mode, F[F_Q], F[F_Q + 1], F[F_Q + 2], F[F_Q + 3], g0, g1, g2, False, 0.0, 0.0,
                                  0.0, 0.0, dt)
        qg = (w, x, y, z)
        ok = okg
    if ok:
        ok = _advance(F, FP, P, g0, g1, g2, has_a, ax, ay, az, cx, cy, cz, beta, dt)
        if ok and zeta > 0.0 and has_a:
            _learn_bias(F, FP, qg[0], qg[1], qg[2], qg[3])
    if not ok:
        if has_a:
            _init_from(F, FP, P, ax, ay, az, t_s, S_REINITIALISED, False, cx, cy, cz)
            return
        filter_set_quat(F, FP, 1.0, 0.0, 0.0, 0.0)
        F[F_INIT] = 0.0
    F[F_T] = t_s
    F[F_STATUS] = S_OK if has_a else S_NO_CORRECTION


@njit(numba.void(_A1, _A1, _M44, _A1, _A2, _A2, numba.boolean, _A2))
def filter_batch(F, FP, P, t_s, gyr, acc, no_z_gyro, quat_out):
    """filter_update over arrays (robovie orient on physical units): quat_out (n, 4)."""
    for i in range(t_s.shape[0]):
        gz = 0.0 if no_z_gyro else gyr[i, 2]
        filter_update(F, FP, P, t_s[i], gyr[i, 0], gyr[i, 1], gz, acc[i, 0], acc[i, 1], acc[i, 2])
        w, x, y, z = filter_quat(F, FP)
        quat_out[i, 0], quat_out[i, 1], quat_out[i, 2], quat_out[i, 3] = w, x, y, z


class OrientationFilter:
    """Madgwick filter with per-sample Δt, gap re-initialisation and input checks.

    ``update(t_s, gyro_rad_s, acc)`` returns the new quaternion (numpy (4,)). ``status``
    tells what the last update did: ``initialising`` (no valid accelerometer yet),
    ``initialised`` / ``reinitialised`` (attitude taken from the accelerometer),
    ``ok``, ``no_correction`` (accelerometer unusable: gyro only), ``rejected`` (non-finite
    gyro or time: state unchanged).

    A view over the compiled :func:`filter_update`: the state lives in ``self._F`` (the F_*
    indices), the parameters in ``self._FP`` (P_*), the tilt EKF's covariance in ``self._P``;
    FusionCore hands the same arrays to its kernel.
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
        self._built = True

    def _configure(self, s: FilterSettings, acc_lp_tau_s: float) -> None:
        """The parameters every mode shares (the tilt EKF's too)."""
        if not s.beta >= 0.0:
            raise ValueError("beta must be finite and >= 0")
        if not s.max_gap_s > 0.0:
            raise ValueError("max_gap_s must be > 0")
        self.settings = s
        self.mode = s.mode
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
        # accelerometer-magnitude gate (0 = off): the correction gain is scaled by
        # max(0, 1 − dev / acc_norm_tol), dev = | |a| / g − 1 |: a translation's linear
        # acceleration changes |a|, gravity does not. g = gravity_norm (units of acc), or
        # (gravity_norm 0) |a| at initialisation (the filter starts at rest), refined at rest.
        self.acc_norm_tol = s.acc_norm_tol
        if s.gravity_norm < 0.0:
            raise ValueError("gravity_norm must be >= 0 (0 = |a| at initialisation)")
        self._g_fixed = s.gravity_norm > 0.0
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

        self._F, self._FP, self._P = np.zeros(F_SIZE), np.zeros(P_SIZE), np.zeros((8, 4, 4))
        FP = self._FP
        FP[P_MODE] = MODE_CODES[s.mode]
        FP[P_BETA] = s.beta
        FP[P_MAX_GAP] = s.max_gap_s
        FP[P_GRG], FP[P_GRT], FP[P_ZETA] = s.gravity_rate_gain, s.gravity_rate_tau_s, s.bias_gain_zeta
        FP[P_BINIT], FP[P_INIT_S], FP[P_ACC_TOL] = s.beta_init, s.init_s, s.acc_norm_tol
        FP[P_G_FIXED] = s.gravity_norm
        FP[P_REST_G], FP[P_REST_A], FP[P_REST_MIN] = s.rest_gyro_rad_s, s.rest_acc_dev, s.rest_min_s
        FP[P_REST_TAU], FP[P_REST_BTAU], FP[P_ACC_LP] = s.rest_tau_s, s.rest_bias_tau_s, self.acc_lp_tau_s
        FP[P_TWO] = 2.0
        FP[P_T_ROLL] = 1.0

    # the parameters are copied into the kernel's arrays at construction: setting one afterwards
    # would change nothing, so it is refused (β, q and the tilt filter's ω_z are settable state)
    _FIXED = frozenset({"mode", "max_gap_s", "gravity_rate_gain", "gravity_rate_tau_s", "bias_gain_zeta",
                        "beta_init", "init_s", "acc_norm_tol", "rest_gyro_rad_s", "rest_acc_dev", "rest_min_s",
                        "rest_tau_s", "rest_bias_tau_s", "acc_lp_tau_s", "acc_noise", "wz_noise", "wz_tau_s",
                        "acc_dev_gain", "wz_max_rad_s", "acc_reject_dev", "acc_vector_mean", "settings"})

    def __setattr__(self, name, value):
        if name in self._FIXED and getattr(self, "_built", False):
            raise AttributeError(f"{name} is fixed when the filter is built (robovie.fusion.factory.make_filter"
                                 f"(settings.changed({name}=...)) builds one with another value)")
        object.__setattr__(self, name, value)

    # -- the state, read from (and for q, beta, wz written to) the kernel's arrays --
    @property
    def beta(self) -> float:
        return float(self._FP[P_BETA])

    @beta.setter
    def beta(self, value: float) -> None:
        self._FP[P_BETA] = float(value)

    @property
    def roll_beta_ratio(self) -> float:
        """Tilt mode: the roll (torso x) axis' β as a share of :attr:`beta` (1: both axes alike;
        the Madgwick modes ignore it)."""
        return float(self._FP[P_T_ROLL])

    @roll_beta_ratio.setter
    def roll_beta_ratio(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError("roll_beta_ratio must be finite and >= 0")
        self._FP[P_T_ROLL] = value

    @property
    def q(self):
        return filter_quat(self._F, self._FP)

    @q.setter
    def q(self, value):
        w, x, y, z = (float(v) for v in value)
        filter_set_quat(self._F, self._FP, w, x, y, z)

    @property
    def quat(self) -> np.ndarray:
        return np.array(filter_quat(self._F, self._FP))

    @property
    def t_s(self):
        return float(self._F[F_T]) if self._F[F_HAS_T] else None

    @property
    def initialised(self) -> bool:
        return bool(self._F[F_INIT])

    @initialised.setter
    def initialised(self, value: bool) -> None:
        self._F[F_INIT] = 1.0 if value else 0.0

    @property
    def status(self) -> str:
        return STATUS_NAMES[int(self._F[F_STATUS])]

    @property
    def gravity_norm(self):
        return float(self._F[F_GN]) if self._F[F_HAS_GN] else None

    @property
    def gyro_bias_rad_s(self) -> list:
        return self._F[F_GB:F_GB + 3].tolist()

    @property
    def rest_bias_rad_s(self) -> list:
        return self._F[F_RB:F_RB + 3].tolist()

    @property
    def at_rest(self) -> bool:
        return bool(self._F[F_AT_REST])

    @property
    def _boost_t0(self):
        """None: no gain ramp; NaN: one starts at the next update; else its start time."""
        b = self._F[F_BOOST]
        return None if b == 0.0 else (math.nan if b == 1.0 else float(self._F[F_BOOST_T0]))

    def boost(self) -> None:
        """Restart the fast-convergence gain ramp (from the next update's time)."""
        filter_boost(self._F, self._FP)

    def beta_at(self, t_s: float) -> float:
        return filter_beta_at(self._F, self._FP, float(t_s))

    def reset(self) -> None:
        filter_reset(self._F, self._FP, self._P)

    def update(self, t_s: float, gyro_rad_s, acc) -> np.ndarray:
        filter_update(self._F, self._FP, self._P, float(t_s), float(gyro_rad_s[0]), float(gyro_rad_s[1]),
                      float(gyro_rad_s[2]), float(acc[0]), float(acc[1]), float(acc[2]))
        return np.array(filter_quat(self._F, self._FP))

    def update_batch(self, t_s, gyro_rad_s, acc, no_z_gyro: bool = False) -> np.ndarray:
        """:meth:`update` over arrays (t (n,), gyro (n, 3), acc (n, 3)) in one compiled loop:
        the quaternions (n, 4), sample for sample what ``update`` gives."""
        t = np.ascontiguousarray(t_s, dtype=float)
        g = np.ascontiguousarray(gyro_rad_s, dtype=float).reshape(-1, 3)
        a = np.ascontiguousarray(acc, dtype=float).reshape(-1, 3)
        if not (len(t) == len(g) == len(a)):
            raise ValueError(f"t, gyro and acc need one row per sample ({len(t)}, {len(g)}, {len(a)})")
        out = np.empty((len(t), 4))
        filter_batch(self._F, self._FP, self._P, t, g, a, bool(no_z_gyro), out)
        return out
