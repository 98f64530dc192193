"""VS-IX001 signal conditioning (SPEC §4, thesis §6.1.3, §8.2.2). Pure stages.

Order for one raw sample: drop failed reads → accel zero/scale → gyro offset and one
integration (the gyro outputs angular *acceleration*) → optional walking-mode bias
removal → IMU → torso axis mapping.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np


def adc_rail_ok(value_counts: float, adc_min_counts: float, adc_max_counts: float) -> bool:
    """False at the 12-bit ADC's rails: a clipped conversion is as wrong as a failed read."""
    return adc_min_counts < value_counts < adc_max_counts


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
        ok = math.isfinite(value_counts) and abs(value_counts) <= threshold_counts
        if not ok:
            self.counts[axis] += 1
        return ok


def condition_accel(raw_counts, zero_counts, one_g_counts):
    """Subtract per-axis zeros, rescale X and Y so 1 g reads like Z (in Z's counts)."""
    raw = np.asarray(raw_counts, dtype=float)
    zero = np.asarray(zero_counts, dtype=float)
    one_g = np.abs(np.asarray(one_g_counts, dtype=float))
    scale = one_g[2] / one_g  # Z keeps its own scale (§6.1.3: "about 1000" per g)
    return (raw - zero) * scale


class GyroIntegrator:
    """Angular acceleration counts → angular velocity, one integration, own Δt per sample.

    ``ω_deg_s += c_p · (g − offset) · Δt`` per axis (§6.1.3). A dropped axis holds its
    velocity for that sample. Δt ≤ 0 or above ``max_gap_s`` adds nothing.
    """

    def __init__(self, offset_counts, scale_deg_per_count_s2, max_gap_s: float = math.inf,
                 leak_tau_s: float = 0.0, max_rate_deg_s: float = 0.0):
        self.offset_counts = np.asarray(offset_counts, dtype=float)
        self.scale_deg_per_count_s2 = np.asarray(scale_deg_per_count_s2, dtype=float)
        self.max_gap_s = max_gap_s
        # robustness (0 = off, the thesis' plain integration): a leak pulls the velocity
        # back to 0 with this time constant; a |ω| above max_rate is a broken integration
        # (a spike or a clipped read integrated) and re-zeroes the velocity.
        self.leak_tau_s = float(leak_tau_s)
        self.max_rate_deg_s = float(max_rate_deg_s)
        self.rate_resets = 0
        self.reset()

    def reset(self, omega_deg_s=None) -> None:
        n = self.offset_counts.shape[0]
        self.omega_deg_s = np.zeros(n) if omega_deg_s is None else np.asarray(omega_deg_s, float).copy()
        self.t_s = None

    def update(self, t_s: float, counts, valid=None) -> np.ndarray:
        counts = np.asarray(counts, dtype=float)
        if self.t_s is not None:
            dt = t_s - self.t_s
            if 0.0 < dt <= self.max_gap_s:
                inc = self.scale_deg_per_count_s2 * (counts - self.offset_counts) * dt
                if valid is not None:
                    inc = np.where(valid, inc, 0.0)
                w = self.omega_deg_s
                if self.leak_tau_s > 0.0:
                    w = w * math.exp(-dt / self.leak_tau_s)
                self.omega_deg_s = w + inc
                if self.max_rate_deg_s > 0.0 and float(np.max(np.abs(self.omega_deg_s))) > self.max_rate_deg_s:
                    self.omega_deg_s = np.zeros_like(self.omega_deg_s)
                    self.rate_resets += 1
        if self.t_s is None or t_s > self.t_s:
            self.t_s = t_s
        return self.omega_deg_s.copy()


