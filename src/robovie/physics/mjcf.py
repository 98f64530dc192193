"""Our own MJCF of the Robovie-X, generated from the robot model data (issue 8).

Why MuJoCo: contact with friction (sliding and torsional), servo torque limits and a
floating base are what decide whether the robot slips, spins or falls on a slope; a
well-kept physics library does that better than hand-written dynamics.

The tree follows :mod:`robovie.kinematics` exactly (so FK of the MJCF equals
``kinematics.sole_in_torso``): torso (origin = IMU, x forward, y left, z up) → per leg
hip roll at ``RobotModel.hip_roll_position_m`` → 34 mm → hip pitch → thigh → knee →
shank → ankle pitch → 48 mm → ankle roll at the sole point G, whose box foot has its
bottom face through G.  Every joint's axis is the robot model's ``axis_in_torso`` (the
motor's positive sense), so a MuJoCo joint angle *is* the motor angle (rad) and zero is
the straight-legged, arms-down pose.  Limits from the robot model; masses from
``defaults.toml`` ``[mass]`` normalised to the model's total mass.

Floors (the floor is a box, its top face the walking surface):
* ``Floor.fixed(pitch, roll)`` — static, tilted in the XML about the start point
  (MuJoCo ignores a static geom's pose changed after loading, so a new slope means a
  new model);
* ``Floor.moving()`` — on a mocap body at ``[floor] pivot_m`` whose pose the body sets
  every step (a plane tilted by hand during the walk);
* ``Floor.flat_then_incline(pitch, roll, edge_x)`` — two boxes: flat for x < edge, then
  inclined from the edge line on.
Tilts use the slope convention of :mod:`robovie.frames` (plane frame → earth =
``robovie.sim.body.plane_matrix(pitch, roll)``; facing uphill = negative pitch).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robovie.config import load_core_defaults
from robovie.frames import matrix_to_quat
from robovie.sim.body import plane_matrix

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")
SIDES = ("left", "right")
LEG = ("hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")


def load_physics_config(path=None, overrides: dict | None = None) -> dict:
    """``defaults.toml``, merged with an optional TOML file and a dict (by section)."""
    return load_core_defaults(DEFAULTS_PATH, path, overrides)


@dataclass(frozen=True)
class Floor:
    kind: str                      # fixed | moving | flat_then_incline
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    edge_x_m: float = 0.0

    @classmethod
    def fixed(cls, pitch_rad=0.0, roll_rad=0.0):
        return cls("fixed", float(pitch_rad), float(roll_rad))

    @classmethod
    def moving(cls):
        return cls("moving")

    @classmethod
    def flat_then_incline(cls, pitch_rad, roll_rad, edge_x_m):
        return cls("flat_then_incline", float(pitch_rad), float(roll_rad), float(edge_x_m))


def link_names() -> list[str]:
    """The robot's bodies as :func:`build_mjcf` writes them, in model order (the torso first)."""
    arm = ("upper_arm", "upper_arm_roll", "forearm")
    leg = ("hip", "thigh", "shank", "ankle", "foot")
    return (["torso", "head"] + [f"{s}_{k}" for s in SIDES for k in arm]
            + [f"{s}_{k}" for s in SIDES for k in leg])


def _v(a) -> str:
    return " ".join(f"{float(x):.9g}" for x in a)


def _quat_of(R) -> str:
    return _v(matrix_to_quat(R))


def mass_split(cfg: dict, total_kg: float) -> dict:
    """Per-body masses (kg), shares of ``[mass]`` scaled to ``total_kg``."""
    m = cfg["mass"]
    per_robot = (m["torso"] + m["head"] + 2 * (m["upper_arm"] + m["forearm"])
                 + 2 * (m["hip"] + m["thigh"] + m["shank"] + m["ankle"] + m["foot"]))
    k = total_kg / per_robot
    return {name: float(v) * k for name, v in m.items()}


