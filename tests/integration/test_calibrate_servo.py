"""`robovie calibrate servo --yes --drive-sim` (issue 21) against `robovie sim` whose servos
have another scale than the robot model's (sim.servo_units_per_deg): the wizard must find
the simulated scale, store it with the other constants, and leave the offsets as they were."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import REPO, wait_for
from robovie.calibration import load_calibration
from robovie.robot_model import load_robot_model

pytestmark = pytest.mark.integration
TRUE_SCALE = 12.5            # the simulated servos'; the model says 10


def test_servo_wizard_finds_the_simulated_scale(procs, probe, tmp_path):
    sock = str(tmp_path / "sim.sock")
    procs.robovie("sim", "sim", "--socket", sock, "--walk", "standing",
                  "--set", f"sim.servo_units_per_deg={TRUE_SCALE}")
    wait_for(lambda: (probe.status("sim") or {}).get("state") == "running", 20, what="the sim running")
    out = tmp_path / "cal.toml"
    r = subprocess.run([sys.executable, "-m", "robovie.cli", "calibrate", "servo", "--sim-socket", sock,
                        "--yes", "--drive-sim", "--settle-s", "0.4", "--joints", "head_yaw,right_elbow",
                        "--out", str(out)], capture_output=True, text=True, timeout=120, cwd=REPO,
                       env=dict(os.environ))
    assert r.returncode == 0, r.stdout + r.stderr
    cal = load_calibration(out)
    assert cal.servo_units_per_deg == pytest.approx(TRUE_SCALE, rel=0.02)
    assert set(cal.servo_by_joint) == {"head_yaw", "right_elbow"}
    assert cal.acc_one_g_counts == (968.0, 1034.0, 1000.0)        # the other constants kept
    # the offsets are back where they were
    model = load_robot_model()
    for j in ("head_yaw", "right_elbow"):
        assert probe.command("sim", "var", {"index": model.offset_var_of(j)})["value"] == 0


def test_servo_wizard_without_a_board_is_one_line(tmp_path, port_base):
    r = subprocess.run([sys.executable, "-m", "robovie.cli", "calibrate", "servo", "--sim-socket",
                        str(tmp_path / "none.sock"), "--yes", "--out", str(tmp_path / "c.toml")],
                       capture_output=True, text=True, timeout=60, cwd=REPO, env=dict(os.environ))
    assert r.returncode == 2 and "no USB device" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "c.toml").exists()
    r = subprocess.run([sys.executable, "-m", "robovie.cli", "calibrate", "servo", "--amplitude-deg", "40",
                        "--yes"], capture_output=True, text=True, timeout=60, cwd=REPO, env=dict(os.environ))
    assert r.returncode == 2 and "amplitude" in r.stderr and "Traceback" not in r.stderr
