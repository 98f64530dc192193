"""Balance terms beyond the thesis (issue 19): gyro damping on ankles and hips, lateral balance
on the ankle/hip rolls. Laws (signs, scale, dead-band, saturation) and the corrector's wiring:
every gain 0 is exactly the thesis' output, the terms act while walking only, a missing,
invalid or over-range rate switches the damping off, a stale orientation drops the terms at
once, the stage averages the rates over the motor tick."""
import functools
import math
from types import SimpleNamespace

import pytest

from robovie import frames, kinematics
from robovie.corrector import Corrector, load_corrector_config
from robovie.corrector.laws import (clamp_abs, dead_band, lateral_balance_deg, rate_damping_deg, stance_sides,
                                    torso_pitch_integral_step)
from robovie.robot_model import load_robot_model

from corrector_walks import PRE_TUNE, synthetic_walk

MODEL = load_robot_model()
DT = 0.02
UP = frames.quat_from_roll_pitch(0.0, 0.0)
# the terms shipped on: the ankle-roll damping (bench/results/terms.md), and the small gains
# robovie tune's study s2 trial 18 gave three more (bench/results/tuned.md)
SHIPPED_ON = ("gyro_ankle_roll_rad_per_rad_s", "gyro_ankle_pitch_rad_per_rad_s", "gyro_hip_pitch_rad_per_rad_s",
              "lateral_ankle_roll_deg_per_deg")
GAINS = ("gyro_ankle_pitch_rad_per_rad_s", "gyro_hip_pitch_rad_per_rad_s", "gyro_ankle_roll_rad_per_rad_s",
         "gyro_hip_roll_rad_per_rad_s", "lateral_ankle_roll_deg_per_deg", "lateral_hip_roll_deg_per_deg",
         "torso_pitch_integral_deg_per_deg_s", "sagittal_ankle_pitch_deg_per_deg")


def est(pitch=0.0, roll=0.0, ready=True):
    return SimpleNamespace(slope_pitch_deg=pitch, slope_roll_deg=roll, ready=ready)


def q_of(roll_deg, pitch_deg):
    return frames.quat_from_roll_pitch(math.radians(roll_deg), math.radians(pitch_deg))


walk = synthetic_walk      # test_corrector_core's walk


WALK = None


def corrector(walking=True, **gains):
    global WALK
    if WALK is None:
        WALK = walk()
    cfg = load_corrector_config()
    cfg["gains"].update(gains)
    return Corrector(MODEL, WALK if walking else None, cfg)


def run(c, n, rates=(0.0, 0.0), q=UP, slope=est(), t0=0.0, pose=(1, 0.1), orient_t=None):
    out = None
    for k in range(n):
        t = t0 + k * DT
        o = (q, t if orient_t is None else orient_t) if rates == "none" else \
            (q, t if orient_t is None else orient_t, rates)
        out = c.tick(t, o, (slope, t), pose)
    return out, t0 + n * DT


# -- laws ----------------------------------------------------------------------------------------
def test_rate_damping_is_gain_times_rate_in_degrees():
    assert rate_damping_deg(1.0, 0.03) == pytest.approx(math.degrees(0.03))
    assert rate_damping_deg(-2.0, 0.05) == pytest.approx(-math.degrees(0.1))
    assert rate_damping_deg(3.0, 0.0) == 0.0


def test_lateral_balance_dead_band_and_gain():
    assert lateral_balance_deg(1.5, 0.5, 2.0) == 0.0                  # inside the dead-band
    assert lateral_balance_deg(5.0, 0.5, 2.0) == pytest.approx(1.5)   # (5 − 2)·0.5, continuous at the edge
    assert lateral_balance_deg(-5.0, 0.5, 2.0) == pytest.approx(-1.5)
    assert lateral_balance_deg(-4.0, 1.0) == pytest.approx(-4.0)
    assert clamp_abs(9.0, 6.0) == 6.0 and clamp_abs(-9.0, 6.0) == -6.0 and clamp_abs(1.0, 6.0) == 1.0


