"""Corrections from the moment the robot is placed (issue 19, item 2's first term): standing,
before the slope estimate is ready, ``before_slope_ready = "orientation"`` stands the torso
up from the orientation alone; ``"wait"`` (the thesis, shipped) sends nothing until the
estimate is ready. The plant here: feet flat on a plane, the torso tilted by the plane less
the ankle correction in force (what the physics does, without its dynamics)."""
import math
from types import SimpleNamespace

import pytest

from robovie import frames
from robovie.corrector import Corrector, load_corrector_config
from robovie.robot_model import load_robot_model

MODEL = load_robot_model()
DT = 0.02
PLANE_PITCH, PLANE_ROLL = -11.0, 3.0          # 11° uphill, left side 3° higher


def est(pitch=0.0, roll=0.0, ready=True):
    return SimpleNamespace(slope_pitch_deg=pitch, slope_roll_deg=roll, ready=ready)


def corrector(mode):
    cfg = load_corrector_config()
    cfg["gains"]["before_slope_ready"] = mode
    return Corrector(MODEL, None, cfg)


def ankle_correction(c, out):
    """(pitch, roll) the ankles turn the soles by: the right (downhill) leg, which only the
    ankle terms move (the left one is raised through the IK)."""
    o = out.offsets_deg if out else {}
    return (c._s_ap["right"] * o.get("right_ankle_pitch", 0.0), c._s_ar["right"] * o.get("right_ankle_roll", 0.0))


def stand(c, seconds, ready_after_s=math.inf, estimate=(PLANE_PITCH, PLANE_ROLL), t0=0.0, out=None):
    rows = []
    for k in range(int(round(seconds / DT))):
        t = t0 + k * DT
        ap, ar = ankle_correction(c, out)
        torso_pitch, torso_roll = PLANE_PITCH - ap, PLANE_ROLL - ar
        q = frames.quat_from_roll_pitch(math.radians(torso_roll), math.radians(torso_pitch))
        ready = t >= ready_after_s
        out = c.tick(t, (q, t), (est(*estimate, ready=ready) if ready else est(ready=False), t))
        rows.append((t, torso_pitch, torso_roll, out))
    return rows


def test_the_thesis_path_waits_for_the_slope_estimate():
    rows = stand(corrector("wait"), 3.0)
    t, pitch, roll, out = rows[-1]
    assert not out.active and "slope not ready" in out.reason
    assert all(v == 0.0 for v in out.offsets_deg.values())
    assert pitch == PLANE_PITCH                              # the torso keeps the plane's tilt
    assert load_corrector_config()["gains"]["before_slope_ready"] == "wait"   # shipped: the thesis


def test_orientation_stands_the_torso_up_before_the_estimate_is_ready():
    rows = stand(corrector("orientation"), 4.0)
    t, pitch, roll, out = rows[-1]
    assert out.active and "slope from the orientation" in out.reason
    assert abs(pitch) < 0.2 and abs(roll) < 0.2              # the torso upright, from the orientation alone
    first = next(r for r in rows if abs(r[1]) < 0.5 * abs(PLANE_PITCH))
    assert first[0] < 1.5                                     # half-way up within 1.5 s of placement
    # no overshoot past upright by more than a fraction of a degree (a slow integrator on the tilt)
    assert max(r[1] for r in rows) < 0.5
    assert out.raised_side == "left"                          # §7.1.4: the uphill leg raised, as from the estimate


def test_the_estimate_takes_over_without_a_jump():
    c = corrector("orientation")
    rows = stand(c, 3.0)
    before = rows[-1][3].offsets_deg
    rows += stand(c, 2.0, ready_after_s=0.0, estimate=(PLANE_PITCH + 0.5, PLANE_ROLL), t0=3.0, out=rows[-1][3])
    after = rows[-1][3]
    assert after.active and "orientation" not in after.reason
    steps = [max(abs(b.offsets_deg[n] - a.offsets_deg[n]) for n in a.offsets_deg)
             for (_, _, _, a), (_, _, _, b) in zip(rows[140:], rows[141:])]
    assert max(steps) < 0.05                                   # deg per tick across the hand-over
    assert ankle_correction(c, after)[0] == pytest.approx(PLANE_PITCH + 0.5, abs=0.1)
    assert before.keys() == after.offsets_deg.keys()


def test_no_substitute_for_a_dead_slope_stage_or_a_stale_orientation():
    c = corrector("orientation")
    up = frames.quat_from_roll_pitch(0.0, math.radians(-8.0))
    for k in range(100):
        t = k * DT
        out = c.tick(t, (up, t), None)                        # no slope message ever: not placement
    assert not out.active and "no slope" in out.reason and out.envelope == 0.0
    c = corrector("orientation")
    for k in range(100):
        t = k * DT
        out = c.tick(t, (up, t - 0.5), (est(ready=False), t))   # stale orientation
    assert not out.active and "stale" in out.reason and out.envelope == 0.0


def test_the_switch_is_checked_and_live():
    c = corrector("wait")
    c.set_params(before_slope_ready="orientation")
    assert c.params["before_slope_ready"] == "orientation"
    with pytest.raises(ValueError, match="before_slope_ready"):
        c.set_params(before_slope_ready="always")


def _placed(mode):
    from robovie.physics.lockstep import run_lockstep
    s = run_lockstep("incline_uphill", 2, slope_deg=10.0, robot="spread", stand_s=1.6, blend_s=0.2, duration_s=0.2,
                     overrides=[f"corrector:gains.before_slope_ready='{mode}'"], trace=True)
    return s, [r for r in s.extra["trace"] if 0.7 <= r["t"] <= 0.9]


def test_physics_placed_on_10_degrees_uphill_the_torso_stands_up_before_the_estimate():
    """A short physics run (2 s): the erect robot placed on 10° uphill (seed 2 does not tip in the
    body's settling) leans back with the plane until the estimate is ready (the thesis); from
    the orientation it is most of the way up by 0.8 s, when no estimate exists yet."""
    wait, rows_w = _placed("wait")
    orient, rows_o = _placed("orientation")
    assert rows_w and rows_o
    assert all(math.isnan(r["est_pitch_deg"]) for r in rows_w + rows_o)      # no slope estimate yet
    assert all(r["torso_pitch_deg"] < -9.5 for r in rows_w)                  # still the plane's tilt
    assert all(r["torso_pitch_deg"] > -7.0 for r in rows_o)                  # standing up
    assert not orient.fell and not wait.fell
