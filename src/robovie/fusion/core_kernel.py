"""FusionCore's whole per-sample path as one compiled kernel (issue 18), and its batch loop.

:func:`process_k` is FusionCore.process without the dict: the drop / ADC-rail checks, the
accelerometer conditioning, the rest detector, the gyro integrator with its leak, the two
moving-average bias windows, the tilt-rate reference, the mounting / IMU → torso mapping,
the walk's predicted acceleration subtracted (when on), the recovery boost, the init-refuse rule, the max_step substeps and the filter update
(robovie.fusion.madgwick.filter_update, every mode). Its pieces are the conditioning
functions (robovie.fusion.conditioning) and the filter kernel: the only sources of those
algorithms. :func:`process_batch_k` runs it over arrays (``FusionCore.process_batch``).

The state lives in arrays FusionCore owns: the filter's (F, FP, P), ``S`` (the conditioning
stages' state at the S_* offsets, then the core's own at C_*), ``BUF`` (the ring buffers, one
row per sample: walking window, standing window, tilt-rate windows, rest window), ``CP``
(parameters at the K_* offsets) and ``OUT`` (the last result at O_*).
"""
from __future__ import annotations

import math

from robovie.jit import njit, numba
from robovie.fusion.conditioning import (GY_SIZE, GYP_SIZE, MB_HEAD, RS_SIZE, RSP_SIZE, TR_SIZE, adc_rail_ok,
                                         condition_accel_k, drop_ok, gyro_update, mat3_vec, mavg_reset,
                                         mavg_update, rest_update, subtract3, tilt_rate_reset, tilt_rate_update)
from robovie.fusion.madgwick import (F_BOOST, F_INIT, F_STATUS, F_T, S_INITIALISING, S_REINITIALISED,
                                     S_REJECTED, filter_boost, filter_quat, filter_update)

# quality codes (robovie.fusion.pipeline.Quality, in this order)
Q_OK, Q_INITIALISING, Q_REINITIALISED, Q_DROPPED, Q_REJECTED = range(5)

# S: the stages' states, then the core's
S_GY = 0
S_MB = S_GY + GY_SIZE                 # walking window (2 axes)
S_MS = S_MB + MB_HEAD + 2             # standing window
S_TR = S_MS + MB_HEAD + 2
S_RS = S_TR + TR_SIZE
C_OM = S_RS + RS_SIZE                 # ω torso (3), rad/s
C_COUNT = C_OM + 3                    # rest_samples, recoveries, adc_rail, acc_zero, init_refused
C_DROPS = C_COUNT + 5                 # per axis: acc x, y, z, gyro x, y
C_HAS_LAST = C_DROPS + 5
C_VG_BIAS = C_HAS_LAST + 1            # the visual gyroscope's bias estimate (3), rad/s
C_SCR = C_VG_BIAS + 3                 # scratch (4)
C_ACC_COMP = C_SCR + 4                # the walk's predicted linear acceleration (3), torso frame, Z counts
S_SIZE = C_ACC_COMP + 3
COUNTERS = ("rest_samples", "recoveries", "adc_rail", "acc_zero", "init_refused")

# CP: parameters
K_GY = 0
K_RS = K_GY + GYP_SIZE
K_DROP_THR = K_RS + RSP_SIZE
(K_REJECT_RAIL, K_ADC_MIN, K_ADC_MAX, K_SKIP_ZERO, K_STANDING_REMOVAL, K_INIT_TOL, K_ONE_G, K_MAX_STEP,
 K_MAX_GAP, K_RECOVER, K_ZERO, K_ONEG, K_M, K_HAS_TR, K_HAS_REST, K_WALKING, K_VG_ON, K_VG_HEADING_FREE,
 K_NB, K_NS, K_NR) = (K_DROP_THR + 1 + i for i in (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 13, 16, 25, 26, 27, 28,
                                                    29, 30, 31, 32))
K_ACC_COMP = K_NR + 1                 # 1: subtract S[C_ACC_COMP] from the accelerometer (conditioning.walk_accel_comp)
K_HOLD_GAP = K_ACC_COMP + 1           # walking: a gap up to this holds the attitude (bias.walking_hold_gap_s)
CP_SIZE = K_HOLD_GAP + 1

# OUT: the last result, then the visual gyroscope's history of this sample's filter updates
O_Q, O_ROLL, O_PITCH, O_W, O_DROPS, O_NHIST, O_HIST = 0, 4, 5, 6, 8, 13, 14
O_HIST_ROW = 5                         # t, q (4)

