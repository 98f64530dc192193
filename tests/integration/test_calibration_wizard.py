"""`robovie calibrate accel|gyro --yes --drive-sim` against `robovie sim` + the usb-bridge
as real processes: the wizard holds the simulated robot in each phase and must recover
the board's true constants (data/boards/sim_default.toml)."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from robovie import bus
from robovie.calibration import load_calibration
from robovie.sim.config import load_board_config
from conftest import REPO

pytestmark = pytest.mark.integration
TRUE = load_board_config("sim_default")["imu"]


def rig(procs, probe, tmp_path):
    sock = str(tmp_path / "sim.sock")
    procs.sim_rig(sock, ("--walk", "standing"))
    probe.collect(bus.IMU_RAW, 5, timeout=10)


def wizard(tmp_path, *args, timeout=60):
    out = tmp_path / "robot.toml"
    r = subprocess.run([sys.executable, "-m", "robovie.cli", "calibrate", *args, "--yes", "--drive-sim",
                        "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return load_calibration(out), r.stdout


def test_accel_wizard_recovers_zeros_scales_and_mounting(procs, probe, tmp_path):
    rig(procs, probe, tmp_path)
    cal, log = wizard(tmp_path, "accel", "--move-s", "1.0", "--capture-s", "1.0")
    np.testing.assert_allclose(cal.acc_zero_counts, TRUE["accel"]["zero_counts"], atol=3.0)
    np.testing.assert_allclose(cal.acc_one_g_counts, TRUE["accel"]["one_g_counts"], rtol=0.005)
    np.testing.assert_allclose(cal.acc_mounting_rotvec_deg, TRUE["accel"]["misalignment_deg"], atol=0.2)
    print("accel", cal.acc_zero_counts, cal.acc_one_g_counts, cal.acc_mounting_rotvec_deg)
    assert "capturing" in log and "previous" in log


def test_gyro_wizard_recovers_offsets_and_scales_and_plots(procs, probe, tmp_path):
    rig(procs, probe, tmp_path)
    # 3 s still: the offset is a mean of ~600 samples of 2 counts of noise (σ 0.08 count), so
    # 0.3 is 3.6σ; with 1.5 s (σ 0.12) a plain noise outlier failed it now and then
    # a 2 s rotation: the scale is the integral of the angular acceleration the bridge sampled
    # during it. A 1 s rotation once gave 5.27 against 4.8 (9.9 %) on CI beside the compose
    # build, and passed on the re-run: a pause in the sampling is the likely cause, and over 2 s
    # the same pause weighs half
    cal, log = wizard(tmp_path, "gyro", "--move-s", "1.0", "--still-s", "3.0", "--rotate-s", "2.0",
                      "--after-s", "1.0")
    np.testing.assert_allclose(cal.gyro_offset_counts, TRUE["gyro"]["offset_counts"], atol=0.3)
    np.testing.assert_allclose(cal.gyro_scale_deg_per_count_s2, TRUE["gyro"]["scale_deg_per_count_s2"], rtol=0.08)
    print("gyro", cal.gyro_offset_counts, cal.gyro_scale_deg_per_count_s2)
    assert (tmp_path / "robot_gyro_x.png").exists() and (tmp_path / "robot_gyro_y.png").exists()
