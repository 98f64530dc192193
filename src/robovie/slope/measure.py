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

from robovie import frames, kinematics
from robovie import kinematics_kernel as kk
from robovie.jit import njit, numba

SIDES = ("left", "right")


def sole_quats_in_torso(model, joints_deg, feet: str = "both"):
    """Sole → torso quaternions [w,x,y,z] of the requested feet from FK (robovie.kinematics)."""
    sides = SIDES if feet == "both" else (feet,)
    if feet not in ("both", "left", "right"):
        raise ValueError(f"feet must be both, left or right, got {feet!r}")
    out = []
    for side in sides:
        q_rad = kinematics.leg_joints_rad(model, side, joints_deg)
        R, _p = kinematics.sole_in_torso(model, side, q_rad)
        out.append(frames.matrix_to_quat(R))
    return out


# MP, the measurement's parameters: per leg (left, right) the chain's geometry G
# (robovie.kinematics_kernel.leg_chain_k) and the five motor signs, then which feet
MP_G, MP_SIGN, MP_FEET = 0, 14, 24
MP_SIZE = 25
FEET = ("both", "left", "right")

_F8 = numba.float64
_A1 = numba.float64[::1]


def measure_params(model, feet: str = "both") -> np.ndarray:
    """MP of :func:`measure_k` for ``model`` and ``feet``."""
    if feet not in FEET:
        raise ValueError(f"feet must be both, left or right, got {feet!r}")
    rows = []
    for side in SIDES:       # kinematics_kernel.leg_chain_k's G: the hip-roll joint, then the links
        g = model.leg
        rows.append(np.asarray(model.hip_roll_position_m(side), dtype=float).tolist()
                    + [g.hip_roll_to_pitch_m, g.thigh_m, g.shank_m, g.ankle_to_sole_m])
    signs = [[float(kinematics.MOTOR_SIGN[side][j]) for j in kinematics.LEG_JOINTS] for side in SIDES]
    return np.array(rows[0] + rows[1] + signs[0] + signs[1] + [float(FEET.index(feet))])


@njit(numba.types.Tuple((numba.boolean, _F8, _F8))(_A1, _A1, _F8, _F8, _F8, _F8, numba.float64[:, ::1]))
def measure_k(MP, LEG, qw, qx, qy, qz, CH):
    """(ok, slope_pitch_rad, slope_roll_rad): :func:`measure_slope` on ``LEG`` = the commanded
    motor angles (deg) of the left leg's five joints then the right's (kinematics.LEG_JOINTS
    order; the unused leg's are not read). ``CH`` is scratch (5 × 12). ok false where the
    Python path raised (a zero norm, a non-finite slope). The compiled twin of
    :func:`sole_quats_in_torso`, the soles' average in one hemisphere and frames' product and
    angles (robovie.kinematics_kernel says why a twin; tests/unit/test_slope_kernel.py pins it)."""
    feet = int(MP[MP_FEET])
    rw = rx = ry = rz = 0.0
    aw = ax = ay = az = 0.0
    first = True
    for side in range(2):
        if (feet == 1 and side == 1) or (feet == 2 and side == 0):
            continue
        g = MP[MP_G + 7 * side:MP_G + 7 * side + 7]
        sg = MP[MP_SIGN + 5 * side:MP_SIGN + 5 * side + 5]
        b = 5 * side      # kinematics.leg_joints_rad, then the motor → geometric signs
        kk.leg_chain_k(g, sg[0] * math.radians(LEG[b]), sg[1] * math.radians(LEG[b + 1]),
                               sg[2] * math.radians(LEG[b + 2]), sg[3] * math.radians(LEG[b + 3]),
                               sg[4] * math.radians(LEG[b + 4]), CH)
        ok, w, x, y, z = kk.matrix_to_quat_k(CH[4, 0], CH[4, 1], CH[4, 2], CH[4, 3], CH[4, 4],
                                                 CH[4, 5], CH[4, 6], CH[4, 7], CH[4, 8])
        if not ok:
            return False, math.nan, math.nan
        if first:         # average_quats: the normalised sum in the first one's hemisphere
            rw, rx, ry, rz = w, x, y, z
            first = False
        sign = 1.0 if w * rw + x * rx + y * ry + z * rz >= 0 else -1.0
        aw, ax, ay, az = aw + sign * w, ax + sign * x, ay + sign * y, az + sign * z
    ok, aw, ax, ay, az = kk.normalized4_k(aw, ax, ay, az)
    ok2, qw, qx, qy, qz = kk.normalized4_k(qw, qx, qy, qz)
    if not (ok and ok2):
        return False, math.nan, math.nan
    ew, ex, ey, ez = kk.quat_multiply_k(qw, qx, qy, qz, aw, ax, ay, az)
    ok, ew, ex, ey, ez = kk.normalized4_k(ew, ex, ey, ez)
    if not ok:
        return False, math.nan, math.nan
    roll, pitch = kk.roll_pitch_k(ew, ex, ey, ez)
    if not (math.isfinite(roll) and math.isfinite(pitch)):
        return False, math.nan, math.nan
    return True, pitch, roll


def leg_joints_deg(model, joints_deg, feet: str = "both") -> np.ndarray:
    """``LEG`` of :func:`measure_k` from a joints dict (deg): KeyError for a used leg's missing
    joint; the unused leg's entries are 0."""
    leg = [0.0] * 10
    for k, side in enumerate(SIDES):
        if feet in ("both", side):
            for j, name in enumerate(model.leg_joint_names(side)):
                leg[5 * k + j] = float(joints_deg[name])
    return np.array(leg)


def measure_slope(model, torso_quat, joints_deg, feet: str = "both") -> tuple[float, float]:
    """(slope_pitch_rad, slope_roll_rad) of the plane under the chosen feet (§7.1.4).

    ``torso_quat``: torso → earth [w,x,y,z]; ``joints_deg``: commanded joints incl. offsets,
    motor convention. q_sole→earth = q_torso→earth ⊗ q_sole→torso (the soles' average in one
    hemisphere when both are used); roll/pitch as in :mod:`robovie.frames` (slope pitch + =
    ground falls away ahead, roll + = left higher). Computed by :func:`measure_k`.
    """
    mp = measure_params(model, feet)
    q = np.asarray(torso_quat, dtype=float).reshape(4).tolist()   # measure_k normalises it
    ok, pitch, roll = measure_k(mp, leg_joints_deg(model, joints_deg, feet), q[0], q[1], q[2], q[3],
                                np.empty((5, 12)))
    if not ok:
        raise ValueError("non-finite slope")
    return pitch, roll
