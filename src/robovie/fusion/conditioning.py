"""VS-IX001 signal conditioning (SPEC §4, thesis §6.1.3, §8.2.2). Pure stages.

Order for one raw sample: drop failed reads → accel zero/scale → gyro offset and one
integration (the gyro outputs angular *acceleration*) → optional walking-mode bias
removal → IMU → torso axis mapping.

Each stage's arithmetic is a compiled function (robovie.jit, issue 18) over a state array
(and a ring buffer where it keeps a window): FusionCore's kernel (robovie.fusion.core_kernel)
calls them inside its one compiled per-sample path, and the classes below are thin views
over the same functions and arrays (their own, or views into FusionCore's ``state=`` /
``buffer=``), so each algorithm has one source.
"""
from __future__ import annotations

import math

import numpy as np

from robovie.fsum_kernel import ring_fsum  # noqa: F401 (re-exported; the slope kernel calls it too)
from robovie.jit import fma, njit, numba

_F8 = numba.float64
_A1 = numba.float64[:]
_A2 = numba.float64[:, :]
_V2 = numba.types.UniTuple(_F8, 2)
_V3 = numba.types.UniTuple(_F8, 3)


@njit(numba.boolean(_F8, _F8, _F8))
def adc_rail_ok(value_counts, adc_min_counts, adc_max_counts):
    """False at the 12-bit ADC's rails: a clipped conversion is as wrong as a failed read."""
    return adc_min_counts < value_counts < adc_max_counts


@njit(numba.boolean(_F8, _F8))
def drop_ok(value_counts, threshold_counts):
    """A read, not a failure: finite and |value| ≤ threshold (§6.1.3)."""
    return math.isfinite(value_counts) and abs(value_counts) <= threshold_counts


def valid_mask(values_counts, threshold_counts: float):
    """True where |value| ≤ threshold (§6.1.3: larger values are failed reads or ≥ 6 g).

    Zero-valued dropouts pass on purpose: the thesis leaves them to the filter's low-pass.
    """
    v = np.asarray(values_counts, dtype=float)
    return np.isfinite(v) & (np.abs(v) <= threshold_counts)


class DropCounter:
    """Counts dropped samples per named axis."""

    def __init__(self, axes):
        self.counts = {a: 0 for a in axes}

    def check(self, axis: str, value_counts: float, threshold_counts: float) -> bool:
        ok = drop_ok(float(value_counts), float(threshold_counts))
        if not ok:
            self.counts[axis] += 1
        return ok


@njit(_V3(_F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8))
def condition_accel_k(r0, r1, r2, z0, z1, z2, g0, g1, g2):
    """Subtract per-axis zeros, rescale X and Y so 1 g reads like Z (in Z's counts)."""
    g0, g1, g2 = abs(g0), abs(g1), abs(g2)
    # Z keeps its own scale (§6.1.3: "about 1000" per g)
    return (r0 - z0) * (g2 / g0), (r1 - z1) * (g2 / g1), (r2 - z2) * (g2 / g2)


@njit(_V3(_F8, _F8, _F8, _F8, _F8, _F8))
def subtract3(a0, a1, a2, b0, b1, b2):
    """``a − b`` per axis: the accelerometer (torso frame) less a predicted linear acceleration
    of the torso (robovie.fusion.walk_accel: the walk's own, known motion), so the filter sees
    gravity's direction, not the gait's sway."""
    return a0 - b0, a1 - b1, a2 - b2


def condition_accel(raw_counts, zero_counts, one_g_counts):
    """Subtract per-axis zeros, rescale X and Y so 1 g reads like Z (in Z's counts)."""
    raw = np.asarray(raw_counts, dtype=float).tolist()
    zero = np.asarray(zero_counts, dtype=float).tolist()
    one_g = np.asarray(one_g_counts, dtype=float).tolist()
    if not (len(raw) == len(zero) == len(one_g) == 3):
        raise ValueError("condition_accel takes three axes of counts, zeros and 1 g")
    return np.array(condition_accel_k(*raw, *zero, *one_g))


