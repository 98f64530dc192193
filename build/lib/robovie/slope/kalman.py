"""The §8.3 slope Kalman filter and its initialisation from samples at rest.

State x = [slope about X (roll), slope about Y (pitch)] in degrees; A = I₂, C = I₂ (eq. 8.1).
"""
from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter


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
    """filterpy KalmanFilter with F = H = I₂; Q, R diagonal (deg², same value on both axes)."""

    def __init__(self, q_deg2: float, r_deg2: float):
        self.kf = KalmanFilter(dim_x=2, dim_z=2)
        self.kf.F = np.eye(2)
        self.kf.H = np.eye(2)
        self.set_noise(q_deg2, r_deg2)
        self.initialised = False

    def set_noise(self, q_deg2: float, r_deg2: float) -> None:
        for k, v in (("q_deg2", q_deg2), ("r_deg2", r_deg2)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{k} must be finite and > 0, got {v!r}")
        self.kf.Q = np.eye(2) * float(q_deg2)
        self.kf.R = np.eye(2) * float(r_deg2)

    def initialise(self, mean_deg, var_deg2) -> None:
        self.kf.x = np.asarray(mean_deg, dtype=float).reshape(2, 1).copy()
        self.kf.P = np.diag(np.asarray(var_deg2, dtype=float))  # §8.3 eq. 8.2
        self.initialised = True

    def predict(self) -> None:
        self.kf.predict()

    def update(self, z_deg) -> None:
        self.kf.update(np.asarray(z_deg, dtype=float).reshape(2, 1))

    @property
    def x(self) -> np.ndarray:
        return self.kf.x.ravel()

    @property
    def var(self) -> np.ndarray:
        return np.diag(self.kf.P).copy()
