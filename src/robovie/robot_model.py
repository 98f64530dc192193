"""The Robovie-X as data: joints, limits, offset variables, leg geometry, IMU mounting.

Everything numeric lives in ``robovie/data/robovie_x.toml`` (documented there); this
module loads and validates it.  The erect pose (§7.1.1) is computed at load from the leg
IK, not typed in.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from robovie import kinematics
from robovie.config import loads_toml
from robovie.joints import JOINT_NAMES  # noqa: F401  (re-exported: the board's joints, in board order)
from robovie.kinematics import LegGeometry  # noqa: F401  (re-exported: the model's leg)

AXES = ("pitch", "roll", "yaw")
SIDES = ("left", "right", "center")
_AXIS_COMPONENT = {"roll": 0, "pitch": 1, "yaw": 2}


class RobotModelError(ValueError):
    """The robot model file is malformed or inconsistent."""


@dataclass(frozen=True)
class Joint:
    name: str
    side: str                  # left / right / center
    axis: str                  # pitch / roll / yaw
    min_deg: float
    max_deg: float
    servo_units_per_deg: float
    offset_var: int            # user variable the walk program adds to this motor
    axis_in_torso: tuple[float, float, float] = (0.0, 0.0, 1.0)  # erect pose

    def clamp_deg(self, value_deg: float) -> float:
        return min(self.max_deg, max(self.min_deg, float(value_deg)))


@dataclass(frozen=True, eq=False)  # holds arrays: identity equality
class RobotModel:
    joints: Mapping[str, Joint]                 # board order
    leg: LegGeometry
    erect_pose_deg: Mapping[str, float]
    status_var: int
    imu_vars: Mapping[str, int] = field(default_factory=dict)  # accel_x..gyro_y -> 129..133
    imu_axes_in_torso: np.ndarray = field(default_factory=lambda: np.eye(3))
    hip_midpoint_from_imu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    erect_leg_shortening_m: float = 0.0
    mass_kg: float = 0.0
    dimensions_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    user_var_range: tuple[int, int] = (66, 128)

    def leg_joint_names(self, side: str) -> tuple[str, ...]:
        """The 5 joint names of a leg: hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll."""
        if side not in kinematics.SIDES:
            raise ValueError(f"leg side must be 'left' or 'right', got {side!r}")
        return tuple(f"{side}_{j}" for j in kinematics.LEG_JOINTS)

    def clamp_deg(self, name: str, value_deg: float) -> float:
        return self._joint(name).clamp_deg(value_deg)

    def offset_var_of(self, name: str) -> int:
        return self._joint(name).offset_var

    def _joint(self, name: str) -> Joint:
        try:
            return self.joints[name]
        except KeyError:
            raise KeyError(f"unknown joint {name!r}; known: {', '.join(self.joints)}") from None

    def hip_roll_position_m(self, side: str) -> np.ndarray:
        """Hip-roll joint of ``side`` relative to the torso origin (IMU), torso frame."""
        if side not in kinematics.SIDES:
            raise ValueError(f"leg side must be 'left' or 'right', got {side!r}")
        lateral = 0.5 * self.leg.hip_spacing_m * (1.0 if side == "left" else -1.0)
        return np.asarray(self.hip_midpoint_from_imu_m, dtype=float) + np.array([0.0, lateral, 0.0])

    def erect_foot_pose(self, side: str) -> kinematics.FootPose:
        """§7.1.1: sole flat, directly under the hip-roll joint, leg shortened."""
        del side  # same for both legs
        return kinematics.FootPose(0.0, 0.0, -(self.leg.full_length_m - self.erect_leg_shortening_m))

    def imu_to_torso(self, v_imu) -> np.ndarray:
        """A vector measured in IMU axes, expressed in the torso frame (§6.1.3)."""
        return self.imu_axes_in_torso @ np.asarray(v_imu, dtype=float)


def _default_path():
    return resources.files("robovie").joinpath("data/robovie_x.toml")


def load_robot_model(path=None) -> RobotModel:
    """Load and validate the robot model (default: the packaged ``robovie_x.toml``)."""
    src = _default_path() if path is None else Path(path)
    try:
        data = loads_toml(src.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise RobotModelError(f"{src}: not valid TOML: {e}") from None
    try:
        return _build(data)
    except RobotModelError as e:
        raise RobotModelError(f"{src}: {e}") from None
    except KeyError as e:
        raise RobotModelError(f"{src}: missing key {e.args[0]!r}") from None


def _unit_vector(value, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or abs(np.linalg.norm(v) - 1.0) > 1e-9:
        raise RobotModelError(f"{what} must be a unit 3-vector, got {value!r}")
    return v


def _build(data: dict) -> RobotModel:
    vars_ = data["vars"]
    lo, hi = int(vars_["user_min"]), int(vars_["user_max"])

    joints: dict[str, Joint] = {}
    used_vars: dict[int, str] = {}

    def claim(var: int, owner: str) -> None:
        if not lo <= var <= hi:
            raise RobotModelError(f"{owner}: variable {var} outside the user range {lo}-{hi}")
        if var in used_vars:
            raise RobotModelError(f"{owner}: variable {var} already used by {used_vars[var]}")
        used_vars[var] = owner

    for raw in data["joint"]:
        name = raw["name"]
        if name not in JOINT_NAMES:
            raise RobotModelError(f"unknown joint {name!r}")
        if name in joints:
            raise RobotModelError(f"joint {name!r} listed twice")
        side, axis = raw["side"], raw["axis"]
        if side not in SIDES:
            raise RobotModelError(f"joint {name!r}: unknown side {side!r} (one of {SIDES})")
        if axis not in AXES:
            raise RobotModelError(f"joint {name!r}: unknown axis {axis!r} (one of {AXES})")
        expected_side = name.split("_", 1)[0] if name.split("_", 1)[0] in ("left", "right") else "center"
        if side != expected_side:
            raise RobotModelError(f"joint {name!r}: side {side!r}, its name says {expected_side!r}")
        direction = _unit_vector(raw["axis_in_torso"], f"joint {name!r} axis_in_torso")
        if abs(abs(direction[_AXIS_COMPONENT[axis]]) - 1.0) > 1e-9:
            raise RobotModelError(f"joint {name!r}: axis_in_torso {list(direction)} is not a {axis} axis")
        min_deg, max_deg = float(raw["min_deg"]), float(raw["max_deg"])
        if not (math.isfinite(min_deg) and math.isfinite(max_deg)) or min_deg > max_deg:
            raise RobotModelError(f"joint {name!r}: min_deg {min_deg} > max_deg {max_deg}")
        units = float(raw["servo_units_per_deg"])
        if not units > 0:
            raise RobotModelError(f"joint {name!r}: servo_units_per_deg must be > 0, got {units}")
        var = raw["offset_var"]
        if not isinstance(var, int):
            raise RobotModelError(f"joint {name!r}: offset_var must be an integer, got {var!r}")
        claim(var, f"joint {name!r} offset_var")
        joints[name] = Joint(name, side, axis, min_deg, max_deg, units, var,
                             tuple(float(c) for c in direction))
    missing = [n for n in JOINT_NAMES if n not in joints]
    if missing:
        raise RobotModelError(f"missing joints: {', '.join(missing)}")
    joints = {n: joints[n] for n in JOINT_NAMES}  # canonical board order

    # The leg axes must match the motor sign convention the IK implements (§5.2-5.3).
    for side in kinematics.SIDES:
        for short in kinematics.LEG_JOINTS:
            name = f"{side}_{short}"
            expected = kinematics.motor_axis_in_torso(side, short)
            if not np.allclose(joints[name].axis_in_torso, expected):
                raise RobotModelError(
                    f"joint {name!r}: axis_in_torso {list(joints[name].axis_in_torso)} disagrees "
                    f"with the kinematics' motor convention {list(expected)}")

    status_var = vars_["status"]
    claim(status_var, "status variable")
    imu_vars = {k: int(vars_[k]) for k in ("accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y")}

    imu = data["imu"]
    imu_axes = np.column_stack([_unit_vector(imu[f"{a}_in_torso"], f"imu {a}_in_torso")
                                for a in ("x", "y", "z")])
    if abs(np.linalg.det(imu_axes) - 1.0) > 1e-9:
        raise RobotModelError("imu axes must form a right-handed orthonormal frame")

    leg_raw = data["leg"]
    leg = LegGeometry(*(float(leg_raw[k]) for k in (
        "hip_roll_to_pitch_m", "thigh_m", "shank_m", "ankle_to_sole_m", "hip_spacing_m")))
    if min(leg.hip_roll_to_pitch_m, leg.thigh_m, leg.shank_m, leg.ankle_to_sole_m, leg.hip_spacing_m) <= 0:
        raise RobotModelError(f"leg lengths must be positive: {leg}")
    hip_mid = tuple(float(c) for c in leg_raw["hip_midpoint_from_imu_m"])
    if len(hip_mid) != 3:
        raise RobotModelError("leg.hip_midpoint_from_imu_m must have 3 components")

    erect = data["erect"]
    shortening = float(erect["leg_shortening_m"])
    if not 0.0 <= shortening < leg.thigh_m + leg.shank_m - abs(leg.thigh_m - leg.shank_m):
        raise RobotModelError(f"erect.leg_shortening_m {shortening} not reachable")

    robot = data["robot"]
    model = RobotModel(
        joints=MappingProxyType(joints), leg=leg, erect_pose_deg=MappingProxyType({}),
        status_var=status_var, imu_vars=MappingProxyType(imu_vars), imu_axes_in_torso=imu_axes,
        hip_midpoint_from_imu_m=hip_mid, erect_leg_shortening_m=shortening,
        mass_kg=float(robot["mass_kg"]), dimensions_m=tuple(float(d) for d in robot["dimensions_m"]),
        user_var_range=(lo, hi))

    pose = {"head_yaw": float(erect["head_yaw_deg"])}
    for side in kinematics.SIDES:
        for part in ("shoulder_pitch", "shoulder_roll", "elbow"):
            pose[f"{side}_{part}"] = float(erect[f"{part}_deg"])
        leg_rad = kinematics.leg_ik(leg, side, model.erect_foot_pose(side))
        pose = kinematics.with_leg_joints_deg(model, side, pose, leg_rad)
    pose = {n: pose[n] for n in JOINT_NAMES}
    for name, value in pose.items():
        j = joints[name]
        if not j.min_deg <= value <= j.max_deg:
            raise RobotModelError(f"erect pose: {name} = {value:.3f} deg outside [{j.min_deg}, {j.max_deg}]")
    object.__setattr__(model, "erect_pose_deg", MappingProxyType(pose))
    return model
