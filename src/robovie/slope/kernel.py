"""SlopeEstimator's whole per-sample update as one compiled kernel (issue 18), and its batch loop.

:func:`update_k` is SlopeEstimator.update without the objects: the input checks (time,
orientation, age, order), the auto mode (a changing pose index = walking) with its noise
switch, the commanded joints (the walk's periodic spline at the pose's time, or the
standing pose, plus the offsets in force), the §7.1.4 measurement with its forward
kinematics (robovie.slope.measure.measure_k), the bad-input counts, the rest
initialisation's collection, the §8.3 Kalman filters (robovie.slope.kalman) and the gait
cycle's mean (:func:`cycle_add`), and the readiness. It is split where a stand-in
measurement (``measure=``, Python) goes in between: :func:`pre_k` (checks, mode, joints)
and :func:`post_k` (counts, initialisation, filter, readiness). The one step left to
Python is the decision on a full initialisation batch (numpy's percentile, mean and
variance, robovie.slope.kalman.RestInitializer.decide, once per 200 samples): the kernels
return ``NEED_INIT`` and :func:`finish_k` completes the sample after it.

State: ``S`` (the filter at E_KF, then the estimator's own at E_*, the cycle mean's at E_CY),
``IB`` (the initialisation's samples), ``RING`` (the cycle mean's window: t, roll, pitch);
parameters ``EP`` (P_*), the measurement's ``MP``, the walk's spline (``STARTS``, ``COEF``),
the standing pose (``STAND``, ``SMASK``) and the legs' columns ``LEGC``; ``OUT`` the result.
"""
from __future__ import annotations

import math

import numpy as np

from robovie.fsum_kernel import ring_fsum
from robovie.jit import njit, numba
from robovie.slope.kalman import KF_INIT, KF_P, KF_Q, KF_R, KF_SIZE, KF_X, kf_predict, kf_update
from robovie.slope.measure import measure_k

BAD_REASONS = ("bad_time", "stale", "out_of_order", "nan_orientation", "missing_offsets",
               "nan_joints", "bad_pose", "kinematics")
# rejection codes: 0 = used, else 1 + the index in BAD_REASONS
R_BAD_TIME, R_STALE, R_OUT_OF_ORDER, R_NAN_ORIENTATION, R_MISSING_OFFSETS, R_NAN_JOINTS, R_BAD_POSE, \
    R_KINEMATICS = range(1, 9)
DONE, NEED_INIT, NEED_GROW = 0, 1, 2

# the cycle mean's state: period, head (oldest row), count, the two running sums, adds
CY_PERIOD, CY_HEAD, CY_N, CY_SUM, CY_ADDS = 0, 1, 2, 3, 5
CY_SIZE = 6

# S: the filter, then the estimator's own, then the cycle mean's
E_KF = 0
E_MODE = E_KF + KF_SIZE                # 0 standing, 1 walking
E_HAS_PIDX, E_PIDX, E_HAS_PCH, E_PCH_T = E_MODE + 1, E_MODE + 2, E_MODE + 3, E_MODE + 4
E_LAST_T = E_MODE + 5                  # newest used sample's time (-inf: none)
E_HAS_GOOD, E_GOOD_T = E_MODE + 6, E_MODE + 7
E_INIT_N = E_MODE + 8                  # samples collected towards the initialisation
E_BAD = E_MODE + 9                     # counts per BAD_REASONS (8)
E_CY = E_BAD + 8
S_SIZE = E_CY + CY_SIZE

# EP: parameters
(P_MODE_CFG, P_MAX_AGE, P_READY_TIMEOUT, P_HOLD, P_Q_STANDING, P_R_STANDING, P_Q_WALKING, P_R_WALKING,
 P_HAS_CYCLE, P_INIT_SAMPLES, P_NPOSE, P_PERIOD, P_HAS_WALK, P_HAS_STAND, P_NW, P_FIRST_POSE) = range(16)
