"""Phase modulation through the offsets (issue 19, corrector gains.gait_*): the legs play the
walk up to gait_lag_max_s behind the board's, slower when the torso tips back and with longer
double supports on steep ground; repaid at 1 + gait_catch_up; every gain 0 = the thesis."""
import math
from types import SimpleNamespace

import pytest

from robovie import frames, kinematics
from robovie.corrector import Corrector, load_corrector_config
from robovie.corrector.laws import gait_lag_step, stance_sides
from robovie.robot_model import load_robot_model

from corrector_walks import PRE_TUNE, synthetic_walk

MODEL = load_robot_model()
DT = 0.02
WALK = synthetic_walk(MODEL)
TERMS = ("gait_slow_s_per_deg_s", "gait_double_support_s")


def est(pitch=0.0, roll=0.0):
    return SimpleNamespace(slope_pitch_deg=pitch, slope_roll_deg=roll, ready=True)


def q_pitch(deg):
    return frames.quat_from_roll_pitch(0.0, math.radians(deg))


def corrector(**kw):
    cfg = load_corrector_config()
    for k, v in kw.items():
        cfg["limits" if k in cfg["limits"] else "gains"][k] = v
    return Corrector(MODEL, WALK, cfg)


def run(c, n, pitch_deg=0.0, slope=est(), t0=0.0, pose=(1, 0.1), walking_clock=False):
    """n ticks; ``pose`` fixed, or with walking_clock the board's walk advancing from t0."""
    out, lags = None, []
    for k in range(n):
        t = t0 + k * DT
        p = WALK.pose_at(t) if walking_clock else pose
        out = c.tick(t, (q_pitch(pitch_deg), t, (0.0, 0.0)), (slope, t), p)
        lags.append(c._lag_s)
    return out, lags


# -- the law -------------------------------------------------------------------------------
def test_lag_law_grows_with_the_backward_tip_stops_and_repays():
    # inside the dead-band: repaid at catch_up per second, never below 0
    assert gait_lag_step(0.1, 1.5, 0.2, 2.0, False, 0.5, 0.02, 0.25) == pytest.approx(0.09)
    assert gait_lag_step(0.005, 0.0, 0.2, 2.0, False, 0.5, 0.02, 0.25) == 0.0
    # tipped back 4° with a 2° dead-band: the legs' walk plays at 1 − 0.2·2 = 0.6
    assert gait_lag_step(0.0, 4.0, 0.2, 2.0, False, 0.5, 0.02, 0.25) == pytest.approx(0.4 * 0.02)
    # never faster than stopping (rate ≤ 1), never past max_lag_s
    assert gait_lag_step(0.0, 40.0, 0.2, 2.0, False, 0.5, 0.02, 0.25) == pytest.approx(0.02)
    assert gait_lag_step(0.245, 40.0, 0.2, 2.0, False, 0.5, 0.02, 0.25) == 0.25
    # tipping forward is not slowed: repaid
    assert gait_lag_step(0.1, -5.0, 0.2, 2.0, False, 0.5, 0.02, 0.25) == pytest.approx(0.09)
    # a held double support stops the legs' walk whatever the tip
    assert gait_lag_step(0.1, 0.0, 0.0, 2.0, True, 0.5, 0.02, 0.25) == pytest.approx(0.12)


# -- in the corrector ------------------------------------------------------------------------
def test_shipped_gains_are_zero_and_zero_is_the_thesis():
    cfg = load_corrector_config()
    assert all(cfg["gains"][k] == 0.0 for k in TERMS)
    a, la = run(corrector(), 150, pitch_deg=-6.0, slope=est(12.0), walking_clock=True)
    b, lb = run(corrector(gait_slow_s_per_deg_s=0.0, gait_double_support_s=0.0, gait_catch_up=2.0), 150,
                pitch_deg=-6.0, slope=est(12.0), walking_clock=True)
    assert a.offsets_deg == b.offsets_deg and set(la) == set(lb) == {0.0}