def test_torso_pitch_integral_law_dead_band_and_anti_windup():
    assert dead_band(0.5, 1.0) == 0.0 and dead_band(3.0, 1.0) == 2.0 and dead_band(-3.0, 1.0) == -2.0
    i = 0.0
    for _ in range(50):                    # 4° forward, 1° dead-band, 0.5 deg/(deg·s), 1 s
        i = torso_pitch_integral_step(i, 4.0, 0.5, 1.0, 0.02, 6.0)
    assert i == pytest.approx(1.5)
    for _ in range(500):
        i = torso_pitch_integral_step(i, 4.0, 0.5, 1.0, 0.02, 6.0)
    assert i == 6.0                        # held at the cap
    assert torso_pitch_integral_step(i, -0.9, 0.5, 1.0, 0.02, 6.0) == 6.0   # inside the band: kept
    assert torso_pitch_integral_step(i, -11.0, 0.5, 1.0, 0.02, 6.0) == pytest.approx(5.9)


def test_stance_sides_from_the_commanded_feet():
    assert stance_sides({"left": -0.20, "right": -0.182}, 0.003) == ("left",)
    assert stance_sides({"left": -0.181, "right": -0.20}, 0.003) == ("right",)
    assert stance_sides({"left": -0.200, "right": -0.199}, 0.003) == ("left", "right")


# -- wiring ---------------------------------------------------------------------------------------
def test_shipped_gains_are_zero_and_zero_gains_are_exactly_the_thesis():
    cfg = load_corrector_config()
    assert all(cfg["gains"][k] == 0.0 for k in GAINS if k not in SHIPPED_ON)
    assert all(cfg["gains"][k] > 0.0 for k in SHIPPED_ON)
    thesis, rated = corrector(**dict.fromkeys(GAINS, 0.0)), corrector(**dict.fromkeys(GAINS, 0.0))
    t = 0.0
    for k in range(200):   # walking on a slope with a moving torso: the rates must change nothing
        pose = WALK.pose_at((k * DT) % WALK.period_s)
        q = q_of(3.0 * math.sin(k / 7.0), 2.0 * math.cos(k / 5.0))
        a = thesis.tick(t, (q, t), (est(-6.0, 4.0), t), pose)
        b = rated.tick(t, (q, t, (2.0 * math.sin(k / 3.0), -1.5)), (est(-6.0, 4.0), t), pose)
        assert a.offsets_deg == b.offsets_deg and a.reason == b.reason
        t += DT


def _geometric(c, out, joint):
    """The offset of ``joint`` on each leg as the geometric rotation (motor value × motor sign)."""
    axis = 0 if joint.endswith("roll") else 1
    return {s: out.offsets_deg[f"{s}_{joint}"] * kinematics.motor_axis_in_torso(s, joint)[axis]
            for s in ("left", "right")}


@pytest.mark.parametrize("joint,rate,key", [
    ("ankle_pitch", (0.0, 1.0), "gyro_ankle_pitch_rad_per_rad_s"),
    ("hip_pitch", (0.0, 1.0), "gyro_hip_pitch_rad_per_rad_s"),
    ("ankle_roll", (1.0, 0.0), "gyro_ankle_roll_rad_per_rad_s"),
    ("hip_roll", (1.0, 0.0), "gyro_hip_roll_rad_per_rad_s")])
def test_damping_turns_the_joint_against_the_torso_rate(joint, rate, key):
    """Pitching forward (ω_y > 0) turns both legs the way the slope term turns the ankles for a
    plane falling away ahead (the torso is pitched back); rolling left side up (ω_x > 0) the way
    it turns them for a plane with the left side higher (the torso's left side goes down)."""
    g = 0.04
    base = dict.fromkeys(GAINS, 0.0)
    c0, c = corrector(**base), corrector(**{**base, key: g})
    o0, _ = run(c0, 60, rates=rate)
    o, _ = run(c, 60, rates=rate)
    d = {s: _geometric(c, o, joint)[s] - _geometric(c0, o0, joint)[s] for s in ("left", "right")}
    assert d["left"] == pytest.approx(math.degrees(g), abs=1e-9)
    assert d["right"] == pytest.approx(math.degrees(g), abs=1e-9)
    # the slope term's sense, for the ankles (a tested convention, test_corrector_core)
    slope = est(pitch=5.0) if joint.endswith("pitch") else est(roll=5.0)
    s_ref, _ = run(corrector(walking=False, **base), 300, slope=slope, pose=None)
    ankle = "ankle_pitch" if joint.endswith("pitch") else "ankle_roll"
    assert all(v > 1.0 for v in _geometric(c0, s_ref, ankle).values())
    # opposite rate, opposite offset
    on, _ = run(corrector(**{**base, key: g}), 60, rates=(-rate[0], -rate[1]))
    assert _geometric(c, on, joint)["left"] - _geometric(c0, o0, joint)["left"] == pytest.approx(-math.degrees(g))


