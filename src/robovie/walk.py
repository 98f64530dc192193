"""The walk the board plays, and the commanded joints at any instant (SPEC §7, thesis §8.5).

A walk is what RobovieMaker 2 authors: a cyclic list of poses, each reached over its own
transition time; the board interpolates the poses with a periodic cubic spline (§8.5)
and, in the thesis' walk program, sets the ``status`` variable before each pose.  The PC
cannot read the joints, so it rebuilds the command from this file, the same spline, and
the status value (which pose is playing) plus the time since it changed.

Walk file format (TOML, ``robovie/data/walks/<name>.toml``)::

    name = "default"                 # optional, defaults to the file stem
    description = "..."              # optional
    [[pose]]                         # one table per pose, in playing order (cyclic)
    name = "right_swing_1"           # free text
    status = 1                       # value the walk program writes to `status` before
                                     # this pose starts (integer, unique in the walk)
    time_s = 0.125                   # transition time: the pose is reached time_s after
                                     # it starts (> 0)
    [pose.joints_deg]                # motor angles (deg, motor convention) for any of the
    left_knee = 75.2                 # 17 joints; missing joints take the erect pose
                                     # (robot_model.erect_pose_deg)

Timing: pose ``k`` starts at ``start_k = sum(time_s of poses 0..k-1)`` and is reached at
``start_k + time_s_k``; the period is the sum of all times.  During ``[start_k, end_k)``
the command moves from pose ``k-1`` (cyclically, pose ``n-1`` for ``k = 0``) to pose
``k``; so at ``t = 0`` the command equals the last pose.
"""
from __future__ import annotations

import bisect
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from robovie.config import loads_toml
from robovie.robot_model import RobotModel, load_robot_model

BUILTIN_WALKS = ("default", "standing")
_BUILTIN_FILES = {"default": "default_walk.toml", "standing": "standing.toml"}


class WalkFileError(ValueError):
    """A walk file is malformed; the message names the file, pose and field."""


class PeriodicCubicSpline:
    """C² periodic cubic spline through ``values[i]`` at ``knots_s[i]`` (vector valued).

    ``knots_s`` has ``n`` strictly increasing times starting at 0; the period closes the
    last segment back onto the first value.  Fitted once (one ``n × n`` cyclic solve for
    all columns); evaluation is a bisect plus Horner's rule per column.
    """

    def __init__(self, knots_s, values, period_s: float):
        x = np.asarray(knots_s, dtype=float)
        y = np.asarray(values, dtype=float)
        if y.ndim == 1:
            y = y[:, None]
        n = len(x)
        if n < 1 or y.shape[0] != n:
            raise ValueError("need one value row per knot")
        if x[0] != 0.0 or np.any(np.diff(x) <= 0) or not period_s > x[-1]:
            raise ValueError("knots must start at 0, increase strictly and stay below the period")
        xs = np.append(x, period_s)
        h = np.diff(xs)                                   # segment lengths, n of them
        y_next = np.roll(y, -1, axis=0)
        slope = (y_next - y) / h[:, None]
        # Cyclic tridiagonal system for the second derivatives M (periodic end conditions,
        # §8.5: "s_{n-1}(x_n) = s_1(x_1) and the same for the derivatives").
        A = np.zeros((n, n))
        rhs = np.zeros_like(y)
        for i in range(n):
            hp, hi = h[i - 1], h[i]
            A[i, (i - 1) % n] += hp
            A[i, i] += 2.0 * (hp + hi)
            A[i, (i + 1) % n] += hi
            rhs[i] = 6.0 * (slope[i] - slope[i - 1])
        M = np.linalg.solve(A, rhs)
        M_next = np.roll(M, -1, axis=0)
        # s_i(u) = d + c u + b u² + a u³, u = t - x_i   (thesis eq. 8.4)
        self._coef = np.stack([
            (M_next - M) / (6.0 * h[:, None]),
            0.5 * M,
            slope - h[:, None] * (2.0 * M + M_next) / 6.0,
            y,
        ], axis=1)                                         # (n, 4, columns)
        self._starts = [float(v) for v in x]
        self.period_s = float(period_s)
        # the same coefficients per segment as plain floats, (a, b, c, d) per column: values_at's
        # Horner in float arithmetic is numpy's elementwise one, operation for operation (IEEE,
        # no FMA), without numpy's dispatch on 17 values (issue 18 step 6: 18 → ~5 µs per call)
        self._rows = [list(zip(*(self._coef[i, k].tolist() for k in range(4)))) for i in range(n)]

    def segment(self, t_s: float) -> tuple[int, float]:
        """(segment index, time since its start) of ``t_s`` taken modulo the period."""
        t = math.fmod(float(t_s), self.period_s)
        if t < 0.0:
            t += self.period_s
        if t >= self.period_s:   # fmod rounding of a negative tiny t
            t = 0.0
        i = bisect.bisect_right(self._starts, t) - 1
        return i, t - self._starts[i]

    def values_at(self, t_s: float) -> list[float]:
        """Every column's value at ``t_s`` as a list of floats: ``self(t_s).tolist()``, bit for bit."""
        i, u = self.segment(t_s)
        return [((a * u + b) * u + c) * u + d for a, b, c, d in self._rows[i]]

    def __call__(self, t_s: float, column: int | None = None, nu: int = 0) -> np.ndarray:
        """Value (``nu = 0``) or ``nu``-th derivative (1, 2, 3) at ``t_s``."""
        i, u = self.segment(t_s)
        a, b, c, d = self._coef[i] if column is None else self._coef[i, :, column]
        if nu == 0:
            return ((a * u + b) * u + c) * u + d
        if nu == 1:
            return (3.0 * a * u + 2.0 * b) * u + c
        if nu == 2:
            return 6.0 * a * u + 2.0 * b
        if nu == 3:
            return 6.0 * a
        raise ValueError(f"derivative order must be 0..3, got {nu}")