_F8 = numba.float64
_A1 = numba.float64[::1]
_A2 = numba.float64[:, ::1]
_M44 = numba.float64[:, :, ::1]


def buffer_rows(window_samples: int, standing_window_samples: int, rest_window_samples: int) -> int:
    """Rows of BUF: walking window, standing window, the tilt-rate's two windows, rest window."""
    return window_samples + standing_window_samples + 2 * window_samples + rest_window_samples


@njit(numba.boolean(_A1, _A1, numba.int64, _F8))
def _check(S, CP, axis, v):
    ok = drop_ok(v, CP[K_DROP_THR])
    if not ok:
        S[C_DROPS + axis] += 1.0
    if ok and CP[K_REJECT_RAIL] != 0.0 and not adc_rail_ok(v, CP[K_ADC_MIN], CP[K_ADC_MAX]):
        S[C_DROPS + axis] += 1.0
        S[C_COUNT + 2] += 1.0
        return False
    return ok


@njit(numba.void(_A1, _A1, _A1, _A1))
def _write_result(F, FP, S, OUT):
    """The result of FusionCore._result: the quaternion, roll / pitch (deg), ω torso, drops."""
    w, x, y, z = filter_quat(F, FP)
    OUT[O_Q], OUT[O_Q + 1], OUT[O_Q + 2], OUT[O_Q + 3] = w, x, y, z
    n = math.sqrt(w * w + x * x + y * y + z * z)          # frames.roll_pitch_from_quat
    w, x, y, z = w / n, x / n, y / n, z / n
    OUT[O_ROLL] = math.degrees(math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)))
    OUT[O_PITCH] = math.degrees(math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x)))))
    OUT[O_W], OUT[O_W + 1] = S[C_OM], S[C_OM + 1]
    for i in range(5):
        OUT[O_DROPS + i] = S[C_DROPS + i]


@njit(numba.void(_A1, _A1, _M44, _A1, _A1, _F8, _F8, _F8, _F8, _F8, _F8, _F8))
def _filter_step(F, FP, P, S, CP, t_s, w0, w1, w2, a0, a1, a2):
    """One filter update (the visual gyroscope's bias removed first, its history kept)."""
    if CP[K_VG_ON] != 0.0:
        b0, b1, b2 = S[C_VG_BIAS], S[C_VG_BIAS + 1], S[C_VG_BIAS + 2]
        w0, w1 = w0 - b0, w1 - b1
        if CP[K_VG_HEADING_FREE] == 0.0:     # no z gyro to debias in a heading-free mode
            w2 = w2 - b2
    filter_update(F, FP, P, t_s, w0, w1, w2, a0, a1, a2)


@njit(numba.void(_A1, _A1, _A1, _F8))
def _record(F, FP, OUT, t_s):
    if F[F_STATUS] != S_REJECTED:
        k = int(OUT[O_NHIST])
        i = O_HIST + O_HIST_ROW * k
        if i + O_HIST_ROW <= OUT.shape[0]:
            w, x, y, z = filter_quat(F, FP)
            OUT[i], OUT[i + 1], OUT[i + 2], OUT[i + 3], OUT[i + 4] = t_s, w, x, y, z
            OUT[O_NHIST] = k + 1


