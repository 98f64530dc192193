"""§7.1.4 measurement: a known plane and a known offset map give the plane back."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from robovie import frames, kinematics
from robovie.robot_model import load_robot_model
from robovie.slope import SlopeEstimator, load_slope_config, measure_slope

MODEL = load_robot_model()


def torso_on_plane(plane_roll_deg, plane_pitch_deg, joints_deg, side="right"):
    """Torso → earth quaternion of a robot whose ``side`` sole lies flat on the plane."""
    R_se = frames.quat_to_matrix(frames.quat_from_roll_pitch(
        math.radians(plane_roll_deg), math.radians(plane_pitch_deg)))
    R_st, _ = kinematics.sole_in_torso(MODEL, side, kinematics.leg_joints_rad(MODEL, side, joints_deg))
    return frames.matrix_to_quat(R_se @ R_st.T)   # R_te = R_se · R_st⁻¹


def corrected_joints(pitch, roll):
    from robovie.corrector import Corrector
    c = Corrector(MODEL)
    slope = SimpleNamespace(slope_pitch_deg=pitch, slope_roll_deg=roll, ready=True)
    q_up = frames.quat_from_roll_pitch(0.0, 0.0)
    for k in range(400):
        out = c.tick(k * 0.02, (q_up, k * 0.02), (slope, k * 0.02))
    return out.offsets_deg


@pytest.mark.parametrize("pitch,roll", [(0, 0), (6, 0), (-8, 0), (0, 10), (5, -7), (-12, 15)])
def test_known_plane_and_offsets_give_the_plane_back(pitch, roll):
    offsets = {"left_ankle_pitch": -pitch + 3.0, "right_ankle_pitch": pitch - 1.0,
               "left_ankle_roll": roll, "right_ankle_roll": roll, "left_knee": 4.0,
               "left_hip_pitch": 2.0}
    j = {n: v + offsets.get(n, 0.0) for n, v in MODEL.erect_pose_deg.items()}
    q = torso_on_plane(roll, pitch, j, side="right")
    p_rad, r_rad = measure_slope(MODEL, q, j, feet="right")
    assert math.degrees(p_rad) == pytest.approx(pitch, abs=1e-6)
    assert math.degrees(r_rad) == pytest.approx(roll, abs=1e-6)


@pytest.mark.parametrize("pitch,roll", [(6, 0), (0, 10), (4, -8)])
def test_corrected_upright_torso_still_reads_the_plane(pitch, roll):
    """The corrector straightens the torso; the offsets in force keep the estimate right."""
    offsets = corrected_joints(pitch, roll)
    j = {n: v + offsets[n] for n, v in MODEL.erect_pose_deg.items()}
    q = torso_on_plane(roll, pitch, j)
    r_t, p_t = frames.roll_pitch_from_quat(q)
    assert abs(math.degrees(r_t)) < 0.05 and abs(math.degrees(p_t)) < 0.05  # torso upright
    p_rad, r_rad = measure_slope(MODEL, q, j, feet="both")      # both soles on the plane
    assert math.degrees(p_rad) == pytest.approx(pitch, abs=0.05)
    assert math.degrees(r_rad) == pytest.approx(roll, abs=0.05)

    # through the estimator, with the commanded pose + offset map in force
    est = SlopeEstimator(MODEL, config=load_slope_config())
    for k in range(210):
        e = est.update(k * 0.005, q, now_s=k * 0.005, offsets_deg=offsets)
    assert e.ready
    assert e.slope_pitch_deg == pytest.approx(pitch, abs=0.05)
    assert e.slope_roll_deg == pytest.approx(roll, abs=0.05)
    # without the offsets the estimate collapses towards the torso's (zero) inclination
    est0 = SlopeEstimator(MODEL, config=load_slope_config())
    for k in range(210):
        e0 = est0.update(k * 0.005, q, now_s=k * 0.005, offsets_deg={})
    assert abs(e0.slope_pitch_deg) + abs(e0.slope_roll_deg) < 0.1


def test_both_feet_average_of_equal_soles_is_exact():
    j = dict(MODEL.erect_pose_deg)
    q = torso_on_plane(3.0, -4.0, j)
    p, r = measure_slope(MODEL, q, j, feet="both")
    assert (math.degrees(p), math.degrees(r)) == pytest.approx((-4.0, 3.0), abs=1e-9)


def test_unknown_feet_refused():
    with pytest.raises(ValueError, match="feet"):
        measure_slope(MODEL, [1, 0, 0, 0], MODEL.erect_pose_deg, feet="middle")


def test_walking_phase_plus_offsets_reconstructs_the_commanded_joints():
    """pose (index, since) + offset map → walk value at that instant + offsets → the plane."""
    from test_corrector_core import synthetic_walk
    walk = synthetic_walk()
    est = SlopeEstimator(MODEL, walk, config=load_slope_config(
        overrides={"measurement": {"feet": "right"}}))
    offsets = {"right_ankle_pitch": 4.0, "right_ankle_roll": -6.0}
    for k in range(260):
        t = k * 0.005
        pose = walk.pose_at(t % walk.period_s)
        cmd = walk.joints_deg_at(walk.time_of(*pose))
        j = {n: v + offsets.get(n, 0.0) for n, v in cmd.items()}
        q = torso_on_plane(-6.0, 4.0, j, side="right")
        e = est.update(t, q, now_s=t, pose=pose, offsets_deg=offsets)
        if k >= 1:
            assert e.measured_pitch_deg == pytest.approx(4.0, abs=1e-6)
            assert e.measured_roll_deg == pytest.approx(-6.0, abs=1e-6)
    assert e.mode == "walking"
