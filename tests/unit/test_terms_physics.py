"""One short MuJoCo run for each of issue 19's switchable terms that had only unit tests
(issue 19, "Done when": CI covers the new terms with unit tests and one short physics run
each). The other terms' runs are beside their unit tests (test_corrector_balance.py: ankle-roll
damping, lateral ankle roll, torso-pitch integral; test_corrector_phase.py: double support;
test_corrector_placement.py, _wide_stance.py, _fast_follow.py, _roll_ratio.py, _arms_ratio.py;
test_fusion_tilt.py, test_fusion_walk_accel.py).

Each run is the slope table's function (``run_lockstep``: the four services' stages on their
shipped configs in the one event loop, the randomised robot of the seed) with one key changed,
and asserts what the term does in the closed loop, not how well the robot then walks: that is
measured in bench/results/terms.md and slope_cycle.md."""
from __future__ import annotations

import functools

import numpy as np
import pytest

from robovie import kinematics

# the shipped balance terms off, so a term's own answer stands alone against a baseline
BALANCE_OFF = ("corrector:gains.gyro_ankle_pitch_rad_per_rad_s=0.0", "corrector:gains.gyro_hip_pitch_rad_per_rad_s=0.0",
               "corrector:gains.gyro_ankle_roll_rad_per_rad_s=0.0", "corrector:gains.gyro_hip_roll_rad_per_rad_s=0.0",
               "corrector:gains.lateral_ankle_roll_deg_per_deg=0.0")
LEG_JOINTS = ("ankle_pitch", "hip_pitch", "ankle_roll", "hip_roll", "knee")


@functools.lru_cache(maxsize=None)
def _walk(scenario, seed, slope_deg, duration_s, sets):
    from robovie.physics.lockstep import run_lockstep
    s = run_lockstep(scenario, seed, slope_deg=slope_deg, robot="randomised", stand_s=2.0, duration_s=duration_s,
                     trace=True, overrides=list(sets))
    return s, [r for r in s.extra["trace"] if r["walk_t"] is not None]


def _offsets(rows, joint):
    return np.array([r["offsets"].get(joint, 0.0) for r in rows])


# -- the balance terms without a run of their own: the gyro damping of ankle pitch, hip pitch and
# hip roll, the lateral hip roll, the sagittal ankle pitch (corrector.Corrector._balance) -----------
@pytest.mark.parametrize("sets, joint, axis", [
    (("gyro_ankle_pitch_rad_per_rad_s=0.04",), "ankle_pitch", 1),
    (("gyro_hip_pitch_rad_per_rad_s=0.04",), "hip_pitch", 1),
    (("gyro_hip_roll_rad_per_rad_s=0.04",), "hip_roll", 0),
    (("lateral_hip_roll_deg_per_deg=0.5",), "hip_roll", 0),
    (("sagittal_ankle_pitch_deg_per_deg=0.5", "sagittal_deadband_deg=0.0"), "ankle_pitch", 1),
])
def test_physics_a_balance_term_turns_its_joint_by_one_angle_on_both_legs(sets, joint, axis):
    """Flat ground, randomised seed 0, the walk's first 0.5 s, against the same walk with every
    balance term off: the term's joint moves on both legs (the torso's rate or angle times the
    gain, laws.py), the other leg joints hardly (only through the robot's changed motion), and
    both legs get the same geometric angle (times each motor's sign)."""
    base, rows0 = _walk("flat", 0, None, 1.0, BALANCE_OFF)
    on, rows1 = _walk("flat", 0, None, 1.0, (*BALANCE_OFF, *(f"corrector:gains.{s}" for s in sets)))
    assert not base.fell and not on.fell
    n = min(len(rows0), len(rows1))
    early = [i for i in range(n) if rows1[i]["walk_t"] < 0.5]
    assert len(early) > 20

    def delta(side, j):
        name = f"{side}_{j}"
        return _offsets([rows1[i] for i in early], name) - _offsets([rows0[i] for i in early], name)

    rms = {(s, j): float(np.sqrt(np.mean(delta(s, j) ** 2))) for s in ("left", "right") for j in LEG_JOINTS}
    target = min(rms[("left", joint)], rms[("right", joint)])
    others = max(v for (s, j), v in rms.items() if j != joint)
    print(f"{sets}: {joint} rms {target:.3f} deg, other leg joints at most {others:.3f}")
    assert target > 0.5
    assert others < 0.2 * target
    sign = {s: kinematics.motor_axis_in_torso(s, joint)[axis] for s in ("left", "right")}
    geo_l, geo_r = sign["left"] * delta("left", joint), sign["right"] * delta("right", joint)
    assert np.max(np.abs(geo_l - geo_r)) < 0.1 * np.max(np.abs(geo_l))


# -- the slope drivers at a rate instead of eq. 7.6 (gains.walking_slope_rate_deg_s) --------------
HAND_TILT = ("hand_tilt", 0, 8.0)       # tilted from 1 s into the walk to 8° uphill over 3 s (scenarios.py)
SLOPE_ONLY = (*BALANCE_OFF, "corrector:gains.foot_follow_pitch=0.0")   # the ankle pitch = the slope driver's