@njit(_V3(_A1, _F8, _F8, _F8))
def mat3_vec(M, v0, v1, v2):
    """``M @ v`` for the 3x3 mapping M (flat, row-major), rounded as numpy's ``@`` (OpenBLAS
    dgemv) rounds it on this machine: fma(m2, v2, fma(m0, v0, m1·v1)) per row. Plain floats
    differ in the last bit, and the closed loop in mode full grows that past 1e-9 (tests/golden);
    tests/unit/test_fusion_kernel.py checks the order against numpy."""
    out0 = fma(M[2], v2, fma(M[0], v0, M[1] * v1))
    out1 = fma(M[5], v2, fma(M[3], v0, M[4] * v1))
    out2 = fma(M[8], v2, fma(M[6], v0, M[7] * v1))
    return out0, out1, out2


# -- gyro integrator: state [ω_x, ω_y, t_s, has t_s, rate resets], parameters
# [offset x, y, scale x, y, max_gap_s, leak_tau_s, max_rate_deg_s]
GY_SIZE, GYP_SIZE = 5, 8


@njit(numba.void(_A1, _A1, _F8, _F8, _F8, numba.boolean, numba.boolean))
def gyro_update(st, prm, t_s, c0, c1, ok0, ok1):
    """ω_deg_s += c_p · (g − offset) · Δt per axis (§6.1.3), into st[0:2]; Δt at most prm[7]
    (> 0) in the sum: one angular-acceleration sample stands for that long at most."""
    if st[3] != 0.0:
        dt = t_s - st[2]
        if 0.0 < dt <= prm[4]:
            h = dt if prm[7] <= 0.0 else min(dt, prm[7])
            i0 = prm[2] * (c0 - prm[0]) * h
            i1 = prm[3] * (c1 - prm[1]) * h
            if not ok0:
                i0 = 0.0
            if not ok1:
                i1 = 0.0
            w0, w1 = st[0], st[1]
            if prm[5] > 0.0:
                k = math.exp(-dt / prm[5])
                w0, w1 = w0 * k, w1 * k
            w0, w1 = w0 + i0, w1 + i1
            if prm[6] > 0.0 and max(abs(w0), abs(w1)) > prm[6]:
                w0, w1 = 0.0, 0.0
                st[4] += 1.0
            st[0], st[1] = w0, w1
    if st[3] == 0.0 or t_s > st[2]:
        st[2] = t_s
        st[3] = 1.0


class GyroIntegrator:
    """Angular acceleration counts → angular velocity, one integration, own Δt per sample.

    ``ω_deg_s += c_p · (g − offset) · Δt`` per axis (§6.1.3). A dropped axis holds its
    velocity for that sample. Δt ≤ 0 or above ``max_gap_s`` adds nothing. ``max_dt_s`` > 0:
    a sample is integrated over at most that long (the leak still runs over the whole Δt):
    after a stall of the reads (a paused process, a loaded machine) the one sample that ends
    it is not one instant's angular acceleration — an impact's, at walking — spread over the
    whole gap (92 ms × 40 rad/s² read 3.5 rad/s of roll rate that was not there, and the
    filter turned 16° with it: bench/results/live_stalls.md). Two axes (the VS-IX001's x, y).
    A view over :func:`gyro_update`.
    """

    def __init__(self, offset_counts, scale_deg_per_count_s2, max_gap_s: float = math.inf,
                 leak_tau_s: float = 0.0, max_rate_deg_s: float = 0.0, *, max_dt_s: float = 0.0,
                 state=None, params=None):
        self.offset_counts = np.asarray(offset_counts, dtype=float)
        self.scale_deg_per_count_s2 = np.asarray(scale_deg_per_count_s2, dtype=float)
        if self.offset_counts.shape != (2,) or self.scale_deg_per_count_s2.shape != (2,):
            raise ValueError("GyroIntegrator integrates the two gyro axes: two offsets and two scales")
        self._st = np.zeros(GY_SIZE) if state is None else state
        self._prm = np.zeros(GYP_SIZE) if params is None else params
        self._prm[0:2] = self.offset_counts
        self._prm[2:4] = self.scale_deg_per_count_s2
        self._prm[4] = max_gap_s
        # robustness (0 = off, the thesis' plain integration): a leak pulls the velocity
        # back to 0 with this time constant; a |ω| above max_rate is a broken integration
        # (a spike or a clipped read integrated) and re-zeroes the velocity.
        self.leak_tau_s = leak_tau_s
        self._prm[6] = float(max_rate_deg_s)
        if not max_dt_s >= 0.0:
            raise ValueError("max_dt_s must be >= 0 (0: no bound)")
        self._prm[7] = float(max_dt_s)
        self.reset()

    max_gap_s = property(lambda self: float(self._prm[4]))
    max_dt_s = property(lambda self: float(self._prm[7]))
    max_rate_deg_s = property(lambda self: float(self._prm[6]))
    rate_resets = property(lambda self: int(self._st[4]))

    @property
    def leak_tau_s(self) -> float:
        return float(self._prm[5])

    @leak_tau_s.setter
    def leak_tau_s(self, value: float) -> None:
        self._prm[5] = float(value)

    @property
    def omega_deg_s(self) -> np.ndarray:
        return self._st[0:2].copy()

    @property
    def t_s(self):
        return float(self._st[2]) if self._st[3] else None

    @t_s.setter
    def t_s(self, value) -> None:
        self._st[2], self._st[3] = (0.0, 0.0) if value is None else (float(value), 1.0)

    def reset(self, omega_deg_s=None) -> None:
        w = np.zeros(2) if omega_deg_s is None else np.asarray(omega_deg_s, float)
        self._st[0:2] = w
        self._st[2] = self._st[3] = 0.0

    def update(self, t_s: float, counts, valid=None) -> np.ndarray:
        c = np.asarray(counts, dtype=float).tolist()
        if len(c) != 2:
            raise ValueError(f"expected 2 gyro axes, got {len(c)}")
        ok = (True, True) if valid is None else (bool(valid[0]), bool(valid[1]))
        gyro_update(self._st, self._prm, float(t_s), c[0], c[1], ok[0], ok[1])
        return self._st[0:2].copy()