EP_SIZE = 16
MODE_CFG = ("auto", "standing", "walking")

# OUT: this sample's result
O_REJ, O_READY, O_HAS_Z, O_Z, O_LEG_MISSING = 0, 1, 2, 3, 5
OUT_SIZE = 6

# the batch's per-sample rows
(B_ROLL, B_PITCH, B_VAR_ROLL, B_VAR_PITCH, B_MODE, B_READY, B_T, B_MEAS_ROLL, B_MEAS_PITCH, B_REJ,
 B_INIT_COUNT) = range(11)
B_SIZE = 11

_F8 = numba.float64
_I8 = numba.int64
_B = numba.boolean
_A1 = numba.float64[::1]
_A2 = numba.float64[:, ::1]
_A3 = numba.float64[:, :, ::1]
_IA2 = numba.int64[:, ::1]


@njit(numba.types.UniTuple(_F8, 2)(_A1, numba.int64, _A2, _F8, _F8, _F8))
def cycle_add(C, o, RING, t_s, z0, z1):
    """CycleMean.add: the new (t, z) in, everything older than one period out, the window's
    mean back; the running sums exact again (math.fsum) every 1024 adds: no drift on a long
    walk. ``RING`` must have room for one more row (the caller grows it)."""
    size = RING.shape[0]
    head, n = int(C[o + CY_HEAD]), int(C[o + CY_N])
    j = (head + n) % size
    RING[j, 0], RING[j, 1], RING[j, 2] = t_s, z0, z1
    n += 1
    C[o + CY_SUM] += z0
    C[o + CY_SUM + 1] += z1
    while RING[head, 0] <= t_s - C[o + CY_PERIOD]:
        C[o + CY_SUM] -= RING[head, 1]
        C[o + CY_SUM + 1] -= RING[head, 2]
        head = (head + 1) % size
        n -= 1
    C[o + CY_HEAD], C[o + CY_N] = head, n
    C[o + CY_ADDS] += 1.0
    if C[o + CY_ADDS] % 1024.0 == 0.0:
        newest = (head + n - 1) % size
        C[o + CY_SUM] = ring_fsum(RING, newest, n, 1, size, False)
        C[o + CY_SUM + 1] = ring_fsum(RING, newest, n, 2, size, False)
    return C[o + CY_SUM] / n, C[o + CY_SUM + 1] / n


@njit(numba.void(_A1, _A1, _F8, _B, _F8))
def _update_mode(S, EP, t_s, has_pose, pidx):
    first = EP[P_FIRST_POSE] != 0.0
    if has_pose:
        if (S[E_HAS_PIDX] != 0.0 and pidx != S[E_PIDX]) or (first and S[E_HAS_PIDX] == 0.0):
            S[E_HAS_PCH], S[E_PCH_T] = 1.0, t_s   # a changing pose index = walking
        S[E_HAS_PIDX], S[E_PIDX] = 1.0, pidx
    elif first:
        S[E_HAS_PIDX] = 0.0        # no walk pose (status 0, not started): the next one seen starts a walk
    cfg = EP[P_MODE_CFG]
    if cfg == 1.0:
        mode = 0.0
    elif cfg == 2.0:
        mode = 1.0
    else:
        ch = S[E_PCH_T]
        mode = 1.0 if S[E_HAS_PCH] != 0.0 and 0 <= t_s - ch <= EP[P_HOLD] else 0.0
    if mode != S[E_MODE]:
        S[E_MODE] = mode
        if mode == 1.0:
            S[E_KF + KF_Q], S[E_KF + KF_R] = EP[P_Q_WALKING], EP[P_R_WALKING]
        else:
            S[E_KF + KF_Q], S[E_KF + KF_R] = EP[P_Q_STANDING], EP[P_R_STANDING]


