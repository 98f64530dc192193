"""Lockstep runs (issue 8): the walk makes progress on flat ground; same seed, same run."""
import math

import numpy as np

from robovie.physics.lockstep import run_lockstep


def test_walk_on_flat_ground_makes_forward_progress_without_falling():
    s = run_lockstep("flat", 0, corrections=False, duration_s=6.0, stand_s=0.5, blend_s=0.5)
    assert not s.fell
    assert s.progress_m > 0.15          # nominal 5 cm/s; about 4.5 cm/s measured
    assert s.tilt_max_deg < 15.0


def test_lockstep_is_deterministic_per_seed():
    kw = dict(slope_deg=3.0, corrections=True, duration_s=1.5, stand_s=1.2, blend_s=0.3)
    a = run_lockstep("incline_uphill", 5, **kw).as_dict()
    b = run_lockstep("incline_uphill", 5, **kw).as_dict()
    c = run_lockstep("incline_uphill", 6, **kw).as_dict()
    for d in (a, b, c):
        d.pop("wall_s")
        d.pop("cpu_s")
        d.pop("build_s")
    assert a == b
    assert a != c
    assert a["max_offset_deg"] > 0.5    # the corrector ran and its offsets went through the board


def test_corrections_off_send_no_offsets_and_the_slope_estimate_is_close():
    s = run_lockstep("incline_uphill", 1, slope_deg=4.0, corrections=False, duration_s=2.0,
                     stand_s=1.5, blend_s=0.5)
    assert s.max_offset_deg == 0.0
    assert math.isfinite(s.slope_err_pitch_deg) and s.slope_err_pitch_deg < 4.0


def _fusion_error_deg(rows):
    e = np.array([(r["fusion_pitch_deg"] - r["torso_pitch_deg"], r["fusion_roll_deg"] - r["torso_roll_deg"])
                  for r in rows])
    return e.mean(axis=0), np.sqrt((e ** 2).mean(axis=0))


def test_fusion_follows_the_physics_torso_standing_and_walking():
    """Standing: the mounting correction is in the lockstep's calibration (without it the
    VS-IX001 misalignment quirk read -0.8° pitch / +1.15° roll). Walking: the leaky
    integration (bias.walking_leak_tau_s) keeps the dropouts' lost Δω from piling up
    (without it 5.9° / 6.3° rms pitch / roll in this window, measured; with it 0.97° / 2.2° at the
    shipped β walking 0.3 of robovie tune s3, which passes more of the lateral sway than s2's 0.171)."""
    s = run_lockstep("flat", 0, corrections=False, duration_s=10.0, stand_s=3.0, blend_s=0.5, trace=True)
    assert not s.fell
    tr = s.extra["trace"]
    t0 = tr[0]["t"]
    standing = [r for r in tr if r["walk_t"] is None and r["t"] - t0 > 2.0]
    walking = [r for r in tr if r["walk_t"] is not None and r["walk_t"] > 2.0]
    mean, _ = _fusion_error_deg(standing)
    assert len(standing) > 20 and max(abs(mean)) < 0.3, mean
    _, rms = _fusion_error_deg(walking)
    assert len(walking) > 300 and max(rms) < 2.6, rms


def test_corrections_on_flat_ground_keep_the_robot_walking():
    # before the two fixes above every seed 0-3 fell within 5-11 s
    s = run_lockstep("flat", 0, corrections=True, duration_s=12.0)
    assert not s.fell and s.progress_m > 0.3, (s.fall_t_s, s.progress_m)
    assert s.max_offset_deg > 0.1        # the corrector ran


# the walking gains when the stall faults below were measured and fixed (robovie tune s2 trial 18):
# the negative controls fall with them; the shipped s3 gains walk even without some of the fixes
S2_GAINS = ("corrector:gains.c_walking=0.0144", "corrector:gains.c_walking_roll_ratio=1.0",
            "fusion:filter.tilt_beta_walking=0.171")


def test_the_flat_walk_survives_usb_read_stalls_that_felled_it():
    """The bridge's process paused 90 ms every ~0.5 s (a loaded CI machine; under max_gap_s, so
    no re-initialisation): the sample after each pause was integrated over the whole gap (one
    angular acceleration × 90 ms) and fusion turned ~16° with it; the robot fell sideways at
    3.2 s. Bounded (fusion bias.max_integration_dt_s, bias.walking_hold_gap_s) it walks."""
    stalls = dict(stages=("usb-bridge",), pause_s=0.09, every_s=0.5, seed=0)
    s = run_lockstep("flat", 0, duration_s=5.0, stalls=stalls)
    assert s.extra["stalls"]["pauses"] >= 8 and s.extra["stalls"]["deferred"]["usb-bridge"] > 0
    assert not s.fell and s.torso_roll_max_deg < 10.0
    s2 = run_lockstep("flat", 0, duration_s=5.0, stalls=stalls, overrides=S2_GAINS)
    assert not s2.fell and s2.torso_roll_max_deg < 10.0
    off = run_lockstep("flat", 0, duration_s=5.0, stalls=stalls,
                       overrides=(*S2_GAINS, "fusion:bias.max_integration_dt_s=0.0", "fusion:bias.walking_hold_gap_s=0.0"))
    assert off.fell, "the unbounded integration should fell this walk (the test would not see the fix)"


def test_the_flat_walk_survives_the_short_frequent_pauses_of_a_loaded_machine():
    """The bridge paused 12 ms every ~50 ms (what a loaded machine does to the 200 Hz loop: many
    reads 10-17 ms apart): fusion's integrated rate misses part of its integral each time and the
    gyro damping terms fed that back; the robot fell sideways at 2.1 s. With the rates withheld
    after a gap (corrector stage.rate_gap_s, rate_holdoff_s) it walks."""
    stalls = dict(stages=("usb-bridge",), pause_s=0.012, every_s=0.05, seed=0)
    s = run_lockstep("flat", 0, duration_s=4.0, stalls=stalls)
    assert not s.fell and s.torso_roll_max_deg < 10.0
    s2 = run_lockstep("flat", 0, duration_s=4.0, stalls=stalls, overrides=S2_GAINS)
    assert not s2.fell and s2.torso_roll_max_deg < 10.0
    off = run_lockstep("flat", 0, duration_s=4.0, stalls=stalls, overrides=(*S2_GAINS, "corrector:stage.rate_gap_s=0.0"))
    assert off.fell, "the rates through every gap should fell this walk (the test would not see the fix)"
