"""Leg kinematics of the Robovie-X (SPEC §3, thesis §5.1-5.3).

Chain of one leg, from the torso (frames as in :mod:`robovie.frames`: x forward, y left,
z up), in the erect pose with every joint at zero the leg hangs straight down:

    hip-roll joint H --(34 mm down)--> hip pitch T --thigh 62 mm--> knee K
        --shank 60 mm--> ankle pitch A --48 mm--> sole point G (on the ankle-roll axis)

The ankle-roll axis is taken to lie on the ground (§5.1), so G is the sole point under
the ankle and the ankle roll only turns the sole about it.

*Geometric* angles below turn about the torso's +x (rolls) and +y (pitches), right-hand
rule.  *Motor* angles (what RobovieMaker 2 and the offsets use) are geometric angles
times the motor sign ``MOTOR_SIGN[side][joint]`` (the joint's axis in the torso frame is
``sign * geometric axis``; the robot model file stores the same axes and is checked
against this table on load):

* hip roll, both legs ``-x``: positive swings the left leg inward and the right leg
  outward (§5.2), i.e. both feet towards the robot's right;
* ankle roll, both legs ``+x``: mounted flipped with respect to the hip (§5.2);
* pitch motors mirrored (§5.3): left hip/ankle pitch ``-y``, left knee ``+y``, so the
  knee-forward solution has ``knee > 0`` on the left leg; the right leg has the opposite
  signs, i.e. ``q3, q4, q5`` change sign.

Foot pose (the thesis' 5 variables, §5.1): ``dx, dy, dz`` of G from the hip-roll joint in
the torso frame; ``alpha`` = total roll of the sole about x, ``beta`` = total pitch about
y (geometric senses, +x / +y).  Exactly, the sole frame is

    R_sole = Rx(q1) · Ry(beta) · Rx(alpha - q1),   q1 = atan2(dy, -dz)

(hip roll, then the three pitch joints about the rolled y axis, then the ankle roll): a
flat sole is alpha = beta = 0; with beta = 0 the sole is rolled by exactly alpha.

The thesis' printed formulas mix frames and have typos (SPEC §3).  Here, in motor terms
(left leg; the right leg negates the pitch joints):

    hip_roll = -q1,   ankle_roll = alpha - q1 = alpha + hip_roll,
    knee = +acos((TA² - TK² - KA²) / (2 TK KA)),
    hip_pitch = -(psi - qA)  (psi = direction of T->A from straight down),
    ankle_pitch = -beta - hip_pitch + knee          (thesis: q5 = -β - q3 + q4).

``leg_ik`` is checked against ``leg_fk`` by property tests, not by the printed formulas.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from robovie.frames import rot_x, rot_y


@dataclass(frozen=True)
class LegGeometry:
    hip_roll_to_pitch_m: float
    thigh_m: float
    shank_m: float
    ankle_to_sole_m: float
    hip_spacing_m: float

    @property
    def full_length_m(self) -> float:
        """Hip-roll joint to sole with the leg straight."""
        return self.hip_roll_to_pitch_m + self.thigh_m + self.shank_m + self.ankle_to_sole_m



LEG_JOINTS = ("hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
SIDES = ("left", "right")

# Which torso axis each leg joint turns about (geometric sense) ...
GEOMETRIC_AXIS = {
    "hip_roll": (1.0, 0.0, 0.0),
    "hip_pitch": (0.0, 1.0, 0.0),
    "knee": (0.0, 1.0, 0.0),
    "ankle_pitch": (0.0, 1.0, 0.0),
    "ankle_roll": (1.0, 0.0, 0.0),
}
# ... and the motor sign convention of the thesis (§5.2-5.3), see module docstring.
MOTOR_SIGN = {
    "left": {"hip_roll": -1, "hip_pitch": -1, "knee": 1, "ankle_pitch": -1, "ankle_roll": 1},
    "right": {"hip_roll": -1, "hip_pitch": 1, "knee": -1, "ankle_pitch": 1, "ankle_roll": 1},
}


class UnreachableError(ValueError):
    """The requested foot pose is outside what the leg can reach."""


@dataclass(frozen=True)
class FootPose:
    """Sole point G relative to that leg's hip-roll joint (torso frame, m) and the
    thesis' total sole roll ``alpha_rad`` (about x) and pitch ``beta_rad`` (about y)."""

    dx_m: float
    dy_m: float
    dz_m: float
    alpha_rad: float = 0.0
    beta_rad: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.dx_m, self.dy_m, self.dz_m, self.alpha_rad, self.beta_rad])

    @property
    def position_m(self) -> np.ndarray:
        return np.array([self.dx_m, self.dy_m, self.dz_m])


