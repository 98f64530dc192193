"""The tilt EKF's arithmetic (mode ``tilt``; the model is described in robovie.fusion.tilt).

Compiled (robovie.jit: numba, declared signature, cached); these functions are its only source.
They live apart from tilt.py so that the filter kernel (robovie.fusion.madgwick, which
runs every mode as one compiled update) and the TiltFilter class (tilt.py, built on
OrientationFilter) both import them without a cycle.
"""
from __future__ import annotations

import math

import numpy as np

from robovie.jit import njit, numba

_SQRT_3_4 = math.sqrt(0.75)

# The EKF's arithmetic is compiled (robovie.jit: numba, declared signature, cached); these functions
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


@njit(numba.void(_F8, _F8, _F8, _M, _M))
def _project_into(g0, g1, g2, P, out):
    """Remove the (meaningless) rotation about g from the δ block of P (T P T, T = I − g gᵀ),
    into ``out`` (another array than P)."""
    g = (g0, g1, g2)
    v = (P[0, 0] * g0 + P[0, 1] * g1 + P[0, 2] * g2,       # P_δδ g
         P[1, 0] * g0 + P[1, 1] * g1 + P[1, 2] * g2,
         P[2, 0] * g0 + P[2, 1] * g1 + P[2, 2] * g2)
    c = v[0] * g0 + v[1] * g1 + v[2] * g2
    gpw = g0 * P[0, 3] + g1 * P[1, 3] + g2 * P[2, 3]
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


@njit(_M(_F8, _F8, _F8, _M))
def _project(g0, g1, g2, P):
    """:func:`_project_into` a new array."""
    out = np.zeros((4, 4))
    _project_into(g0, g1, g2, P, out)
    return out


# what _advance_kernel's first result means (0: a good step)
_ERRORS = {1: "gravity estimate collapsed", 2: "tilt EKF innovation covariance", 3: "tilt EKF diverged"}


@njit(numba.types.Tuple((numba.int64, _F8, _F8, _F8, _F8, _M, numba.boolean))(
    _F8, _F8, _F8, _F8, _M, _F8, _F8, numba.boolean, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8,
    _F8, _F8, _F8, _F8, _F8, numba.boolean, _F8, _F8, _F8, numba.float64[:, :, ::1]))
def _advance_kernel(g0x, g0y, g0z, wz, P, gx, gy, has_a, ax, ay, az, cx, cy, cz, beta, roll_ratio, dt,
                    acc_noise, wz_noise, wz_tau_s, acc_dev_gain, acc_reject_dev, acc_vector_mean,
                    acc_lp_tau_s, gravity_norm, wz_max_rad_s, W):
    """One EKF step (TiltFilter._advance): (error, g, ω_z, P, accelerometer rejected).

    ``roll_ratio``: the x (roll) gyro error as a share of y's (β's), 1 isotropic.
    ``has_a``: (ax, ay, az) is the unit accelerometer direction to correct with and
    (cx, cy, cz) the raw sample; ``gravity_norm`` 0: not known yet. error ≠ 0 (_ERRORS):
    the step failed, the rest is to be ignored. ``W`` (7+, 4, 4): the step's scratch matrices
    (W[1:8]; allocating them each step cost more than the arithmetic); the returned P is one
    of them (or P itself), to be copied by the caller."""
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
    A = W[1]
    for i in range(3):
        Ph = Phi[i]
        for j in range(4):
            A[i, j] = Ph[0] * P[0, j] + Ph[1] * P[1, j] + Ph[2] * P[2, j]
    for j in range(4):
        A[2, j] = A[2, j] - dt * P[3, j]
        A[3, j] = lam * P[3, j]
    Pn = W[2]
    for i in range(4):
        for j in range(3):
            Ph = Phi[j]
            Pn[i, j] = A[i, 0] * Ph[0] + A[i, 1] * Ph[1] + A[i, 2] * Ph[2]
        Pn[i, 2] -= dt * A[i, 3]
        Pn[i, 3] = lam * A[i, 3]
    sg = max(beta, 0.0) / _SQRT_3_4
    sg2 = sg * sg * dt      # x/y gyro error (Madgwick's β)
    # a smaller x share trusts the gyro more in roll, where a walk's lateral sway is the
    # accelerometer's largest error, and keeps pitch following a tilting plane (issue 19)
    Pn[0, 0] += sg2 * (roll_ratio * roll_ratio)     # × 1.0 is exact: ratio 1 is the isotropic filter
    Pn[1, 1] += sg2
    Pn[3, 3] += wz_noise * wz_noise * dt
    wz *= lam
    P = W[3]
    _project_into(g[0], g[1], g[2], Pn, P)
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
        M = W[4]
        M[0, 0], M[0, 1], M[1, 0], M[1, 1], M[2, 0], M[2, 1] = pab, -paa, pbb, -pab, pbw, -paw
        K = W[5]
        for i in range(3):
            m0, m1 = M[i, 0], M[i, 1]
            K[i, 0] = m0 * i00 + m1 * i01
            K[i, 1] = m0 * i01 + m1 * i11
        da = K[0, 0] * y1 + K[0, 1] * y2
        db = K[1, 0] * y1 + K[1, 1] * y2
        dw = K[2, 0] * y1 + K[2, 1] * y2
        # P3 ← P3 − K Mᵀ
        P3 = W[6]
        P3[0, 0], P3[0, 1], P3[0, 2] = paa, pab, paw
        P3[1, 0], P3[1, 1], P3[1, 2] = pab, pbb, pbw
        P3[2, 0], P3[2, 1], P3[2, 2] = paw, pbw, pww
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
        Pc = W[7]
        _project_into(g[0], g[1], g[2], P, Pc)
        P = Pc
    total = 0.0
    for i in range(4):
        row = 0.0
        for j in range(4):
            row += P[i, j]
        total += row
    if not math.isfinite(wz + total):      # any inf/nan in P or ω_z
        return 3, g[0], g[1], g[2], wz, P, rejected
    return 0, g[0], g[1], g[2], max(-wz_max_rad_s, min(wz_max_rad_s, wz)), P, rejected
