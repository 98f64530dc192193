"""FusionCore: raw VS-IX001 samples → torso orientation."""
import math

import numpy as np
import pytest

from robovie.calibration import Calibration
from robovie.frames import remove_heading
from robovie.fusion import load_fusion_config
from robovie.fusion.pipeline import FusionCore, Quality

from fusion_samples import CAL, raw_sample, up_for

CFG = load_fusion_config()
# the thesis-faithful path: offset only when standing, no rest detector, no |ω| bound
THESIS = {"bias": {"standing_removal": False, "max_rate_deg_s": 0.0}, "rest": {"enabled": False}}


def test_output_keys_and_level_robot():
    core = FusionCore(CAL)
    r = core.process(raw_sample(0.0, [0, 0, 1]))
    assert set(r) >= {"quat_wxyz", "roll_deg", "pitch_deg", "gyro_x_rad_s", "gyro_y_rad_s", "quality"}
    r = core.process(raw_sample(0.005, [0, 0, 1]))
    assert r["quality"] == Quality.OK == "ok"
    assert abs(r["roll_deg"]) < 1e-6 and abs(r["pitch_deg"]) < 1e-6


@pytest.mark.parametrize("roll_deg,pitch_deg", [(10.0, 0.0), (0.0, 15.0), (-8.0, 12.0)])
def test_tilted_robot_reads_its_roll_and_pitch(roll_deg, pitch_deg):
    core = FusionCore(CAL)
    for i in range(400):
        r = core.process(raw_sample(i * 0.005, up_for(roll_deg, pitch_deg)))
    # the normalised gradient step leaves a limit cycle of about 2·β·Δt (β in force:
    # standing uses filter.beta_standing); the tilt EKF (proportional correction) has none
    f = CFG["filter"]
    tilt = f["mode"] == "tilt"
    assert core.bias_mode == "standing"
    assert core.filter.beta == (f["tilt_beta_standing"] if tilt else f["beta_standing"])
    tol_deg = 0.05 if tilt else math.degrees(2 * core.filter.beta * 0.005) * 1.1
    assert r["roll_deg"] == pytest.approx(roll_deg, abs=tol_deg)
    assert r["pitch_deg"] == pytest.approx(pitch_deg, abs=tol_deg)


def test_angular_acceleration_is_integrated_to_torso_rate():
    core = FusionCore(CAL, config=load_fusion_config(overrides=THESIS))
    t = 0.0
    core.process(raw_sample(t, [0, 0, 1]))
    for _ in range(100):                       # 20 deg/s² about torso x for 0.5 s
        t += 0.005
        r = core.process(raw_sample(t, [0, 0, 1], (20.0, 0.0, 0.0)))
    assert r["gyro_x_rad_s"] == pytest.approx(math.radians(10.0), rel=1e-6)
    assert abs(r["gyro_y_rad_s"]) < 1e-9


@pytest.mark.parametrize("bad", [0, 32767, -32767])
def test_dropouts_in_raw_counts(bad):
    core = FusionCore(CAL)
    for i in range(50):
        s = raw_sample(i * 0.005, up_for(5.0, 0.0))
        if i % 3 == 1:
            s["acc_y_counts"] = bad
        if i % 5 == 2:
            s["gyro_x_counts"] = bad
        r = core.process(s)
        assert np.all(np.isfinite(r["quat_wxyz"])) and abs(np.linalg.norm(r["quat_wxyz"]) - 1) < 1e-9
        if bad and (i % 3 == 1 or i % 5 == 2):
            assert r["quality"] == Quality.DROPPED_SAMPLE
    if bad:
        assert r["drops"]["acc_y_counts"] == len(range(1, 50, 3))
        assert r["drops"]["gyro_x_counts"] == len(range(2, 50, 5))
        assert abs(r["gyro_x_rad_s"]) < 1e-9          # a ±32767 read never reached the integrator
    assert r["roll_deg"] == pytest.approx(5.0, abs=1.0)


def test_repeated_timestamp_and_gap_reinitialise():
    core = FusionCore(CAL)
    core.process(raw_sample(0.0, [0, 0, 1]))
    core.process(raw_sample(0.005, [0, 0, 1]))
    r = core.process(raw_sample(0.005, up_for(20.0, 0.0)))
    assert r["quality"] == Quality.REINITIALISED and r["roll_deg"] == pytest.approx(20.0, abs=1e-6)
    r = core.process(raw_sample(10.0, up_for(0.0, -10.0)))
    assert r["quality"] == Quality.REINITIALISED and r["pitch_deg"] == pytest.approx(-10.0, abs=1e-6)


def test_missing_key_or_nan_time_is_rejected_and_repeats_last():
    core = FusionCore(CAL)
    good = core.process(raw_sample(0.0, up_for(3.0, 0.0)))
    r = core.process({"t": 0.01})
    assert r["quality"] == Quality.REJECTED and r["quat_wxyz"] == good["quat_wxyz"]
    r = core.process(raw_sample(float("nan"), [0, 0, 1]))
    assert r["quality"] == Quality.REJECTED


def test_walking_mode_removes_a_gyro_offset_that_standing_mode_integrates():
    wrong = Calibration(CAL.acc_zero_counts, CAL.acc_one_g_counts, [2.0, -1.8], CAL.gyro_scale_deg_per_count_s2)
    rates = {}
    for mode in ("standing", "walking"):
        cfg = load_fusion_config(overrides={**THESIS, "bias": {**THESIS["bias"], "mode": mode,
                                                               "window_samples": 100}})
        core = FusionCore(wrong, config=cfg)    # offset 0.6 counts off on x
        for i in range(600):
            r = core.process(raw_sample(i * 0.005, [0, 0, 1]))
        rates[mode] = abs(r["gyro_y_rad_s"])    # IMU x is the torso's y
    assert rates["standing"] > 0.05
    assert rates["walking"] < 0.2 * rates["standing"]