def motor_axis_in_torso(side: str, joint: str) -> tuple[float, float, float]:
    """Positive rotation axis of a leg motor in the torso frame, erect pose."""
    sign = MOTOR_SIGN[_check_side(side)][joint]
    return tuple(sign * c for c in GEOMETRIC_AXIS[joint])


def _check_side(side: str) -> str:
    if side not in SIDES:
        raise ValueError(f"leg side must be 'left' or 'right', got {side!r}")
    return side


def _wrap_rad(a: float) -> float:
    """Angle into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def foot_rotation(foot: FootPose) -> np.ndarray:
    """Rotation matrix sole -> torso of a foot pose (see module docstring).

    Defined for the physical branch, sole below the hip-roll joint (``dz_m < 0``), the
    one :func:`leg_ik` solves for."""
    q1 = math.atan2(foot.dy_m, -foot.dz_m)
    return rot_x(q1) @ rot_y(foot.beta_rad) @ rot_x(foot.alpha_rad - q1)


def leg_ik(geom: "LegGeometry", side: str, foot: FootPose, clamp: bool = False) -> dict[str, float]:
    """Motor angles (rad) that put the sole of ``side`` at ``foot``.

    Knee-forward solution.  Raises :class:`UnreachableError` when the ankle pitch point
    is farther from (or closer to) the hip pitch than the thigh and shank allow, or when
    the pose is degenerate.  With ``clamp=True`` the hip->ankle distance is projected
    onto the reachable interval [|thigh - shank|, thigh + shank] (same direction), so the
    returned joints reach the nearest boundary point instead of raising; the sole then
    sits off the requested point along the hip->ankle line.
    """
    _check_side(side)
    values = (foot.dx_m, foot.dy_m, foot.dz_m, foot.alpha_rad, foot.beta_rad)
    if not all(math.isfinite(v) for v in values):
        raise UnreachableError(f"foot pose has non-finite values: {foot!r}")
    thigh, shank = geom.thigh_m, geom.shank_m
    ankle_to_sole, roll_to_pitch = geom.ankle_to_sole_m, geom.hip_roll_to_pitch_m

    # §5.2 frontal plane: hip roll puts G in the leg plane, at distance L below H.
    l_front = math.hypot(foot.dy_m, foot.dz_m)
    if l_front == 0.0:
        raise UnreachableError(f"{side} foot {foot!r} on the hip-roll axis: leg plane undefined")
    q1 = math.atan2(foot.dy_m, -foot.dz_m)

    # §5.3 sagittal plane (leg-plane coordinates: x forward, z along the rolled leg).
    sb, cb = math.sin(foot.beta_rad), math.cos(foot.beta_rad)
    ta_x = foot.dx_m + ankle_to_sole * sb
    ta_z = roll_to_pitch - l_front + ankle_to_sole * cb
    ta = math.hypot(ta_x, ta_z)
    ta_min, ta_max = abs(thigh - shank), thigh + shank
    if not (ta_min <= ta <= ta_max):
        if not clamp:
            what = "too far from" if ta > ta_max else "too close to"
            raise UnreachableError(
                f"{side} foot {foot!r}: ankle pitch {ta:.4f} m from the hip pitch, {what} "
                f"the reachable range [{ta_min:.4f}, {ta_max:.4f}] m")
        if ta == 0.0:
            ta_x, ta_z, ta = 0.0, -1.0, 1.0
        scale = min(max(ta, ta_min), ta_max) / ta
        ta_x, ta_z, ta = ta_x * scale, ta_z * scale, ta * scale
    cos_knee = (ta * ta - thigh * thigh - shank * shank) / (2.0 * thigh * shank)
    knee = math.acos(min(1.0, max(-1.0, cos_knee)))          # knee forward: >= 0
    psi = math.atan2(-ta_x, -ta_z)                            # T->A, from straight down
    q_a = math.atan2(shank * math.sin(knee), thigh + shank * math.cos(knee))
    hip_pitch = psi - q_a
    ankle_pitch = _wrap_rad(foot.beta_rad - hip_pitch - knee)
    ankle_roll = _wrap_rad(foot.alpha_rad - q1)

    geometric = {"hip_roll": q1, "hip_pitch": hip_pitch, "knee": knee,
                 "ankle_pitch": ankle_pitch, "ankle_roll": ankle_roll}
    sign = MOTOR_SIGN[side]
    return {j: sign[j] * geometric[j] + 0.0 for j in LEG_JOINTS}  # +0.0: no -0.0


def _geometric(side: str, joints_rad: Mapping[str, float]) -> dict[str, float]:
    sign = MOTOR_SIGN[_check_side(side)]
    try:
        return {j: sign[j] * float(joints_rad[j]) for j in LEG_JOINTS}
    except KeyError as e:
        raise KeyError(f"leg joints need keys {LEG_JOINTS}, missing {e.args[0]!r}") from None


def leg_fk(geom: "LegGeometry", side: str, joints_rad: Mapping[str, float]) -> FootPose:
    """Foot pose of ``side`` for motor angles (rad) keyed like :data:`LEG_JOINTS`."""
    g = _geometric(side, joints_rad)
    t3 = g["hip_pitch"]
    t34 = t3 + g["knee"]
    beta = t34 + g["ankle_pitch"]
    x = -(geom.thigh_m * math.sin(t3) + geom.shank_m * math.sin(t34)
          + geom.ankle_to_sole_m * math.sin(beta))
    z = -(geom.hip_roll_to_pitch_m + geom.thigh_m * math.cos(t3)
          + geom.shank_m * math.cos(t34) + geom.ankle_to_sole_m * math.cos(beta))
    q1 = g["hip_roll"]
    return FootPose(x, -math.sin(q1) * z, math.cos(q1) * z,
                    _wrap_rad(q1 + g["ankle_roll"]), _wrap_rad(beta))


def _leg_chain(model, side: str, joints_rad: Mapping[str, float]) -> list[tuple[tuple, list]]:
    """The leg's points from the torso down as plain floats ``[(R, p), ...]``: the hip-roll
    joint, the hip-pitch joint, the knee, the ankle and the sole point G, each with the
    rotation of the link below it (the last: sole -> torso)."""
    # plain float math on 3x3 tuples (issue 18: numpy dispatch on 3x3 costs µs per product)
    g = _geometric(side, joints_rad)
    geom = model.leg
    R = _rx(g["hip_roll"])
    p = np.asarray(model.hip_roll_position_m(side), dtype=float).tolist()
    chain = [(R, p)]
    h = -geom.hip_roll_to_pitch_m           # R @ (link · down) = −link · R[:, 2]
    p = [p[0] + R[0][2] * h, p[1] + R[1][2] * h, p[2] + R[2][2] * h]
    for joint, link_m in (("hip_pitch", geom.thigh_m), ("knee", geom.shank_m),
                          ("ankle_pitch", geom.ankle_to_sole_m)):
        R = _ry_after(R, g[joint])
        chain.append((R, p))
        d = -link_m
        p = [p[0] + R[0][2] * d, p[1] + R[1][2] * d, p[2] + R[2][2] * d]
    chain.append((_rx_after(R, g["ankle_roll"]), p))
    return chain


def leg_chain_in_torso(model, side: str, joints_rad: Mapping[str, float]) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(R, p), ...]`` of the leg's points from the torso down, in the torso frame (m):
    the hip-roll joint, the hip-pitch joint, the knee, the ankle and the sole point G, each
    with the rotation of the link below it (the last: sole -> torso). The live view draws
    the leg from it (:mod:`robovie.liveview.scene`); :func:`sole_in_torso` is its last."""
    return [(np.array(R), np.array(p)) for R, p in _leg_chain(model, side, joints_rad)]