# -- moving-average bias: state [head, length, since the last exact re-sum, resum_every,
# running sum (n_axes)], ring buffer (window_samples, n_axes)
MB_HEAD = 4


@njit(numba.void(_A2, _A1, _A1, _A1))
def mavg_update(buf, st, v, out):
    """out = v − mean of the window with v (the current sample included)."""
    N, k = buf.shape[0], buf.shape[1]
    h, L = int(st[0]), int(st[1])
    if L == N:
        for i in range(k):
            old = buf[h, i]
            buf[h, i] = v[i]
            st[MB_HEAD + i] = (st[MB_HEAD + i] + v[i]) - old
    else:
        for i in range(k):
            buf[h, i] = v[i]
            st[MB_HEAD + i] = st[MB_HEAD + i] + v[i]
        L += 1
    st[0] = (h + 1) % N
    st[1] = L
    st[2] += 1.0
    if st[2] >= st[3]:        # the exact sum against float drift, oldest sample first
        for i in range(k):
            s = 0.0
            for j in range(L):
                s += buf[(h - L + 1 + j) % N, i]
            st[MB_HEAD + i] = s
        st[2] = 0.0
    for i in range(k):
        out[i] = v[i] - st[MB_HEAD + i] / L


@njit(numba.void(_A1))
def mavg_reset(st):
    st[0] = st[1] = st[2] = 0.0
    st[MB_HEAD:] = 0.0


class MovingAverageBias:
    """Subtract the mean of the last N samples (the current one included), §8.2.2.

    O(1) per sample: a running sum adds the new sample and drops the one N back (the
    thesis' footnote). Until N samples are in, the mean of those seen so far is used.
    The sum is recomputed exactly every ``resum_every`` samples against float drift.
    A view over :func:`mavg_update`.
    """

    def __init__(self, window_samples: int, n_axes: int = 2, resum_every: int = 100_000, *,
                 state=None, buffer=None):
        if int(window_samples) < 1:
            raise ValueError("window_samples must be >= 1")
        self.window_samples = int(window_samples)
        self.n_axes = n_axes
        self.resum_every = resum_every
        self._st = np.zeros(MB_HEAD + n_axes) if state is None else state
        self._buf = np.zeros((self.window_samples, n_axes)) if buffer is None else buffer
        if self._buf.shape != (self.window_samples, n_axes) or self._st.shape != (MB_HEAD + n_axes,):
            raise ValueError("state / buffer do not fit the window")
        self._st[3] = resum_every
        self._out = np.zeros(n_axes)
        self.reset()

    def reset(self) -> None:
        mavg_reset(self._st)

    def mean(self) -> np.ndarray:
        return self._st[MB_HEAD:] / max(1, int(self._st[1]))

    def update(self, value) -> np.ndarray:
        v = np.array(value, dtype=float).reshape(self.n_axes)
        mavg_update(self._buf, self._st, v, self._out)
        return self._out.copy()