def test_the_damped_sole_turns_as_on_the_matching_plane():
    """The pitch-rate terms on hip and ankle together turn the sole relative to the torso about
    +y, as the downhill plane's ankle correction does (the torso, feet flat, pitched back)."""
    base = dict.fromkeys(GAINS, 0.0)
    c0 = corrector(**base)
    c = corrector(**{**base, "gyro_ankle_pitch_rad_per_rad_s": 0.02, "gyro_hip_pitch_rad_per_rad_s": 0.02})
    o0, _ = run(c0, 60, rates=(0.0, 1.0))
    o, _ = run(c, 60, rates=(0.0, 1.0))
    cmd = WALK.joints_deg_at(WALK.time_of(1, 0.1))          # run()'s pose
    for s in ("left", "right"):
        j0 = {n: cmd[n] + o0.offsets_deg[n] for n in cmd}
        j1 = {n: cmd[n] + o.offsets_deg[n] for n in cmd}
        R0, _ = kinematics.sole_in_torso(MODEL, s, kinematics.leg_joints_rad(MODEL, s, j0))
        R1, _ = kinematics.sole_in_torso(MODEL, s, kinematics.leg_joints_rad(MODEL, s, j1))
        _, p0 = frames.roll_pitch_from_quat(frames.matrix_to_quat(R0))
        _, p1 = frames.roll_pitch_from_quat(frames.matrix_to_quat(R1))
        assert math.degrees(p1 - p0) == pytest.approx(2 * math.degrees(0.02), abs=1e-6)


def test_lateral_term_answers_the_torso_roll_beyond_the_dead_band():
    base = dict.fromkeys(GAINS, 0.0)
    c0 = corrector(**base)
    c = corrector(**{**base, "lateral_ankle_roll_deg_per_deg": 0.5, "lateral_deadband_deg": 1.0})
    o0, _ = run(c0, 60, q=q_of(4.0, 0.0))
    o, _ = run(c, 60, q=q_of(4.0, 0.0))
    d = _geometric(c, o, "ankle_roll")["left"] - _geometric(c0, o0, "ankle_roll")["left"]
    assert d == pytest.approx(0.5 * 3.0, abs=1e-6)           # left side up 4°: (4 − 1)·0.5 against it
    o0, _ = run(corrector(**base), 60, q=q_of(0.8, 0.0))
    o, _ = run(corrector(**{**base, "lateral_ankle_roll_deg_per_deg": 0.5, "lateral_deadband_deg": 1.0}), 60,
               q=q_of(0.8, 0.0))
    assert o.offsets_deg == o0.offsets_deg                    # inside the dead-band: nothing


def test_sagittal_term_answers_the_torso_pitch_beyond_the_dead_band():
    """Leaning forward 4° (frames pitch +) walking: both ankle pitches turn by (4 − 1.5)·0.5 the
    way the slope term turns them for a plane falling away ahead (which pitches the feet-flat
    torso forward too); inside the dead-band nothing; leaning back the other way."""
    base = dict.fromkeys(GAINS, 0.0)
    on = {**base, "sagittal_ankle_pitch_deg_per_deg": 0.5, "sagittal_deadband_deg": 1.5}
    c0, c = corrector(**base), corrector(**on)
    o0, _ = run(c0, 60, q=q_of(0.0, 4.0))
    o, _ = run(c, 60, q=q_of(0.0, 4.0))
    for s in ("left", "right"):
        d = _geometric(c, o, "ankle_pitch")[s] - _geometric(c0, o0, "ankle_pitch")[s]
        assert d == pytest.approx(0.5 * 2.5, abs=1e-6)
    s_ref, _ = run(corrector(walking=False, **base), 300, slope=est(pitch=5.0), pose=None)
    assert all(v > 1.0 for v in _geometric(c0, s_ref, "ankle_pitch").values())   # the slope term's sense
    o0, _ = run(corrector(**base), 60, q=q_of(0.0, -4.0))
    o, _ = run(corrector(**on), 60, q=q_of(0.0, -4.0))
    assert _geometric(c, o, "ankle_pitch")["left"] - _geometric(c0, o0, "ankle_pitch")["left"] == \
        pytest.approx(-0.5 * 2.5, abs=1e-6)
    o0, _ = run(corrector(**base), 60, q=q_of(0.0, 1.2))
    o, _ = run(corrector(**on), 60, q=q_of(0.0, 1.2))
    assert o.offsets_deg == o0.offsets_deg


