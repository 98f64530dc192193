"""What the physics board plays: stand erect, blend into the walk, then walk (a ``Motion``).

The thesis initialises with the robot erect and still (§7.1.2, §8.3: 200 samples at rest)
before the walk is started, so a run starts with ``stand_s`` in the erect pose, then
``blend_s`` of a straight-line blend from the erect pose to the walk's first command,
then the walk itself (its own time from 0).  While standing and blending the ``status``
variable reads ``STANDING_STATUS`` (0: no walk pose is playing); from then on the walk's
own statuses, exactly as the walk file gives them.
"""
from __future__ import annotations

STANDING_STATUS = 0


class StandThenWalk:
    def __init__(self, walk, erect_deg: dict, stand_s: float, blend_s: float):
        if stand_s < 0 or blend_s < 0:
            raise ValueError("stand_s and blend_s must be >= 0")
        self.walk = walk
        self.erect_deg = dict(erect_deg)
        self.stand_s = float(stand_s)
        self.blend_s = float(blend_s)
        self.walk_start_s = self.stand_s + self.blend_s
        self._first = walk.joints_deg_at(0.0)

    def walk_time(self, t_s: float) -> float | None:
        """Walk time at board time ``t_s``, or None before the walk starts."""
        return None if t_s < self.walk_start_s else t_s - self.walk_start_s

    def joints_deg_at(self, t_s: float) -> dict:
        if t_s >= self.walk_start_s:
            return self.walk.joints_deg_at(t_s - self.walk_start_s)
        if t_s <= self.stand_s or self.blend_s == 0.0:
            return dict(self.erect_deg)
        x = (t_s - self.stand_s) / self.blend_s
        return {n: (1 - x) * self.erect_deg[n] + x * self._first[n] for n in self._first}

    def pose_at(self, t_s: float) -> tuple[int, float]:
        if t_s < self.walk_start_s:
            return -1, t_s
        return self.walk.pose_at(t_s - self.walk_start_s)

    def status_of(self, pose_index: int) -> int:
        return STANDING_STATUS if pose_index < 0 else self.walk.status_of(pose_index)