class MovingAverageBias:
    """Subtract the mean of the last N samples (the current one included), §8.2.2.

    O(1) per sample: a running sum adds the new sample and drops the one N back (the
    thesis' footnote). Until N samples are in, the mean of those seen so far is used.
    The sum is recomputed exactly every ``resum_every`` samples against float drift.
    """

    def __init__(self, window_samples: int, n_axes: int = 2, resum_every: int = 100_000):
        if int(window_samples) < 1:
            raise ValueError("window_samples must be >= 1")
        self.window_samples = int(window_samples)
        self.n_axes = n_axes
        self.resum_every = resum_every
        self.reset()

    def reset(self) -> None:
        self._buf = deque()
        self._sum = np.zeros(self.n_axes)
        self._since_resum = 0

    def mean(self) -> np.ndarray:
        return self._sum / max(1, len(self._buf))

    def update(self, value) -> np.ndarray:
        v = np.asarray(value, dtype=float)
        self._buf.append(v)
        self._sum = self._sum + v
        if len(self._buf) > self.window_samples:
            self._sum = self._sum - self._buf.popleft()
        self._since_resum += 1
        if self._since_resum >= self.resum_every:
            self._sum = np.sum(np.array(self._buf), axis=0)
            self._since_resum = 0
        return v - self._sum / len(self._buf)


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
    """

    def __init__(self, window_samples: int):
        if int(window_samples) < 1:
            raise ValueError("window_samples must be >= 1")
        self.n = int(window_samples)
        self.reset()

    def reset(self) -> None:
        # (gx, gy, gz, t) rows in plain floats: this runs on every sample of the service
        self._new, self._old = deque(), deque()
        self._s_new, self._s_old = [0.0] * 4, [0.0] * 4
        self._last_dir = None
        self._count = 0

    def update(self, t_s: float, acc=None) -> np.ndarray:
        if acc is not None:
            ax, ay, az = float(acc[0]), float(acc[1]), float(acc[2])
            n = math.sqrt(ax * ax + ay * ay + az * az)
            if n > 0.0 and math.isfinite(n):
                self._last_dir = (ax / n, ay / n, az / n)
        if self._last_dir is None:
            return np.zeros(2)
        row = (*self._last_dir, float(t_s))
        self._new.append(row)
        sn, so = self._s_new, self._s_old
        for i in range(4):
            sn[i] += row[i]
        if len(self._new) > self.n:
            moved = self._new.popleft()
            self._old.append(moved)
            for i in range(4):
                sn[i] -= moved[i]
                so[i] += moved[i]
            if len(self._old) > self.n:
                gone = self._old.popleft()
                for i in range(4):
                    so[i] -= gone[i]
        self._count += 1
        if self._count >= 10_000:            # float drift of the running sums
            self._s_new = [math.fsum(r[i] for r in self._new) for i in range(4)]
            self._s_old = [math.fsum(r[i] for r in self._old) for i in range(4)]
            sn, so = self._s_new, self._s_old
            self._count = 0
        if len(self._old) < self.n:
            return np.zeros(2)
        # the sums stand for the means (same count n): the cross product's scale cancels
        # against the norms
        x1, y1, z1 = so[0], so[1], so[2]
        x2, y2, z2 = sn[0], sn[1], sn[2]
        dt = (sn[3] - so[3]) / self.n
        n1 = math.sqrt(x1 * x1 + y1 * y1 + z1 * z1)
        n2 = math.sqrt(x2 * x2 + y2 * y2 + z2 * z2)
        if not (dt > 0.0 and n1 > 0.0 and n2 > 0.0):
            return np.zeros(2)
        k = -1.0 / (n1 * n2 * dt)
        wx = k * (y1 * z2 - z1 * y2)
        wy = k * (z1 * x2 - x1 * z2)
        return np.array((math.degrees(wx), math.degrees(wy)))


class RestDetector:
    """Stillness from the last N samples: per-axis standard deviation of the accelerometer
    (conditioned counts) and of the gyro's angular-acceleration counts below thresholds,
    and |a| within ``max_norm_dev`` of 1 g. O(1) running sums.

    At rest the true angular velocity is zero, whatever the integrated gyro says.
    Accelerometer samples with a dropped axis (or an exact-zero dropout, §6.1.3) are left
    out of the window.
    """

    def __init__(self, window_samples: int, max_acc_std_counts: float, max_gyro_std_counts: float,
                 max_norm_dev: float, one_g_counts: float, max_acc_drift_counts: float = math.inf):
        if int(window_samples) < 4:
            raise ValueError("rest window_samples must be >= 4")
        self.n = int(window_samples)
        self.max_acc_drift_counts = float(max_acc_drift_counts)
        self.max_acc_std_counts = float(max_acc_std_counts)
        self.max_gyro_std_counts = float(max_gyro_std_counts)
        self.max_norm_dev = float(max_norm_dev)
        self.one_g_counts = float(one_g_counts)
        self.reset()

    def reset(self) -> None:
        # plain-float running sums: this runs on every sample of the service
        self._buf = deque()
        self._half = deque()          # the newest n//2 accelerometer samples
        self._h1 = [0.0] * 3
        self._s1 = [0.0] * 5
        self._s2 = [0.0] * 5
        self._count = 0
        self.at_rest = False

    def update(self, acc_counts, gyro_counts) -> bool:
        v = (float(acc_counts[0]), float(acc_counts[1]), float(acc_counts[2]),
             float(gyro_counts[0]), float(gyro_counts[1]))
        s1, s2, h1 = self._s1, self._s2, self._h1
        self._buf.append(v)
        for i in range(5):
            s1[i] += v[i]
            s2[i] += v[i] * v[i]
        if len(self._buf) > self.n:
            old = self._buf.popleft()
            for i in range(5):
                s1[i] -= old[i]
                s2[i] -= old[i] * old[i]
        self._half.append(v)
        for i in range(3):
            h1[i] += v[i]
        if len(self._half) > self.n // 2:
            gone = self._half.popleft()
            for i in range(3):
                h1[i] -= gone[i]
        self._count += 1
        if self._count >= 10_000:            # float drift of the running sums
            self._s1 = s1 = [math.fsum(r[i] for r in self._buf) for i in range(5)]
            self._s2 = s2 = [math.fsum(r[i] * r[i] for r in self._buf) for i in range(5)]
            self._h1 = h1 = [math.fsum(r[i] for r in self._half) for i in range(3)]
            self._count = 0
        if len(self._buf) < self.n:
            self.at_rest = False
            return False
        n = self.n
        mean = [x / n for x in s1]
        std = [math.sqrt(max(s2[i] / n - mean[i] * mean[i], 0.0)) for i in range(5)]
        norm_dev = abs(math.sqrt(mean[0] ** 2 + mean[1] ** 2 + mean[2] ** 2) / self.one_g_counts - 1.0)
        # a slow rotation hides in the noise of the spread but not in the mean's drift:
        # newest half vs oldest half of the window
        nh = len(self._half)
        drift = max(abs(h1[i] / nh - (s1[i] - h1[i]) / (n - nh)) for i in range(3))
        self.at_rest = bool(drift <= self.max_acc_drift_counts
                            and max(std[:3]) <= self.max_acc_std_counts
                            and max(std[3:]) <= self.max_gyro_std_counts
                            and norm_dev <= self.max_norm_dev)
        return self.at_rest


def map_to_torso(imu_to_torso, v_imu):
    """``v_torso = M @ v_imu`` with the 3x3 mapping (robot model / config owned)."""
    return np.asarray(imu_to_torso, dtype=float) @ np.asarray(v_imu, dtype=float)


def check_mapping(imu_to_torso) -> np.ndarray:
    """Validate a mapping: a proper rotation (orthonormal, det +1) so the gyro maps too."""
    M = np.asarray(imu_to_torso, dtype=float)
    if M.shape != (3, 3) or not np.allclose(M @ M.T, np.eye(3), atol=1e-6) or np.linalg.det(M) < 0:
        raise ValueError(f"imu_to_torso must be a 3x3 proper rotation, got {M.tolist()}")
    return M
