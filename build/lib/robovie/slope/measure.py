"""§7.1.4 measurement model: plane inclination = torso orientation ⊗ predicted sole orientation.

The feet are assumed flat on the ground and the joints assumed at their last command (the
robot has no joint feedback), so the sole → torso rotation comes from forward kinematics of
the commanded joints: the walk's (or standing pose's) value at this instant **plus the
offsets in force**. Using the offsets is what keeps the estimate from collapsing to zero
once the corrector has straightened the torso.
"""
from __future__ import annotations

import math

import numpy as np

from robovie import frames

SIDES = ("left", "right")


def sole_quats_in_torso(model, joints_deg, feet: str = "both"):
    """Sole → torso quaternions [w,x,y,z] of the requested feet from FK (robovie.kinematics)."""
    from robovie import kinematics  # colleague's module; imported lazily
    sides = SIDES if feet == "both" else (feet,)
    if feet not in ("both", "left", "right"):
        raise ValueError(f"feet must be both, left or right, got {feet!r}")
    out = []
    for side in sides:
        q_rad = kinematics.leg_joints_rad(model, side, joints_deg)
        R, _p = kinematics.sole_in_torso(model, side, q_rad)
        out.append(frames.matrix_to_quat(R))
    return out


def average_quats(quats) -> np.ndarray:
    """Normalised sum in one hemisphere: exact for equal inputs, fine for nearby ones."""
    acc = np.zeros(4)
    ref = quats[0]
    for q in quats:
        acc += q if float(np.dot(q, ref)) >= 0 else -q
    return frames.quat_normalize(acc)


def measure_slope(model, torso_quat, joints_deg, feet: str = "both") -> tuple[float, float]:
    """(slope_pitch_rad, slope_roll_rad) of the plane under the chosen feet (§7.1.4).

    ``torso_quat``: torso → earth [w,x,y,z]; ``joints_deg``: commanded joints incl. offsets,
    motor convention. q_sole→earth = q_torso→earth ⊗ q_sole→torso; roll/pitch as in
    :mod:`robovie.frames` (slope pitch + = ground falls away ahead, roll + = left higher).
    """
    q_st = average_quats(sole_quats_in_torso(model, joints_deg, feet))
    q_se = frames.quat_multiply(frames.quat_normalize(torso_quat), q_st)
    roll, pitch = frames.roll_pitch_from_quat(q_se)
    if not (math.isfinite(roll) and math.isfinite(pitch)):
        raise ValueError("non-finite slope")
    return pitch, roll