@dataclass(frozen=True)
class Pose:
    name: str
    status: int
    time_s: float                        # transition time to reach this pose
    joints_deg: Mapping[str, float]      # all 17 joints, board order


class Walk:
    """A loaded walk: poses, timing and the commanded joints at any time."""

    def __init__(self, name: str, poses: list[Pose], joint_names: tuple[str, ...], description: str = ""):
        if not poses:
            raise ValueError("a walk needs at least one pose")
        self.name = name
        self.description = description
        self.poses = tuple(poses)
        self.joint_names = tuple(joint_names)
        self._column = {n: i for i, n in enumerate(self.joint_names)}
        times = [p.time_s for p in self.poses]
        self.period_s = float(sum(times))
        self._starts = [0.0]
        for t in times[:-1]:
            self._starts.append(self._starts[-1] + t)
        # value at start_k is the pose reached just before: pose k-1 (cyclic)
        values = [[self.poses[k - 1].joints_deg[n] for n in self.joint_names] for k in range(len(self.poses))]
        self.spline = PeriodicCubicSpline(self._starts, values, self.period_s)
        self._status_to_index = {p.status: k for k, p in enumerate(self.poses)}

    # -- commanded joints ---------------------------------------------------------------
    def joints_deg_at(self, t_s: float) -> dict[str, float]:
        """Commanded motor angles (deg) of all joints at walk time ``t_s`` (periodic)."""
        return dict(zip(self.joint_names, self.spline.values_at(t_s)))

    def joint_deg_at(self, name: str, t_s: float) -> float:
        try:
            column = self._column[name]
        except KeyError:
            raise KeyError(f"unknown joint {name!r}") from None
        return float(self.spline(t_s, column))

    def joints_deg_derivative_at(self, t_s: float, nu: int = 1) -> dict[str, float]:
        """``nu``-th time derivative (deg/s^nu) of the command at ``t_s``."""
        return dict(zip(self.joint_names, self.spline(t_s, nu=nu).tolist()))

    # -- phase and status ---------------------------------------------------------------
    def pose_start_s(self, pose_index: int) -> float:
        return self._starts[self._check_index(pose_index)]

    def pose_time_s(self, pose_index: int) -> float:
        """Walk time at which pose ``pose_index`` is reached (end of its transition)."""
        k = self._check_index(pose_index)
        return self._starts[k] + self.poses[k].time_s

    def pose_at(self, t_s: float) -> tuple[int, float]:
        """(index of the pose playing at ``t_s``, seconds since it started)."""
        return self.spline.segment(t_s)

    def time_of(self, pose_index: int, since_s: float) -> float:
        """Walk time ``since_s`` after pose ``pose_index`` started (inverse of pose_at
        for ``0 <= since_s < time_s``); the walk is periodic, so any value evaluates."""
        return self._starts[self._check_index(pose_index)] + float(since_s)

    def status_of(self, pose_index: int) -> int:
        return self.poses[self._check_index(pose_index)].status

    def pose_index_of_status(self, status: int) -> int:
        try:
            return self._status_to_index[int(status)]
        except KeyError:
            raise KeyError(f"walk {self.name!r} has no pose with status {status!r}; "
                           f"statuses: {sorted(self._status_to_index)}") from None

    def _check_index(self, pose_index: int) -> int:
        if not 0 <= pose_index < len(self.poses):
            raise IndexError(f"pose index {pose_index} outside 0..{len(self.poses) - 1}")
        return int(pose_index)