@njit(_I8(_A1, _A1, _A3, _A1, _A1, _IA2, _A1, _A1, _A1, _A1, _B, _F8, _F8))
def _command(EP, STARTS, COEF, STAND, SMASK, LEGC, J, LEG, OFF, OUT, has_pose, pidx, psince):
    """The commanded joints (deg) into J (the walk's at the pose's time, or the standing
    pose, plus OFF) and the legs' into LEG: a rejection code, or 0."""
    use_walk = has_pose and EP[P_HAS_WALK] != 0.0
    nu = J.shape[0]
    if use_walk:
        npose = int(EP[P_NPOSE])
        if not (0 <= pidx < npose):
            return R_BAD_POSE
        tw = STARTS[int(pidx)] + psince        # Walk.time_of
        if math.isinf(tw):
            return R_BAD_POSE                   # math.fmod(±inf) raises: not a pose
        period = EP[P_PERIOD]                   # PeriodicCubicSpline.segment
        tm = np.fmod(tw, period)                # exact, as math.fmod
        if tm < 0.0:
            tm += period
        if tm >= period:
            tm = 0.0
        lo, hi = 0, npose                       # bisect.bisect_right
        while lo < hi:
            mid = (lo + hi) // 2
            if tm < STARTS[mid]:
                hi = mid
            else:
                lo = mid + 1
        i = lo - 1
        u = tm - STARTS[i]
        nw = int(EP[P_NW])
        for c in range(nw):
            a, b, cc, d = COEF[i, 0, c], COEF[i, 1, c], COEF[i, 2, c], COEF[i, 3, c]
            J[c] = (((a * u + b) * u + cc) * u + d) + OFF[c]
        for c in range(nw):
            if not math.isfinite(J[c]):
                return R_NAN_JOINTS
        row = 0
    else:
        if EP[P_HAS_STAND] == 0.0:
            return R_BAD_POSE
        for c in range(nu):
            J[c] = STAND[c] + OFF[c]
        for c in range(nu):
            if SMASK[c] != 0.0 and not math.isfinite(J[c]):
                return R_NAN_JOINTS
        row = 1
    missing = False
    for k in range(10):
        c = LEGC[row, k]
        if c < 0:
            missing = True
            LEG[k] = 0.0
        else:
            LEG[k] = J[c]
    OUT[O_LEG_MISSING] = 1.0 if missing else 0.0
    return 0


@njit(_I8(_A1, _A1, _A1, _A3, _A1, _A1, _IA2, _A1, _A1, _A1, _A1, _F8, _F8, _B, _F8, _F8, _F8, _F8, _B,
          _F8, _F8, _I8, _I8))
def pre_k(S, EP, STARTS, COEF, STAND, SMASK, LEGC, J, LEG, OFF, OUT, t_s, now_s, q_ok, q0, q1, q2, q3,
          has_pose, pidx, psince, pre_rej, src):
    """The checks, the mode and the joints: a rejection code, or 0. ``src`` 0: the joints were
    given (LEG filled by the caller, ``pre_rej`` its verdict); 1: the command (walk or standing
    pose) plus OFF (``pre_rej``: the offsets' verdict)."""
    OUT[O_REJ] = 0.0
    OUT[O_HAS_Z] = 0.0
    OUT[O_Z] = OUT[O_Z + 1] = math.nan
    OUT[O_LEG_MISSING] = 0.0
    if not (math.isfinite(t_s) and math.isfinite(now_s)):
        return R_BAD_TIME
    if (not q_ok or not (math.isfinite(q0) and math.isfinite(q1) and math.isfinite(q2) and math.isfinite(q3))
            or not max(max(abs(q0), abs(q1)), max(abs(q2), abs(q3))) > 0):
        return R_NAN_ORIENTATION
    max_age = EP[P_MAX_AGE]
    if now_s - t_s > max_age or t_s - now_s > max_age:
        return R_STALE
    if t_s < S[E_LAST_T]:
        return R_OUT_OF_ORDER
    _update_mode(S, EP, t_s, has_pose, pidx)
    if pre_rej != 0:
        return pre_rej
    if src == 1:
        return _command(EP, STARTS, COEF, STAND, SMASK, LEGC, J, LEG, OFF, OUT, has_pose, pidx, psince)
    return 0


