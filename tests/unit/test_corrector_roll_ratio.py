"""Walking, the roll slope driver at its own share of c_walking (gains.c_walking_roll_ratio,
issue 19: a tilting plane wants the pitch driver fast, a steep sideways plane a slow roll one);
1 = eq. 7.6 on both (the thesis; shipped 0.144 since robovie tune s3), standing untouched,
c_walking × ratio ≤ 1 enforced."""
from types import SimpleNamespace

import pytest

from robovie import frames
from robovie.corrector import load_corrector_config

from corrector_walks import corrector

DT = 0.02
UP = frames.quat_from_roll_pitch(0.0, 0.0)


def drivers(c, n, pose=(1, 0.1), pitch=8.0, roll=8.0):
    """(pitch, roll) slope drivers after each of n ticks on a plane of this pitch and roll."""
    est = SimpleNamespace(slope_pitch_deg=pitch, slope_roll_deg=roll, ready=True)
    out = []
    for k in range(n):
        t = k * DT
        c.tick(t, (UP, t, (0.0, 0.0)), (est, t), pose)
        out.append((c._smooth.y[0], c._smooth.y[1]))
    return out


def test_one_is_eq_7_6_on_both_drivers():
    cw = load_corrector_config()["gains"]["c_walking"]
    ys = drivers(corrector(c_walking_roll_ratio=1.0), 50)
    assert ys[-1][0] == pytest.approx(8.0 * (1 - (1 - cw) ** 50), rel=1e-12)
    assert ys[-1][1] == pytest.approx(8.0 * (1 - (1 - cw) ** 50), rel=1e-12)


def test_the_roll_driver_follows_at_its_share_the_pitch_driver_as_before():
    cw, ratio = 0.1, 0.2
    ys = drivers(corrector(c_walking=cw, c_walking_roll_ratio=ratio), 40)
    ref = drivers(corrector(c_walking=cw, c_walking_roll_ratio=1.0), 40)
    assert [y[0] for y in ys] == [y[0] for y in ref]                      # pitch untouched
    assert ys[-1][1] == pytest.approx(8.0 * (1 - (1 - cw * ratio) ** 40), rel=1e-12)
    assert ys[-1][1] < 0.6 * ref[-1][1]


def test_standing_is_untouched():
    a = drivers(corrector(walking=False, c_walking_roll_ratio=0.2), 30, pose=None)
    b = drivers(corrector(walking=False, c_walking_roll_ratio=1.0), 30, pose=None)
    assert a == b


def test_out_of_bounds_or_over_one_is_refused():
    with pytest.raises(ValueError, match="c_walking_roll_ratio"):
        corrector(c_walking=0.5, c_walking_roll_ratio=3.0)
    with pytest.raises(ValueError, match="c_walking_roll_ratio"):
        corrector(c_walking_roll_ratio=0.0)


def test_physics_the_ankles_follow_a_plane_tilting_in_roll_more_slowly():
    """MuJoCo, the slope table's function: randomised seed 3, the plane tilted by hand in roll to
    8° (from 1 s into the walk, over 3 s), c_walking 0.1. Late in the tilt the ankle-roll offsets
    with c_walking_roll_ratio 0.2 are well below those of eq. 7.6 on both drivers, and the
    ankle-pitch ones (a level-pitch plane: the sway only) move by far less than that."""
    from robovie.physics.lockstep import run_lockstep

    def ankles(ratio):
        r = run_lockstep("hand_tilt:pitch_deg=0,roll_deg=8", 3, corrections=True,
                         duration_s=4.2, robot="randomised", trace=True,
                         overrides=["corrector:gains.c_walking=0.1", f"corrector:gains.c_walking_roll_ratio={ratio}"])
        rows = [x for x in r.extra["trace"] if x["walk_t"] is not None and 3.5 <= x["walk_t"] <= 4.1]
        assert len(rows) > 20
        mean = lambda j: sum(abs(x["offsets"][f"left_{j}"]) + abs(x["offsets"][f"right_{j}"])  # noqa: E731
                             for x in rows) / (2 * len(rows))
        return mean("ankle_roll"), mean("ankle_pitch")

    (roll_1, pitch_1), (roll_02, pitch_02) = ankles(1.0), ankles(0.2)
    print(f"ankle roll {roll_1:.2f} -> {roll_02:.2f} deg, pitch {pitch_1:.2f} -> {pitch_02:.2f} deg")
    assert roll_1 > 1.0 and roll_02 < 0.7 * roll_1
    assert abs(pitch_02 - pitch_1) < 0.5 * (roll_1 - roll_02)
