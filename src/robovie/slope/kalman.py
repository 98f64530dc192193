"""The §8.3 slope Kalman filter and its initialisation from samples at rest.

State x = [slope about X (roll), slope about Y (pitch)] in degrees; A = I₂, C = I₂ (eq. 8.1).
"""
from __future__ import annotations

import math

import numpy as np


class RestInitializer:
    """Collects ``samples`` measurements at rest; §8.3 state = mean, P0 = diag(variances).

    A batch whose central 95 % range on either axis exceeds ``max_range_deg`` is rejected
    (the robot moved) and collection starts again; ``rejections`` counts those.
    """

    def __init__(self, samples: int, max_range_deg: float, ddof: int = 1):
        if samples < 2:
            raise ValueError("init.samples must be ≥ 2 (a variance needs two samples)")
        self.samples = int(samples)
        self.max_range_deg = float(max_range_deg)
        self.ddof = int(ddof)
        self.rejections = 0
        self._buf: list[tuple[float, float]] = []

    def reset(self) -> None:
        self._buf.clear()

    @property
    def count(self) -> int:
        return len(self._buf)

    def add(self, roll_deg: float, pitch_deg: float, max_range_deg: float | None = None):
        """Add one sample; returns (mean[2], var[2]) when a still batch is complete, else None.
        ``max_range_deg`` overrides the stillness limit for this batch (walking)."""
        self._buf.append((roll_deg, pitch_deg))
        if len(self._buf) < self.samples:
            return None
        a = np.asarray(self._buf)
        self._buf.clear()
        limit = self.max_range_deg if max_range_deg is None else float(max_range_deg)
        # The central 95 % of the batch, not its extremes: a USB stall makes the orientation
        # filter jump for a sample or two, which is not the robot moving.
        lo, hi = np.percentile(a, [2.5, 97.5], axis=0)
        if np.any(hi - lo > limit):
            self.rejections += 1  # moved during the capture: restart (§8.3 "a robot immobile")
            return None
        return a.mean(axis=0), a.var(axis=0, ddof=self.ddof)


class SlopeKalman:
    """§8.3 eq. 8.1 with A = C = I₂ and Q, R diagonal (the same value on both axes): two
    independent scalar filters, in plain float math (issue 18: a general matrix Kalman filter
    on 2×2 numpy arrays cost ~40 µs per update). Each step is written as filterpy's
    ``KalmanFilter`` evaluates it (tests/unit/test_slope_kalman.py compares the two):
    predict ``P ← 1·P + Q``; update ``S = P + R``, ``K = P·(1/S)``, ``x ← x + K (z − x)``,
    ``P ← (1 − K) P (1 − K) + K R K`` (Joseph form)."""

    def __init__(self, q_deg2: float, r_deg2: float):
        self._x = [0.0, 0.0]
        self._p = [1.0, 1.0]
        self.set_noise(q_deg2, r_deg2)
        self.initialised = False

    def set_noise(self, q_deg2: float, r_deg2: float) -> None:
        for k, v in (("q_deg2", q_deg2), ("r_deg2", r_deg2)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be finite and > 0, got {v!r}")
        self._q, self._r = float(q_deg2), float(r_deg2)

    def initialise(self, mean_deg, var_deg2) -> None:
        x = np.asarray(mean_deg, dtype=float).reshape(2).tolist()
        p = np.asarray(var_deg2, dtype=float).reshape(2).tolist()   # §8.3 eq. 8.2: P0 = diag(variances)
        self._x, self._p = x, p
        self.initialised = True

    def predict(self) -> None:
        q = self._q
        self._p = [1.0 * p + q for p in self._p]

    def update(self, z_deg) -> None:
        z0, z1 = (float(v) for v in z_deg)
        r = self._r
        x, p = [], []
        for zi, xi, pi in ((z0, self._x[0], self._p[0]), (z1, self._x[1], self._p[1])):
            k = pi * (1.0 / (pi + r))
            x.append(xi + k * (zi - xi))
            ik = 1.0 - k
            p.append(ik * pi * ik + k * r * k)
        self._x, self._p = x, p

    @property
    def x(self) -> np.ndarray:
        return np.array(self._x)

    @property
    def var(self) -> np.ndarray:
        return np.array(self._p)

    @property
    def P(self) -> np.ndarray:
        """The 2×2 covariance (diagonal: the axes never couple)."""
        return np.diag(self._p)

    @property
    def Q(self) -> np.ndarray:
        return np.eye(2) * self._q

    @property
    def R(self) -> np.ndarray:
        return np.eye(2) * self._r
