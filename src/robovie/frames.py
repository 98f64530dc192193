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


# The helpers below run on every sample of every core (issue 18): they unpack to Python
# floats (``ndarray.tolist()``) and do the arithmetic in plain float math, because numpy on
# a 4-vector costs microseconds per call in dispatch alone. Same formulas, same IEEE operations.
def _four(q):
    """(w, x, y, z) as Python floats, or None for anything that is not 4 numbers."""
    if type(q) is np.ndarray:
        return q.tolist() if q.shape == (4,) and q.dtype.kind in "fiu" else None
    if type(q) in (list, tuple) and len(q) == 4:
        try:
            return [float(v) for v in q]
        except (TypeError, ValueError):
            return None
    return None


def _normalized4(q):
    """``quat_normalize(q)`` as four Python floats."""
    v = _four(q)
    if v is None:
        return quat_normalize(q).tolist()
    w, x, y, z = v
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise quaternion {np.asarray(q, dtype=float)!r}")
    return [w / n, x / n, y / n, z / n]


def quat_normalize(q):
    v = _four(q)
    if v is not None:
        return np.array(_normalized4(v))
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"cannot normalise quaternion {q!r}")
    return q / n


def quat_multiply(a, b):
    """Hamilton product a ⊗ b of [w, x, y, z] quaternions."""
    aw, ax, ay, az = a.tolist() if type(a) is np.ndarray else a
    bw, bx, by, bz = b.tolist() if type(b) is np.ndarray else b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def quat_conjugate(q):
    w, x, y, z = q.tolist() if type(q) is np.ndarray else q
    return np.array([w, -x, -y, -z], dtype=float)


def quat_to_matrix(q):
    """Rotation matrix R such that v_earth = R @ v_torso."""
    w, x, y, z = _normalized4(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(R):
    """Inverse of :func:`quat_to_matrix` (Shepperd's method), with w ≥ 0."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(f"a rotation matrix is 3x3, not {R.shape}")
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s]
    elif r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        q = [(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s]
    elif r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        q = [(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s]
    else:
        s = math.sqrt(1.0 + r22 - r00 - r11) * 2
        q = [(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s]
    q = _normalized4(q)
    return np.array(q) if q[0] >= 0 else -np.array(q)


def roll_pitch_from_quat(q):
    """(roll_rad, pitch_rad) of a sensor → earth quaternion, yaw discarded (ZYX)."""
    w, x, y, z = _normalized4(q)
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
    qw, qx, qy, qz = _normalized4(q)
    n = math.hypot(qw, qz)
    if n < 1e-12:  # 180° swing: any twist; pick none
        q = np.array([qw, qx, qy, qz])
        return q if qw >= 0 else -q
    # conj(twist) ⊗ q, twist = [w/n, 0, 0, z/n] (quat_multiply's formula with its zeros)
    tw, tz = qw / n, -(qz / n)
    sw = tw * qw - 0.0 * qx - 0.0 * qy - tz * qz
    sx = tw * qx + 0.0 * qw + 0.0 * qz - tz * qy
    sy = tw * qy - 0.0 * qz + 0.0 * qw + tz * qx
    sz = tw * qz + 0.0 * qy - 0.0 * qx + tz * qw
    m = math.sqrt(sw * sw + sx * sx + sy * sy + sz * sz)
    swing = [sw / m, sx / m, sy / m, sz / m]
    return np.array(swing) if swing[0] >= 0 else -np.array(swing)


def inclination_rad(q):
    """Angle between the torso's z axis and the earth's vertical."""
    w, x, y, z = _normalized4(q)
    return math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))     # quat_to_matrix(q)[2, 2]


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