def test_terms_are_capped_by_balance_max_deg():
    base = dict.fromkeys(GAINS, 0.0)
    c0 = corrector(**base)
    c = corrector(**{**base, "gyro_ankle_roll_rad_per_rad_s": 0.2, "lateral_ankle_roll_deg_per_deg": 2.0})
    cap = c.params["balance_max_deg"]
    o0, _ = run(c0, 60, rates=(5.0, 0.0), q=q_of(8.0, 0.0))
    o, _ = run(c, 60, rates=(5.0, 0.0), q=q_of(8.0, 0.0))   # 57° + 16° asked
    d = _geometric(c, o, "ankle_roll")["right"] - _geometric(c0, o0, "ankle_roll")["right"]
    assert d == pytest.approx(cap, abs=1e-9)


def test_standing_adds_no_balance_term():
    base = dict.fromkeys(GAINS, 0.05)
    o0, _ = run(corrector(walking=False, **dict.fromkeys(GAINS, 0.0)), 60, rates=(2.0, 2.0), q=q_of(3, 2), pose=None)
    o, _ = run(corrector(walking=False, **base), 60, rates=(2.0, 2.0), q=q_of(3, 2), pose=None)
    assert o.offsets_deg == o0.offsets_deg


@pytest.mark.parametrize("rates", ["none", None, (math.nan, 0.0), (0.0, 100.0), ("a", 0.0), (1.0,)])
def test_missing_or_invalid_rate_switches_the_damping_off(rates):
    g = {**dict.fromkeys(GAINS, 0.0), "gyro_ankle_roll_rad_per_rad_s": 0.05, "gyro_ankle_pitch_rad_per_rad_s": 0.05}
    o0, _ = run(corrector(**dict.fromkeys(GAINS, 0.0)), 60, rates="none")
    o, _ = run(corrector(**g), 60, rates=rates)
    assert o.offsets_deg == o0.offsets_deg and o.active
    assert "gyro damping off" in o.reason


def test_a_stale_orientation_drops_the_terms_at_once():
    """Going stale, the damped corrector's output meets the thesis' within the rate limit's
    steps (balance_max_deg / rate_limit_deg_per_tick ticks), then both ramp to zero together."""
    g = {**dict.fromkeys(GAINS, 0.0), "gyro_ankle_roll_rad_per_rad_s": 0.1}
    c0, c = corrector(**dict.fromkeys(GAINS, 0.0)), corrector(**g)
    _, t = run(c0, 100, rates=(1.0, 0.0), slope=est(roll=5.0))
    _, t = run(c, 100, rates=(1.0, 0.0), slope=est(roll=5.0))
    t_last = t - DT
    n_meet = math.ceil(c.params["balance_max_deg"] / c.params["rate_limit_deg_per_tick"]) + 1
    k = 0
    while t < t_last + 1.0:
        a = c0.tick(t, (UP, t_last, (1.0, 0.0)), (est(roll=5.0), t), (1, 0.1))
        b = c.tick(t, (UP, t_last, (1.0, 0.0)), (est(roll=5.0), t), (1, 0.1))
        if not b.active:
            k += 1
            assert "orientation stale" in b.reason
            if k >= n_meet:
                assert b.offsets_deg == pytest.approx(a.offsets_deg, abs=1e-9)
        t += DT
    assert k > n_meet and all(v == 0.0 for v in b.offsets_deg.values())


def test_negative_or_huge_gains_are_refused():
    c = corrector()
    for key in GAINS:
        with pytest.raises(ValueError, match=key):
            c.set_params(**{key: -0.01})
    with pytest.raises(ValueError, match="gyro_ankle_pitch_rad_per_rad_s"):
        c.set_params(gyro_ankle_pitch_rad_per_rad_s=1.0)


# -- stage -----------------------------------------------------------------------------------------
def _orient_msg(t, gx, gy, **kw):
    return {"t": t, "quat_wxyz": list(UP), "roll_deg": 0.0, "pitch_deg": 0.0, "gyro_x_rad_s": gx,
            "gyro_y_rad_s": gy, "quality": "ok", **kw}