def _floor_xml(cfg: dict, floor: Floor, start_x: float) -> str:
    f, c = cfg["floor"], cfg["contact"]
    half = np.asarray(f["half_size_m"], dtype=float)
    common = (f'condim="{int(c["condim"])}" friction="{_v(c["friction"])}" solref="{_v(c["solref"])}" '
              f'solimp="{_v(c["solimp"])}" margin="{c["margin_m"]}" contype="1" conaffinity="3" '
              f'rgba="{_v(f["rgba"])}"')
    size = f'size="{_v(half)}"'
    if floor.kind == "fixed":
        R = plane_matrix(floor.pitch_rad, floor.roll_rad)
        origin = np.array([start_x, 0.0, 0.0])
        centre = origin + R @ np.array([0.0, 0.0, -half[2]])
        return f'<geom name="floor" type="box" {size} pos="{_v(centre)}" quat="{_quat_of(R)}" {common}/>'
    if floor.kind == "moving":
        pivot = np.asarray(f["pivot_m"], dtype=float)
        return (f'<body name="floor_body" mocap="true" pos="{_v(pivot)}">'
                f'<geom name="floor" type="box" {size} pos="0 0 {-half[2]:.9g}" {common}/></body>')
    if floor.kind == "flat_then_incline":
        e = floor.edge_x_m
        flat = (f'<geom name="floor" type="box" size="{_v([half[0], half[1], half[2]])}" '
                f'pos="{_v([e - half[0], 0.0, -half[2]])}" {common}/>')
        R = plane_matrix(floor.pitch_rad, floor.roll_rad)
        centre = np.array([e, 0.0, 0.0]) + R @ np.array([half[0], 0.0, -half[2]])
        incl = (f'<geom name="floor_incline" type="box" {size} pos="{_v(centre)}" '
                f'quat="{_quat_of(R)}" {common}/>')
        return flat + "\n    " + incl
    raise ValueError(f"unknown floor kind {floor.kind!r}")


def _joint(model, name: str, cfg: dict) -> str:
    j = model.joints[name]
    s = cfg["servo"]
    damping = float(s["stall_torque_nm"]) / float(s["no_load_speed_rad_s"])   # back-EMF
    return (f'<joint name="{name}" type="hinge" axis="{_v(j.axis_in_torso)}" limited="true" '
            f'range="{math.radians(j.min_deg):.9g} {math.radians(j.max_deg):.9g}" '
            f'damping="{damping:.9g}" armature="{float(s["armature_kg_m2"]):.9g}" '
            f'frictionloss="{float(s["frictionloss_nm"]):.9g}"/>')


def _capsule(length_m: float, radius_m: float, mass_kg: float, name: str) -> str:
    return (f'<geom name="{name}" type="capsule" fromto="0 0 0 0 0 {-length_m:.9g}" size="{radius_m:.9g}" '
            f'mass="{mass_kg:.9g}" contype="2" conaffinity="0" rgba="0.85 0.85 0.9 1"/>')


