"""Visual gyroscope input (thesis §6.1, §9 future work; SPEC §1).

A camera gives an absolute, drift-free orientation at < 20 Hz, stamped with its capture
time (≈ 50 ms before it arrives). It takes the role Madgwick gives the magnetometer: a
heading and drift-free reference. Latency is handled by keeping a short history of the
filter's estimates: the visual orientation is compared with the estimate *at the capture
time*, and that error (a rotation in the earth frame, which the gyro propagation since
then leaves unchanged to first order) corrects the current estimate. An integral term
on the same error, in the sensor frame, estimates the gyro bias.

Without visual updates the wrapped filter behaves exactly as it does alone (the bias
estimate stays zero). With a heading-free mode (``thesis``/``projected``) only the
inclination part of the error is used; ``full`` mode also takes the heading.
"""
from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np

from robovie.frames import quat_conjugate, quat_multiply, quat_normalize, quat_to_matrix, remove_heading
from robovie import jit
from robovie.fusion.madgwick import OrientationFilter, filter_quat, filter_set_quat


def _rotvec_of(q):
    """Rotation vector (rad) of a unit quaternion, shortest way round."""
    q = q if q[0] >= 0 else -q
    s = math.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if s < 1e-12:
        return np.zeros(3)
    return (2.0 * math.atan2(s, q[0]) / s) * np.asarray(q[1:], float)


def _quat_of(rv):
    th = float(np.linalg.norm(rv))
    if th < 1e-12:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = np.asarray(rv, float) / th
    return np.concatenate([[math.cos(th / 2)], math.sin(th / 2) * axis])


class VisualGyroFilter:
    """Wraps an :class:`OrientationFilter`; ``visual_update`` fuses a delayed absolute quat.

    ``gain`` (1/s-free, per visual sample): share of the orientation error removed at each
    visual update. ``bias_gain`` (per visual sample): share of the error rate taken into the
    gyro-bias estimate. ``history_s``: how far back a capture time may be.
    """

    def __init__(self, filt: OrientationFilter, gain: float = 0.3, bias_gain: float = 0.05,
                 history_s: float = 0.5, max_bias_rad_s: float = 0.5):
        jit.load(filter_quat, filter_set_quat)   # visual_update's, at the start (robovie/jit.py)
        self.filter = filt
        self.gain = float(gain)
        self.bias_gain = float(bias_gain)
        self.history_s = float(history_s)
        self.max_bias_rad_s = float(max_bias_rad_s)
        self.bias_rad_s = np.zeros(3)
        self._hist_t = deque()
        self._hist_q = deque()
        self._last_visual_t = None
        self.heading_free = filt.mode != "full"

    @property
    def quat(self):
        return self.filter.quat

    def update(self, t_s, gyro_rad_s, acc):
        g = np.asarray(gyro_rad_s, float) - self.bias_rad_s
        if self.heading_free:
            g[2] = gyro_rad_s[2]   # no z gyro to debias, nothing observable about it here
        q = self.filter.update(t_s, g, acc)
        if self.filter.status != "rejected":
            self.record(t_s, q)
        return q

    def record(self, t_s: float, q) -> None:
        """Keep the filter's estimate q at t_s (FusionCore's kernel runs the filter, with the
        bias removed as ``update`` removes it, and hands each estimate here)."""
        self._hist_t.append(float(t_s))
        self._hist_q.append(q)
        while self._hist_t and self._hist_t[0] < t_s - self.history_s:
            self._hist_t.popleft()
            self._hist_q.popleft()

    def _estimate_at(self, t_s):
        if not self._hist_t:
            return None
        ts = list(self._hist_t)
        i = bisect.bisect_left(ts, t_s)
        if i == 0:
            return self._hist_q[0] if abs(ts[0] - t_s) < 1e-3 else None
        if i >= len(ts):
            return self._hist_q[-1]
        # nearest neighbour: the IMU runs 10x faster than the camera
        return self._hist_q[i] if ts[i] - t_s < t_s - ts[i - 1] else self._hist_q[i - 1]

    def visual_update(self, t_capture_s: float, quat_wxyz) -> bool:
        """Fuse an absolute orientation captured at ``t_capture_s``; False if unusable."""
        q_vis = np.asarray(quat_wxyz, float)
        if not np.all(np.isfinite(q_vis)) or not math.isfinite(t_capture_s) or not self.filter.initialised:
            return False
        q_vis = quat_normalize(q_vis)
        q_then = self._estimate_at(t_capture_s)
        if q_then is None:
            return False
        if self.heading_free:
            q_vis = remove_heading(q_vis)
            q_then = remove_heading(q_then)
        # earth-frame error e with q_vis = e ⊗ q_then
        e = quat_multiply(q_vis, quat_conjugate(q_then))
        rv_earth = _rotvec_of(e)
        # correct the current estimate by a share of it (earth-frame left multiplication)
        q_now = self.filter.quat
        q_new = quat_normalize(quat_multiply(_quat_of(self.gain * rv_earth), q_now))
        if self.heading_free:
            q_new = remove_heading(q_new)
        self.filter.q = tuple(q_new.tolist())
        # gyro bias: the error in the sensor frame, per second since the last visual sample
        if self._last_visual_t is not None and t_capture_s > self._last_visual_t:
            dt = t_capture_s - self._last_visual_t
            R_then = quat_to_matrix(q_then)
            rv_sensor = R_then.T @ rv_earth
            self.bias_rad_s = self.bias_rad_s - self.bias_gain * rv_sensor / dt
            self.bias_rad_s = np.clip(self.bias_rad_s, -self.max_bias_rad_s, self.max_bias_rad_s)
        self._last_visual_t = t_capture_s
        # the stored history is now stale by the applied correction: shift it too
        corr = _quat_of(self.gain * rv_earth)
        self._hist_q = deque(quat_normalize(quat_multiply(corr, qh)) for qh in self._hist_q)
        return True