def test_bias_mode_switch_and_bad_values():
    core = FusionCore(CAL)
    core.set_bias_mode("walking")
    assert core.bias_mode == "walking"
    with pytest.raises(ValueError):
        core.set_bias_mode("running")
    with pytest.raises(ValueError):
        FusionCore(CAL, imu_to_torso=np.diag([1.0, 1.0, -1.0]))


@pytest.mark.parametrize("tol,refused", [(0.3, True), (0.0, False)])
def test_a_gap_does_not_reinitialise_from_a_zero_z_dropout(tol, refused):
    """After a gap the attitude would come from one sample; one whose Z axis reads 0.15 g
    (a torn read, an impact) is not one to take it from (filter.init_acc_norm_tol). An
    exact-zero axis is skipped before this (conditioning.skip_zero_accel)."""
    core = FusionCore(CAL, config=load_fusion_config(overrides={"filter": {"init_acc_norm_tol": tol}}))
    up = up_for(5.0, -10.0)
    for i in range(400):
        core.process(raw_sample(i * 0.005, up))
    bad = raw_sample(400 * 0.005 + 0.3, up)          # 0.3 s late: over filter.max_gap_s
    bad["acc_z_counts"] = CAL.acc_zero_counts[2] + 0.15 * CAL.acc_one_g_counts[2]
    r = core.process(bad)
    err = math.hypot(r["roll_deg"] - 5.0, r["pitch_deg"] + 10.0)
    if refused:
        assert core.counters["init_refused"] == 1 and r["quality"] != Quality.REINITIALISED
        assert err < 1.0, err
        r = core.process(raw_sample(400 * 0.005 + 0.305, up))    # the next good sample carries on
        assert r["quality"] == Quality.OK and math.hypot(r["roll_deg"] - 5.0, r["pitch_deg"] + 10.0) < 1.0
    else:
        assert r["quality"] == Quality.REINITIALISED and err > 30.0, err


def _walking_core(**bias):
    core = FusionCore(CAL, config=load_fusion_config(overrides={"bias": bias} if bias else None))
    core.set_bias_mode("walking")
    for i in range(400):                                  # level, still: 2 s
        core.process(raw_sample(i * 0.005, [0, 0, 1]))
    return core


@pytest.mark.parametrize("gap_s", [0.13, 0.4])
def test_walking_a_gap_holds_the_attitude_instead_of_one_accelerometer_sample(gap_s):
    """A paused process (a loaded machine: ~130 ms and more) leaves a gap in the samples. While
    walking the sample after it reads the sway and an impact as tilt (here 15° of roll): the
    attitude is held (bias.walking_hold_gap_s), and the rate across the gap restarts from 0."""
    t = 400 * 0.005 + gap_s                               # over filter.max_gap_s (0.1)
    held = _walking_core().process(raw_sample(t, up_for(15.0, 0.0), (0.0, 3000.0, 0.0)))
    assert held["quality"] == Quality.OK
    assert abs(held["roll_deg"]) < 0.5 and held["gyro_x_rad_s"] == 0.0 and held["gyro_y_rad_s"] == 0.0
    off = _walking_core(walking_hold_gap_s=0.0).process(raw_sample(t, up_for(15.0, 0.0)))
    assert off["quality"] == Quality.REINITIALISED and off["roll_deg"] == pytest.approx(15.0, abs=1e-6)


def test_a_long_gap_or_standing_still_reinitialises():
    """Beyond walking_hold_gap_s (a cable out: the robot may have been moved) and standing (the
    accelerometer is the attitude then) a gap re-initialises from the accelerometer, as before."""
    long_gap = _walking_core().process(raw_sample(400 * 0.005 + 0.8, up_for(15.0, 0.0)))
    assert long_gap["quality"] == Quality.REINITIALISED and long_gap["roll_deg"] == pytest.approx(15.0, abs=1e-6)
    core = FusionCore(CAL)
    for i in range(400):
        core.process(raw_sample(i * 0.005, [0, 0, 1]))
    r = core.process(raw_sample(400 * 0.005 + 0.13, up_for(15.0, 0.0)))
    assert r["quality"] == Quality.REINITIALISED and r["roll_deg"] == pytest.approx(15.0, abs=1e-6)


@pytest.mark.parametrize("bound_s,expect_rad_s", [(0.01, 0.01), (0.0, 0.09)])
def test_a_late_sample_spreads_its_angular_acceleration_over_at_most_max_integration_dt(bound_s, expect_rad_s):
    """The sample after a 90 ms stall (under max_gap_s) is one instant's angular acceleration,
    not the gap's: integrated over at most bias.max_integration_dt_s (0: the whole Δt, as before)."""
    cfg = load_fusion_config(overrides={**THESIS, "bias": {**THESIS["bias"], "max_integration_dt_s": bound_s}})
    core = FusionCore(CAL, config=cfg)
    core.process(raw_sample(0.0, [0, 0, 1]))
    core.process(raw_sample(0.005, [0, 0, 1]))
    alpha = math.degrees(1.0)                             # 1 rad/s² about torso x, deg/s²
    r = core.process(raw_sample(0.095, [0, 0, 1], (alpha, 0.0, 0.0)))
    assert r["quality"] == Quality.OK
    assert r["gyro_x_rad_s"] == pytest.approx(expect_rad_s, rel=1e-6)