# -- tilt-rate reference: state [head, rows, samples since the exact re-sum, has a direction,
# last direction (3), newer window's sums (gx, gy, gz, t), older window's sums], ring (2N, 4)
TR_SIZE = 15
_TR_DIR, _TR_SN, _TR_SO = 4, 7, 11


@njit(_V2(_A2, _A1, _F8, numba.boolean, _F8, _F8, _F8))
def tilt_rate_update(buf, st, t_s, has_acc, ax, ay, az):
    """(ω_x, ω_y) deg/s of the gravity direction's motion between the two windows."""
    if has_acc:
        n = math.sqrt(ax * ax + ay * ay + az * az)
        if n > 0.0 and math.isfinite(n):
            st[_TR_DIR], st[_TR_DIR + 1], st[_TR_DIR + 2] = ax / n, ay / n, az / n
            st[3] = 1.0
    if st[3] == 0.0:
        return 0.0, 0.0
    size = buf.shape[0]
    N = size // 2
    h, L = int(st[0]), int(st[1])
    gone0 = gone1 = gone2 = gone3 = 0.0
    if L == size:
        gone0, gone1, gone2, gone3 = buf[h, 0], buf[h, 1], buf[h, 2], buf[h, 3]
    buf[h, 0], buf[h, 1], buf[h, 2], buf[h, 3] = st[_TR_DIR], st[_TR_DIR + 1], st[_TR_DIR + 2], t_s
    for i in range(4):
        st[_TR_SN + i] += buf[h, i]
    if L + 1 > N:           # the newer window's oldest row moves to the older window
        m = (h - N) % size
        for i in range(4):
            st[_TR_SN + i] -= buf[m, i]
            st[_TR_SO + i] += buf[m, i]
        if L + 1 > size:    # and the older window's oldest leaves
            st[_TR_SO] -= gone0
            st[_TR_SO + 1] -= gone1
            st[_TR_SO + 2] -= gone2
            st[_TR_SO + 3] -= gone3
    L = min(L + 1, size)
    st[0] = (h + 1) % size
    st[1] = L
    st[2] += 1.0
    n_new = min(L, N)
    n_old = L - n_new
    if st[2] >= 10_000:            # float drift of the running sums
        for i in range(4):
            st[_TR_SN + i] = ring_fsum(buf, h, n_new, i, size, False)
            st[_TR_SO + i] = ring_fsum(buf, h - n_new, n_old, i, size, False)
        st[2] = 0.0
    if n_old < N:
        return 0.0, 0.0
    # the sums stand for the means (same count n): the cross product's scale cancels
    # against the norms
    x1, y1, z1 = st[_TR_SO], st[_TR_SO + 1], st[_TR_SO + 2]
    x2, y2, z2 = st[_TR_SN], st[_TR_SN + 1], st[_TR_SN + 2]
    dt = (st[_TR_SN + 3] - st[_TR_SO + 3]) / N
    n1 = math.sqrt(x1 * x1 + y1 * y1 + z1 * z1)
    n2 = math.sqrt(x2 * x2 + y2 * y2 + z2 * z2)
    if not (dt > 0.0 and n1 > 0.0 and n2 > 0.0):
        return 0.0, 0.0
    k = -1.0 / (n1 * n2 * dt)
    wx = k * (y1 * z2 - z1 * y2)
    wy = k * (z1 * x2 - x1 * z2)
    return math.degrees(wx), math.degrees(wy)


@njit(numba.void(_A1))
def tilt_rate_reset(st):
    st[:] = 0.0


