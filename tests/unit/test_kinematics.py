"""Leg kinematics (SPEC §3, thesis §5): IK/FK round trips, conventions, erect pose."""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from robovie import kinematics as kin
from robovie.frames import rot_x
from robovie.kinematics import FootPose, UnreachableError, leg_fk, leg_ik, sole_in_torso
from robovie.robot_model import load_robot_model

MODEL = load_robot_model()
GEOM = MODEL.leg
TOL = 1e-9
SIDES = st.sampled_from(["left", "right"])


def _limits_rad(side, short, margin_deg=0.0):
    j = MODEL.joints[f"{side}_{short}"]
    return math.radians(j.min_deg + margin_deg), math.radians(j.max_deg - margin_deg)


@st.composite
def leg_joints(draw, side):
    """Motor angles inside the model's limits, knee kept off the straight singularity."""
    out = {}
    for short in kin.LEG_JOINTS:
        lo, hi = _limits_rad(side, short)
        if short == "knee":  # knee-forward branch, at least 2 deg bent
            sign = kin.MOTOR_SIGN[side]["knee"]
            lo, hi = (math.radians(2.0), hi) if sign > 0 else (lo, math.radians(-2.0))
        out[short] = draw(st.floats(lo, hi, allow_nan=False))
    return out


def _pose_close(a: FootPose, b: FootPose, tol=TOL):
    assert np.allclose(a.position_m, b.position_m, atol=tol, rtol=0), (a, b)
    assert abs(a.alpha_rad - b.alpha_rad) < tol and abs(a.beta_rad - b.beta_rad) < tol, (a, b)


@st.composite
def side_and_joints(draw):
    side = draw(SIDES)
    return side, draw(leg_joints(side))


@settings(max_examples=300, deadline=None)
@given(side_and_joints())
def test_ik_of_fk_returns_the_joints(sj):
    side, q = sj
    foot = leg_fk(GEOM, side, q)
    assume(foot.dz_m < 0)  # leg below the hip: the IK's (only physical) branch
    back = leg_ik(GEOM, side, foot)
    for j in kin.LEG_JOINTS:
        assert abs(back[j] - q[j]) < 1e-8, (j, back[j], q[j])
    _pose_close(leg_fk(GEOM, side, back), foot)


@settings(max_examples=300, deadline=None)
@given(side=SIDES,
       dx=st.floats(-0.08, 0.08), dy=st.floats(-0.08, 0.08), dz=st.floats(-0.21, -0.05),
       alpha=st.floats(-0.6, 0.6), beta=st.floats(-0.8, 0.8))
def test_fk_of_ik_returns_the_requested_pose_across_the_workspace(side, dx, dy, dz, alpha, beta):
    foot = FootPose(dx, dy, dz, alpha, beta)
    try:
        q = leg_ik(GEOM, side, foot)
    except UnreachableError:
        # must really be out of reach: ankle-pitch point beyond thigh + shank or inside |thigh - shank|
        l_front = math.hypot(dy, dz)
        ta = math.hypot(dx + GEOM.ankle_to_sole_m * math.sin(beta),
                        GEOM.hip_roll_to_pitch_m - l_front + GEOM.ankle_to_sole_m * math.cos(beta))
        assert ta > GEOM.thigh_m + GEOM.shank_m or ta < abs(GEOM.thigh_m - GEOM.shank_m)
        return
    assert all(math.isfinite(v) for v in q.values())
    _pose_close(leg_fk(GEOM, side, q), foot)


@settings(max_examples=200, deadline=None)
@given(dx=st.floats(-0.06, 0.06), dy=st.floats(-0.05, 0.05), dz=st.floats(-0.2, -0.12),
       alpha=st.floats(-0.4, 0.4), beta=st.floats(-0.5, 0.5))
def test_left_right_mirror_symmetry(dx, dy, dz, alpha, beta):
    """Mirroring the pose through the sagittal plane negates every motor angle: the pitch
    motors are mirrored (§5.3) and the roll motors are not (§5.2), while the mirrored
    geometry negates the roll angles."""
    try:
        left = leg_ik(GEOM, "left", FootPose(dx, dy, dz, alpha, beta))
    except UnreachableError:
        assume(False)
    right = leg_ik(GEOM, "right", FootPose(dx, -dy, dz, -alpha, beta))
    for j in kin.LEG_JOINTS:
        assert abs(right[j] + left[j]) < TOL, j


def test_motor_sign_conventions_of_the_thesis():
    erect = {s: leg_ik(GEOM, s, MODEL.erect_foot_pose(s)) for s in ("left", "right")}
    # §5.3 knee-forward: knee > 0 on the left leg, mirrored (< 0) on the right
    assert erect["left"]["knee"] > 0 > erect["right"]["knee"]
    # knee forward of the hip in the sagittal plane: the knee point sits at x > 0
    for side, q in erect.items():
        sign = kin.MOTOR_SIGN[side]
        t3 = sign["hip_pitch"] * q["hip_pitch"]
        assert -GEOM.thigh_m * math.sin(t3) > 0
    # §5.2 hip roll: positive moves the left leg inward (-y) and the right leg outward (-y)
    for side in ("left", "right"):
        q = dict(erect[side], hip_roll=math.radians(5.0))
        assert leg_fk(GEOM, side, q).dy_m < 0
    # §5.2 ankle roll flipped: positive tilts the left leg outward over a grounded foot
    q = dict(erect["left"], ankle_roll=math.radians(5.0))
    R, _ = sole_in_torso(MODEL, "left", q)
    leg_up_in_sole = R.T @ np.array([0.0, 0.0, 1.0])
    assert leg_up_in_sole[1] > 0