@njit(numba.int64(_F8, _F8, _F8, _F8, _F8, _F8, _A1, _A1, _M44, _A1, _A2, _A1, _A1))
def process_k(t, acc_x, acc_y, acc_z, gyro_x, gyro_y, F, FP, P, S, BUF, CP, OUT):
    """One raw sample (counts; t finite, the caller checked) → the quality code; the result in OUT."""
    OUT[O_NHIST] = 0.0
    ok0 = _check(S, CP, 0, acc_x)
    ok1 = _check(S, CP, 1, acc_y)
    ok2 = _check(S, CP, 2, acc_z)
    ok3 = _check(S, CP, 3, gyro_x)
    ok4 = _check(S, CP, 4, gyro_y)
    acc_ok = ok0 and ok1 and ok2
    gyr_ok = ok3 and ok4
    dropped = not (acc_ok and gyr_ok)
    has_a = acc_ok
    ai0 = ai1 = ai2 = 0.0
    if acc_ok:
        ai0, ai1, ai2 = condition_accel_k(acc_x, acc_y, acc_z, CP[K_ZERO], CP[K_ZERO + 1], CP[K_ZERO + 2],
                                          CP[K_ONEG], CP[K_ONEG + 1], CP[K_ONEG + 2])
    no_zero = acc_x != 0.0 and acc_y != 0.0 and acc_z != 0.0
    nb, ns, nr = int(CP[K_NB]), int(CP[K_NS]), int(CP[K_NR])
    r_tr = nb + ns
    r_rs = r_tr + 2 * nb
    has_rest = CP[K_HAS_REST] != 0.0
    # rest detector (accelerometer samples with an exact-zero dropout left out)
    if has_rest and has_a and gyr_ok and no_zero:
        rest_update(BUF[r_rs:r_rs + nr, :5], S[S_RS:S_RS + RS_SIZE], CP[K_RS:K_RS + RSP_SIZE],
                    ai0, ai1, ai2, gyro_x, gyro_y)
    at_rest = has_rest and S[S_RS + 3] != 0.0
    # a gap over max_gap_s while walking, up to walking_hold_gap_s (a paused process, a loaded
    # machine): the attitude is held, not retaken from this one accelerometer sample (mid-stride
    # it reads the sway and the impacts as tilt: 3-18° of roll measured live); the rate across
    # the gap is unknown and restarts from zero, the walking mean, as after a re-initialisation
    dt_gap = t - F[F_T]
    held = (CP[K_WALKING] != 0.0 and F[F_INIT] != 0.0 and CP[K_HOLD_GAP] > CP[K_MAX_GAP]
            and CP[K_MAX_GAP] < dt_gap <= CP[K_HOLD_GAP])
    # gyro: offset, one integration (§6.1.3), moving-average bias removal (§8.2.2)
    GY = S[S_GY:S_GY + GY_SIZE]
    gyro_update(GY, CP[K_GY:K_GY + GYP_SIZE], t, gyro_x if ok3 else 0.0, gyro_y if ok4 else 0.0, ok3, ok4)
    if held:
        GY[0] = GY[1] = 0.0
        mavg_reset(S[S_MB:S_MB + MB_HEAD + 2])
        mavg_reset(S[S_MS:S_MS + MB_HEAD + 2])
        if CP[K_HAS_TR] != 0.0:
            tilt_rate_reset(S[S_TR:S_TR + TR_SIZE])
    w0, w1 = GY[0], GY[1]
    if at_rest:   # still: the true rate is 0, whatever the integration accumulated
        GY[0] = GY[1] = 0.0
        GY[2] = t
        GY[3] = 1.0
        w0 = w1 = 0.0
        S[C_COUNT] += 1.0
    v = S[C_SCR:C_SCR + 2]
    o = S[C_SCR + 2:C_SCR + 4]
    v[0], v[1] = w0, w1
    mavg_update(BUF[0:nb, :2], S[S_MB:S_MB + MB_HEAD + 2], v, o)
    ww0, ww1 = o[0], o[1]
    if CP[K_HAS_TR] != 0.0:
        tr0, tr1 = tilt_rate_update(BUF[r_tr:r_tr + 2 * nb, :4], S[S_TR:S_TR + TR_SIZE], t, has_a and no_zero,
                                    ai0, ai1, ai2)
        ww0, ww1 = ww0 + tr0, ww1 + tr1
    v[0], v[1] = w0, w1
    mavg_update(BUF[nb:nb + ns, :2], S[S_MS:S_MS + MB_HEAD + 2], v, o)
    if CP[K_WALKING] != 0.0:
        w0, w1 = ww0, ww1
    elif CP[K_STANDING_REMOVAL] != 0.0:
        w0, w1 = o[0], o[1]
    if at_rest:
        w0 = w1 = 0.0
    M = CP[K_M:K_M + 9]
    om0, om1, om2 = mat3_vec(M, math.radians(w0), math.radians(w1), 0.0)
    S[C_OM], S[C_OM + 1], S[C_OM + 2] = om0, om1, om2

    if has_a and CP[K_SKIP_ZERO] != 0.0 and not no_zero:
        S[C_COUNT + 3] += 1.0
        has_a = False      # no correction from this sample, gyro propagation only
    at0 = at1 = at2 = 0.0  # zero norm: the filter skips the correction
    if has_a:
        at0, at1, at2 = mat3_vec(M, ai0, ai1, ai2)
        if CP[K_ACC_COMP] != 0.0:      # the walk's own acceleration out (robovie.fusion.walk_accel)
            at0, at1, at2 = subtract3(at0, at1, at2, S[C_ACC_COMP], S[C_ACC_COMP + 1], S[C_ACC_COMP + 2])
    if held:               # no accelerometer for the filter: it holds the estimate, restarts its clock
        at0 = at1 = at2 = 0.0
    if at_rest and CP[K_RECOVER] > 0.0 and F[F_INIT] != 0.0 and has_a and not held:
        # recovery: at rest the accelerometer is the truth; far from it → fast gain again
        qw, qx, qy, qz = filter_quat(F, FP)
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
        e0, e1, e2 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
        n = math.sqrt(at0 * at0 + at1 * at1 + at2 * at2)
        if n > 0 and math.acos(max(-1.0, min(1.0, (e0 * at0 + e1 * at1 + e2 * at2) / n))) > CP[K_RECOVER]:
            if F[F_BOOST] == 0.0:
                filter_boost(F, FP)
                S[C_COUNT + 1] += 1.0
    # the filter: (re)initialise only from a plausible sample, a long Δt in substeps
    init = F[F_INIT] != 0.0
    t0 = F[F_T]
    gap = not init or not (0.0 < t - t0 <= CP[K_MAX_GAP])
    if gap and CP[K_INIT_TOL] > 0.0:
        n = math.sqrt(at0 * at0 + at1 * at1 + at2 * at2) / CP[K_ONE_G]
        if n > 0.0 and not abs(n - 1.0) <= CP[K_INIT_TOL]:
            at0 = at1 = at2 = 0.0
            S[C_COUNT + 4] += 1.0
    h = CP[K_MAX_STEP]
    if h > 0.0 and not gap and t - t0 > h:
        n_steps = math.ceil((t - t0) / h)
        for k in range(1, n_steps):
            tk = t0 + (t - t0) * k / n_steps
            _filter_step(F, FP, P, S, CP, tk, om0, om1, om2, at0, at1, at2)
            _record(F, FP, OUT, tk)
    _filter_step(F, FP, P, S, CP, t, om0, om1, om2, at0, at1, at2)
    _record(F, FP, OUT, t)
    st = F[F_STATUS]
    if st == S_REJECTED:
        if S[C_HAS_LAST] == 0.0:
            _write_result(F, FP, S, OUT)
        return Q_REJECTED
    if st == S_INITIALISING:
        quality = Q_INITIALISING
    elif st == S_REINITIALISED:
        quality = Q_REINITIALISED
        # the integrated velocity is meaningless across a gap
        GY[0] = GY[1] = GY[2] = GY[3] = 0.0
        mavg_reset(S[S_MB:S_MB + MB_HEAD + 2])
        mavg_reset(S[S_MS:S_MS + MB_HEAD + 2])
        if CP[K_HAS_TR] != 0.0:
            tilt_rate_reset(S[S_TR:S_TR + TR_SIZE])
    elif dropped:
        quality = Q_DROPPED
    else:
        quality = Q_OK
    _write_result(F, FP, S, OUT)
    S[C_HAS_LAST] = 1.0
    return quality


