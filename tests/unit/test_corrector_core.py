"""Corrector: signs of the standing corrections, walking FK/IK, ramps, falls, params."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

from robovie import frames, kinematics
from robovie.corrector import Corrector, load_corrector_config
from robovie.robot_model import load_robot_model

from corrector_walks import synthetic_walk

MODEL = load_robot_model()
DT = 0.02
UP = frames.quat_from_roll_pitch(0.0, 0.0)


def est(pitch=0.0, roll=0.0, ready=True):
    return SimpleNamespace(slope_pitch_deg=pitch, slope_roll_deg=roll, ready=ready)


def q_of(roll_deg, pitch_deg):
    return frames.quat_from_roll_pitch(math.radians(roll_deg), math.radians(pitch_deg))


def run(c, n, slope=est(), q=UP, t0=0.0, pose=None):
    out = None
    for k in range(n):
        t = t0 + k * DT
        out = c.tick(t, (q, t), (slope, t), pose(t) if callable(pose) else pose)
    return out, t0 + n * DT


def sole(side, joints_deg):
    return kinematics.sole_in_torso(MODEL, side, kinematics.leg_joints_rad(MODEL, side, joints_deg))


def applied(offsets, base=None):
    base = MODEL.erect_pose_deg if base is None else base
    return {n: base[n] + offsets.get(n, 0.0) for n in base}


def test_all_17_joints_and_zero_on_flat_ground():
    c = Corrector(MODEL)
    out, _ = run(c, 60)
    assert set(out.offsets_deg) == set(MODEL.joints) and len(out.offsets_deg) == 17
    assert out.active and out.reason == "" and out.envelope == 1.0
    assert all(abs(v) < 1e-9 for v in out.offsets_deg.values())


def test_standing_pitch_ankles_by_theta_and_sole_matches_plane():
    c = Corrector(MODEL)
    out, _ = run(c, 300, slope=est(pitch=6.0))
    o = out.offsets_deg
    # motor senses: left ankle pitch axis −y, right +y (robovie.kinematics)
    assert o["left_ankle_pitch"] == pytest.approx(-6.0, abs=1e-3)
    assert o["right_ankle_pitch"] == pytest.approx(6.0, abs=1e-3)
    for n in ("left_hip_pitch", "left_knee", "right_knee", "left_ankle_roll", "left_hip_roll"):
        assert o[n] == pytest.approx(0.0, abs=1e-9)
    j = applied(o)
    for side in ("left", "right"):       # torso upright ⇒ sole→torso = the plane's rotation
        R, _ = sole(side, j)
        roll, pitch = frames.roll_pitch_from_quat(frames.matrix_to_quat(R))
        assert math.degrees(pitch) == pytest.approx(6.0, abs=1e-3)
        assert math.degrees(roll) == pytest.approx(0.0, abs=1e-6)


def test_standing_roll_raises_uphill_leg_only():
    c = Corrector(MODEL)
    out, _ = run(c, 300, slope=est(roll=8.0))          # left side higher
    o = out.offsets_deg
    assert out.raised_side == "left"
    # downhill (right) leg never lowered: only its ankle roll turns
    for n in ("right_hip_roll", "right_hip_pitch", "right_knee", "right_ankle_pitch"):
        assert o[n] == pytest.approx(0.0, abs=1e-9)
    assert o["right_ankle_roll"] == pytest.approx(8.0, abs=1e-3)
    assert o["left_knee"] > 1.0                         # left knee bends more (raise)
    j = applied(o)
    Rl, pl = sole("left", j)
    Rr, pr = sole("right", j)
    _, pr0 = sole("right", MODEL.erect_pose_deg)
    assert np.allclose(pr, pr0)                          # downhill foot unmoved
    dh = MODEL.leg.hip_spacing_m * math.tan(math.radians(8.0))
    assert pl[2] - pr[2] == pytest.approx(dh, abs=1e-5)  # uphill sole higher by Δh
    for R in (Rl, Rr):                                   # both soles on the plane
        roll, pitch = frames.roll_pitch_from_quat(frames.matrix_to_quat(R))
        assert math.degrees(roll) == pytest.approx(8.0, abs=1e-3)
        assert math.degrees(pitch) == pytest.approx(0.0, abs=1e-3)
    # the two sole points lie in the plane: (pl - pr) ⟂ plane normal
    n = frames.quat_to_matrix(q_of(8.0, 0.0)) @ np.array([0, 0, 1.0])
    assert float(np.dot(pl - pr, n)) == pytest.approx(0.0, abs=1e-6)

    c2 = Corrector(MODEL)
    out2, _ = run(c2, 300, slope=est(roll=-8.0))
    assert out2.raised_side == "right" and out2.offsets_deg["right_knee"] < -1.0
    for n in ("left_hip_roll", "left_hip_pitch", "left_knee", "left_ankle_pitch"):
        assert out2.offsets_deg[n] == pytest.approx(0.0, abs=1e-9)


def test_arms_answer_torso_inclination_with_thesis_signs():
    cfg = load_corrector_config()
    c_b, c_r = cfg["gains"]["c_b"], cfg["gains"]["c_r"]
    c = Corrector(MODEL)
    out, _ = run(c, 300, q=q_of(0.0, 10.0))             # torso falling forward 10°
    o = out.offsets_deg
    # arms swing backward (uphill): left shoulder pitch + = forward, right mirrored
    assert o["left_shoulder_pitch"] == pytest.approx(-c_b * 10.0, abs=1e-3)
    assert o["right_shoulder_pitch"] == pytest.approx(c_b * 10.0, abs=1e-3)
    c = Corrector(MODEL)
    out, _ = run(c, 300, q=q_of(-6.0, 0.0))             # right side up (thesis φ = +6)
    o = out.offsets_deg
    assert o["right_shoulder_roll"] == pytest.approx(c_r * 6.0, abs=1e-3)   # + raises sideways
    assert o["left_shoulder_roll"] == 0.0                                   # downhill at side
    c = Corrector(MODEL)
    out, _ = run(c, 300, q=q_of(6.0, 0.0))
    assert out.offsets_deg["left_shoulder_roll"] == pytest.approx(c_r * 6.0, abs=1e-3)
    assert out.offsets_deg["right_shoulder_roll"] == 0.0


def test_smoothing_step_response_on_the_ankle():
    c = Corrector(MODEL)
    cc = c.params["c"]
    _, t = run(c, 60)                                    # envelope at 1, drivers at 0
    for k in range(1, 40):
        o = c.tick(t, (UP, t), (est(pitch=4.0), t)).offsets_deg
        t += DT
        assert o["right_ankle_pitch"] == pytest.approx(4.0 * (1 - (1 - cc) ** k), abs=1e-9)


def test_stale_orientation_ramps_to_zero_within_ramp_s():
    c = Corrector(MODEL)
    out, t = run(c, 300, slope=est(pitch=10.0, roll=12.0), q=q_of(-5, 10))
    big = max(abs(v) for v in out.offsets_deg.values())
    assert big > 10
    t_last = t - DT                                       # newest orientation ever received
    ramp_s, age = c.params["ramp_s"], c.params["max_age_s"]
    t_stale = None
    while t < t_last + age + ramp_s + 0.2:
        out = c.tick(t, (q_of(-5, 10), t_last), (est(pitch=10.0, roll=12.0), t))
        if not out.active and t_stale is None:
            t_stale = t
            assert "orientation stale" in out.reason
        if t_stale is not None and t >= t_stale + ramp_s - 1e-9:
            assert all(v == 0.0 for v in out.offsets_deg.values()), t - t_stale
        t += DT
    assert t_stale is not None and t_stale <= t_last + age + DT + 1e-9


@pytest.mark.parametrize("bad", ["not_ready", "slope_stale", "disabled", "none"])
def test_other_inactive_causes_ramp_and_say_why(bad):
    c = Corrector(MODEL)
    _, t = run(c, 100, slope=est(pitch=5.0))
    if bad == "disabled":
        c.set_enabled(False)
    for _ in range(int(0.5 / DT) + 1):
        s = {"not_ready": (est(5.0, ready=False), t), "slope_stale": (est(5.0), t - 1.0),
             "disabled": (est(5.0), t), "none": None}[bad]
        out = c.tick(t, (UP, t), s)
        t += DT
    assert not out.active and all(v == 0.0 for v in out.offsets_deg.values())
    assert {"not_ready": "slope not ready", "slope_stale": "slope stale",
            "disabled": "disabled", "none": "no slope"}[bad] in out.reason
    if bad == "disabled":
        c.set_enabled(True)
        out, _ = run(c, 40, slope=est(pitch=5.0), t0=t)
        assert out.active and out.offsets_deg["right_ankle_pitch"] > 1.0


def test_fall_detection_with_hysteresis():
    c = Corrector(MODEL)
    p = c.params
    t = 0.0
    events = []
    for tilt in [0, 10, 30, p["fall_tilt_deg"] + 5, 40, 30, p["fall_clear_deg"] + 1,
                 p["fall_tilt_deg"] + 1, p["fall_clear_deg"] - 1, 10]:
        out = c.tick(t, (q_of(0, tilt), t), (est(), t))
        events.append((tilt, out.fall, out.fall_event))
        t += DT
    falls = [f for _, f, _ in events]
    assert falls == [False, False, False, True, True, True, True, True, False, False]
    assert [e for _, _, e in events].count(True) == 1 and c.falls == 1
    out = c.tick(t, (q_of(0, 80), t), (est(), t))
    assert out.fall_event and "fall" in out.reason and c.falls == 2


def test_set_params_validates_and_names_the_key():
    c = Corrector(MODEL)
    c.set_params(c_b=0.3, c_r=0.8, c=0.2)
    assert c.params["c_b"] == 0.3 and c._smooth.c == 0.2
    for kw, key in [({"c_b": -1}, "c_b"), ({"c": 0.0}, "c"), ({"c": float("nan")}, "c"),
                    ({"rate_limit_deg_per_tick": "fast"}, "rate_limit_deg_per_tick"),
                    ({"ramp_s": True}, "ramp_s"), ({"bogus": 1}, "bogus"),
                    ({"c_r": 0.1}, "c_r"), ({"fall_clear_deg": 50.0}, "fall_clear_deg"),
                    ({"rate_limit_deg_per_tick": 0.5}, "rate_limit_deg_per_tick")]:
        with pytest.raises(ValueError, match=key):
            c.set_params(**kw)
    assert c.params["c_b"] == 0.3                          # failed calls change nothing


# -- walking -------------------------------------------------------------------------------
@pytest.mark.parametrize("phase", [0.05, 0.2, 0.3, 0.55, 0.7, 0.9])
def test_walking_time_variant_raise_fk_of_commanded_plus_offsets(phase):
    walk = synthetic_walk()
    c = Corrector(MODEL, walk)
    roll = 7.0
    pose = walk.pose_at(phase)
    out, _ = run(c, 400, slope=est(roll=roll), pose=pose)
    assert out.mode == "walking" and out.raised_side == "left" and out.active
    cmd = walk.joints_deg_at(walk.time_of(*pose))
    sr = c._smooth.y[1]                                  # the smoothed roll the raise used
    dh = MODEL.leg.hip_spacing_m * math.tan(math.radians(sr))
    o = out.offsets_deg
    # the time-variant part alone: FK(commanded + raise offsets) = commanded foot raised by Δh
    tv = dict(o)
    tv["left_ankle_roll"] -= sr                           # remove the time-invariant ankle roll
    q_cmd = kinematics.leg_joints_rad(MODEL, "left", cmd)
    f_cmd = kinematics.leg_fk(MODEL.leg, "left", q_cmd)
    f_new = kinematics.leg_fk(MODEL.leg, "left", kinematics.leg_joints_rad(MODEL, "left", applied(tv, cmd)))
    assert f_new.as_array() == pytest.approx(
        np.array([f_cmd.dx_m, f_cmd.dy_m, f_cmd.dz_m + dh, f_cmd.alpha_rad, f_cmd.beta_rad]), abs=1e-9)
    # the whole correction: the uphill sole also rolled by the slope
    R, _ = sole("left", applied(o, cmd))
    roll_s, _ = frames.roll_pitch_from_quat(frames.matrix_to_quat(R))
    R0, _ = sole("left", cmd)
    roll0, _ = frames.roll_pitch_from_quat(frames.matrix_to_quat(R0))
    assert math.degrees(roll_s - roll0) == pytest.approx(sr, abs=1e-6)
    # the raise differs with the leg's configuration (§8.5 fig. 8.5), ankle roll does not
    assert o["right_ankle_roll"] == pytest.approx(sr, abs=1e-9)


@pytest.mark.parametrize("phase", [0.05, 0.2, 0.55, 0.7])
@pytest.mark.parametrize("pitch", [-8.0, 6.0])
def test_walking_feet_follow_the_pitched_plane(phase, pitch):
    """Walking on slope pitch p, each foot dx ahead of its hip goes −k·dx·tan(p) up along torso z (k = foot_follow_pitch)
    (uphill, p < 0: the leading foot raised, the trailing one lowered), its orientation kept."""
    walk = synthetic_walk()
    c = Corrector(MODEL, walk)
    pose = walk.pose_at(phase)
    out, _ = run(c, 400, slope=est(pitch=pitch), pose=pose)
    assert out.active and out.mode == "walking"
    cmd = walk.joints_deg_at(walk.time_of(*pose))
    sp = c._smooth.y[0]                                  # the smoothed pitch the correction used
    o = out.offsets_deg
    moved = 0
    for side in ("left", "right"):
        tv = dict(o)                                     # remove the time-invariant ankle pitch
        tv[f"{side}_ankle_pitch"] -= kinematics.motor_axis_in_torso(side, "ankle_pitch")[1] * sp
        q_cmd = kinematics.leg_joints_rad(MODEL, side, cmd)
        f_cmd = kinematics.leg_fk(MODEL.leg, side, q_cmd)
        f_new = kinematics.leg_fk(MODEL.leg, side, kinematics.leg_joints_rad(MODEL, side, applied(tv, cmd)))
        dz = -c.params["foot_follow_pitch"] * f_cmd.dx_m * math.tan(math.radians(sp))
        assert f_new.as_array() == pytest.approx(
            np.array([f_cmd.dx_m, f_cmd.dy_m, f_cmd.dz_m + dz, f_cmd.alpha_rad, f_cmd.beta_rad]), abs=1e-9)
        if abs(f_cmd.dx_m) > 1e-3:
            moved += 1
            # uphill (p < 0): a leading foot (dx > 0) goes up; downhill it goes down
            assert np.sign(f_new.dz_m - f_cmd.dz_m) == np.sign(f_cmd.dx_m) * -np.sign(pitch)
    assert moved >= 1                                    # the phase has a foot off the hip line


def test_foot_follow_pitch_zero_is_the_thesis_ankles_only():
    walk = synthetic_walk()
    cfg = load_corrector_config(overrides={"gains": {"foot_follow_pitch": 0.0}})
    c = Corrector(MODEL, walk, cfg)
    out, _ = run(c, 400, slope=est(pitch=-8.0), pose=walk.pose_at(0.2))
    o = out.offsets_deg
    for n in ("left_hip_pitch", "left_knee", "right_hip_pitch", "right_knee"):
        assert o[n] == pytest.approx(0.0, abs=1e-9)
    assert abs(o["left_ankle_pitch"]) > 5.0
    # the shipped default follows: hips and knees move on the same input
    c1 = Corrector(MODEL, walk)
    out1, _ = run(c1, 400, slope=est(pitch=-8.0), pose=walk.pose_at(0.2))
    assert max(abs(out1.offsets_deg[n]) for n in ("left_knee", "right_knee")) > 0.1


def test_foot_follow_pitch_is_a_run_time_parameter_of_the_stage():
    from robovie.stages.config import service_config
    from robovie.stages.corrector import CorrectorStage
    walk = synthetic_walk()
    stage = CorrectorStage(service_config("corrector"), model=MODEL, walk=walk)
    assert stage.set_params({"foot_follow_pitch": 0.0})["params"]["foot_follow_pitch"] == 0.0
    out, _ = run(stage.core, 400, slope=est(pitch=-8.0), pose=walk.pose_at(0.2))
    assert out.offsets_deg["left_knee"] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="foot_follow_pitch"):
        stage.set_params({"foot_follow_pitch": 2.0})          # outside the bounds [0, 1.5]
    assert stage.core.params["foot_follow_pitch"] == 0.0


def test_walking_offsets_depend_on_phase():
    walk = synthetic_walk()
    knees = []
    for phase in (0.1, 0.6):
        c = Corrector(MODEL, walk)
        out, _ = run(c, 300, slope=est(roll=7.0), pose=walk.pose_at(phase))
        knees.append(out.offsets_deg["left_knee"])
    assert abs(knees[0] - knees[1]) > 0.1


def test_bad_pose_ramps_out():
    walk = synthetic_walk()
    c = Corrector(MODEL, walk)
    _, t = run(c, 100, slope=est(roll=5.0), pose=(0, 0.1))
    for _ in range(30):
        out = c.tick(t, (UP, t), (est(roll=5.0), t), (99, float("nan")))
        t += DT
    assert "pose invalid" in out.reason and all(v == 0 for v in out.offsets_deg.values())


def test_walking_slope_rate_follows_a_step_of_the_estimate_at_the_rate():
    """gains.walking_slope_rate_deg_s (issue 19): walking, the slope driver moves toward the
    estimate at the rate, not by eq. 7.6's c_walking; the arms keep eq. 7.6; 0 = eq. 7.6."""
    walk = synthetic_walk()
    pose = walk.pose_at(0.2)
    rate = 5.0
    fast = Corrector(MODEL, walk, load_corrector_config(
        overrides={"gains": {"walking_slope_rate_deg_s": rate, "foot_follow_pitch": 0.0, "c_walking": 0.01}}))
    slow = Corrector(MODEL, walk, load_corrector_config(overrides={"gains": {"foot_follow_pitch": 0.0,
                                                                             "c_walking": 0.01}}))
    for c in (fast, slow):
        run(c, 100, pose=pose)                     # ramped in on flat ground
    ankle = "left_ankle_pitch"
    seen = {}
    for name, c in (("fast", fast), ("slow", slow)):
        out, _ = run(c, 50, slope=est(pitch=-8.0), pose=pose, t0=2.0)     # 1 s after an 8° step
        seen[name] = abs(out.offsets_deg[ankle])
        assert c._smooth.y[0] == pytest.approx(-rate * 1.0 if name == "fast" else -8.0 * (1 - (1 - 0.01) ** 50),
                                              rel=0.05)
    assert seen["fast"] == pytest.approx(rate * 1.0, rel=0.05) and seen["slow"] < 3.5   # 5° against 3.2°
    out, _ = run(fast, 50, slope=est(pitch=-8.0), pose=pose, t0=3.0)    # 2 s: there, and held
    assert fast._smooth.y[0] == -8.0
    with pytest.raises(ValueError, match="walking_slope_rate_deg_s"):
        fast.set_params(walking_slope_rate_deg_s=-1.0)


