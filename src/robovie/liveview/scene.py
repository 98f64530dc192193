"""The live 3D scene as plain dicts in the field names of Foxglove's well-known schemas
(``foxglove.FrameTransform``, ``foxglove.SceneUpdate`` and their parts), so this module is
pure (no SDK, no Zenoh) and the tool only converts the dicts (:func:`robovie.liveview.
server.to_sdk`).

Frames (all children of ``world``, the earth frame: z up, heading arbitrary, see
:mod:`robovie.frames`):

* ``torso`` — the fused orientation (robovie/orient), placed so that the midpoint of the
  two soles (forward kinematics of the commanded joints plus offsets) sits at the origin;
* ``torso_true`` — the simulator's truth (robovie/sim/truth), placed the same way;
* ``ground`` — the ground plane's tilt: the simulator's plane when it publishes truth,
  otherwise the slope estimate;
* ``ground_estimated`` — the slope estimate (robovie/slope).

A slope is the roll/pitch of a flat sole on the ground (frames.py), so a plane's frame is
``quat_from_roll_pitch(slope_roll, slope_pitch)``: + pitch = the ground falls away ahead,
+ roll = the left side higher.

Entities: the plane (a thin box in ``ground``), the robot as boxes in ``torso`` (torso,
head, and each leg link between the joints of :func:`robovie.kinematics.leg_chain_in_torso`,
the soles), and the slope estimate as an arrow in ``ground_estimated`` pointing downhill,
its length proportional to the inclination. Sizes are display choices (the ``[scene]``
section of the tool's defaults), not the robot's data.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from robovie import kinematics
from robovie.frames import matrix_to_quat, quat_from_roll_pitch, quat_normalize, quat_to_matrix

WORLD = "world"
TORSO = "torso"
TORSO_TRUE = "torso_true"
GROUND = "ground"
GROUND_ESTIMATED = "ground_estimated"
FRAMES = (TORSO, TORSO_TRUE, GROUND, GROUND_ESTIMATED)


@dataclass(frozen=True)
class SceneStyle:
    """Display sizes and colours (from the tool's ``[scene]`` config section)."""

    torso_size_m: tuple[float, float, float]
    head_size_m: tuple[float, float, float]
    link_width_m: float
    foot_size_m: tuple[float, float, float]
    plane_size_m: float
    plane_thickness_m: float
    arrow_m_per_deg: float
    arrow_max_m: float
    robot_rgba: tuple[float, float, float, float]
    plane_rgba: tuple[float, float, float, float]
    arrow_rgba: tuple[float, float, float, float]
    arrow_not_ready_rgba: tuple[float, float, float, float]

    @classmethod
    def from_config(cls, s: Mapping) -> "SceneStyle":
        return cls(**{k: (tuple(float(x) for x in v) if isinstance(v, list) else float(v))
                      for k, v in s.items() if k in cls.__dataclass_fields__})


def timestamp(t_s: float) -> dict:
    sec = int(math.floor(t_s))
    return {"sec": sec, "nsec": min(999_999_999, int(round((t_s - sec) * 1e9)))}


def _vec(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q_wxyz) -> dict:
    """A [w, x, y, z] quaternion (the project's order) in Foxglove's {x, y, z, w}."""
    w, x, y, z = (float(c) for c in quat_normalize(q_wxyz))
    return {"x": x, "y": y, "z": z, "w": w}


def _pose(R: np.ndarray, p) -> dict:
    return {"position": _vec(p), "orientation": _quat(matrix_to_quat(R))}


def _color(rgba) -> dict:
    return dict(zip("rgba", (float(c) for c in rgba)))


def plane_quat_wxyz(slope_pitch_deg: float, slope_roll_deg: float) -> np.ndarray:
    """The frame of a plane of that slope (earth ← plane)."""
    return quat_from_roll_pitch(math.radians(slope_roll_deg), math.radians(slope_pitch_deg))


_CHAINS: dict = {}     # the last pose's chains: one scene asks for them three times


def _leg_chains(model, joints_deg: Mapping[str, float]) -> dict:
    full = {**model.erect_pose_deg, **joints_deg}
    key = (id(model), tuple(sorted(full.items())))
    got = _CHAINS.get(key)
    if got is None:
        got = {side: kinematics.leg_chain_in_torso(model, side, kinematics.leg_joints_rad(model, side, full))
               for side in kinematics.SIDES}
        _CHAINS.clear()
        _CHAINS[key] = got
    return got


def feet_midpoint_m(model, joints_deg: Mapping[str, float]) -> np.ndarray:
    """Midpoint of the two sole points G in the torso frame (m)."""
    chains = _leg_chains(model, joints_deg)
    return 0.5 * (chains["left"][-1][1] + chains["right"][-1][1])


def robot_cubes(model, joints_deg: Mapping[str, float], style: SceneStyle) -> list[dict]:
    """``foxglove.CubePrimitive`` dicts of the robot in the torso frame: torso, head, and
    per leg the hip block, thigh, shank, ankle link and sole, in the pose of ``joints_deg``
    (motor degrees; missing joints take the erect pose)."""
    color = _color(style.robot_rgba)
    eye = np.eye(3)
    hip_mid = np.asarray(model.hip_midpoint_from_imu_m, dtype=float)
    tx, ty, tz = style.torso_size_m
    # the torso box spans from the hips up; the head sits on it
    torso_c = hip_mid + np.array([0.0, 0.0, tz / 2])
    head_c = hip_mid + np.array([0.0, 0.0, tz + style.head_size_m[2] / 2])
    cubes = [{"pose": _pose(eye, torso_c), "size": _vec(style.torso_size_m), "color": color},
             {"pose": _pose(eye, head_c), "size": _vec(style.head_size_m), "color": color}]
    w = style.link_width_m
    for side, chain in _leg_chains(model, joints_deg).items():
        for (R, p), (_R2, p2) in zip(chain[:-1], chain[1:]):
            length = float(np.linalg.norm(p2 - p))
            if length <= 0.0:
                continue
            # the link runs along -z of the joint's rotation, from p to the next point
            cubes.append({"pose": _pose(R, 0.5 * (p + p2)), "size": _vec((w, w, length)), "color": color})
        R_sole, g = chain[-1]
        fx, fy, fz = style.foot_size_m
        centre = g + R_sole @ np.array([0.0, 0.0, fz / 2])   # the sole's underside at G
        cubes.append({"pose": _pose(R_sole, centre), "size": _vec((fx, fy, fz)), "color": color})
    return cubes


def placed_transform(t_s: float, child: str, q_wxyz, model, joints_deg) -> dict:
    """``foxglove.FrameTransform`` world → a torso frame of orientation ``q_wxyz``, the
    soles' midpoint at the world origin (the robot stands on the plane through it)."""
    R = quat_to_matrix(q_wxyz)
    return {"timestamp": timestamp(t_s), "parent_frame_id": WORLD, "child_frame_id": child,
            "translation": _vec(-R @ feet_midpoint_m(model, joints_deg)), "rotation": _quat(q_wxyz)}


def plane_transform(t_s: float, child: str, slope_pitch_deg: float, slope_roll_deg: float) -> dict:
    return {"timestamp": timestamp(t_s), "parent_frame_id": WORLD, "child_frame_id": child,
            "translation": _vec((0.0, 0.0, 0.0)),
            "rotation": _quat(plane_quat_wxyz(slope_pitch_deg, slope_roll_deg))}


def frame_transforms(t_s: float, model, joints_deg, orient: dict | None, slope: dict | None,
                     truth: dict | None) -> dict:
    """A ``foxglove.FrameTransforms`` dict from the latest bus messages (each may be None)."""
    out = []
    if orient is not None:
        out.append(placed_transform(t_s, TORSO, orient["quat_wxyz"], model, joints_deg))
    if truth is not None:
        out.append(placed_transform(t_s, TORSO_TRUE, truth["torso_quat_wxyz"], model, joints_deg))
        out.append(plane_transform(t_s, GROUND, truth["plane_pitch_deg"], truth["plane_roll_deg"]))
    if slope is not None:
        out.append(plane_transform(t_s, GROUND_ESTIMATED, slope["slope_pitch_deg"], slope["slope_roll_deg"]))
        if truth is None:
            out.append(plane_transform(t_s, GROUND, slope["slope_pitch_deg"], slope["slope_roll_deg"]))
    return {"transforms": out}


def slope_arrow(slope: dict, style: SceneStyle) -> dict | None:
    """``foxglove.ArrowPrimitive`` in ``ground_estimated``: downhill, length ∝ inclination
    (None on a level estimate: no direction to show)."""
    pitch, roll = slope["slope_pitch_deg"], slope["slope_roll_deg"]
    incl_deg = math.hypot(pitch, roll)
    if incl_deg < 1e-3:
        return None
    yaw = math.atan2(-roll, pitch)       # + pitch: downhill ahead (+x); + roll: downhill right (-y)
    length = min(style.arrow_max_m, style.arrow_m_per_deg * incl_deg)
    q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    rgba = style.arrow_rgba if slope.get("ready") else style.arrow_not_ready_rgba
    return {"pose": {"position": _vec((0.0, 0.0, style.plane_thickness_m)), "orientation": _quat(q)},
            "shaft_length": 0.8 * length, "shaft_diameter": style.link_width_m,
            "head_length": 0.2 * length, "head_diameter": 2.5 * style.link_width_m,
            "color": _color(rgba)}


def scene_update(t_s: float, model, joints_deg, slope: dict | None, style: SceneStyle) -> dict:
    """A ``foxglove.SceneUpdate`` dict: the plane, the robot, the slope arrow."""
    ts = timestamp(t_s)
    s = style.plane_size_m
    plane = {"pose": {"position": _vec((0.0, 0.0, -style.plane_thickness_m / 2)),
                      "orientation": _quat((1.0, 0.0, 0.0, 0.0))},
             "size": _vec((s, s, style.plane_thickness_m)), "color": _color(style.plane_rgba)}
    entities = [
        {"timestamp": ts, "frame_id": GROUND, "id": "plane", "frame_locked": True, "cubes": [plane]},
        {"timestamp": ts, "frame_id": TORSO, "id": "robot", "frame_locked": True,
         "cubes": robot_cubes(model, joints_deg, style)},
    ]
    arrow = slope_arrow(slope, style) if slope is not None else None
    entities.append({"timestamp": ts, "frame_id": GROUND_ESTIMATED, "id": "slope_estimate",
                     "frame_locked": True, "arrows": [arrow] if arrow else []})
    return {"entities": entities}


def commanded_joints_deg(model, walk, pose, offsets_deg: Mapping[str, float] | None) -> dict:
    """The joints the board is commanding without a simulator's truth: the walk's pose at
    ``pose = (pose_index, since_s)`` (the corrector's :class:`robovie.stages.pose.
    PoseTracker`), or the erect pose, plus the corrector's offsets."""
    base = dict(model.erect_pose_deg) if pose is None or walk is None \
        else walk.joints_deg_at(walk.time_of(*pose))
    for name, off in (offsets_deg or {}).items():
        if name in base:
            base[name] = base[name] + off
    return base
