"""The servo scale in the calibration file and in the bridge (issue 21)."""
from __future__ import annotations

from dataclasses import replace

import pytest

from robovie import calibration as C
from robovie.robot_model import load_robot_model


def nominal():
    from robovie.stages.fusion import default_calibration_path
    return C.load_calibration(default_calibration_path())


def test_servo_constants_round_trip(tmp_path):
    cal = replace(nominal(), servo_units_per_deg=11.25, servo_by_joint={"head_yaw": 11.5, "left_elbow": 11.0})
    C.save_calibration(cal, tmp_path / "c.toml")
    back = C.load_calibration(tmp_path / "c.toml")
    assert back.servo_units_per_deg == 11.25 and back.servo_by_joint == {"head_yaw": 11.5, "left_elbow": 11.0}
    assert back.gyro_scale_deg_per_count_s2 == cal.gyro_scale_deg_per_count_s2
    assert nominal().servo_units_per_deg is None     # a file without [servo]: not calibrated


@pytest.mark.parametrize("bad", [0.0, -3.0, float("nan"), True])
def test_bad_servo_scale_is_refused(bad):
    with pytest.raises(ValueError, match="servo"):
        replace(nominal(), servo_units_per_deg=bad)


def test_scale_from_the_two_angles():
    assert C.servo_scale(50, 4.0, -4.0) == 12.5
    assert C.servo_scale(50, 14.0, 6.0) == 12.5          # a reference that is not zero cancels
    with pytest.raises(ValueError):
        C.servo_scale(50, 3.0, 3.0)


def test_model_with_servo_scale():
    model = load_robot_model()
    m = C.with_servo_scale(model, replace(nominal(), servo_units_per_deg=12.0, servo_by_joint={"head_yaw": 13.0}))
    assert m.joints["head_yaw"].servo_units_per_deg == 13.0
    assert m.joints["left_knee"].servo_units_per_deg == 12.0
    assert model.joints["left_knee"].servo_units_per_deg == 10.0      # the loaded model untouched
    assert m.erect_pose_deg == model.erect_pose_deg
    assert C.with_servo_scale(model, nominal()) is model
    with pytest.raises(ValueError, match="unknown joint"):
        C.with_servo_scale(model, replace(nominal(), servo_units_per_deg=12.0, servo_by_joint={"tail": 1.0}))


def test_bridge_writes_with_the_calibrated_scale(tmp_path):
    from robovie.sim.clock import ManualClock
    from robovie.sim.usb_backend import get_inprocess_backend
    from robovie.stages.bridge import BridgeStage
    from robovie.stages.config import service_config
    from robovie.sim.factory import build_board, default_spec
    path = tmp_path / "robot.toml"
    C.save_calibration(replace(nominal(), servo_units_per_deg=12.0), path)
    cfg = service_config("usb-bridge", [f'bridge.calibration="{path}"'])
    clock = ManualClock(1000.0)
    board = build_board(default_spec(scenario="flat", walk="standing"), clock)
    model = board.model
    stage = BridgeStage(cfg, model=model, backend=get_inprocess_backend(board, cfg["usb"]), clock=clock.now_s)
    for k in range(40):
        clock.advance(0.005)
        if k % 4 == 0:
            stage.on_offsets({"t": clock.now_s(), "offsets_deg": {"left_ankle_pitch": 2.0}})
        stage.cycle()
    assert board.var(model.offset_var_of("left_ankle_pitch")) == 24        # 2° × 12 units/deg, not × 10