def build_mjcf(model=None, cfg: dict | None = None, floor: Floor | None = None) -> str:
    """The MJCF text of the robot on ``floor`` (default: flat fixed floor)."""
    if model is None:
        from robovie.robot_model import load_robot_model
        model = load_robot_model()
    cfg = cfg or load_physics_config()
    floor = floor or Floor.fixed()
    g, c, sim = cfg["geometry"], cfg["contact"], cfg["sim"]
    m = mass_split(cfg, model.mass_kg)
    leg = model.leg
    r = float(g["limb_radius_m"])
    foot_half = np.asarray(g["foot_half_m"], dtype=float)
    foot_geom_common = (f'condim="{int(c["condim"])}" friction="{_v(c["friction"])}" '
                        f'solref="{_v(c["solref"])}" solimp="{_v(c["solimp"])}" margin="{c["margin_m"]}" '
                        f'contype="1" conaffinity="1"')

    def leg_xml(side: str) -> str:
        n = {k: f"{side}_{k}" for k in LEG}
        hip = model.hip_roll_position_m(side)
        foot_c = [float(g["foot_center_x_m"]), 0.0, foot_half[2]]
        return f"""
      <body name="{side}_hip" pos="{_v(hip)}">
        {_joint(model, n["hip_roll"], cfg)}
        {_capsule(leg.hip_roll_to_pitch_m, r, m["hip"], side + "_hip_geom")}
        <body name="{side}_thigh" pos="0 0 {-leg.hip_roll_to_pitch_m:.9g}">
          {_joint(model, n["hip_pitch"], cfg)}
          {_capsule(leg.thigh_m, r, m["thigh"], side + "_thigh_geom")}
          <body name="{side}_shank" pos="0 0 {-leg.thigh_m:.9g}">
            {_joint(model, n["knee"], cfg)}
            {_capsule(leg.shank_m, r, m["shank"], side + "_shank_geom")}
            <body name="{side}_ankle" pos="0 0 {-leg.shank_m:.9g}">
              {_joint(model, n["ankle_pitch"], cfg)}
              {_capsule(leg.ankle_to_sole_m - 2 * foot_half[2] - r, r, m["ankle"], side + "_ankle_geom")}
              <body name="{side}_foot" pos="0 0 {-leg.ankle_to_sole_m:.9g}">
                {_joint(model, n["ankle_roll"], cfg)}
                <site name="{side}_sole" pos="0 0 0" size="0.003"/>
                <geom name="{side}_foot_geom" type="box" size="{_v(foot_half)}" pos="{_v(foot_c)}"
                      mass="{m["foot"]:.9g}" {foot_geom_common} rgba="0.3 0.3 0.35 1"/>
              </body>
            </body>
          </body>
        </body>
      </body>"""

    def arm_xml(side: str) -> str:
        sy = 1.0 if side == "left" else -1.0
        sh = np.asarray(g["shoulder_m"], dtype=float) * np.array([1.0, sy, 1.0])
        return f"""
      <body name="{side}_upper_arm" pos="{_v(sh)}">
        {_joint(model, side + "_shoulder_pitch", cfg)}
        <geom name="{side}_shoulder_geom" type="sphere" size="{r:.9g}" mass="{0.5 * m["upper_arm"]:.9g}"
              contype="2" conaffinity="0" rgba="0.85 0.85 0.9 1"/>
        <body name="{side}_upper_arm_roll" pos="0 0 0">
          {_joint(model, side + "_shoulder_roll", cfg)}
          {_capsule(float(g["upper_arm_m"]), r, 0.5 * m["upper_arm"], side + "_upper_arm_geom")}
          <body name="{side}_forearm" pos="0 0 {-float(g["upper_arm_m"]):.9g}">
            {_joint(model, side + "_elbow", cfg)}
            {_capsule(float(g["forearm_m"]), r, m["forearm"], side + "_forearm_geom")}
          </body>
        </body>
      </body>"""

    s = cfg["servo"]
    torque = float(s["stall_torque_nm"])
    actuators = "\n    ".join(
        f'<motor name="{name}" joint="{name}" gear="1" ctrllimited="true" ctrlrange="{-torque:.9g} {torque:.9g}"/>'
        for name in model.joints)
    start_x = float(cfg["start"]["x_m"])
    height = leg.full_length_m - model.hip_midpoint_from_imu_m[2]
    return f"""<mujoco model="robovie_x">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{float(sim["timestep_s"]):.9g}" integrator="{sim["integrator"]}" gravity="0 0 {-float(sim["gravity_m_s2"]):.9g}"/>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light name="sun" pos="0 -1 2" dir="0 0.5 -1" directional="true"/>
    {_floor_xml(cfg, floor, start_x)}
    <body name="torso" pos="{start_x:.9g} 0 {height:.9g}">
      <freejoint name="root"/>
      <site name="imu" pos="0 0 0" size="0.004"/>
      <geom name="torso_geom" type="box" size="{_v(g["torso_half_m"])}" pos="{_v(g["torso_center_m"])}"
            mass="{m["torso"]:.9g}" contype="2" conaffinity="0" rgba="0.9 0.9 0.95 1"/>
      <body name="head" pos="0 0 0">
        {_joint(model, "head_yaw", cfg)}
        <geom name="head_geom" type="box" size="{_v(g["head_half_m"])}" pos="{_v(g["head_center_m"])}"
              mass="{m["head"]:.9g}" contype="2" conaffinity="0" rgba="0.2 0.4 0.8 1"/>
      </body>{arm_xml("left")}{arm_xml("right")}{leg_xml("left")}{leg_xml("right")}
    </body>
  </worldbody>
  <actuator>
    {actuators}
  </actuator>
  <sensor>
    <accelerometer name="imu_acc" site="imu"/>
    <gyro name="imu_gyro" site="imu"/>
  </sensor>
</mujoco>
"""
