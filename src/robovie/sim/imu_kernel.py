"""The VS-IX001 model's conversion, compiled (issue 18 step 5): :meth:`Vsix001Model.convert
<robovie.sim.imu_model.Vsix001Model.convert>` calls :func:`convert_k` once per conversion.

The model's random draws stay in numpy (the same Generator calls in the same order, so a
seed gives the same stream); the arithmetic on them is here, in the order of the Python it
replaced (numba without fastmath: IEEE operations as written, no FMA contraction), so the
counts are the same bits (tests/unit/test_sim_imu_kernel.py against that Python, kept there
as the reference). Kept apart from imu_model.py, which the CLI imports, so numba loads only
where a model is built (the simulated board's start).
"""
from __future__ import annotations

import math

import numpy as np

from robovie.frames import GRAVITY_M_S2
from robovie.jit import njit, numba

_A1 = numba.float64[::1]
_RAD_TO_DEG = 180.0 / math.pi     # math.degrees' own factor (CPython: x * (180.0 / pi))

# the layout of the parameter vector (params_vector)
M, ZERO, ONE_G, ACC_NOISE, G_OFF, G_SENS, UP, G_SCALE, G_NOISE = 0, 9, 12, 15, 18, 20, 26, 29, 31
LO, HI, ZP, FP, FS, N_PARAMS = 33, 34, 35, 36, 37, 38


def params_vector(M_, zero, one_g, acc_noise, g_off, g_sens, up, g_scale, g_noise, lo, hi, zp, fp, fs) -> np.ndarray:
    """The model's true parameters as the one float64 vector :func:`convert_k` reads."""
    p = np.empty(N_PARAMS)
    p[M:M + 9] = np.asarray(M_, dtype=float).reshape(9)
    for at, v, n in ((ZERO, zero, 3), (ONE_G, one_g, 3), (ACC_NOISE, acc_noise, 3), (G_OFF, g_off, 2),
                     (G_SENS, g_sens, 6), (UP, up, 3), (G_SCALE, g_scale, 2), (G_NOISE, g_noise, 2)):
        p[at:at + n] = np.asarray(v, dtype=float).reshape(n)
    p[LO], p[HI], p[ZP], p[FP], p[FS] = lo, hi, zp, fp, fs
    return p


@njit(numba.boolean(_A1, _A1))
def finite6_k(f, a):
    """Both 3-vectors finite."""
    for i in range(3):
        if not (math.isfinite(f[i]) and math.isfinite(a[i])):
            return False
    return True


@njit(numba.boolean(_A1, _A1, _A1, _A1, _A1, _A1, numba.boolean, _A1, _A1, numba.int64[::1]))
def convert_k(f, a, n3, n2, u, neg, dropouts, P, vals, out):
    """One conversion into ``out`` (acc_x, acc_y, acc_z, gyro_x, gyro_y counts): the mounting
    and misalignment, g units, the accelerometer's zero, scale and noise ``n3``, the gyro's
    offset, its shift with the specific force, α in deg/s² over its scale and noise ``n2``;
    rounded half to even, clipped to the ADC range; with ``dropouts`` the per-value dropouts
    from the uniform draws ``u`` (which) and ``neg`` (sign of a full-scale read). ``vals``
    gets the unrounded values; False (``out`` untouched) when one is not finite (the caller
    lets Python's round give its error)."""
    f0, f1, f2 = f[0], f[1], f[2]
    a0, a1, a2 = a[0], a[1], a[2]
    # the specific force in g, IMU axes (rows of the mounting matrix M)
    fg0 = (P[M] * f0 + P[M + 1] * f1 + P[M + 2] * f2) / GRAVITY_M_S2
    fg1 = (P[M + 3] * f0 + P[M + 4] * f1 + P[M + 5] * f2) / GRAVITY_M_S2
    fg2 = (P[M + 6] * f0 + P[M + 7] * f1 + P[M + 8] * f2) / GRAVITY_M_S2
    vals[0] = P[ZERO] + P[ONE_G] * fg0 + P[ACC_NOISE] * n3[0]
    vals[1] = P[ZERO + 1] + P[ONE_G + 1] * fg1 + P[ACC_NOISE + 1] * n3[1]
    vals[2] = P[ZERO + 2] + P[ONE_G + 2] * fg2 + P[ACC_NOISE + 2] * n3[2]
    d0, d1, d2 = fg0 - P[UP], fg1 - P[UP + 1], fg2 - P[UP + 2]
    for i in range(2):                                 # no Z gyro (§2.1)
        r, s = M + 3 * i, G_SENS + 3 * i
        alpha_deg_s2 = (P[r] * a0 + P[r + 1] * a1 + P[r + 2] * a2) * _RAD_TO_DEG
        shift = P[s] * d0 + P[s + 1] * d1 + P[s + 2] * d2
        vals[3 + i] = P[G_OFF + i] + shift + alpha_deg_s2 / P[G_SCALE + i] + P[G_NOISE + i] * n2[i]
    for i in range(5):
        if not math.isfinite(vals[i]):
            return False
    lo, hi = P[LO], P[HI]
    for i in range(5):
        v = np.rint(vals[i])                          # Python's round: half to even
        v = v if v > lo else lo                       # max(v, lo), then min(·, hi)
        v = v if v < hi else hi
        out[i] = int(v)
    if dropouts:
        zp, fp, fs = P[ZP], P[FP], int(P[FS])
        for i in range(5):
            if u[i] < zp:
                out[i] = 0
            elif u[i] < zp + fp:
                out[i] = -fs if neg[i] < 0.5 else fs
    return True