def sole_in_torso(model, side: str, joints_rad: Mapping[str, float]):
    """``(R, p)``: rotation sole -> torso and position (m) of the sole point G relative
    to the torso origin (the IMU), for motor angles (rad) of that leg.

    The last point of the leg's chain (:func:`leg_chain_in_torso`); it agrees with
    :func:`leg_fk` (``p = hip_roll_position + (dx, dy, dz)``, ``R = foot_rotation(fk)``),
    which the tests check.
    """
    R, p = _leg_chain(model, side, joints_rad)[-1]
    return np.array(R), np.array(p)


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))


def _ry_after(R, a):
    """R @ rot_y(a)."""
    c, s = math.cos(a), math.sin(a)
    return tuple((r[0] * c - r[2] * s, r[1], r[0] * s + r[2] * c) for r in R)


def _rx_after(R, a):
    """R @ rot_x(a)."""
    c, s = math.cos(a), math.sin(a)
    return tuple((r[0], r[1] * c + r[2] * s, -r[1] * s + r[2] * c) for r in R)


def leg_joints_rad(model, side: str, joints_deg: Mapping[str, float]) -> dict[str, float]:
    """One leg's motor angles in rad (short keys) from a full joints dict in degrees."""
    names = model.leg_joint_names(side)
    return {short: math.radians(float(joints_deg[name])) for short, name in zip(LEG_JOINTS, names)}


def with_leg_joints_deg(model, side: str, joints_deg: Mapping[str, float],
                        leg_rad: Mapping[str, float]) -> dict[str, float]:
    """Copy of a full joints dict (deg) with one leg replaced by ``leg_rad`` (rad)."""
    out = dict(joints_deg)
    for short, name in zip(LEG_JOINTS, model.leg_joint_names(side)):
        out[name] = math.degrees(float(leg_rad[short]))
    return out