def test_stage_averages_the_rates_over_the_motor_tick_and_exposes_the_keys():
    from robovie.stages.config import service_config
    from robovie.stages.corrector import LIVE_PARAMS, CorrectorStage
    stage = CorrectorStage(service_config("corrector"), model=MODEL, walk=walk())
    for k, (gx, gy) in enumerate([(0.0, 1.0), (1.0, 1.0), (2.0, -1.0), (3.0, 3.0)]):
        stage.on_orient(_orient_msg(0.005 * k, gx, gy))
    assert stage.orient[1] == pytest.approx(0.015) and stage.orient[2] == pytest.approx((1.5, 1.0))
    stage.step(0.02)
    stage.on_orient(_orient_msg(0.02, -4.0, 0.5))
    assert stage.orient[2] == pytest.approx((-4.0, 0.5))       # a new tick's mean
    stage.step(0.04)
    assert stage.orient[2] == pytest.approx((-4.0, 0.5))       # nothing new: the newest kept (its t ages)
    msg = _orient_msg(0.05, 0.0, 0.0)
    del msg["gyro_x_rad_s"]
    stage.on_orient(msg)
    assert stage.orient[2] is None                              # no rate: the damping is off
    for key in GAINS + ("lateral_deadband_deg", "balance_max_deg", "max_rate_rad_s"):
        assert key in LIVE_PARAMS
    assert stage.set_params({"gyro_ankle_roll_rad_per_rad_s": 0.04})["params"]["gyro_ankle_roll_rad_per_rad_s"] == 0.04


# -- physics: one short run per term --------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _flat(seed, *sets):
    from robovie.physics.lockstep import run_lockstep
    return run_lockstep("flat", seed, robot="randomised", stand_s=2.0, duration_s=4.0,
                        overrides=[f"corrector:gains.{s}" for s in sets])


def test_physics_ankle_roll_damping_keeps_randomised_seed_6_walking_on_flat_ground():
    """Randomised seed 6 (hip-roll servo offsets +1.0°/+1.6°) rocks sideways over its stance foot
    with growing roll and falls in the walk's second step (bench/results/terms.md); the ankle
    rolls damping the torso's roll rate keep it walking, the roll small."""
    off = _flat(6, "gyro_ankle_roll_rad_per_rad_s=0.0")
    on = _flat(6, "gyro_ankle_roll_rad_per_rad_s=0.03")   # the shipped gain, stated
    assert off.fell and 0.0 < off.fall_t_s < 4.0
    assert not on.fell and on.progress_m > 0.1
    assert on.torso_roll_max_deg < 10.0


def test_torso_pitch_integral_drives_the_stance_hip_only_and_restarts_when_standing():
    """Pose 0 of the test walk lifts the left foot (reached at pose 1's start): the right leg is in stance, and
    both are down at pose 1 (pose 2's start). A torso leaning
    4° forward for 1 s (1° dead-band, 0.5 deg/(deg·s)) pitches the stance hip back by 1.5°."""
    base = dict.fromkeys(GAINS, 0.0)
    g = {**base, "torso_pitch_integral_deg_per_deg_s": 0.5}
    c0, c = corrector(**base), corrector(**g)
    o0, t = run(c0, 50, q=q_of(0.0, 4.0), pose=(1, 0.0))
    o, t = run(c, 50, q=q_of(0.0, 4.0), pose=(1, 0.0))
    d = {s: _geometric(c, o, "hip_pitch")[s] - _geometric(c0, o0, "hip_pitch")[s] for s in ("left", "right")}
    assert d["right"] == pytest.approx(1.5, abs=0.05)          # + = torso pitched back (the damping's sense)
    assert d["left"] == pytest.approx(0.0, abs=1e-9)            # the swing hip is the walk's
    o, _ = run(c, 50, q=q_of(0.0, 4.0), pose=(2, 0.0), t0=t)   # double support: both hips
    assert min(abs(v) for v in _geometric(c, o, "hip_pitch").values()) > 1.5
    run(c, 2, q=q_of(0.0, 4.0), pose=None, t0=t + 1.0)           # standing: the sum is forgotten
    assert c._pitch_integral_deg == 0.0
    o, _ = run(corrector(**g), 50, q=q_of(0.0, -0.8), pose=(1, 0.0))   # inside the dead-band: nothing
    o0, _ = run(corrector(**base), 50, q=q_of(0.0, -0.8), pose=(1, 0.0))
    assert o.offsets_deg == o0.offsets_deg


