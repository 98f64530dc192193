"""The walk's predicted torso acceleration (robovie.fusion.walk_accel) and its subtraction in fusion."""
import math

import numpy as np
import pytest

from robovie.fusion import load_fusion_config
from robovie.fusion.pipeline import FusionCore
from robovie.fusion.walk_accel import WalkAccelTable, torso_in_sole, walk_accel_samples
from robovie.robot_model import load_robot_model
from robovie.stages.config import service_config
from robovie.stages.fusion import FusionStage
from robovie.walk import load_walk, walk_from_dict

from fusion_samples import CAL, raw_sample, up_for

MODEL = load_robot_model()
COMP_ON = {"conditioning": {"walk_accel_comp": True}}


def _sway_walk(sway_m: float, period_s: float = 1.0, n: int = 8):
    """Both feet flat under the hips, the torso shifted sideways by sway·cos(2πt/T) at the poses."""
    from robovie import kinematics as kin
    height = MODEL.leg.full_length_m - MODEL.erect_leg_shortening_m
    poses = []
    for k in range(n):
        y = sway_m * math.cos(2.0 * math.pi * (k + 1) / n)
        joints = dict(MODEL.erect_pose_deg)
        for side in kin.SIDES:
            joints = kin.with_leg_joints_deg(MODEL, side, joints,
                                             kin.leg_ik(MODEL.leg, side, kin.FootPose(0.0, -y, -height)))
        poses.append({"name": f"p{k}", "status": k + 1, "time_s": period_s / n, "joints_deg": joints})
    return walk_from_dict({"pose": poses}, MODEL)


def test_torso_in_sole_is_the_sole_in_torso_inverted():
    joints = load_walk("default", model=MODEL).joints_deg_at(0.3)
    R, r = torso_in_sole(MODEL, "left", joints)
    from robovie import kinematics
    R2, p = kinematics.sole_in_torso(MODEL, "left", kinematics.leg_joints_rad(MODEL, "left", joints))
    assert np.allclose(R, R2) and np.allclose(R @ r + p, 0.0)


def test_a_sideways_sway_predicts_minus_omega_squared_times_the_shift():
    # torso at y(t) over feet fixed on the ground: a_y = y'' of the spline through the poses; a pure
    # cosine sampled at 8 knots: the periodic cubic spline's second derivative at a knot is within a
    # few % of −ω²·y there; x stays 0 and z small (feet flat and under the hips, the torso upright;
    # the joints, not the positions, are interpolated, so the height moves a little between knots)
    sway, T = 0.02, 1.0
    walk = _sway_walk(sway, T)
    s = walk_accel_samples(walk, MODEL, 800, 0.002)
    w2 = (2.0 * math.pi / T) ** 2
    for k in range(8):                       # knot k: pose k-1 reached, torso at y = sway·cos(2πk/8)
        i = k * 100
        y = sway * math.cos(2.0 * math.pi * k / 8)
        assert s["acc_torso_m_s2"][i, 1] == pytest.approx(-w2 * y, abs=0.06 * w2 * sway)
    assert np.max(np.abs(s["acc_torso_m_s2"][:, 0])) < 1e-4 * w2 * sway
    assert np.max(np.abs(s["acc_torso_m_s2"][:, 2])) < 0.03 * w2 * sway
    # both feet on the ground all along: each foot's prediction is the same, the blend is even
    assert np.allclose(s["acc_left"], s["acc_right"], atol=1e-6)
    assert np.allclose(s["stance_left"], 0.5)


def test_the_table_interpolates_periodically_with_its_lag():
    walk = _sway_walk(0.02)
    table = WalkAccelTable(walk, MODEL, n=400, lag_s=0.0)
    s = walk_accel_samples(walk, MODEL, 400, 0.002)
    g = table.gravity_m_s2
    assert table.at_g(0.25)[1] * g == pytest.approx(s["acc_torso_m_s2"][100, 1])
    mid = 0.5 * (s["acc_torso_m_s2"][100, 1] + s["acc_torso_m_s2"][101, 1])
    assert table.at_g(0.25 + 0.5 / 400)[1] * g == pytest.approx(mid)
    assert table.at_g(3.25) == pytest.approx(table.at_g(0.25))          # periodic
    assert table.at_g(-0.75) == pytest.approx(table.at_g(0.25))
    lagged = WalkAccelTable(walk, MODEL, n=400, lag_s=0.04)
    assert lagged.at_g(0.29) == pytest.approx(table.at_g(0.25))


def test_the_default_walk_picks_the_lower_foot_as_stance():
    s = walk_accel_samples(load_walk("default", model=MODEL), MODEL, 400, 0.002)
    # right swing 0 → 3/8 (left stands), left swing 1/2 → 7/8 (right stands)
    assert np.all(s["stance_left"][20:130] == 1.0) and np.all(s["stance_left"][220:330] == 0.0)
    # the sway: towards the stance foot's side mid-swing, so the torso accelerates away from it
    assert s["acc_torso_m_s2"][75, 1] < -0.5 and s["acc_torso_m_s2"][275, 1] > 0.5


