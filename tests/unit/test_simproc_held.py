"""robovie.sim.held.HeldBody: the robot held in someone's hands (calibration wizard, `hold` command)."""
import math

import numpy as np
import pytest

from robovie.frames import (GRAVITY_M_S2, quat_conjugate, quat_from_roll_pitch, quat_multiply,
                            quat_to_matrix, roll_pitch_from_quat)
from robovie.sim.held import HeldBody


class FakeBody:
    """The Body interface (robovie.sim.body): level torso, its own specific force."""

    def __init__(self, q=(1.0, 0.0, 0.0, 0.0)):
        self.t_s = None
        self.q = np.asarray(q, float)
        self.scenario = None
        self.steps = 0

    def step(self, t_s, joints):
        self.t_s = t_s
        self.steps += 1

    def imu_inputs(self):
        return np.array([0.1, 0.2, GRAVITY_M_S2]), np.array([0.3, 0.0, 0.0])

    def truth(self):
        r, p = roll_pitch_from_quat(self.q)
        return {"t_s": self.t_s, "torso_quat": self.q.tolist(), "torso_roll_rad": r, "torso_pitch_rad": p,
                "angular_velocity_rad_s": [0.0, 0.0, 0.0], "plane_pitch_rad": 0.0}


def rotation_angle(qa, qb):
    e = quat_multiply(quat_conjugate(np.asarray(qa)), np.asarray(qb))
    return 2.0 * math.atan2(float(np.linalg.norm(e[1:])), abs(float(e[0])))


def run_hold(roll_deg, pitch_deg, duration_s, q0=(1.0, 0.0, 0.0, 0.0), dt=0.005, extra_s=1.0):
    inner = FakeBody(q0)
    body = HeldBody(inner)
    body.step(0.0, {})
    body.hold(quat_from_roll_pitch(math.radians(roll_deg), math.radians(pitch_deg)), duration_s)
    rows = []
    for k in range(1, int((duration_s + extra_s) / dt) + 1):
        body.step(k * dt, {})
        tr = body.truth()
        f, alpha = body.imu_inputs()
        rows.append((k * dt, np.asarray(tr["torso_quat"]), np.asarray(tr["angular_velocity_rad_s"]), f, alpha, tr))
    return inner, body, rows


@pytest.mark.parametrize("roll_deg,pitch_deg", [(90.0, 0.0), (0.0, -90.0), (25.0, -15.0), (180.0, 0.0)])
def test_reaches_the_requested_roll_pitch_within_the_duration_and_stays(roll_deg, pitch_deg):
    _, _, rows = run_hold(roll_deg, pitch_deg, 2.0)
    target = quat_from_roll_pitch(math.radians(roll_deg), math.radians(pitch_deg))
    for t, q, w, _f, _a, tr in rows:
        if t >= 2.0:
            assert rotation_angle(q, target) < 1e-6
            assert np.allclose(w, 0.0, atol=1e-12)
            assert tr["held"] is True
    # truth's roll/pitch fields agree with its quaternion
    r, p = roll_pitch_from_quat(rows[-1][1])
    assert rows[-1][5]["torso_roll_rad"] == pytest.approx(r) and rows[-1][5]["torso_pitch_rad"] == pytest.approx(p)


def test_path_is_smooth_and_monotonic_with_rate_zero_at_both_ends():
    q_start = np.array([1.0, 0.0, 0.0, 0.0])
    _, _, rows = run_hold(30.0, -20.0, 2.0)
    angles = [rotation_angle(q_start, q) for _t, q, *_ in rows]
    assert np.all(np.diff(angles) >= -1e-12)                       # never turns back
    steps = np.diff([0.0] + angles)
    total = angles[-1]
    assert np.max(steps) < 2.0 * total / (2.0 / 0.005)             # smoothstep: peak rate 1.5x the mean
    w_norm = np.array([np.linalg.norm(w) for _t, _q, w, *_ in rows])
    assert w_norm[0] < 0.01 * w_norm.max() and w_norm[int(1.99 / 0.005)] < 0.02 * w_norm.max()


def test_angular_velocity_and_acceleration_are_the_derivatives_of_the_path():
    dt = 0.005
    _, _, rows = run_hold(40.0, 10.0, 2.0, dt=dt, extra_s=0.0)
    for i in range(5, len(rows) - 5, 37):
        q_prev, q_next = rows[i - 1][1], rows[i + 1][1]
        e = quat_multiply(quat_conjugate(q_prev), q_next)          # body-frame increment
        w_fd = 2.0 * e[1:] / (2 * dt)
        assert np.allclose(rows[i][2], w_fd, atol=2e-4)
        a_fd = (rows[i + 1][2] - rows[i - 1][2]) / (2 * dt)
        assert np.allclose(rows[i][4], a_fd, atol=2e-3)


@pytest.mark.parametrize("roll_deg,pitch_deg", [(90.0, 0.0), (0.0, 90.0), (-35.0, 20.0)])
def test_specific_force_is_gravity_in_the_torso_frame(roll_deg, pitch_deg):
    _, _, rows = run_hold(roll_deg, pitch_deg, 1.0)
    for _t, q, _w, f, _a, _tr in rows[::10]:
        assert np.linalg.norm(f) == pytest.approx(GRAVITY_M_S2)
        assert np.allclose(quat_to_matrix(q) @ f, [0.0, 0.0, GRAVITY_M_S2], atol=1e-9)   # +1 g up
    # held on its right side (left up, roll +90°): +1 g along torso +y
    if (roll_deg, pitch_deg) == (90.0, 0.0):
        assert np.allclose(rows[-1][3], [0.0, GRAVITY_M_S2, 0.0], atol=1e-9)


def test_a_new_hold_starts_from_where_the_last_one_is_and_release_hands_back():
    inner = FakeBody()
    body = HeldBody(inner)
    body.step(0.0, {})
    body.hold(quat_from_roll_pitch(math.radians(60.0), 0.0), 2.0)
    body.step(1.0, {})                                             # halfway (smoothstep: 30°)
    q_mid = np.asarray(body.truth()["torso_quat"])
    assert math.degrees(roll_pitch_from_quat(q_mid)[0]) == pytest.approx(30.0, abs=1e-6)
    body.hold(quat_from_roll_pitch(0.0, math.radians(-45.0)), 1.0)
    assert rotation_angle(np.asarray(body.truth()["torso_quat"]), q_mid) < 1e-9   # no jump
    body.step(2.0, {})
    assert math.degrees(body.truth()["torso_pitch_rad"]) == pytest.approx(-45.0, abs=1e-6)
    assert inner.steps == 3                                        # the inner body keeps running
    body.release()
    assert "held" not in body.truth()
    assert np.allclose(body.imu_inputs()[0], inner.imu_inputs()[0])


def test_attribute_writes_reach_the_inner_body():
    inner = FakeBody()
    body = HeldBody(inner)
    body.scenario = {"kind": "fixed", "pitch_deg": 5.0}
    assert inner.scenario == {"kind": "fixed", "pitch_deg": 5.0}
    assert body.scenario is inner.scenario


def test_zero_duration_is_a_jump():
    _, _, rows = run_hold(20.0, 0.0, 0.0, extra_s=0.02)
    assert math.degrees(roll_pitch_from_quat(rows[0][1])[0]) == pytest.approx(20.0, abs=1e-9)
