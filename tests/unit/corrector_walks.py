"""The corrector tests' synthetic walk and a corrector on it (test_corrector_core, test_corrector_balance, test_corrector_fast_follow, test_corrector_roll_ratio)."""
import functools

from robovie import kinematics
from robovie.robot_model import load_robot_model


def corrector(walking=True, **gains):
    """The shipped corrector config with these [gains] changed, on the synthetic walk (or none:
    standing); the robot model and the walk are built once per process."""
    from robovie.corrector import Corrector, load_corrector_config
    cfg = load_corrector_config()
    cfg["gains"].update(gains)
    model, walk = _model_and_walk()
    return Corrector(model, walk if walking else None, cfg)


@functools.lru_cache(maxsize=1)
def _model_and_walk():
    model = load_robot_model()
    return model, synthetic_walk(model)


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


# The shipped values before robovie tune's (issue 19, study s2 trial 18: bench/results/tuned.md),
# for the physics tests that show one term's mechanism on the robot as it was measured then.
PRE_TUNE = ["corrector:gains.c_b=0.5", "corrector:gains.c_r=1.0", "corrector:gains.c=0.05",
            "corrector:gains.c_walking=0.01", "corrector:gains.foot_follow_pitch=1.0",
            "corrector:gains.c_before_slope=0.02", "corrector:gains.gyro_ankle_roll_rad_per_rad_s=0.03",
            "corrector:gains.gyro_ankle_pitch_rad_per_rad_s=0.0", "corrector:gains.gyro_hip_pitch_rad_per_rad_s=0.0",
            "corrector:gains.lateral_ankle_roll_deg_per_deg=0.0", "corrector:limits.balance_max_deg=6.0",
            "fusion:filter.tilt_beta_walking=0.1", "slope-estimator:walking.q_deg2=2.5e-5",
            "slope-estimator:walking_cycle.q_deg2=1.0e-4",
            # and before study s3 trial 0 (c_walking and β walking as above: s2's own are not these)
            "corrector:gains.c_walking_roll_ratio=1.0"]


KNEES = frozenset({"left_knee", "right_knee"})


def only_knees_straightened(clamped_counts: dict, writes: int, share: float = 0.05) -> bool:
    """The bridge's clamps on a 10° plane with the shipped (tuned) values: the feet following
    the plane's pitch (foot_follow_pitch 1.05) straighten a knee more than 5° beyond the walk's
    command for a few ticks of some steps. The bridge bounds an offset by the joint's own range
    (it does not know the command: bridge.OffsetWriter.to_units), which cuts those. So: knees
    only, and each on at most ``share`` of the ``writes``."""
    return set(clamped_counts) <= KNEES and all(n <= share * writes for n in clamped_counts.values())
