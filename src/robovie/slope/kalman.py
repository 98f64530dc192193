"""The §8.3 slope Kalman filter and its initialisation from samples at rest.

State x = [slope about X (roll), slope about Y (pitch)] in degrees; A = I₂, C = I₂ (eq. 8.1).

The filter's arithmetic is compiled (robovie.jit, issue 18) over a state array: the slope
estimator's kernel (robovie.slope.kernel) calls the same functions inside its one compiled
per-sample path, and :class:`SlopeKalman` is a view over them and its array (its own, or a
slice of the estimator's state), so the algorithm has one source.
"""
from __future__ import annotations

import math

import numpy as np

from robovie.jit import njit, numba

# the filter's state array: x (2), P's diagonal (2), q, r, initialised
KF_X, KF_P, KF_Q, KF_R, KF_INIT = 0, 2, 4, 5, 6
KF_SIZE = 7

_A1 = numba.float64[::1]
_F8 = numba.float64


@njit(numba.void(_A1, numba.int64))
def kf_predict(S, o):
    """``P ← 1·P + Q`` per axis (filterpy's order, see SlopeKalman)."""
    q = S[o + KF_Q]
    S[o + KF_P] = 1.0 * S[o + KF_P] + q
    S[o + KF_P + 1] = 1.0 * S[o + KF_P + 1] + q


@njit(numba.void(_A1, numba.int64, _F8, _F8))
def kf_update(S, o, z0, z1):
    """``S = P + R``, ``K = P·(1/S)``, ``x ← x + K (z − x)``, ``P ← (1 − K) P (1 − K) + K R K``."""
    r = S[o + KF_R]
    for i in range(2):
        zi = z0 if i == 0 else z1
        xi, pi = S[o + KF_X + i], S[o + KF_P + i]
        k = pi * (1.0 / (pi + r))
        S[o + KF_X + i] = xi + k * (zi - xi)
        ik = 1.0 - k
        S[o + KF_P + i] = ik * pi * ik + k * r * k


@njit(numba.void(_A1, numba.int64, _F8, _F8))
def kf_reset(S, o, q, r):
    """A new, uninitialised filter with noise (q, r): x = 0, P = 1."""
    S[o + KF_X] = S[o + KF_X + 1] = 0.0
    S[o + KF_P] = S[o + KF_P + 1] = 1.0
    S[o + KF_Q], S[o + KF_R] = q, r
    S[o + KF_INIT] = 0.0


def check_noise(q_deg2: float, r_deg2: float) -> tuple[float, float]:
    for k, v in (("q_deg2", q_deg2), ("r_deg2", r_deg2)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{k} must be finite and > 0, got {v!r}")
    return float(q_deg2), float(r_deg2)


class RestInitializer:
    """Collects ``samples`` measurements at rest; §8.3 state = mean, P0 = diag(variances).

    A batch whose central 95 % range on either axis exceeds ``max_range_deg`` is rejected
    (the robot moved) and collection starts again; ``rejections`` counts those.

    The samples are kept in ``buffer`` (``samples`` × 2) with the count in ``state[index]``:
    the slope estimator's kernel fills the same array; the decision on a full batch
    (:meth:`decide`, numpy's percentile, mean and variance) runs here, once per batch.
    """

    def __init__(self, samples: int, max_range_deg: float, ddof: int = 1, *, buffer=None, state=None,
                 index: int = 0):
        if samples < 2:
            raise ValueError("init.samples must be ≥ 2 (a variance needs two samples)")
        self.samples = int(samples)
        self.max_range_deg = float(max_range_deg)
        self.ddof = int(ddof)
        self.rejections = 0
        self.buffer = np.zeros((self.samples, 2)) if buffer is None else buffer
        self._state = np.zeros(1) if state is None else state
        self._i = int(index)

    def reset(self) -> None:
        self._state[self._i] = 0.0

    @property
    def count(self) -> int:
        return int(self._state[self._i])

    def add(self, roll_deg: float, pitch_deg: float, max_range_deg: float | None = None):
        """Add one sample; returns (mean[2], var[2]) when a still batch is complete, else None.
        ``max_range_deg`` overrides the stillness limit for this batch (walking)."""
        n = self.count
        self.buffer[n, 0], self.buffer[n, 1] = roll_deg, pitch_deg
        self._state[self._i] = n + 1
        if n + 1 < self.samples:
            return None
        return self.decide(max_range_deg)

    def decide(self, max_range_deg: float | None = None):
        """The full batch's verdict (the count back to 0): (mean[2], var[2]), or None."""
        a = self.buffer[:self.samples].copy()
        self._state[self._i] = 0.0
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
    independent scalar filters (issue 18: a general matrix Kalman filter on 2×2 numpy arrays
    cost ~40 µs per update), compiled (:func:`kf_predict`, :func:`kf_update`). Each step is
    written as filterpy's ``KalmanFilter`` evaluates it (tests/unit/test_slope_kalman.py
    compares the two): predict ``P ← 1·P + Q``; update ``S = P + R``, ``K = P·(1/S)``,
    ``x ← x + K (z − x)``, ``P ← (1 − K) P (1 − K) + K R K`` (Joseph form).

    ``state``/``offset``: a view over another array (the slope estimator's state)."""

    def __init__(self, q_deg2: float, r_deg2: float, *, state=None, offset: int = 0):
        self._s = np.zeros(KF_SIZE) if state is None else state
        self._o = int(offset)
        q, r = check_noise(q_deg2, r_deg2)
        kf_reset(self._s, self._o, q, r)

    @property
    def initialised(self) -> bool:
        return self._s[self._o + KF_INIT] != 0.0

    def set_noise(self, q_deg2: float, r_deg2: float) -> None:
        q, r = check_noise(q_deg2, r_deg2)
        self._s[self._o + KF_Q], self._s[self._o + KF_R] = q, r

    def initialise(self, mean_deg, var_deg2) -> None:
        x = np.asarray(mean_deg, dtype=float).reshape(2).tolist()
        p = np.asarray(var_deg2, dtype=float).reshape(2).tolist()   # §8.3 eq. 8.2: P0 = diag(variances)
        o = self._o
        self._s[o + KF_X], self._s[o + KF_X + 1] = x
        self._s[o + KF_P], self._s[o + KF_P + 1] = p
        self._s[o + KF_INIT] = 1.0

    def predict(self) -> None:
        kf_predict(self._s, self._o)

    def update(self, z_deg) -> None:
        z0, z1 = (float(v) for v in z_deg)
        kf_update(self._s, self._o, z0, z1)

    @property
    def x(self) -> np.ndarray:
        return self._s[self._o + KF_X:self._o + KF_X + 2].copy()

    @property
    def var(self) -> np.ndarray:
        return self._s[self._o + KF_P:self._o + KF_P + 2].copy()

    @property
    def P(self) -> np.ndarray:
        """The 2×2 covariance (diagonal: the axes never couple)."""
        return np.diag(self.var)

    @property
    def Q(self) -> np.ndarray:
        return np.eye(2) * self._s[self._o + KF_Q]

    @property
    def R(self) -> np.ndarray:
        return np.eye(2) * self._s[self._o + KF_R]