class TiltRateReference:
    """The mean angular rate (gyro axes x, y; deg/s) over the last N samples as the
    accelerometer sees it, for the walking bias removal to give back.

    The moving average of §8.2.2 cannot tell a gyro drift from a slow real rotation: both
    are in the window's mean, so the corrector turning the torso over ~2 s was stripped
    from the rate and fusion lagged the torso by 3.5° (closed loop, walking on 10°). The
    gravity direction averaged over the newer N samples (g2) and the N before them (g1)
    is free of the step accelerations (one window ≥ one step, §8.2.2) and moved only by
    the real rotation: ω⊥ = −(g1 × g2) / Δt, from dg/dt = −ω × g in the sensor frame
    (Δt between the two halves' mean times). Its x, y components, in the sensor frame
    of the gyro axes, are the part of the window mean that is rotation, not drift; it
    lags the window mean by N/2 samples, and reads 0 until 2N samples are in.
    Accelerometer samples that were dropped (``None``) repeat the last good direction.
    A view over :func:`tilt_rate_update`.
    """

    def __init__(self, window_samples: int, *, state=None, buffer=None):
        if int(window_samples) < 1:
            raise ValueError("window_samples must be >= 1")
        self.n = int(window_samples)
        self._st = np.zeros(TR_SIZE) if state is None else state
        self._buf = np.zeros((2 * self.n, 4)) if buffer is None else buffer
        self.reset()

    def reset(self) -> None:
        tilt_rate_reset(self._st)

    def update(self, t_s: float, acc=None) -> np.ndarray:
        if acc is None:
            return np.array(tilt_rate_update(self._buf, self._st, float(t_s), False, 0.0, 0.0, 0.0))
        return np.array(tilt_rate_update(self._buf, self._st, float(t_s), True, float(acc[0]), float(acc[1]),
                                         float(acc[2])))


# -- rest detector: state [head, rows, samples since the exact re-sum, at rest, newest half's
# accelerometer sums (3), sums (5), sums of squares (5)], parameters [max_acc_std_counts,
# max_gyro_std_counts, max_norm_dev, one_g_counts, max_acc_drift_counts, 2.0], ring (N, 5)
RS_SIZE, RSP_SIZE = 17, 6
_RS_H1, _RS_S1, _RS_S2 = 4, 7, 12


@njit(numba.boolean(_A2, _A1, _A1, _F8, _F8, _F8, _F8, _F8))
def rest_update(buf, st, prm, a0, a1, a2, g0, g1):
    """Stillness of the window with this sample (accelerometer counts conditioned, gyro raw)."""
    n = buf.shape[0]
    half = n // 2
    h, L = int(st[0]), int(st[1])
    old = (buf[h, 0], buf[h, 1], buf[h, 2], buf[h, 3], buf[h, 4])
    buf[h, 0], buf[h, 1], buf[h, 2], buf[h, 3], buf[h, 4] = a0, a1, a2, g0, g1
    for i in range(5):
        v = buf[h, i]
        st[_RS_S1 + i] += v
        st[_RS_S2 + i] += v * v
    if L == n:
        for i in range(5):
            st[_RS_S1 + i] -= old[i]
            st[_RS_S2 + i] -= old[i] * old[i]
    for i in range(3):
        st[_RS_H1 + i] += buf[h, i]
    if min(L, n) + 1 > half:      # the newest half's oldest row leaves it
        m = (h - half) % n
        for i in range(3):
            st[_RS_H1 + i] -= buf[m, i]
    L = min(L + 1, n)
    st[0] = (h + 1) % n
    st[1] = L
    nh = min(L, half)
    st[2] += 1.0
    if st[2] >= 10_000:            # float drift of the running sums
        for i in range(5):
            st[_RS_S1 + i] = ring_fsum(buf, h, L, i, n, False)
            st[_RS_S2 + i] = ring_fsum(buf, h, L, i, n, True)
        for i in range(3):
            st[_RS_H1 + i] = ring_fsum(buf, h, nh, i, n, False)
        st[2] = 0.0
    if L < n:
        st[3] = 0.0
        return False
    m0, m1, m2, m3, m4 = (st[_RS_S1] / n, st[_RS_S1 + 1] / n, st[_RS_S1 + 2] / n, st[_RS_S1 + 3] / n,
                          st[_RS_S1 + 4] / n)
    s0 = math.sqrt(max(st[_RS_S2] / n - m0 * m0, 0.0))
    s1 = math.sqrt(max(st[_RS_S2 + 1] / n - m1 * m1, 0.0))
    s2 = math.sqrt(max(st[_RS_S2 + 2] / n - m2 * m2, 0.0))
    s3 = math.sqrt(max(st[_RS_S2 + 3] / n - m3 * m3, 0.0))
    s4 = math.sqrt(max(st[_RS_S2 + 4] / n - m4 * m4, 0.0))
    two = prm[5]      # x ** 2 as Python computes it (libm pow; robovie.fusion.madgwick P_TWO)
    norm_dev = abs(math.sqrt(math.pow(m0, two) + math.pow(m1, two) + math.pow(m2, two)) / prm[3] - 1.0)
    # a slow rotation hides in the noise of the spread but not in the mean's drift:
    # newest half vs oldest half of the window
    drift = 0.0
    for i in range(3):
        d = abs(st[_RS_H1 + i] / nh - (st[_RS_S1 + i] - st[_RS_H1 + i]) / (n - nh))
        drift = d if i == 0 else max(drift, d)
    rest = (drift <= prm[4] and max(s0, s1, s2) <= prm[0]
            and max(s3, s4) <= prm[1] and norm_dev <= prm[2])
    st[3] = 1.0 if rest else 0.0
    return rest


