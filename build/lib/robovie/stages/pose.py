"""Where the walk is, from the status variable the bridge reads at the IMU rate (§8.5).

The walk program sets ``status`` before each pose; its changes, sampled at 200 Hz while
poses change at most every 20 ms, date each pose's start to within one IMU period. The
phase at a later instant is then ``(pose_index, now − pose_start)``.
"""
from __future__ import annotations

import math


class PoseTracker:
    def __init__(self, walk, max_age_s: float):
        self.walk = walk
        self.max_age_s = max_age_s
        self.status: int | None = None
        self.pose_index: int | None = None
        self.pose_start_t: float | None = None
        self.last_t: float | None = None
        self.unknown_status = 0

    def on_status(self, t_s: float, status: int) -> None:
        if status != self.status:
            self.status = status
            try:
                self.pose_index = self.walk.pose_index_of_status(status)
            except (KeyError, ValueError, IndexError):
                self.pose_index = None      # 0 = not started, or a walk we were not told of
                self.unknown_status += 1
            self.pose_start_t = t_s
        self.last_t = t_s

    def pose_at(self, now_s: float):
        """``(pose_index, since_s)``, or None: standing erect / walk phase unknown."""
        if self.pose_index is None or self.last_t is None or now_s - self.last_t > self.max_age_s:
            return None
        since = max(0.0, now_s - self.pose_start_t)
        # a pose lasts its transition time; past it the next status must be on its way
        return self.pose_index, min(since, self.walk.poses[self.pose_index].time_s)

    @property
    def fresh(self) -> bool:
        return self.last_t is not None and math.isfinite(self.last_t)
