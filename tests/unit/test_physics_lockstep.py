"""Lockstep runs (issue 8): the walk makes progress on flat ground; same seed, same run."""
import math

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
    assert a == b
    assert a != c
    assert a["max_offset_deg"] > 0.5    # the corrector ran and its offsets went through the board


def test_corrections_off_send_no_offsets_and_the_slope_estimate_is_close():
    s = run_lockstep("incline_uphill", 1, slope_deg=4.0, corrections=False, duration_s=2.0,
                     stand_s=1.5, blend_s=0.5)
    assert s.max_offset_deg == 0.0
    assert math.isfinite(s.slope_err_pitch_deg) and s.slope_err_pitch_deg < 4.0
