"""The corrector tests' synthetic walk (test_corrector_core, test_corrector_balance)."""
from robovie import kinematics
from robovie.robot_model import load_robot_model


def synthetic_walk(model=None):
    """4 poses: each foot in turn lifted 1.5 cm and moved 1 cm, built with the IK."""
    from robovie.walk import walk_from_dict
    model = model or load_robot_model()
    poses = []
    for k, (lift_l, lift_r, dx) in enumerate([(0.015, 0, 0.01), (0, 0, 0), (0, 0.015, -0.01), (0, 0, 0)]):
        j = dict(model.erect_pose_deg)
        for side, lift in (("left", lift_l), ("right", lift_r)):
            f = model.erect_foot_pose(side)
            f = kinematics.FootPose(dx if side == "left" else -dx, 0.0, f.dz_m + lift)
            j = kinematics.with_leg_joints_deg(model, side, j, kinematics.leg_ik(model.leg, side, f))
        poses.append({"name": f"p{k}", "status": k + 1, "time_s": 0.25, "joints_deg": j})
    return walk_from_dict({"name": "synthetic", "pose": poses}, model)
