"""The experimenter's hand (issue 19, placing the robot on a slope): a backstop behind the
placed physics robot until ``hold_s``. Short runs of the MuJoCo body and one lockstep."""
import math

import numpy as np
import pytest

from robovie.config import ConfigError
from robovie.frames import inclination_rad, matrix_to_quat
from robovie.physics.body import PhysicsBody
from robovie.physics.mjcf import Floor, load_physics_config
from robovie.robot_model import load_robot_model
from robovie.sim.factory import sim_config

MODEL = load_robot_model()
ERECT = dict(MODEL.erect_pose_deg)
UPHILL_14 = Floor.fixed(math.radians(-14.0), 0.0)     # uphill = negative slope pitch (robovie.frames)


def tilt_deg(body) -> float:
    return math.degrees(inclination_rad(matrix_to_quat(body.torso_matrix())))


def stand_erect(body, seconds, dt=0.005):
    """The erect command (no corrections); the torso's largest tilt from vertical."""
    worst = tilt_deg(body)
    t = body.t_s or 0.0
    for _ in range(int(round(seconds / dt))):
        t += dt
        body.step(t, ERECT)
        worst = max(worst, tilt_deg(body))
    return worst


def test_the_erect_robot_placed_on_14_deg_uphill_falls_without_a_hand():
    # the placement limit the hand is for: the erect robot's weight is behind its heels
    body = PhysicsBody(MODEL, floor=UPHILL_14)
    stand_erect(body, 2.0)
    assert body.fallen


def test_the_hand_holds_the_placed_robot_until_hold_s_then_lets_go():
    body = PhysicsBody(MODEL, floor=UPHILL_14, hold_s=1.5)
    placed = 14.0
    worst = stand_erect(body, 1.45)
    play = load_physics_config()["hold"]["play_deg"]
    assert not body.fallen and body.held
    assert worst < placed + play + 3.0          # the backstop holds it near its placed tilt
    assert body.hand_torque_max_nm > 0.1        # and had to push to do it
    stand_erect(body, 2.0)
    assert not body.held and body.fallen        # released: nothing else holds it (no corrections)
    assert np.all(body.d.xfrc_applied == 0.0)


def test_the_hand_never_stands_the_robot_up():
    # a backstop, not a support: on flat ground the erect robot stands by itself and the hand is never touched
    body = PhysicsBody(MODEL, hold_s=2.0)
    stand_erect(body, 1.0)
    assert body.held and body.hand_torque_max_nm == 0.0
    assert np.all(body.d.xfrc_applied == 0.0)


def test_no_hand_by_default_and_a_bad_hold_time_is_refused():
    assert sim_config()["sim"]["hold_s"] >= 0.0
    body = PhysicsBody(MODEL, floor=UPHILL_14)
    assert not body.held
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="hold_s"):
            PhysicsBody(MODEL, hold_s=bad)
    with pytest.raises(ConfigError, match="hold_s"):
        sim_config(["sim.hold_s=-0.5"])


def test_with_the_hand_the_corrections_stand_the_robot_up_on_12_deg_before_the_walk():
    # issue 19: corrections from the moment the robot is placed (before_slope_ready = orientation):
    # held on 12° uphill, the corrector stands the torso up from the first orientation estimate,
    # so at the walk's start (after the hand let go) the torso is near vertical
    from robovie.physics.lockstep import run_lockstep
    s = run_lockstep("incline_uphill", 1, slope_deg=12.0, duration_s=0.2, robot="randomised", trace=True,
                     overrides=["corrector:gains.before_slope_ready=orientation"], sim_overrides=["sim.hold_s=3.0"])
    before_walk = [r for r in s.extra["trace"] if r["walk_t"] is None and r["t"] > 3.5]
    assert before_walk and not s.fell
    assert max(abs(r["torso_pitch_deg"]) for r in before_walk) < 2.0
    # and the hand was gone before the walk: the robot stood by itself from 3 s on
    assert max(abs(r["torso_pitch_deg"]) for r in s.extra["trace"] if 3.0 <= r["t"]) < 3.0
