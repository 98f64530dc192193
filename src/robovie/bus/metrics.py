"""Rates and rate-limited logging for the service loop and the bus tools."""
from __future__ import annotations

import collections
import logging
import time


class RateLimitedLog:
    """At most one line per reason per ``period_s``; says how many were suppressed."""

    def __init__(self, logger: logging.Logger, period_s: float):
        self.logger, self.period_s = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: collections.Counter = collections.Counter()

    def __call__(self, level: int, reason: str, message: str) -> None:
        now = time.monotonic()
        if now - self._last.get(reason, -1e9) < self.period_s:
            self._suppressed[reason] += 1
            return
        n = self._suppressed.pop(reason, 0)
        self._last[reason] = now
        self.logger.log(level, "%s%s", message, f" (+{n} similar suppressed)" if n else "")


class RateMeter:
    """Recent rate of events (Hz) over the last ``window_s``."""

    def __init__(self, window_s: float = 2.0, maxlen: int = 2048):
        self.window_s = window_s
        self._times: collections.deque = collections.deque(maxlen=maxlen)

    def mark(self, now: float) -> None:
        self._times.append(now)

    def rate(self, now: float) -> float:
        ts = [t for t in self._times if now - t <= self.window_s]
        if len(ts) < 2:
            return 0.0
        return (len(ts) - 1) / max(ts[-1] - ts[0], 1e-9)

