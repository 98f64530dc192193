"""The slope measurement's forward kinematics and quaternion math, compiled (issue 18 step 4).

These are the compiled twins of :func:`robovie.kinematics._leg_chain` (the leg chain from the
torso down) and of :mod:`robovie.frames`' ``_normalized4``, ``quat_multiply``,
``roll_pitch_from_quat`` (its arithmetic on a unit quaternion) and ``matrix_to_quat``, for the
kernels that run them per sample (robovie.slope.measure.measure_k inside the slope estimator's
kernel). Same operations in the same order (numba without fastmath keeps IEEE order, no FMA
contraction), so the results are the same bits: tests/unit/test_slope_kernel.py checks each
against its Python twin.

Why a twin and not the one source: ``robovie.frames`` and ``robovie.kinematics`` are imported
by the bus contract (robovie.bus → robot_model → kinematics → frames), i.e. by every process
and tool; compiled there, each would load numba and its cache at import (+0.9 s per process,
measured). Kept here, only what runs the slope kernel (the slope estimator, the in-process
pipeline) loads it, at its start.
"""
from __future__ import annotations

import math

from robovie.jit import njit, numba

_F8 = numba.float64
_Q = numba.types.UniTuple(_F8, 4)


@njit(numba.types.Tuple((numba.boolean, _F8, _F8, _F8, _F8))(_F8, _F8, _F8, _F8))
def normalized4_k(w, x, y, z):
    """(ok, q / |q|); ok false for a zero or non-finite norm."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n == 0.0:
        return False, w, x, y, z
    return True, w / n, x / n, y / n, z / n


@njit(_Q(_F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8))
def quat_multiply_k(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a ⊗ b."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@njit(numba.types.UniTuple(_F8, 2)(_F8, _F8, _F8, _F8))
def roll_pitch_k(w, x, y, z):
    """(roll_rad, pitch_rad) of a *unit* sensor → earth quaternion (ZYX, yaw discarded)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sinp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return roll, math.asin(sinp)


@njit(numba.types.Tuple((numba.boolean, _F8, _F8, _F8, _F8))(_F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8))
def matrix_to_quat_k(r00, r01, r02, r10, r11, r12, r20, r21, r22):
    """(ok, q) of a rotation matrix (Shepperd's method), normalised, with w ≥ 0."""
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        w, x, y, z = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        w, x, y, z = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2
        w, x, y, z = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    ok, w, x, y, z = normalized4_k(w, x, y, z)
    if ok and not w >= 0:
        w, x, y, z = -w, -x, -y, -z
    return ok, w, x, y, z




@njit(numba.void(numba.float64[:, ::1], numba.int64, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8,
                 _F8, _F8, _F8))
def _chain_row(CH, i, r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2):
    CH[i, 0], CH[i, 1], CH[i, 2] = r00, r01, r02
    CH[i, 3], CH[i, 4], CH[i, 5] = r10, r11, r12
    CH[i, 6], CH[i, 7], CH[i, 8] = r20, r21, r22
    CH[i, 9], CH[i, 10], CH[i, 11] = p0, p1, p2


@njit(numba.void(numba.float64[::1], _F8, _F8, _F8, _F8, _F8, numba.float64[:, ::1]))
def leg_chain_k(G, hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll, CH):
    """The leg's chain from the torso down (issue 18: compiled, the one source of the FK):
    ``G`` = [hip-roll joint x, y, z (m, torso frame), hip roll → pitch, thigh, shank, ankle →
    sole (m)]; the five *geometric* angles (rad); ``CH`` (5 × 12) receives per point (the
    hip-roll joint, the hip-pitch joint, the knee, the ankle, the sole point G) the rotation
    of the link below it (row-major 3×3) and the point (m). The sums are in the order of the
    plain-float chain it replaced (R @ rot_y(a) column by column), so it rounds alike."""
    c, s = math.cos(hip_roll), math.sin(hip_roll)
    r00, r01, r02 = 1.0, 0.0, 0.0
    r10, r11, r12 = 0.0, c, -s
    r20, r21, r22 = 0.0, s, c
    p0, p1, p2 = G[0], G[1], G[2]
    _chain_row(CH, 0, r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2)
    h = -G[3]                                 # R @ (link · down) = −link · R[:, 2]
    p0, p1, p2 = p0 + r02 * h, p1 + r12 * h, p2 + r22 * h
    for k in range(3):
        a = hip_pitch if k == 0 else (knee if k == 1 else ankle_pitch)
        c, s = math.cos(a), math.sin(a)       # R @ rot_y(a)
        r00, r02 = r00 * c - r02 * s, r00 * s + r02 * c
        r10, r12 = r10 * c - r12 * s, r10 * s + r12 * c
        r20, r22 = r20 * c - r22 * s, r20 * s + r22 * c
        _chain_row(CH, k + 1, r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2)
        d = -G[4 + k]
        p0, p1, p2 = p0 + r02 * d, p1 + r12 * d, p2 + r22 * d
    c, s = math.cos(ankle_roll), math.sin(ankle_roll)   # R @ rot_x(a)
    r01, r02 = r01 * c + r02 * s, -r01 * s + r02 * c
    r11, r12 = r11 * c + r12 * s, -r11 * s + r12 * c
    r21, r22 = r21 * c + r22 * s, -r21 * s + r22 * c
    _chain_row(CH, 4, r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2)