def test_tipping_back_plays_the_walk_late_by_the_lag():
    """The board's walk frozen at one instant (pose fixed), the torso 5° back: the lag climbs at
    k·(5 − 2) per second to its cap, and the offsets become walk(t − lag) − walk(t) on every joint
    beyond the term-free corrector's (level ground: the other corrections do not depend on the pose)."""
    k = 0.05
    c0, c = corrector(), corrector(gait_slow_s_per_deg_s=k)
    o0, _ = run(c0, 200, pitch_deg=-5.0)
    o, lags = run(c, 200, pitch_deg=-5.0)
    assert lags[9] == pytest.approx(10 * k * 3.0 * DT)
    cap = c.params["gait_lag_max_s"]
    assert max(lags) == lags[-1] == cap
    t = WALK.time_of(1, 0.1)
    late, now = WALK.joints_deg_at(t - cap), WALK.joints_deg_at(t)
    moved = 0
    for n in MODEL.erect_pose_deg:
        want = late.get(n, now.get(n, 0.0)) - now.get(n, 0.0)
        assert o.offsets_deg[n] - o0.offsets_deg[n] == pytest.approx(want, abs=1e-6), n
        moved += abs(want) > 0.5
    assert moved >= 4                      # the legs really play another pose
    # upright again: repaid at catch_up per second, back to the thesis' offsets exactly
    o, lags = run(c, 100, pitch_deg=0.0, t0=4.0)
    o0, _ = run(c0, 100, pitch_deg=0.0, t0=4.0)
    assert lags[0] == pytest.approx(cap - c.params["gait_catch_up"] * DT)
    assert lags[-1] == 0.0 and o.offsets_deg == pytest.approx(o0.offsets_deg, abs=1e-9)


def _both_down(c, t):
    j = {n: v for n, v in c._walk_pose(t).items()}
    dz = {s: kinematics.leg_fk(MODEL.leg, s, kinematics.leg_joints_rad(MODEL, s, j)).dz_m for s in ("left", "right")}
    return len(stance_sides(dz, c.params["stance_tolerance_m"])) == 2


def test_steep_ground_lengthens_each_double_support_and_the_swing_repays_it():
    ds = 0.06
    c = corrector(gait_double_support_s=ds)
    # 8 s of walk (1 s cycles, 2 double supports each); steep once the smoothed slope driver
    # (eq. 7.6, c_walking: τ 2 s) passes gait_steep_deg, after ~2.2 s
    _, lags = run(c, 400, slope=est(12.0), walking_clock=True)
    assert max(lags) == pytest.approx(ds, abs=1e-9)                  # each held exactly ds, never more
    grew = [k for k in range(1, len(lags)) if lags[k] > lags[k - 1]]
    late = [k for k in grew if k >= 150]                             # from 3 s: 10 double supports
    assert len(late) >= 10 * round(ds / DT) * 0.75                   # held in (almost) every one
    for k in grew:                                                   # and only in double support
        assert _both_down(c, k * DT - lags[k - 1])
    assert min(lags[150:]) == 0.0                                    # repaid within each step
    _, flat = run(corrector(gait_double_support_s=ds), 400, slope=est(4.0), walking_clock=True)
    assert set(flat) == {0.0}                                        # not steep: the thesis' timing


def test_standing_repays_the_lag_at_once_and_the_cap_bounds_it():
    c = corrector(gait_slow_s_per_deg_s=1.0, gait_lag_max_s=0.1)
    _, lags = run(c, 50, pitch_deg=-30.0)
    assert max(lags) == 0.1
    c.tick(1.0, (q_pitch(-30.0), 1.0, (0.0, 0.0)), (est(), 1.0), None)
    assert c._lag_s == 0.0


@pytest.mark.parametrize("key, bad", [("gait_slow_s_per_deg_s", -0.1), ("gait_double_support_s", 0.6),
                                      ("gait_catch_up", 0.0), ("gait_lag_max_s", math.nan)])
def test_out_of_range_values_are_refused(key, bad):
    with pytest.raises(ValueError, match=key):
        corrector(**{key: bad})


def test_physics_a_longer_double_support_on_a_10_deg_uphill():
    """The term in the MuJoCo body (the slope table's function): randomised seed 1 walking a
    10° uphill; from 2 s into the walk (steep by then) both soles touch the plane in 18.5 % of
    the motor ticks with the thesis' timing and over 25 % with each double support held 40 ms
    longer (repaid at 1.3×); it still walks. bench/results/terms.md has the slope table's view
    (measured with the shipped values before the tuner's: PRE_TUNE)."""
    from robovie.physics.lockstep import run_lockstep

    def share(ds):
        r = run_lockstep("incline_uphill", 1, slope_deg=10.0, corrections=True, duration_s=6, robot="randomised",
                         overrides=[*PRE_TUNE, f"corrector:gains.gait_double_support_s={ds}",
                                    "corrector:gains.gait_catch_up=0.3"],
                         trace=True)
        rows = [x for x in r.extra["trace"] if x["walk_t"] is not None and x["walk_t"] > 2.0]
        assert not r.fell and len(rows) > 150
        return sum(1 for x in rows if x["feet"].get("left") and x["feet"].get("right")) / len(rows)

    thesis, held = share(0.0), share(0.04)
    assert thesis < 0.22 and held > thesis + 0.06
