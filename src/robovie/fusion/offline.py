"""Offline orientation of a recording, over arrays: the core of ``robovie orient``.

The CSV reading and writing is the command's (``robovie.cli.orient``). Physical input
(t s, gyro rad/s, accelerometer in any unit) runs the configured filter from
``make_filter``; VS-IX001 counts run the whole :class:`FusionCore` (conditioning, torso
frame). Output rows ``t,qw,qx,qy,qz,roll_deg,pitch_deg`` (sensor → earth, earth z up).
"""
from __future__ import annotations


import numpy as np

from robovie.frames import roll_pitch_from_quat
from robovie.fusion.factory import make_filter
from robovie.fusion.pipeline import FusionCore
from robovie.fusion.settings import FilterSettings

RAW_COLUMNS = ("t", "acc_x_counts", "acc_y_counts", "acc_z_counts", "gyro_x_counts", "gyro_y_counts")


def _every(n):
    return max(1, n // 100)


def orient_samples(t, gyr, acc, settings: FilterSettings, no_z_gyro: bool = False, progress=None) -> np.ndarray:
    """Quaternions (n, 4) ``[w, x, y, z]`` for samples ``t`` (n,), ``gyr`` (n, 3), ``acc`` (n, 3)
    through ``make_filter(settings)``, in compiled chunks (``update_batch``: the same update,
    sample for sample). ``progress(done, total)`` is called every ~1 % of the rows."""
    f = make_filter(settings)
    t = np.asarray(t, dtype=float)
    gyr, acc = np.asarray(gyr, dtype=float), np.asarray(acc, dtype=float)
    n = len(t)
    every = _every(n)
    out = np.empty((n, 4))
    for i in range(0, n, every):
        if progress is not None:
            progress(i, n)
        out[i:i + every] = f.update_batch(t[i:i + every], gyr[i:i + every], acc[i:i + every], no_z_gyro=no_z_gyro)
    return out.reshape(n, 4)


def with_angles(t, quats) -> np.ndarray:
    """Output rows (n, 7) ``t,qw,qx,qy,qz,roll_deg,pitch_deg`` of quaternions (n, 4)."""
    rp = np.degrees([roll_pitch_from_quat(q) for q in quats]).reshape(len(quats), 2)
    return np.column_stack([np.asarray(t, dtype=float), quats, rp])


def orient_raw(rows, calibration, config: dict, imu_to_torso=None, progress=None) -> np.ndarray:
    """(n, 7) rows (torso frame) for VS-IX001 count rows in :data:`RAW_COLUMNS` order, through
    ``FusionCore.process_batch`` in chunks (the live path's kernel, sample for sample)."""
    core = FusionCore(calibration, imu_to_torso=imu_to_torso, config=config)
    rows = np.asarray(rows, dtype=float)
    n = rows.shape[0]
    out = np.empty((n, 7))
    every = _every(n)
    for i in range(0, n, every):
        if progress is not None:
            progress(i, n)
        r = rows[i:i + every]
        res = core.process_batch(r[:, 0], r[:, 1:4], r[:, 4:6])
        out[i:i + every, 0] = r[:, 0]
        out[i:i + every, 1:5] = res["quat_wxyz"]
        out[i:i + every, 5] = res["roll_deg"]
        out[i:i + every, 6] = res["pitch_deg"]
    return out