@njit(numba.void(_A1, _A1, _A1, _F8, _I8))
def finish_k(S, EP, OUT, now_s, rej):
    """The readiness (initialised, and a usable sample within ready_timeout_s)."""
    OUT[O_REJ] = rej
    ready = (S[E_KF + KF_INIT] != 0.0 and S[E_HAS_GOOD] != 0.0 and math.isfinite(now_s)
             and now_s - S[E_GOOD_T] <= EP[P_READY_TIMEOUT])
    OUT[O_READY] = 1.0 if ready else 0.0


@njit(_I8(_A1, _A1, _A2, _A2, _A1, _F8, _F8, _I8, _F8, _F8))
def post_k(S, EP, IB, RING, OUT, t_s, now_s, rej, z0, z1):
    """The sample's verdict counted, then the initialisation, or the filter (§8.3) with the
    cycle mean (walking_cycle): DONE, or NEED_INIT when the batch of rest samples is full."""
    has_z = rej == 0
    if rej != 0:
        S[E_BAD + rej - 1] += 1.0
    else:
        S[E_LAST_T] = t_s
        S[E_HAS_GOOD], S[E_GOOD_T] = 1.0, t_s
        OUT[O_HAS_Z], OUT[O_Z], OUT[O_Z + 1] = 1.0, z0, z1
    if S[E_KF + KF_INIT] == 0.0:
        if has_z:
            n = int(S[E_INIT_N])
            IB[n, 0], IB[n, 1] = z0, z1
            S[E_INIT_N] = n + 1
            if n + 1 >= int(EP[P_INIT_SAMPLES]):
                OUT[O_REJ] = rej
                return NEED_INIT
    elif has_z:
        kf_predict(S, E_KF)
        if EP[P_HAS_CYCLE] != 0.0:
            # the window runs in both modes (a standing sample measures the same plane);
            # walking, the filter takes its mean (walking_cycle)
            c0, c1 = cycle_add(S, E_CY, RING, t_s, z0, z1)
            if S[E_MODE] == 1.0:
                z0, z1 = c0, c1
                OUT[O_Z], OUT[O_Z + 1] = z0, z1
        kf_update(S, E_KF, z0, z1)
    else:
        kf_predict(S, E_KF)      # no usable sample: keep the value, let the variance grow
    finish_k(S, EP, OUT, now_s, rej)
    return DONE


@njit(_I8(_A1, _A1, _A1, _A1, _A3, _A1, _A1, _IA2, _A2, _A2, _A2, _A1, _A1, _A1, _A1, _F8, _F8, _B, _F8,
          _F8, _F8, _F8, _B, _F8, _F8, _I8, _I8))
def update_k(S, EP, MP, STARTS, COEF, STAND, SMASK, LEGC, IB, RING, CH, J, LEG, OFF, OUT, t_s, now_s, q_ok,
             q0, q1, q2, q3, has_pose, pidx, psince, pre_rej, src):
    """One SlopeEstimator.update with the FK measurement: DONE or NEED_INIT (see the module)."""
    rej = pre_k(S, EP, STARTS, COEF, STAND, SMASK, LEGC, J, LEG, OFF, OUT, t_s, now_s, q_ok, q0, q1, q2, q3,
                has_pose, pidx, psince, pre_rej, src)
    z0 = z1 = math.nan
    if rej == 0:
        if OUT[O_LEG_MISSING] != 0.0:
            rej = R_KINEMATICS           # the FK reads a leg joint the command does not have
        else:
            m = max(max(abs(q0), abs(q1)), max(abs(q2), abs(q3)))
            q0, q1, q2, q3 = q0 / m, q1 / m, q2 / m, q3 / m      # pre-scale: huge values cannot overflow
            n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            ok, pitch, roll = measure_k(MP, LEG, q0 / n, q1 / n, q2 / n, q3 / n, CH)
            if ok:
                z0, z1 = math.degrees(roll), math.degrees(pitch)   # state order: X, Y
                if not (math.isfinite(z0) and math.isfinite(z1)):
                    rej = R_KINEMATICS
            else:
                rej = R_KINEMATICS
    return post_k(S, EP, IB, RING, OUT, t_s, now_s, rej, z0, z1)


