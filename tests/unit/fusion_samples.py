"""Board counts for a known torso specific force and angular acceleration, through a fixed
calibration and the shipped IMU → torso mapping: the inputs of FusionCore's unit tests."""
import math

import numpy as np

from robovie.calibration import Calibration
from robovie.frames import quat_from_roll_pitch, quat_to_matrix
from robovie.fusion import load_fusion_config

CAL = Calibration([14.0, -22.0, 31.0], [968.0, 1034.0, 1000.0], [2.6, -1.8], [4.8, 5.3])
M = np.array(load_fusion_config()["imu_to_torso"]["matrix"])  # v_torso = M v_imu


def raw_sample(t, up_torso, alpha_torso_deg_s2=(0.0, 0.0, 0.0)):
    """Board counts for a torso 'up' direction (specific force, g) and angular accel."""
    f_imu = M.T @ np.asarray(up_torso, float)
    acc = np.asarray(CAL.acc_zero_counts) + np.asarray(CAL.acc_one_g_counts) * f_imu
    a_imu = (M.T @ np.asarray(alpha_torso_deg_s2, float))[:2]
    gyr = np.asarray(CAL.gyro_offset_counts) + a_imu / np.asarray(CAL.gyro_scale_deg_per_count_s2)
    return {"t": t, "acc_x_counts": acc[0], "acc_y_counts": acc[1], "acc_z_counts": acc[2],
            "gyro_x_counts": gyr[0], "gyro_y_counts": gyr[1]}


def up_for(roll_deg, pitch_deg):
    return quat_to_matrix(quat_from_roll_pitch(math.radians(roll_deg), math.radians(pitch_deg)))[2, :]