def test_off_leaves_fusion_bit_for_bit_and_zero_compensation_changes_nothing():
    rng = np.random.default_rng(3)
    samples = []
    for i in range(300):
        up = up_for(3.0 * math.sin(i * 0.05), 2.0) + rng.normal(0, 0.05, 3)
        samples.append(raw_sample(i * 0.005, up, rng.normal(0, 50, 3)))
    off = FusionCore(CAL)
    on = FusionCore(CAL, config=load_fusion_config(overrides=COMP_ON))
    with pytest.raises(ValueError):
        off.set_walk_accel((0.0, 0.1, 0.0))
    for core in (off, on):
        core.set_bias_mode("walking")
    on.set_walk_accel((0.0, 0.0, 0.0))
    for smp in samples:
        a, b = off.process(smp), on.process(smp)
        assert a["quat_wxyz"] == b["quat_wxyz"]          # bit for bit


def test_the_predicted_acceleration_is_subtracted_before_the_filter():
    # level torso accelerating sideways at 0.1 g: the accelerometer reads up + a; without the
    # compensation the filter settles on the tilted direction, with it on the level one
    a = np.array([0.0, 0.1, 0.0])
    f = np.array([0.0, 0.0, 1.0]) + a
    res = {}
    for name, cfg in (("off", None), ("on", load_fusion_config(overrides=COMP_ON))):
        core = FusionCore(CAL, config=cfg)
        core.set_bias_mode("walking")
        if name == "on":
            core.set_walk_accel(a)
        for i in range(2000):
            r = core.process(raw_sample(i * 0.005, f))
        res[name] = r["roll_deg"]
    assert abs(res["off"] - math.degrees(math.atan2(0.1, 1.0))) < 0.3      # the sway read as roll
    assert abs(res["on"]) < 0.05


def test_the_stage_feeds_the_prediction_at_the_pose_phase_only_while_walking_ramped_in():
    st = FusionStage(service_config("fusion", ["conditioning.walk_accel_comp=true"]))
    walk, _tracker, table, gain, ramp_s = st.walk_accel
    assert ramp_s > 0.0
    assert st.walk_accel_at(10.0, 0) == (0.0, 0.0, 0.0)          # status 0: no walk pose playing
    st.core.set_bias_mode("standing")
    assert st.walk_accel_at(10.0, 3) == (0.0, 0.0, 0.0)          # a pose, but not (yet) walking
    st.core.set_bias_mode("walking")
    assert st.walk_accel_at(10.0, 3) == (0.0, 0.0, 0.0)          # the ramp starts at 0
    t4 = 10.0 + ramp_s + 0.01
    st.walk_accel_at(t4, 4)                                       # pose index 3 starts at t4, ramp over
    got = st.walk_accel_at(t4 + 0.05, 4)
    want = [w * g for w, g in zip(table.at_g(walk.time_of(3, 0.05)), gain)]
    assert got == pytest.approx(tuple(want))
    assert got[1] != 0.0 and got[0] == 0.0 and got[2] == 0.0     # shipped gain: the lateral axis only
    st.core.set_bias_mode("standing")                             # the gait stopped: nothing, and
    assert st.walk_accel_at(t4 + 0.06, 4) == (0.0, 0.0, 0.0)
    st.core.set_bias_mode("walking")                              # a new walk ramps in again
    assert st.walk_accel_at(t4 + 0.07, 4) == (0.0, 0.0, 0.0)
    assert FusionStage(service_config("fusion")).walk_accel is None


def test_the_ramp_scales_the_prediction_linearly():
    st = FusionStage(service_config("fusion", ["conditioning.walk_accel_comp=true", "conditioning.walk_accel_ramp_s=1.0",
                                               "fusion.bias_mode=\"walking\""]))
    walk, _tracker, table, gain, _ramp = st.walk_accel
    st.walk_accel_at(10.0, 3)                                     # walking from here on
    got = st.walk_accel_at(10.0 + 0.0625, 3)                      # 1/16 of the ramp
    want = table.at_g(walk.time_of(2, 0.0625))[1] * gain[1]
    assert got[1] == pytest.approx(want / 16.0)


def _walking_roll_error(overrides):
    from robovie.physics.lockstep import run_lockstep
    s = run_lockstep("flat", 0, corrections=False, duration_s=5.0, stand_s=1.5, blend_s=0.5, trace=True,
                     overrides=overrides)
    rows = [r for r in s.extra["trace"] if r["walk_t"] is not None and r["walk_t"] >= 1.0]
    e = np.array([r["fusion_roll_deg"] - r["torso_roll_deg"] for r in rows])
    phase = np.array([int((r["walk_t"] % 1.0) * 10) for r in rows])
    profile = np.array([e[phase == k].mean() for k in range(10)])
    torso = [r["torso_roll_deg"] for r in rows]
    return float(np.sqrt(np.mean(e ** 2))), float(np.sqrt(np.mean(profile[phase] ** 2))), torso


def test_on_the_physics_walk_the_term_takes_the_sway_out_of_fusions_roll():
    """Corrections off, so both runs move the same torso (checked) and only fusion differs:
    measured 1.58° → 0.82° rms roll error, its gait-locked part 1.46° → 0.54°."""
    rms_off, locked_off, torso_off = _walking_roll_error([])
    rms_on, locked_on, torso_on = _walking_roll_error(["fusion:conditioning.walk_accel_comp=true"])
    assert torso_on == torso_off
    assert locked_off > 1.0                       # the sway is there to be removed
    assert locked_on < 0.5 * locked_off
    assert rms_on < 0.65 * rms_off