@njit(numba.void(_A1, _A2, _A2, _A1, _A1, _M44, _A1, _A2, _A1, _A1,
                 _A2, _A1, _A1, _A2, numba.int64[::1], _A2))
def process_batch_k(t, acc, gyr, F, FP, P, S, BUF, CP, OUT, quat, roll_deg, pitch_deg, gyro_rad_s, quality,
                    drops):
    """process_k over the rows; a rejected row (non-finite t, or the filter's refusal) repeats
    the last result, as FusionCore.process does."""
    for i in range(t.shape[0]):
        ti = t[i]
        if math.isfinite(ti):
            q = process_k(ti, acc[i, 0], acc[i, 1], acc[i, 2], gyr[i, 0], gyr[i, 1], F, FP, P, S, BUF, CP, OUT)
        else:
            q = Q_REJECTED
            if S[C_HAS_LAST] == 0.0:
                _write_result(F, FP, S, OUT)
        quality[i] = q
        for j in range(4):
            quat[i, j] = OUT[O_Q + j]
        roll_deg[i] = OUT[O_ROLL]
        pitch_deg[i] = OUT[O_PITCH]
        gyro_rad_s[i, 0] = OUT[O_W]
        gyro_rad_s[i, 1] = OUT[O_W + 1]
        for j in range(5):
            drops[i, j] = OUT[O_DROPS + j]


__all__ = ["process_k", "process_batch_k"]
