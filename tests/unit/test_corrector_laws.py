"""Eq. 7.2–7.4 arm saturation, eq. 7.6 smoothing, §7.1.1 raise height."""
import math

import pytest

from robovie.corrector import (Smoother, arm_pitch_deg, arm_roll_left_deg, arm_roll_right_deg,
                               raise_height_m)


@pytest.mark.parametrize("theta,c_b,expected", [
    (10.0, 0.5, 5.0),            # |θ(1+c_b)| ≤ 90: c_b·θ
    (-10.0, 0.5, -5.0),
    (60.0, 0.5, 30.0),           # exactly at the boundary: both branches give 30
    (70.0, 0.5, 20.0),           # θ(1+c_b) = 105 > 90: 90 − θ
    (-70.0, 0.5, -20.0),         # < −90: −90 − θ (thesis prints θ − 90, a typo)
    (0.0, 2.0, 0.0),
])
def test_eq_7_2_arm_pitch(theta, c_b, expected):
    assert arm_pitch_deg(theta, c_b) == pytest.approx(expected)


@pytest.mark.parametrize("theta", [-89.0, -70.0, -45.0, -31.0, 0.0, 31.0, 45.0, 70.0, 89.0])
@pytest.mark.parametrize("c_b", [0.0, 0.5, 1.0, 2.0])
def test_eq_7_2_never_past_90_in_world(theta, c_b):
    world = theta + arm_pitch_deg(theta, c_b)     # eq. 7.1
    assert abs(world) <= 90.0 + 1e-9
    if abs(theta * (1 + c_b)) <= 90:
        assert world == pytest.approx(theta * (1 + c_b))
    else:
        assert abs(world) == pytest.approx(90.0)


@pytest.mark.parametrize("phi,c_r,right,left", [
    (10.0, 1.0, 10.0, 0.0),      # right side up: only the right (uphill) arm
    (-10.0, 1.0, 0.0, -10.0),    # left side up: only the left arm
    (50.0, 1.0, 40.0, 0.0),      # φ(1+c_r) = 100 > 90: 90 − φ
    (-50.0, 1.0, 0.0, -40.0),    # < −90: −90 − φ
    (45.0, 1.0, 45.0, 0.0),      # boundary
    (0.0, 1.0, 0.0, 0.0),
])
def test_eq_7_3_7_4_arm_roll(phi, c_r, right, left):
    assert arm_roll_right_deg(phi, c_r) == pytest.approx(right)
    assert arm_roll_left_deg(phi, c_r) == pytest.approx(left)
    assert abs(phi + arm_roll_right_deg(phi, c_r) + arm_roll_left_deg(phi, c_r)) <= 90 or abs(phi) > 90


@pytest.mark.parametrize("c", [0.05, 0.3, 1.0])
def test_eq_7_6_step_response_closed_form(c):
    s = Smoother(c, 2)
    for k in range(1, 60):
        y = s.step((1.0, -2.0))
        assert y[0] == pytest.approx(1 - (1 - c) ** k, abs=1e-12)
        assert y[1] == pytest.approx(-2 * (1 - (1 - c) ** k), abs=1e-12)


def test_raise_height_thesis_number():
    # §7.1.1: ΔH = Δ_A·tan 20° ≈ 2.18-2.2 cm with the model's 60.4 mm hip spacing
    assert raise_height_m(0.0604, 20.0) == pytest.approx(0.022, abs=2e-4)
    assert raise_height_m(0.0604, -20.0) == raise_height_m(0.0604, 20.0)
    assert raise_height_m(0.06, 10.0, 30.0) == pytest.approx(0.06 * math.tan(math.radians(10)) / math.cos(math.radians(30)))
