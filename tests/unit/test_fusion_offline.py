"""Offline orient command core."""
import argparse
import math

import numpy as np
import pytest

from robovie.calibration import Calibration, save_calibration
from robovie.cli.orient import add_orient_arguments, run_orient
from robovie.fusion.offline import orient_csv


def write_phys(path, n=400, roll=0.3, pitch=-0.2, gz=0.0):
    t = np.arange(n) * 0.005
    up = [-math.sin(pitch), math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch)]
    rows = np.column_stack([t, np.zeros(n), np.zeros(n), np.full(n, gz), *(9.81 * np.array(up)[:, None] * np.ones(n))])
    np.savetxt(path, rows, delimiter=",", header="t,gx,gy,gz,ax,ay,az", comments="")


def read(path):
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


@pytest.mark.parametrize("mode", ["thesis", "projected", "full", "tilt"])
def test_orient_csv_static_tilt(tmp_path, mode):
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    write_phys(src)
    calls = []
    n = orient_csv(src, dst, mode=mode, beta=0.2, no_z_gyro=False, progress=lambda d, tot: calls.append((d, tot)))
    header, out = read(dst)
    assert n == 400 and header == ["t", "qw", "qx", "qy", "qz", "roll_deg", "pitch_deg"]
    assert np.allclose(np.linalg.norm(out[:, 1:5], axis=1), 1.0, atol=1e-6)
    assert out[-1, 5] == pytest.approx(math.degrees(0.3), abs=0.2)
    assert out[-1, 6] == pytest.approx(math.degrees(-0.2), abs=0.2)
    assert calls[-1] == (400, 400) and len(calls) > 10


def test_no_z_gyro_ignores_gz(tmp_path):
    src = tmp_path / "in.csv"
    write_phys(src, gz=2.0)
    orient_csv(src, tmp_path / "a.csv", mode="full", beta=0.0, no_z_gyro=True)
    orient_csv(src, tmp_path / "b.csv", mode="full", beta=0.0, no_z_gyro=False)
    _, a = read(tmp_path / "a.csv")
    _, b = read(tmp_path / "b.csv")
    assert np.allclose(a[:, 4], a[0, 4]) and not np.allclose(b[:, 4], b[0, 4])


def test_raw_counts_with_calibration_via_cli_helpers(tmp_path):
    cal = Calibration([0, 0, 0], [1000, 1000, 1000], [0, 0], [5, 5])
    save_calibration(cal, tmp_path / "cal.toml")
    n = 200
    # IMU axes: Z to the feet; level robot -> IMU z reads -1 g; a 32767 dropout mid-way
    acc = np.tile([0.0, 0.0, -1000.0], (n, 1))
    acc[50, 0] = 32767
    rows = np.column_stack([np.arange(n) * 0.005, acc, np.zeros((n, 2))])
    np.savetxt(tmp_path / "raw.csv", rows, delimiter=",", comments="",
               header="t,acc_x_counts,acc_y_counts,acc_z_counts,gyro_x_counts,gyro_y_counts")
    p = add_orient_arguments(argparse.ArgumentParser())
    args = p.parse_args([str(tmp_path / "raw.csv"), str(tmp_path / "out.csv"), "--raw",
                         "--calibration", str(tmp_path / "cal.toml"), "--quiet"])
    assert run_orient(args) == 0
    _, out = read(tmp_path / "out.csv")
    assert np.all(np.isfinite(out)) and np.max(np.abs(out[:, 5:7])) < 1e-6


def test_missing_columns_and_raw_without_calibration(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text("t,gx\n0,0\n")
    with pytest.raises(ValueError, match="missing columns"):
        orient_csv(src, tmp_path / "o.csv")
    write_phys(src)
    with pytest.raises(ValueError):
        orient_csv(src, tmp_path / "o.csv", raw=True)
