"""Robot model data (robovie_x.toml) and its validation."""
import math
from importlib import resources

import numpy as np
import pytest

from robovie.robot_model import JOINT_NAMES, RobotModelError, load_robot_model

MODEL = load_robot_model()
TEXT = resources.files("robovie").joinpath("data/robovie_x.toml").read_text(encoding="utf-8")


def _load_edited(tmp_path, old, new):
    assert old in TEXT
    path = tmp_path / "robot.toml"
    path.write_text(TEXT.replace(old, new, 1), encoding="utf-8")
    return load_robot_model(path)


def test_seventeen_joints_in_board_order_with_distinct_user_vars():
    assert tuple(MODEL.joints) == JOINT_NAMES and len(JOINT_NAMES) == 17
    lo, hi = MODEL.user_var_range
    vars_ = [j.offset_var for j in MODEL.joints.values()] + [MODEL.status_var]
    assert len(set(vars_)) == len(vars_) and all(lo <= v <= hi for v in vars_)
    assert MODEL.offset_var_of("left_knee") == MODEL.joints["left_knee"].offset_var
    assert sorted(MODEL.imu_vars.values()) == [129, 130, 131, 132, 133]


def test_leg_joint_names_and_clamp():
    assert MODEL.leg_joint_names("left") == (
        "left_hip_roll", "left_hip_pitch", "left_knee", "left_ankle_pitch", "left_ankle_roll")
    j = MODEL.joints["left_ankle_roll"]
    assert MODEL.clamp_deg("left_ankle_roll", j.max_deg + 7) == j.max_deg
    assert MODEL.clamp_deg("left_ankle_roll", j.min_deg - 7) == j.min_deg
    assert MODEL.clamp_deg("left_ankle_roll", 1.5) == 1.5
    with pytest.raises(KeyError, match="unknown joint"):
        MODEL.clamp_deg("tail", 0.0)
    with pytest.raises(ValueError):
        MODEL.leg_joint_names("center")


def test_hip_spacing_consistent_with_the_erect_shortening():
    """§7.1.1: shortening = hip spacing x tan(outward ankle-roll limit, 20 deg)."""
    outward_deg = MODEL.joints["left_ankle_roll"].max_deg
    assert outward_deg == -MODEL.joints["right_ankle_roll"].min_deg == 20.0
    lift = MODEL.leg.hip_spacing_m * math.tan(math.radians(outward_deg))
    assert abs(lift - MODEL.erect_leg_shortening_m) < 1e-4
    spacing = MODEL.hip_roll_position_m("left") - MODEL.hip_roll_position_m("right")
    assert np.allclose(spacing, [0.0, MODEL.leg.hip_spacing_m, 0.0])


def test_imu_mounting_per_thesis():
    """§6.1.3: accelerometer Z towards the feet, X towards the robot's left."""
    assert np.allclose(MODEL.imu_to_torso([0, 0, 1]), [0, 0, -1])
    assert np.allclose(MODEL.imu_to_torso([1, 0, 0]), [0, 1, 0])
    assert np.allclose(MODEL.imu_to_torso([0, 1, 0]), [1, 0, 0])


def test_erect_pose_arms_down_and_within_limits():
    for name, value in MODEL.erect_pose_deg.items():
        j = MODEL.joints[name]
        assert j.min_deg <= value <= j.max_deg
    for arm in ("shoulder_pitch", "shoulder_roll", "elbow"):
        assert MODEL.erect_pose_deg[f"left_{arm}"] == MODEL.erect_pose_deg[f"right_{arm}"] == 0.0
    assert MODEL.erect_pose_deg["left_knee"] > 0  # bent to shorten the leg


@pytest.mark.parametrize("old,new,message", [
    ('axis = "yaw"', 'axis = "twist"', "unknown axis"),
    ("offset_var = 66", "offset_var = 65", "outside the user range"),
    ("offset_var = 67", "offset_var = 66", "already used"),
    ("status = 100", "status = 70", "already used"),
    ("min_deg = -90.0", "min_deg = 95.0", "min_deg"),
    ('name = "head_yaw"', 'name = "neck"', "unknown joint"),
    ('"left_hip_roll"\nside = "left"\naxis = "roll"\naxis_in_torso = [-1.0',
     '"left_hip_roll"\nside = "left"\naxis = "roll"\naxis_in_torso = [1.0', "motor convention"),
    ("thigh_m = 0.062", "", "thigh_m"),
])
def test_bad_model_file_gives_a_clear_error(tmp_path, old, new, message):
    with pytest.raises(RobotModelError, match=message):
        _load_edited(tmp_path, old, new)
