"""Walk core (SPEC §7, thesis §8.5): periodic cubic spline, phase/status, walk files."""
import math
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from robovie import kinematics as kin
from robovie.robot_model import load_robot_model
from robovie.walk import PeriodicCubicSpline, WalkFileError, load_walk
from robovie.walkgen import generate_walk_poses, poses_to_toml

MODEL = load_robot_model()
DEFAULT = load_walk("default", MODEL)
STANDING = load_walk("standing", MODEL)
EPS = 1e-7


def _scipy_peer(walk):
    """scipy's periodic spline through the same knots (value at start_k = pose k-1)."""
    n = len(walk.poses)
    t = [walk.pose_start_s(k) for k in range(n)] + [walk.period_s]
    rows = [[walk.poses[(k - 1) % n].joints_deg[j] for j in walk.joint_names] for k in range(n + 1)]
    return CubicSpline(t, np.array(rows), bc_type="periodic")


def test_passes_through_every_pose_at_its_time():
    for k, pose in enumerate(DEFAULT.poses):
        got = DEFAULT.joints_deg_at(DEFAULT.pose_time_s(k))
        for name, value in pose.joints_deg.items():
            assert abs(got[name] - value) < 1e-9, (k, name)
            assert abs(DEFAULT.joint_deg_at(name, DEFAULT.pose_time_s(k)) - value) < 1e-9


def test_pose_times_follow_the_transition_times():
    ends = np.cumsum([p.time_s for p in DEFAULT.poses])
    assert np.allclose([DEFAULT.pose_time_s(k) for k in range(len(DEFAULT.poses))], ends)
    assert DEFAULT.period_s == pytest.approx(ends[-1])


@settings(max_examples=200, deadline=None)
@given(t=st.floats(-5.0, 5.0))
def test_matches_scipy_periodic_spline(t):
    peer = _scipy_peer(DEFAULT)
    ours = DEFAULT.joints_deg_at(t)
    ref = peer(t % DEFAULT.period_s)
    assert np.allclose([ours[j] for j in DEFAULT.joint_names], ref, atol=1e-9, rtol=0)
    for nu in (1, 2):
        d = DEFAULT.joints_deg_derivative_at(t, nu)
        assert np.allclose([d[j] for j in DEFAULT.joint_names], peer(t % DEFAULT.period_s, nu),
                           atol=1e-7, rtol=1e-9)


@settings(max_examples=100, deadline=None)
@given(n=st.integers(1, 9), data=st.data())
def test_own_spline_matches_scipy_on_random_knots(n, data):
    h = data.draw(st.lists(st.floats(0.05, 2.0), min_size=n, max_size=n))
    y = data.draw(st.lists(st.floats(-100, 100), min_size=n, max_size=n))
    knots = np.concatenate([[0.0], np.cumsum(h)])
    spline = PeriodicCubicSpline(knots[:-1], y, knots[-1])
    peer = CubicSpline(knots, y + [y[0]], bc_type="periodic") if n >= 2 else None
    for t in np.linspace(-knots[-1], 2 * knots[-1], 37):
        expected = peer(t % knots[-1]) if peer is not None else y[0]
        assert abs(spline(t)[0] - expected) < 1e-9 * max(1.0, max(map(abs, y)))


@pytest.mark.parametrize("nu", [0, 1, 2])
def test_c2_continuity_at_every_knot_and_across_the_wrap(nu):
    """The nu-th derivative barely moves across each knot (k = 0 is the wrap: end of the
    period vs its start): at most 2·EPS times the next derivative's size."""
    for k in range(len(DEFAULT.poses)):
        t = DEFAULT.pose_start_s(k)
        before_t = (t if k else DEFAULT.period_s) - EPS
        before, after = DEFAULT.spline(before_t, nu=nu), DEFAULT.spline(t + EPS, nu=nu)
        slope = np.maximum(np.abs(DEFAULT.spline(before_t, nu=nu + 1)),
                           np.abs(DEFAULT.spline(t + EPS, nu=nu + 1)))
        assert np.all(np.abs(after - before) <= 2 * EPS * slope + 1e-9), (k, nu)