@njit(numba.void(_A1))
def rest_reset(st):
    st[:] = 0.0


class RestDetector:
    """Stillness from the last N samples: per-axis standard deviation of the accelerometer
    (conditioned counts) and of the gyro's angular-acceleration counts below thresholds,
    and |a| within ``max_norm_dev`` of 1 g. O(1) running sums.

    At rest the true angular velocity is zero, whatever the integrated gyro says.
    Accelerometer samples with a dropped axis (or an exact-zero dropout, §6.1.3) are left
    out of the window. A view over :func:`rest_update`.
    """

    def __init__(self, window_samples: int, max_acc_std_counts: float, max_gyro_std_counts: float,
                 max_norm_dev: float, one_g_counts: float, max_acc_drift_counts: float = math.inf, *,
                 state=None, params=None, buffer=None):
        if int(window_samples) < 4:
            raise ValueError("rest window_samples must be >= 4")
        self.n = int(window_samples)
        self._st = np.zeros(RS_SIZE) if state is None else state
        self._prm = np.zeros(RSP_SIZE) if params is None else params
        self._buf = np.zeros((self.n, 5)) if buffer is None else buffer
        self._prm[:] = (max_acc_std_counts, max_gyro_std_counts, max_norm_dev, one_g_counts,
                        max_acc_drift_counts, 2.0)
        self.reset()

    max_acc_std_counts = property(lambda self: float(self._prm[0]))
    max_gyro_std_counts = property(lambda self: float(self._prm[1]))
    max_norm_dev = property(lambda self: float(self._prm[2]))
    one_g_counts = property(lambda self: float(self._prm[3]))
    max_acc_drift_counts = property(lambda self: float(self._prm[4]))

    @property
    def at_rest(self) -> bool:
        return bool(self._st[3])

    def reset(self) -> None:
        rest_reset(self._st)

    def update(self, acc_counts, gyro_counts) -> bool:
        return rest_update(self._buf, self._st, self._prm, float(acc_counts[0]), float(acc_counts[1]),
                           float(acc_counts[2]), float(gyro_counts[0]), float(gyro_counts[1]))


def map_to_torso(imu_to_torso, v_imu):
    """``v_torso = M @ v_imu`` with the 3x3 mapping (robot model / config owned)."""
    return np.asarray(imu_to_torso, dtype=float) @ np.asarray(v_imu, dtype=float)


def check_mapping(imu_to_torso) -> np.ndarray:
    """Validate a mapping: a proper rotation (orthonormal, det +1) so the gyro maps too."""
    M = np.asarray(imu_to_torso, dtype=float)
    if M.shape != (3, 3) or not np.allclose(M @ M.T, np.eye(3), atol=1e-6) or np.linalg.det(M) < 0:
        raise ValueError(f"imu_to_torso must be a 3x3 proper rotation, got {M.tolist()}")
    return M