def test_physics_lateral_roll_term_answers_the_torso_roll_the_slope_term_leaves():
    """A 4° sideways plane with the slope term's roll switched off (max_slope_roll_deg 0): the
    walking torso keeps ≈ 6° of roll. The lateral term (0.5 deg per deg beyond ±0.5°) turns the
    ankle rolls by gain × the fused roll beyond the band, in the slope term's sense, and the walk
    goes on. (It is shipped off: on the bench it made the walk fall, bench/results/terms.md.)"""
    import numpy as np

    from robovie.physics.lockstep import run_lockstep

    def walk(*sets):
        s = run_lockstep("incline_sideways", 0, slope_deg=4.0, robot="randomised", stand_s=2.0, duration_s=3.0,
                         trace=True, overrides=[*PRE_TUNE, "corrector:limits.max_slope_roll_deg=0",
                                                *(f"corrector:gains.{x}" for x in sets)])
        rows = [r for r in s.extra["trace"] if r["walk_t"] is not None]
        sign = kinematics.motor_axis_in_torso("right", "ankle_roll")[0]
        ankle = np.mean([sign * r["offsets"].get("right_ankle_roll", 0.0) for r in rows])
        return s, ankle, np.mean([r["fusion_roll_deg"] for r in rows])
    off, ankle_off, roll_off = walk()
    on, ankle_on, roll_on = walk("lateral_ankle_roll_deg_per_deg=0.5", "lateral_deadband_deg=0.5")
    assert not off.fell and not on.fell
    assert roll_off > 4.0 and abs(ankle_off) < 0.2                      # the roll the slope term leaves
    assert ankle_on == pytest.approx(0.5 * (roll_on - 0.5), abs=0.5)   # the term's answer, in the slope's sense
    assert ankle_on > 1.5


def test_physics_torso_pitch_integral_pitches_a_leaning_walk_back():
    """Randomised seed 8 on a 10° sideways incline walks leaning forward by about 1° (the slope
    term corrects the plane, not the lean); the stance hip's torso-pitch integral (2 deg per
    deg·s, 1° dead-band) halves the lean over a 5 s walk."""
    from robovie.physics.lockstep import run_lockstep

    def walk(*sets):
        return run_lockstep("incline_sideways", 8, slope_deg=10.0, robot="randomised", stand_s=2.0, duration_s=5.0,
                            overrides=["corrector:gains.gyro_ankle_roll_rad_per_rad_s=0.03",
                                       # the walk the term was measured on: the slope's per-sample
                                       # walking filter (the gait-cycle mean leans it less, 0.74°)
                                       "slope-estimator:walking_cycle.enabled=false",
                                       *(f"corrector:gains.{s}" for s in sets)])
    off, on = walk(), walk("torso_pitch_integral_deg_per_deg_s=2.0")
    assert not off.fell and not on.fell
    assert off.torso_pitch_mean_deg > 0.8                       # the lean the term answers
    assert on.torso_pitch_mean_deg < off.torso_pitch_mean_deg - 0.3


def test_stage_withholds_the_rates_after_a_gap_in_the_orientations():
    """A stall of the IMU reads (a paused process, a loaded machine: 12 ms every ~50 ms felled
    the flat lockstep walk through the damping terms) leaves fusion's integrated rate short of
    part of its integral: for stage.rate_holdoff_s after a gap over stage.rate_gap_s the damping
    terms get no rate; orientations on the 200 Hz grid keep them."""
    from robovie.stages.config import service_config
    from robovie.stages.corrector import CorrectorStage
    cfg = service_config("corrector")
    stage = CorrectorStage(cfg, model=MODEL, walk=walk())
    gap, hold = cfg["stage"]["rate_gap_s"], cfg["stage"]["rate_holdoff_s"]
    for k in range(4):
        stage.on_orient(_orient_msg(0.005 * k, 1.0, 1.0))
    assert stage.orient[2] == pytest.approx((1.0, 1.0))
    t = 0.015 + gap + 0.005                                 # the reads stalled
    stage.on_orient(_orient_msg(t, 2.0, 2.0))
    assert stage.orient[2] is None and stage.rates_withheld == 1
    stage.step(t)
    k = 1
    while 0.005 * k < hold - 1e-9:                          # on the grid again, still within the hold-off
        stage.on_orient(_orient_msg(t + 0.005 * k, 2.0, 2.0))
        assert stage.orient[2] is None
        k += 1
    stage.on_orient(_orient_msg(t + hold + 0.001, 2.0, 2.0))
    assert stage.orient[2] == pytest.approx((2.0, 2.0))
    off = CorrectorStage({**cfg, "stage": {**cfg["stage"], "rate_gap_s": 0.0}}, model=MODEL, walk=walk())
    off.on_orient(_orient_msg(0.0, 1.0, 1.0))
    off.on_orient(_orient_msg(0.5, 2.0, 2.0))
    assert off.orient[2] == pytest.approx((1.5, 1.5))       # 0: never withheld (the rates of the tick averaged)
