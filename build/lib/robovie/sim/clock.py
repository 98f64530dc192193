"""Time sources for the simulated board: real monotonic time, or a manual clock that
tests and lockstep runs advance explicitly."""
from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_s(self) -> float: ...


class MonotonicClock:
    """Seconds since construction, from time.monotonic()."""

    def __init__(self):
        self._t0 = time.monotonic()

    def now_s(self) -> float:
        return time.monotonic() - self._t0


class ManualClock:
    """A clock that only moves when told to."""

    def __init__(self, t_s: float = 0.0):
        self._t_s = float(t_s)

    def now_s(self) -> float:
        return self._t_s

    def advance(self, dt_s: float) -> float:
        if dt_s < 0:
            raise ValueError(f"time cannot go backwards (dt_s={dt_s})")
        self._t_s += dt_s
        return self._t_s

    def set(self, t_s: float) -> None:
        if t_s < self._t_s:
            raise ValueError(f"time cannot go backwards ({t_s} < {self._t_s})")
        self._t_s = float(t_s)