@njit(numba.void(_A1, _A1, _A2, numba.int64))
def batch_row(S, OUT, B, i):
    """Row ``i`` of the batch's result from the state after sample ``i``."""
    if S[E_KF + KF_INIT] != 0.0:
        B[i, B_ROLL], B[i, B_PITCH] = S[E_KF + KF_X], S[E_KF + KF_X + 1]
        B[i, B_VAR_ROLL], B[i, B_VAR_PITCH] = S[E_KF + KF_P], S[E_KF + KF_P + 1]
    else:
        B[i, B_ROLL] = B[i, B_PITCH] = math.nan
        B[i, B_VAR_ROLL] = B[i, B_VAR_PITCH] = math.inf
    B[i, B_MODE] = S[E_MODE]
    B[i, B_READY] = OUT[O_READY]
    B[i, B_T] = S[E_GOOD_T] if S[E_HAS_GOOD] != 0.0 else math.nan
    B[i, B_MEAS_ROLL], B[i, B_MEAS_PITCH] = OUT[O_Z], OUT[O_Z + 1]
    B[i, B_REJ] = OUT[O_REJ]
    B[i, B_INIT_COUNT] = S[E_INIT_N]


@njit(numba.types.UniTuple(_I8, 2)(_A1, _A1, _A1, _A1, _A3, _A1, _A1, _IA2, _A2, _A2, _A2, _A1, _A1, _A1,
                                   _A1, _A1, _A1, _A2, numba.boolean[::1], _A1, _A1, _A2, _A2, _I8))
def update_batch_k(S, EP, MP, STARTS, COEF, STAND, SMASK, LEGC, IB, RING, CH, J, LEG, OFF, OUT, T, NOW, Q, HAS_POSE,
                   PIDX, PSINCE, OFFS, B, start):
    """update_k over samples ``start``…: (index, DONE) at the end, or (index, NEED_INIT) after a
    sample whose initialisation batch is full (the caller decides it, finishes the sample with
    finish_k and batch_row, and resumes at index + 1), or (index, NEED_GROW) before a sample the
    cycle window has no room for (the caller grows RING and resumes at index)."""
    n = T.shape[0]
    nu = OFF.shape[0]
    has_cycle = EP[P_HAS_CYCLE] != 0.0
    for i in range(start, n):
        if has_cycle and int(S[E_CY + CY_N]) >= RING.shape[0]:
            return i, NEED_GROW
        for c in range(nu):
            OFF[c] = OFFS[i, c]
        code = update_k(S, EP, MP, STARTS, COEF, STAND, SMASK, LEGC, IB, RING, CH, J, LEG, OFF, OUT, T[i], NOW[i],
                        True, Q[i, 0], Q[i, 1], Q[i, 2], Q[i, 3], HAS_POSE[i], PIDX[i], PSINCE[i], 0, 1)
        if code == NEED_INIT:
            return i, NEED_INIT
        batch_row(S, OUT, B, i)
    return n, DONE


def empty_state() -> np.ndarray:
    S = np.zeros(S_SIZE)
    S[E_LAST_T] = -math.inf
    return S


__all__ = ["BAD_REASONS", "DONE", "NEED_INIT", "NEED_GROW", "update_k", "pre_k", "post_k", "finish_k",
           "update_batch_k", "cycle_add", "empty_state", "KF_INIT", "KF_P", "KF_X"]