def load_walk(name_or_path, model: RobotModel | None = None) -> Walk:
    """Load ``"default"``, ``"standing"`` or a walk file path."""
    model = load_robot_model() if model is None else model
    if isinstance(name_or_path, str) and name_or_path in _BUILTIN_FILES:
        src = resources.files("robovie").joinpath("data/walks", _BUILTIN_FILES[name_or_path])
        stem = name_or_path
    else:
        src = Path(name_or_path)
        stem = src.stem
        if not src.is_file():
            raise WalkFileError(f"no walk {name_or_path!r}: not a built-in ({', '.join(BUILTIN_WALKS)}) "
                                f"nor an existing file")
    try:
        data = loads_toml(src.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise WalkFileError(f"{src}: not valid TOML: {e}") from None
    try:
        return walk_from_dict(data, model, default_name=stem)
    except WalkFileError as e:
        raise WalkFileError(f"{src}: {e}") from None


def walk_from_dict(data: Mapping, model: RobotModel, default_name: str = "walk") -> Walk:
    """Build a :class:`Walk` from parsed walk-file data (see module docstring)."""
    raw_poses = data.get("pose")
    if not isinstance(raw_poses, list) or not raw_poses:
        raise WalkFileError("no [[pose]] tables: a walk needs at least one pose")
    poses: list[Pose] = []
    seen_status: dict[int, int] = {}
    for k, raw in enumerate(raw_poses):
        where = f"pose {k} ({raw.get('name', '?')!r})"
        unknown_keys = set(raw) - {"name", "status", "time_s", "joints_deg"}
        if unknown_keys:
            raise WalkFileError(f"{where}: unknown keys {sorted(unknown_keys)}")
        for key in ("status", "time_s"):
            if key not in raw:
                raise WalkFileError(f"{where}: missing {key!r}")
        status = raw["status"]
        if not isinstance(status, int) or isinstance(status, bool):
            raise WalkFileError(f"{where}: status must be an integer, got {status!r}")
        if status in seen_status:
            raise WalkFileError(f"{where}: status {status} already used by pose {seen_status[status]}")
        seen_status[status] = k
        time_s = raw["time_s"]
        if isinstance(time_s, bool) or not isinstance(time_s, (int, float)) or not (
                math.isfinite(time_s) and time_s > 0):
            raise WalkFileError(f"{where}: time_s must be a positive number of seconds, got {time_s!r}")
        joints = dict(model.erect_pose_deg)
        for name, value in dict(raw.get("joints_deg", {})).items():
            if name not in model.joints:
                raise WalkFileError(f"{where}: unknown joint {name!r}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise WalkFileError(f"{where}: {name} must be a number of degrees, got {value!r}")
            j = model.joints[name]
            if not j.min_deg <= value <= j.max_deg:
                raise WalkFileError(f"{where}: {name} = {value} deg outside its limits "
                                    f"[{j.min_deg}, {j.max_deg}]")
            joints[name] = float(value)
        poses.append(Pose(str(raw.get("name", f"pose_{k}")), status, float(time_s),
                          MappingProxyType({n: joints[n] for n in model.joints})))
    return Walk(str(data.get("name", default_name)), poses, tuple(model.joints),
                str(data.get("description", "")))