def test_a_burst_of_catch_up_ticks_moves_the_offsets_no_faster_than_the_time_it_covers():
    """A paused corrector process runs its missed ticks back to back when it resumes (the
    service loop, up to runtime.max_catchup_ticks): each of those used to move a whole
    rate_limit_deg_per_tick, so the robot got 10 steps (20°) at once after 200 ms. Now the
    limit spends elapsed time: a burst moves at most two ticks' steps; ticks on time, one each."""
    c = Corrector(MODEL)
    c.set_params(c=1.0)                                   # eq. 7.6 off: the target jumps to the slope at once
    run(c, 60)                                            # ready and active, offsets ~0
    rate = c.params["rate_limit_deg_per_tick"]
    t = 60 * DT + 0.2                                     # a 200 ms pause, then 10 ticks 0.1 ms apart
    outs = [c.tick(t + 1e-4 * k, (UP, t), (est(pitch=15.0), t)) for k in range(10)]
    moved = max(abs(v) for v in outs[-1].offsets_deg.values())
    assert 1.9 * rate <= moved <= rate * (2.0 + 9 * 1e-4 / DT) + 1e-6, moved     # not 10 steps
    t2 = t + 1e-3
    prev = outs[-1].offsets_deg
    for k in range(1, 4):                                 # back on time: one whole step per tick
        o = c.tick(t2 + k * DT, (UP, t2 + k * DT), (est(pitch=15.0), t2 + k * DT))
        step = max(abs(o.offsets_deg[n] - prev[n]) for n in prev)
        assert step == pytest.approx(rate, abs=1e-6) or step >= 0.99 * rate, step
        prev = o.offsets_deg