def test_physics_walking_slope_rate_follows_a_tilting_plane_at_its_rate():
    """The plane tilts 8° in 3 s (2.7°/s) under the walk. With the slope drivers at 1°/s the ankle
    pitch follows the estimate by at most about 1° per second of the tilt; eq. 7.6 with the shipped
    c_walking follows it much further in the same time."""
    t1, t2 = 1.0, 4.0                   # the tilt's start and end, walk time

    def rise(*sets):
        s, rows = _walk(*HAND_TILT, 4.2, (*SLOPE_ONLY, *sets))
        t = np.array([r["walk_t"] for r in rows])
        a = np.abs(_offsets(rows, "left_ankle_pitch"))
        return s, a[np.argmin(np.abs(t - t2))] - a[np.argmin(np.abs(t - t1))]

    eq76, rise76 = rise()
    rated, rise_rated = rise("corrector:gains.walking_slope_rate_deg_s=1.0")
    print(f"ankle pitch rise over the tilt: eq. 7.6 {rise76:.2f} deg, at 1 deg/s {rise_rated:.2f} deg")
    assert not eq76.fell and not rated.fell
    assert rise76 > 3.5
    assert 0.3 < rise_rated < 1.0 * (t2 - t1) + 0.5


# -- the gait cycle's mean into a faster walking Kalman (slope-estimator walking_cycle, shipped on) ---
def test_physics_the_gait_cycle_mean_answers_a_tilting_plane_sooner():
    """The same tilting plane: one second after the tilt ends, the walking estimate from the
    gait cycle's mean (shipped) is closer to the plane than the thesis' per-sample walking
    Kalman (§8.3, τ ≈ 2 s), by more than a degree (slope_cycle.md)."""
    def err(*sets):
        s, rows = _walk(*HAND_TILT, 5.0, tuple(sets))
        e = [abs(r["est_pitch_deg"] - r["plane_pitch_deg"]) for r in rows if 4.0 <= r["walk_t"] <= 5.0]
        assert len(e) > 40
        return s, float(np.mean(e))

    cycle, e_cycle = err()
    thesis, e_thesis = err("slope-estimator:walking_cycle.enabled=false")
    print(f"|estimate - plane| 0-1 s after the tilt: cycle mean {e_cycle:.2f} deg, per sample {e_thesis:.2f} deg")
    assert not cycle.fell and not thesis.fell
    assert e_cycle < e_thesis - 1.0


# -- phase modulation: slower legs when the torso tips back (gains.gait_slow_s_per_deg_s) -----------
def test_physics_gait_slow_acts_only_once_the_torso_tips_back_past_its_dead_band():
    """Flat ground, seed 0: the walk's start pitches the torso back by about 5°. With the term at
    0.03 s/(deg·s) and a 4° dead-band the legs' offsets are those of the run without it, bit for
    bit, until the fused pitch first passes −4°; after it the legs play late (their offsets
    differ). With a 10° dead-band (its largest) nothing changes at all."""
    def walk(*sets):
        return _walk("flat", 0, None, 2.0, tuple(f"corrector:gains.{s}" for s in sets))

    base, r0 = walk()
    on, r1 = walk("gait_slow_s_per_deg_s=0.03", "gait_slow_deadband_deg=4.0")
    wide, r2 = walk("gait_slow_s_per_deg_s=0.03", "gait_slow_deadband_deg=10.0")
    assert not base.fell and not on.fell and not wide.fell
    n = min(len(r0), len(r1), len(r2))
    legs = [f"{s}_{j}" for s in ("left", "right") for j in LEG_JOINTS]

    def diff(a, b, i):
        return max(abs(a[i]["offsets"].get(j, 0.0) - b[i]["offsets"].get(j, 0.0)) for j in legs)

    assert all(diff(r2, r0, i) == 0.0 for i in range(n))
    past = [i for i in range(n) if r1[i]["fusion_pitch_deg"] < -4.0]
    assert past, "the walk's start no longer pitches the torso back past 4°: pick another walk"
    first = past[0]
    assert all(diff(r1, r0, i) == 0.0 for i in range(max(first - 1, 0)))   # one tick: the trace's orientation
    assert max(diff(r1, r0, i) for i in range(first, n)) > 0.2


# -- the slope estimator walking from the walk's first pose (slope-estimator:mode.walking_from_first_pose)
@pytest.mark.parametrize("first", [False, True])
def test_physics_walking_from_the_first_pose_switches_the_slope_filter_at_the_walks_start(first):
    """The board's status is 0 until the walk plays its first pose. With the key the slope
    estimate is in walking mode from that first pose; without it (shipped, the thesis' auto mode)
    only from the second, one pose (0.125 s) later."""
    from robovie import bus
    from robovie.physics.lockstep import run_lockstep
    log = []

    def tap(t, key, msg, payload):
        if key == bus.IMU_RAW:
            log.append((t, "status", msg["pose_status"]))
        elif key == bus.SLOPE:
            log.append((t, "mode", msg["mode"]))
    run_lockstep("incline_downhill", 0, slope_deg=6.0, robot="randomised", stand_s=2.0, duration_s=0.4,
                 taps=(tap,), overrides=[f"slope-estimator:mode.walking_from_first_pose={str(first).lower()}"])
    status = [(t, v) for t, kind, v in log if kind == "status"]
    walking = [t for t, kind, v in log if kind == "mode" and v == "walking"]
    first_t, first_pose = next((t, v) for t, v in status if v != 0)
    second_t = next(t for t, v in status if t > first_t and v not in (0, first_pose))
    assert walking and second_t - first_t > 0.1
    start = first_t if first else second_t
    assert start <= walking[0] < start + 0.02          # the next orientations, a bus hop later
