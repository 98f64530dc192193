"""Walking, the arms' drivers (eq. 7.2–7.4: the torso's pitch θ and roll φ) at their own share of
c_walking (gains.c_walking_arms_ratio, issue 19: a fast slope pitch driver answers a tilting
plane, while arms that follow the gait's own torso sway as fast shake a steep sideways walk);
1 = eq. 7.6 with c_walking on every driver (the thesis' single c), standing untouched,
c_walking × ratio ≤ 1 enforced."""
from types import SimpleNamespace

import pytest

from robovie import frames

from corrector_walks import corrector

DT = 0.02
PITCH_DEG, ROLL_DEG = 6.0, -4.0      # the torso's measured tilt, held


def drivers(c, n, pose=(1, 0.1)):
    """The smoother's four drivers (slope pitch, slope roll, arm θ, arm φ) after each of n ticks
    with the torso held at PITCH_DEG / ROLL_DEG on an 8°/8° plane."""
    q = frames.quat_from_roll_pitch(ROLL_DEG * 3.141592653589793 / 180, PITCH_DEG * 3.141592653589793 / 180)
    est = SimpleNamespace(slope_pitch_deg=8.0, slope_roll_deg=8.0, ready=True)
    out = []
    for k in range(n):
        t = k * DT
        c.tick(t, (q, t, (0.0, 0.0)), (est, t), pose)
        out.append(tuple(c._smooth.y))
    return out


def test_one_is_the_same_run():
    a = drivers(corrector(c_walking=0.1, c_walking_arms_ratio=1.0), 40)
    b = drivers(corrector(c_walking=0.1), 40)
    assert a == b


def test_the_arm_drivers_follow_at_their_share_the_slope_drivers_as_before():
    cw, ratio = 0.1, 0.2
    ys = drivers(corrector(c_walking=cw, c_walking_arms_ratio=ratio), 40)
    ref = drivers(corrector(c_walking=cw, c_walking_arms_ratio=1.0), 40)
    assert [y[:2] for y in ys] == [y[:2] for y in ref]                     # slope drivers untouched
    theta_ref, phi_ref = ref[-1][2], ref[-1][3]
    assert abs(theta_ref) > 3.0 and abs(phi_ref) > 2.0                    # eq. 7.6 at c_walking got there
    k = 1 - (1 - cw * ratio) ** 40
    assert ys[-1][2] == pytest.approx(theta_ref / (1 - (1 - cw) ** 40) * k, rel=1e-9)
    assert ys[-1][3] == pytest.approx(phi_ref / (1 - (1 - cw) ** 40) * k, rel=1e-9)
    assert abs(ys[-1][2]) < 0.6 * abs(theta_ref) and abs(ys[-1][3]) < 0.6 * abs(phi_ref)


def test_standing_is_untouched():
    a = drivers(corrector(walking=False, c_walking_arms_ratio=0.2), 30, pose=None)
    b = drivers(corrector(walking=False, c_walking_arms_ratio=1.0), 30, pose=None)
    assert a == b


def test_out_of_bounds_or_over_one_is_refused():
    with pytest.raises(ValueError, match="c_walking_arms_ratio"):
        corrector(c_walking=0.5, c_walking_arms_ratio=3.0)
    with pytest.raises(ValueError, match="c_walking_arms_ratio"):
        corrector(c_walking_arms_ratio=0.0)


def test_physics_the_arms_follow_the_walking_torso_less_on_a_sideways_plane():
    """MuJoCo, the slope table's function: randomised seed 12 on a 12° sideways incline, shipped
    gains (c_walking 0.1). While the gait plays, the shoulder offsets with c_walking_arms_ratio 0.4
    swing with the torso's sway by well under those of eq. 7.6 at c_walking (their tick-to-tick
    change), the ankle-roll offsets (the slope roll driver, its own share) about as before."""
    from robovie.physics.lockstep import run_lockstep

    def swing(ratio):
        r = run_lockstep("incline_sideways", 12, slope_deg=12.0, corrections=True, duration_s=3.0,
                         robot="randomised", trace=True,
                         overrides=[f"corrector:gains.c_walking_arms_ratio={ratio}"])
        rows = [x for x in r.extra["trace"] if x["walk_t"] is not None and 1.0 <= x["walk_t"] <= 3.0]
        assert len(rows) > 40 and not r.fell

        def mean_step(*joints):
            return sum(abs(b["offsets"][j] - a["offsets"][j]) for a, b in zip(rows, rows[1:])
                       for j in joints) / (len(joints) * (len(rows) - 1))
        return (mean_step("left_shoulder_pitch", "right_shoulder_pitch", "left_shoulder_roll", "right_shoulder_roll"),
                mean_step("left_ankle_roll", "right_ankle_roll"))

    (arms_1, ankle_1), (arms_04, ankle_04) = swing(1.0), swing(0.4)
    print(f"shoulder step {arms_1:.3f} -> {arms_04:.3f} deg/tick, ankle roll {ankle_1:.3f} -> {ankle_04:.3f}")
    assert arms_1 > 0.05 and arms_04 < 0.7 * arms_1
    assert abs(ankle_04 - ankle_1) < 0.5 * (arms_1 - arms_04)