def test_third_derivative_jumps_so_the_continuity_check_can_fail():
    jumps = [np.max(np.abs(DEFAULT.spline(DEFAULT.pose_start_s(k) + EPS, nu=3)
                           - DEFAULT.spline((DEFAULT.pose_start_s(k) or DEFAULT.period_s) - EPS, nu=3)))
             for k in range(len(DEFAULT.poses))]
    assert max(jumps) > 1.0


def test_derivatives_continuous_exactly_from_the_coefficients():
    """Left-limit polynomial of segment k-1 equals segment k's at the shared knot."""
    n = len(DEFAULT.poses)
    coef = DEFAULT.spline._coef
    for k in range(n):
        a, b, c, d = coef[k - 1]
        h = DEFAULT.poses[k - 1].time_s
        a2, b2, c2, d2 = coef[k]
        assert np.allclose(((a * h + b) * h + c) * h + d, d2, atol=1e-9)
        assert np.allclose((3 * a * h + 2 * b) * h + c, c2, atol=1e-9)
        assert np.allclose(6 * a * h + 2 * b, 2 * b2, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(t=st.floats(-10.0, 10.0))
def test_periodic(t):
    a = DEFAULT.joints_deg_at(t)
    b = DEFAULT.joints_deg_at(t + DEFAULT.period_s)
    assert all(abs(a[j] - b[j]) < 1e-9 for j in a)


@settings(max_examples=300, deadline=None)
@given(t=st.floats(0.0, 1.0, exclude_max=True))
def test_pose_at_and_time_of_are_inverse(t):
    t_s = t * DEFAULT.period_s
    k, since = DEFAULT.pose_at(t_s)
    assert 0 <= since < DEFAULT.poses[k].time_s + 1e-12
    assert abs(DEFAULT.time_of(k, since) - t_s) < 1e-12
    k2, since2 = DEFAULT.pose_at(DEFAULT.time_of(k, since))
    assert k2 == k and abs(since2 - since) < 1e-12


def test_pose_at_wraps_negative_and_large_times():
    k, since = DEFAULT.pose_at(-0.01)
    assert k == len(DEFAULT.poses) - 1 and abs(since - (DEFAULT.poses[-1].time_s - 0.01)) < 1e-12
    assert DEFAULT.pose_at(3 * DEFAULT.period_s + 0.2) == pytest.approx(DEFAULT.pose_at(0.2))


def test_status_mapping_round_trips_and_rejects_unknown():
    statuses = [DEFAULT.status_of(k) for k in range(len(DEFAULT.poses))]
    assert len(set(statuses)) == len(statuses)
    for k, s in enumerate(statuses):
        assert DEFAULT.pose_index_of_status(s) == k
    with pytest.raises(KeyError, match="no pose with status"):
        DEFAULT.pose_index_of_status(max(statuses) + 1)


@settings(max_examples=50, deadline=None)
@given(t=st.floats(-3.0, 3.0))
def test_standing_walk_is_the_constant_erect_pose(t):
    assert len(STANDING.poses) == 1
    got = STANDING.joints_deg_at(t)
    assert all(abs(got[j] - MODEL.erect_pose_deg[j]) < 1e-12 for j in MODEL.joints)
    d = STANDING.joints_deg_derivative_at(t, 1)
    assert all(abs(v) < 1e-12 for v in d.values())


def test_default_walk_feet_flat_and_in_limits_at_every_pose():
    height = MODEL.leg.full_length_m - MODEL.erect_leg_shortening_m
    lifted = {"left": 0, "right": 0}
    for pose in DEFAULT.poses:
        for name, v in pose.joints_deg.items():
            j = MODEL.joints[name]
            assert j.min_deg <= v <= j.max_deg
        for side in ("left", "right"):
            R, p = kin.sole_in_torso(MODEL, side, kin.leg_joints_rad(MODEL, side, pose.joints_deg))
            assert np.allclose(R, np.eye(3), atol=1e-6), (pose.name, side)
            rise = p[2] - (MODEL.hip_roll_position_m(side)[2] - height)
            assert -1e-6 < rise < 0.03
            lifted[side] += rise > 0.005
    assert lifted["left"] >= 1 and lifted["right"] >= 1
    # never both feet in the air
    for pose in DEFAULT.poses:
        rises = [kin.leg_fk(MODEL.leg, s, kin.leg_joints_rad(MODEL, s, pose.joints_deg)).dz_m
                 for s in ("left", "right")]
        assert min(rises) < -height + 1e-6


def test_committed_default_walk_is_what_the_generator_makes():
    poses = generate_walk_poses(MODEL)
    assert len(poses) == len(DEFAULT.poses)
    for gen, pose in zip(poses, DEFAULT.poses):
        assert gen["status"] == pose.status and gen["time_s"] == pose.time_s
        for name, v in gen["joints_deg"].items():
            assert abs(pose.joints_deg[name] - v) < 1e-6


def test_generator_parameters_take_effect(tmp_path):
    long_steps = generate_walk_poses(MODEL, step_length_m=0.03, lift_m=0.01, period_s=2.0)
    assert all(p["time_s"] == pytest.approx(0.25) for p in long_steps)
    path = tmp_path / "w.toml"
    path.write_text(poses_to_toml(long_steps, "w", "test"), encoding="utf-8")
    walk = load_walk(path, MODEL)
    assert walk.period_s == pytest.approx(2.0)
    assert walk.joints_deg_at(0.25)["left_hip_pitch"] != DEFAULT.joints_deg_at(0.125)["left_hip_pitch"]


def test_missing_joints_default_to_the_erect_pose(tmp_path):
    path = tmp_path / "w.toml"
    path.write_text('[[pose]]\nname = "a"\nstatus = 3\ntime_s = 0.5\n[pose.joints_deg]\nhead_yaw = 10.0\n'
                    '[[pose]]\nname = "b"\nstatus = 4\ntime_s = 0.5\n', encoding="utf-8")
    walk = load_walk(path, MODEL)
    assert walk.poses[0].joints_deg["head_yaw"] == 10.0
    assert walk.poses[0].joints_deg["left_knee"] == MODEL.erect_pose_deg["left_knee"]
    assert walk.joint_deg_at("head_yaw", walk.pose_time_s(0)) == pytest.approx(10.0, abs=1e-12)


POSE = '[[pose]]\nname = "p"\nstatus = 1\ntime_s = 0.5\n'


@pytest.mark.parametrize("text,message", [
    ("name = 'x'\n", "no \\[\\[pose\\]\\]"),
    ('[[pose]]\nname = "p"\nstatus = 1\ntime_s = 0.0\n', "time_s must be a positive"),
    ('[[pose]]\nname = "p"\nstatus = 1\n', "missing 'time_s'"),
    ('[[pose]]\nname = "p"\nstatus = 1.5\ntime_s = 0.5\n', "status must be an integer"),
    (POSE + POSE, "status 1 already used"),
    (POSE + "[pose.joints_deg]\nleft_tail = 1.0\n", "unknown joint 'left_tail'"),
    (POSE + "[pose.joints_deg]\nleft_ankle_roll = 45.0\n", "left_ankle_roll = 45.0 deg outside"),
    (POSE + "speed = 2\n", "unknown keys"),
    ("[[pose]\n", "not valid TOML"),
])
def test_bad_walk_file_gives_a_clear_error(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(WalkFileError, match=message) as info:
        load_walk(path, MODEL)
    assert "bad.toml" in str(info.value)


def test_unknown_walk_name():
    with pytest.raises(WalkFileError, match="not a built-in"):
        load_walk("moonwalk", MODEL)


def test_packaged_walk_files_exist():
    for f in ("default_walk.toml", "standing.toml"):
        assert resources.files("robovie").joinpath("data/walks", f).is_file()
