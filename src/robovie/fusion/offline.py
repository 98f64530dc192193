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
    through ``make_filter(settings)``. ``progress(done, total)`` is called every ~1 % of the rows."""
    f = make_filter(settings)
    gyr = np.array(gyr, dtype=float)
    if no_z_gyro:
        gyr[:, 2] = 0.0
    t, g, a = np.asarray(t, dtype=float).tolist(), gyr.tolist(), np.asarray(acc, dtype=float).tolist()
    n = len(t)
    every = _every(n)
    upd = f.update
    qs = []
    for i in range(n):
        upd(t[i], g[i], a[i])
        qs.append(f.q)
        if progress is not None and i % every == 0:
            progress(i, n)
    return np.array(qs, dtype=float).reshape(n, 4)


def with_angles(t, quats) -> np.ndarray:
    """Output rows (n, 7) ``t,qw,qx,qy,qz,roll_deg,pitch_deg`` of quaternions (n, 4)."""
    rp = np.degrees([roll_pitch_from_quat(q) for q in quats]).reshape(len(quats), 2)
    return np.column_stack([np.asarray(t, dtype=float), quats, rp])


def orient_raw(rows, calibration, config: dict, imu_to_torso=None, progress=None) -> np.ndarray:
    """(n, 7) rows (torso frame) for VS-IX001 count rows in :data:`RAW_COLUMNS` order."""
    core = FusionCore(calibration, imu_to_torso=imu_to_torso, config=config)
    rows = np.asarray(rows, dtype=float)
    n = rows.shape[0]
    out = np.empty((n, 7))
    every = _every(n)
    for i in range(n):
        r = core.process(dict(zip(RAW_COLUMNS, rows[i].tolist())))
        out[i, 0] = rows[i, 0]
        out[i, 1:5] = r["quat_wxyz"]
        out[i, 5] = r["roll_deg"]
        out[i, 6] = r["pitch_deg"]
        if progress is not None and i % every == 0:
            progress(i, n)
    return out
