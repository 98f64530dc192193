"""A simulated camera-based visual gyroscope (SPEC §1, thesis §6.1, §9) from the truth."""
from __future__ import annotations

import collections
import math

import numpy as np

from robovie.frames import quat_from_roll_pitch, quat_multiply, quat_normalize


class VisualGyroSim:
    """A camera-like absolute orientation from the simulator's truth (pure): sampled at
    ``rate_hz``, delivered ``latency_s`` later with ``noise_deg`` of error, stamped with
    its capture time."""

    def __init__(self, rate_hz: float, latency_s: float, noise_deg: float, seed: int):
        self.period_s, self.latency_s = 1.0 / rate_hz, latency_s
        self.noise_rad = math.radians(noise_deg)
        self.rng = np.random.default_rng(seed)
        self._next_capture = None
        self._pending: collections.deque = collections.deque()

    def on_truth(self, t_s: float, quat_wxyz) -> None:
        if self._next_capture is None:
            self._next_capture = t_s
        if t_s >= self._next_capture:
            self._next_capture += self.period_s * max(1, math.floor((t_s - self._next_capture) / self.period_s) + 1)
            e = self.rng.normal(0.0, self.noise_rad, 2)
            noisy = quat_multiply(quat_from_roll_pitch(e[0], e[1]), quat_normalize(quat_wxyz))
            self._pending.append((t_s, noisy / np.linalg.norm(noisy)))

    def due(self, now_s: float) -> list[tuple[float, list[float]]]:
        out = []
        while self._pending and self._pending[0][0] + self.latency_s <= now_s:
            t, q = self._pending.popleft()
            out.append((t, [float(x) for x in q]))
        return out

