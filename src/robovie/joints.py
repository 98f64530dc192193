"""The Robovie-X's 17 joint names in the board's order (SPEC §2), the one list.

A module of its own, without numpy: the bus contract checks every offsets message's joint
names against it (robovie.bus), so every process and every tool (``robovie status``, ``echo``,
``hz``, the control commands) imports it; the robot model (robovie.robot_model) re-exports it.
"""
JOINT_NAMES = (
    "head_yaw",
    "left_shoulder_pitch", "left_shoulder_roll", "left_elbow",
    "right_shoulder_pitch", "right_shoulder_roll", "right_elbow",
    "left_hip_roll", "left_hip_pitch", "left_knee", "left_ankle_pitch", "left_ankle_roll",
    "right_hip_roll", "right_hip_pitch", "right_knee", "right_ankle_pitch", "right_ankle_roll",
)
