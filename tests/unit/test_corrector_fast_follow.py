"""Walking, a slope driver's change beyond ±c_walking_band_deg followed at c_walking +
c_walking_fast (issue 19: a faster answer to a tilting plane); inside the band eq. 7.6 as the
thesis; 0 = the thesis; standing untouched; c_walking + c_walking_fast ≤ 1 enforced."""
import math
from types import SimpleNamespace

import pytest

from robovie import frames
from robovie.corrector import load_corrector_config

from corrector_walks import PRE_TUNE, corrector

DT = 0.02
UP = frames.quat_from_roll_pitch(0.0, 0.0)


def drivers(c, slope_pitch, n, t0=0.0, pose=(1, 0.1)):
    """The smoothed slope-pitch driver after each of n ticks on a plane of this pitch."""
    est = SimpleNamespace(slope_pitch_deg=slope_pitch, slope_roll_deg=0.0, ready=True)
    ys = []
    for k in range(n):
        t = t0 + k * DT
        c.tick(t, (UP, t, (0.0, 0.0)), (est, t), pose)
        ys.append(c._smooth.y[0])
    return ys


def test_zero_is_eq_7_6():
    assert load_corrector_config()["gains"]["c_walking_fast"] == 0.0
    cw = load_corrector_config()["gains"]["c_walking"]
    ys = drivers(corrector(), 10.0, 50)
    assert ys[-1] == pytest.approx(10.0 * (1 - (1 - cw) ** 50), rel=1e-12)


def test_beyond_the_band_the_driver_follows_fast_inside_it_as_the_thesis():
    cw, fast, band = 0.01, 0.1, 2.0
    ys = drivers(corrector(c_walking=cw, c_walking_fast=fast, c_walking_band_deg=band), 10.0, 200)
    # first tick: 0.01·10 + 0.1·(10 − 2)
    assert ys[0] == pytest.approx(cw * 10.0 + fast * 8.0, rel=1e-12)
    # the difference shrinks fast to the band (thesis: 10 → 8.2° in 20 ticks), then at eq. 7.6's pace only
    thesis = drivers(corrector(c_walking=cw), 10.0, 200)
    assert 10.0 - ys[19] < band + 1.0 and 10.0 - thesis[19] > 8.0
    k = next(i for i, y in enumerate(ys) if 10.0 - y <= band)
    d0 = 10.0 - ys[k + 1]
    assert 10.0 - ys[k + 2] == pytest.approx(d0 * (1 - cw), rel=1e-9)
    assert all(y <= 10.0 for y in ys)                                 # never overshoots


def test_standing_is_untouched():
    a = drivers(corrector(walking=False, c_walking_fast=0.5), 10.0, 30, pose=None)
    b = drivers(corrector(walking=False), 10.0, 30, pose=None)
    assert a == b


def test_more_than_one_in_sum_is_refused():
    with pytest.raises(ValueError, match="c_walking_fast"):
        corrector(c_walking=0.5, c_walking_fast=0.6)
    with pytest.raises(ValueError, match="c_walking_band_deg"):
        corrector(c_walking_band_deg=math.nan)


def test_physics_the_ankles_follow_a_tilting_plane_sooner():
    """MuJoCo, the slope table's function: randomised seed 3, the plane tilted by hand to 10°
    (from 1 s into the walk, over 3 s). Between 3.5 and 4.1 s into the walk the slope estimate is
    several degrees behind the plane; with c_walking_fast 0.05 the ankle-pitch offsets are at
    least 1.5× the thesis' eq. 7.6 ones (bench/results/slope_cycle.md: no more seeds walk). The
    shipped values before the tuner's (PRE_TUNE), as measured there."""
    from robovie.physics.lockstep import run_lockstep

    def ankle(fast):
        r = run_lockstep("hand_tilt", 3, slope_deg=10.0, corrections=True, duration_s=4.2, robot="randomised",
                         overrides=[*PRE_TUNE, f"corrector:gains.c_walking_fast={fast}"], trace=True)
        rows = [x for x in r.extra["trace"] if x["walk_t"] is not None and 3.5 <= x["walk_t"] <= 4.1]
        assert len(rows) > 20
        return sum(abs(x["offsets"]["left_ankle_pitch"]) + abs(x["offsets"]["right_ankle_pitch"])
                   for x in rows) / (2 * len(rows))

    thesis, fast = ankle(0.0), ankle(0.05)
    assert thesis > 0.3 and fast > 1.5 * thesis
