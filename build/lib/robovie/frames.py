"""Frames, angle conventions and the small rotation helpers every core shares.

This is the one place the project's frames are stated.

* **Torso frame** ``T``: ``x`` forward, ``y`` to the robot's left, ``z`` up (REP-103),
  origin at the IMU. The VS-IX001's own axes differ (§6.1.3: accelerometer Z towards the
  feet, X towards the robot's left, so Y forward); the robot model holds that mounting
  (``imu_axes_in_torso``) and fusion maps raw counts into ``T`` before anything else.
* **Earth frame** ``E``: ``z`` up (against gravity); heading is arbitrary and unobservable
  on this robot (no Z gyro, no magnetometer), so only inclination is meaningful.
* **Quaternions** are ``[w, x, y, z]`` (scalar first, as Madgwick's ``q1..q4``) and rotate
  torso-frame vectors into the earth frame ("sensor → earth").
* **Roll / pitch** are the ZYX Euler angles of that rotation with yaw discarded:
  ``roll`` about ``x`` (positive = left side up; the thesis' φ in §7.1.4 is positive
  with the right side up, i.e. φ = −roll), ``pitch`` about ``y`` (positive = nose down,
  i.e. falling forward, as the thesis' θ in §7.1.4).
* **Slope** of the ground is the roll/pitch of a frame fixed to a flat sole on the ground,
  with the same convention; facing uphill therefore reads a *negative* slope pitch, and a
  plane whose left side is higher reads a positive slope roll.
* **Joint angles** are in the motor's own sign convention (SPEC §3: mirrored right-leg
  pitch motors, flipped ankle-roll motor); names carry their unit (``_deg``/``_rad``).
"""
from __future__ import annotations

import math

import numpy as np

GRAVITY_M_S2 = 9.80665


def quat_normalize(q):
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise quaternion {q!r}")
    return q / n


def quat_multiply(a, b):
    """Hamilton product a ⊗ b of [w, x, y, z] quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_conjugate(q):
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=float)


def quat_to_matrix(q):
    """Rotation matrix R such that v_earth = R @ v_torso."""
    w, x, y, z = quat_normalize(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R):
    """Inverse of :func:`quat_to_matrix` (Shepperd's method), with w ≥ 0."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = quat_normalize(q)
    return q if q[0] >= 0 else -q


def roll_pitch_from_quat(q):
    """(roll_rad, pitch_rad) of a sensor → earth quaternion, yaw discarded (ZYX)."""
    w, x, y, z = quat_normalize(q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sinp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    return roll, math.asin(sinp)


def quat_from_roll_pitch(roll_rad, pitch_rad, yaw_rad=0.0):
    """Sensor → earth quaternion of ZYX angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def rot_x(angle_rad):
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad):
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad):
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def remove_heading(q):
    """Swing–twist split about earth z: the swing (heading-free) part of ``q``.

    ``q`` = twist_z ⊗ swing; returns ``swing`` with w ≥ 0. Used where yaw is unobservable.
    """
    q = quat_normalize(q)
    w, z = q[0], q[3]
    n = math.hypot(w, z)
    if n < 1e-12:  # 180° swing: any twist; pick none
        return q if q[0] >= 0 else -q
    twist = np.array([w / n, 0.0, 0.0, z / n])
    swing = quat_multiply(quat_conjugate(twist), q)
    swing = swing / np.linalg.norm(swing)
    return swing if swing[0] >= 0 else -swing


def inclination_rad(q):
    """Angle between the torso's z axis and the earth's vertical."""
    R = quat_to_matrix(q)
    return math.acos(max(-1.0, min(1.0, R[2, 2])))


def rotvec_to_matrix(rotvec_rad) -> np.ndarray:
    """Rotation matrix of a rotation vector (rad), Rodrigues; first order near zero."""
    w = np.asarray(rotvec_rad, dtype=float)
    th = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + math.sin(th) / th * K + (1.0 - math.cos(th)) / th ** 2 * K @ K


def matrix_to_rotvec(R) -> np.ndarray:
    """Rotation vector (rad) of a rotation matrix, for angles below π."""
    R = np.asarray(R, dtype=float)
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    th = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-9:
        return 0.5 * w
    return th / (2.0 * math.sin(th)) * w