def test_erect_pose_level_sole_under_the_hip_with_the_shortening():
    for side in ("left", "right"):
        q = kin.leg_joints_rad(MODEL, side, MODEL.erect_pose_deg)
        R, p = sole_in_torso(MODEL, side, q)
        hip = MODEL.hip_roll_position_m(side)
        assert np.allclose(R, np.eye(3), atol=TOL)
        assert np.allclose(p[:2], hip[:2], atol=TOL)
        assert abs((hip[2] - p[2]) - (GEOM.full_length_m - MODEL.erect_leg_shortening_m)) < TOL
        assert abs(GEOM.full_length_m - (hip[2] - p[2]) - 0.022) < 1e-6  # §7.1.1: 2.2 cm


@settings(max_examples=200, deadline=None)
@given(side_and_joints())
def test_sole_in_torso_agrees_with_leg_fk(sj):
    side, q = sj
    foot = leg_fk(GEOM, side, q)
    assume(foot.dz_m < 0)  # foot_rotation's branch (sole below the hip)
    R, p = sole_in_torso(MODEL, side, q)
    assert np.allclose(p, MODEL.hip_roll_position_m(side) + foot.position_m, atol=TOL)
    assert np.allclose(R, kin.foot_rotation(foot), atol=TOL)
    assert np.allclose(R @ R.T, np.eye(3), atol=TOL) and abs(np.linalg.det(R) - 1) < TOL


@settings(max_examples=100, deadline=None)
@given(side=SIDES, dx=st.floats(-0.04, 0.04), dy=st.floats(-0.03, 0.03),
       dz=st.floats(-0.19, -0.14), alpha=st.floats(-0.35, 0.35))
def test_sole_rolled_by_alpha_when_beta_is_zero(side, dx, dy, dz, alpha):
    """With no pitch the sole's orientation is exactly a roll by alpha about torso x."""
    q = leg_ik(GEOM, side, FootPose(dx, dy, dz, alpha, 0.0))
    R, _ = sole_in_torso(MODEL, side, q)
    assert np.allclose(R, rot_x(alpha), atol=TOL)


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("foot", [
    FootPose(0.0, 0.0, -0.30),                 # beyond full extension
    FootPose(0.2, 0.0, -0.1),                  # far forward
    FootPose(0.0, 0.0, -0.0821, 0.0, 0.0),     # ankle pitch on the hip pitch: too close
    FootPose(0.0, 0.0, 0.0),                   # degenerate
])
def test_unreachable_raises_with_a_clear_message(side, foot):
    with pytest.raises(UnreachableError, match=side):
        leg_ik(GEOM, side, foot)


def test_non_finite_pose_raises():
    with pytest.raises(UnreachableError, match="non-finite"):
        leg_ik(GEOM, "left", FootPose(float("nan"), 0.0, -0.18))


@settings(max_examples=300, deadline=None)
@given(side=SIDES, clamp=st.booleans(),
       v=st.lists(st.floats(-1e6, 1e6, allow_nan=False), min_size=5, max_size=5))
def test_never_nan(side, clamp, v):
    try:
        q = leg_ik(GEOM, side, FootPose(*v), clamp=clamp)
    except UnreachableError:
        assert not clamp or math.hypot(v[1], v[2]) == 0.0
        return
    assert all(math.isfinite(x) for x in q.values())
    assert all(math.isfinite(x) for x in leg_fk(GEOM, side, q).as_array())


def test_clamp_projects_onto_the_reach_boundary():
    target = FootPose(0.0, 0.0, -0.30)
    q = leg_ik(GEOM, "left", target, clamp=True)
    assert abs(q["knee"]) < 1e-7           # leg fully extended
    reached = leg_fk(GEOM, "left", q)
    assert abs(reached.dz_m + GEOM.full_length_m) < 1e-9  # nearest point straight below
    assert abs(reached.dx_m) < 1e-9


def test_leg_joint_dict_helpers_round_trip():
    q = leg_ik(GEOM, "right", FootPose(0.01, -0.01, -0.17, 0.05, -0.1))
    full = kin.with_leg_joints_deg(MODEL, "right", MODEL.erect_pose_deg, q)
    assert full["left_knee"] == MODEL.erect_pose_deg["left_knee"]
    back = kin.leg_joints_rad(MODEL, "right", full)
    assert all(abs(back[j] - q[j]) < 1e-12 for j in kin.LEG_JOINTS)
