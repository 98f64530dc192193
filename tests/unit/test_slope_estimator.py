"""SlopeEstimator: readiness, modes, bad inputs (with a stand-in measurement)."""
import math

import numpy as np
import pytest

from robovie import frames
from robovie.slope import SlopeEstimator, load_slope_config


def torso_only(q, joints):
    """Stand-in for FK: soles parallel to the torso, so the slope is the torso's roll/pitch."""
    roll, pitch = frames.roll_pitch_from_quat(q)
    return pitch, roll


def make(**over):
    cfg = load_slope_config(overrides=over)
    return SlopeEstimator(config=cfg, measure=torso_only, standing_pose_deg={})


def q_of(roll_deg, pitch_deg):
    return frames.quat_from_roll_pitch(math.radians(roll_deg), math.radians(pitch_deg))


def feed_rest(est, roll=2.0, pitch=-3.0, n=200, t0=0.0, dt=0.005, noise=0.1, seed=0):
    rng = np.random.default_rng(seed)
    out = None
    for k in range(n):
        t = t0 + k * dt
        r, p = rng.normal([roll, pitch], noise)
        out = est.update(t, q_of(r, p), now_s=t, offsets_deg={})
    return out, t0 + n * dt


def test_not_ready_until_200_still_samples_then_mean():
    est = make()
    e, _ = feed_rest(est, n=199)
    assert not e.ready and e.init_count == 199 and "initialising" in e.reason
    e = est.update(0.995, q_of(2.0, -3.0), now_s=0.995, offsets_deg={})
    assert e.ready and e.reason == ""
    assert e.slope_roll_deg == pytest.approx(2.0, abs=0.05)
    assert e.slope_pitch_deg == pytest.approx(-3.0, abs=0.05)
    assert 0 < e.var_roll_deg2 < 0.05


def test_follows_a_new_plane_in_standing_mode():
    est = make()
    _, t = feed_rest(est, noise=0.0, roll=0.0, pitch=0.0)
    for k in range(400):                  # 2 s on a 5° plane
        e = est.update(t + k * 0.005, q_of(0.0, 5.0), now_s=t + k * 0.005, offsets_deg={})
    assert e.slope_pitch_deg == pytest.approx(5.0, abs=0.05)


@pytest.mark.parametrize("kwargs,reason", [
    (dict(torso_quat=[math.nan, 0, 0, 1], offsets_deg={}), "nan_orientation"),
    (dict(torso_quat=[0, 0, 0, 0], offsets_deg={}), "nan_orientation"),
    (dict(torso_quat=None, offsets_deg=None), "missing_offsets"),
    (dict(torso_quat=None, offsets_deg={}, age_s=0.2), "stale"),
    (dict(torso_quat=None, joints_deg={"left_knee": math.inf}), "nan_joints"),
])
def test_bad_input_is_counted_and_only_predicts(kwargs, reason):
    est = make()
    before, t = feed_rest(est)
    q = kwargs.pop("torso_quat")
    age = kwargs.pop("age_s", 0.0)
    q = q_of(40.0, 40.0) if q is None else q       # a wild value that must not be used
    qv = est.cfg["standing"]["q_deg2"]
    for k in range(1, 4):
        e = est.update(t, q, now_s=t + age, **kwargs)
        t += 0.005
        assert e.rejected == reason
        assert e.bad_counts[reason] == k
        assert e.slope_pitch_deg == before.slope_pitch_deg
        assert e.var_pitch_deg2 == pytest.approx(before.var_pitch_deg2 + k * qv)
        assert math.isnan(e.measured_pitch_deg)
    assert sum(e.bad_counts.values()) == 3


def test_ready_drops_after_timeout_without_usable_samples():
    est = make()
    _, t = feed_rest(est)
    e = est.update(t + 0.05, [math.nan] * 4, now_s=t + 0.05, offsets_deg={})
    assert e.ready                       # one bad sample: still within ready_timeout_s
    e = est.update(t + 0.2, [math.nan] * 4, now_s=t + 0.2, offsets_deg={})
    assert not e.ready and "no usable sample" in e.reason
    e = est.update(t + 0.21, q_of(2, -3), now_s=t + 0.21, offsets_deg={})
    assert e.ready


def test_out_of_order_sample_rejected():
    est = make()
    _, t = feed_rest(est)
    e = est.update(t - 0.5, q_of(2, -3), now_s=t - 0.45, offsets_deg={})
    assert e.rejected == "out_of_order"


def test_reset_reruns_initialisation():
    est = make()
    _, t = feed_rest(est)
    est.reset()
    e = est.update(t, q_of(-1, 1), now_s=t, offsets_deg={})
    assert not e.ready and e.init_count == 1
    e, _ = feed_rest(est, roll=-1.0, pitch=1.0, n=199, t0=t + 0.005)
    assert e.ready and e.slope_roll_deg == pytest.approx(-1.0, abs=0.05)


def test_moving_robot_never_initialises():
    est = make()
    for k in range(600):                 # 4° sway: fails the stillness check every batch
        t = k * 0.005
        e = est.update(t, q_of(4 * math.sin(t * 6), 0), now_s=t, offsets_deg={})
    assert not e.ready and est.init.rejections == 3


def test_auto_mode_walking_when_pose_index_changes_and_noise_switches():
    est = make()
    _, t = feed_rest(est)
    assert est.mode == "standing"
    e = est.update(t, q_of(2, -3), now_s=t, pose=(0, 0.0), offsets_deg={})
    e = est.update(t + 0.01, q_of(2, -3), now_s=t + 0.01, pose=(1, 0.0), offsets_deg={})
    assert e.mode == "walking"
    assert est.kf.R[0, 0] == est.cfg["walking"]["r_deg2"]
    hold = est.cfg["mode"]["walking_hold_s"]
    e = est.update(t + 0.02 + hold, q_of(2, -3), now_s=t + 0.02 + hold, pose=(1, 0.5),
                   offsets_deg={})
    assert e.mode == "standing"
    assert est.kf.R[0, 0] == est.cfg["standing"]["r_deg2"]


@pytest.mark.parametrize("first", [False, True])
def test_walking_from_the_walks_first_pose(first):
    """mode.walking_from_first_pose: the first walk pose seen after none (status 0, the walk not
    started) is walking at once; without it walking starts at the first change of pose, so the
    first pose went through the standing filter. A walk that stops (no pose) and starts again at
    the pose it stopped on is walking again at once too."""
    est = make(mode={"walking_from_first_pose": first})
    _, t = feed_rest(est)
    e = est.update(t, q_of(2, -3), now_s=t, pose=None, offsets_deg={})
    assert e.mode == "standing"
    e = est.update(t + 0.005, q_of(2, -3), now_s=t + 0.005, pose=(0, 0.0), offsets_deg={})
    assert e.mode == ("walking" if first else "standing")
    e = est.update(t + 0.01, q_of(2, -3), now_s=t + 0.01, pose=(1, 0.0), offsets_deg={})
    assert e.mode == "walking"
    t2 = t + 0.02 + est.cfg["mode"]["walking_hold_s"]
    e = est.update(t2, q_of(2, -3), now_s=t2, pose=None, offsets_deg={})     # stopped
    assert e.mode == "standing"
    e = est.update(t2 + 0.005, q_of(2, -3), now_s=t2 + 0.005, pose=(1, 0.0), offsets_deg={})
    assert e.mode == ("walking" if first else "standing")


def test_walking_sway_averages_to_the_slope():
    est = make(mode={"mode": "walking"})
    _, t = feed_rest(est, roll=0.0, pitch=4.0)
    for k in range(2000):                # 10 s of ±3° sway at ~1 Hz around a 4° pitch
        tk = t + k * 0.005
        e = est.update(tk, q_of(3 * math.sin(2 * math.pi * tk), 4 + 3 * math.cos(6.1 * tk)),
                       now_s=tk, offsets_deg={})
    assert e.mode == "walking"
    assert e.slope_pitch_deg == pytest.approx(4.0, abs=0.5)
    assert e.slope_roll_deg == pytest.approx(0.0, abs=0.5)


def _tilting_walk(est, t, seconds=8.0, step_at_s=2.0, to_pitch=8.0):
    """A walking robot (1 Hz sway of ±3°) on a plane that steps from 0 to ``to_pitch`` pitch:
    the estimate's pitch after each second."""
    out = []
    for k in range(int(seconds / 0.005)):
        tk = t + k * 0.005
        plane = to_pitch if k * 0.005 >= step_at_s else 0.0
        sway = 3.0 * math.sin(2 * math.pi * tk)
        e = est.update(tk, q_of(0.5 * sway, plane + sway), now_s=tk, offsets_deg={})
        if k % 200 == 199:
            out.append(e.slope_pitch_deg)
    return out


def test_cycle_mean_answers_a_new_plane_faster_and_still_rejects_the_sway():
    """walking_cycle (issue 19): the gait cycle's mean into a faster Kalman."""
    base = make(mode={"mode": "walking"})
    cyc = make(mode={"mode": "walking"}, walking_cycle={"enabled": True, "period_s": 1.0})
    assert cyc.kf.R[0, 0] == cyc.cfg["walking_cycle"]["r_deg2"] != base.kf.R[0, 0]
    _, t = feed_rest(base, roll=0.0, pitch=0.0)
    feed_rest(cyc, roll=0.0, pitch=0.0)
    b, c = _tilting_walk(base, t), _tilting_walk(cyc, t)
    # 2 s after the step (index 3: t = 4 s), the thesis path has made about 63 % of it; the
    # cycle mean (0.5 s window delay + τ 0.5 s) nearly all of it
    assert c[3] > 7.0 and b[3] < 6.0, (b, c)
    # settled, both hold the plane: the 3° sway is averaged out, not followed
    assert c[-1] == pytest.approx(8.0, abs=0.3)
    assert max(c[5:]) - min(c[5:]) < 0.3


def test_cycle_mean_window_is_by_time():
    from robovie.slope.estimator import CycleMean
    m = CycleMean(1.0)
    assert m.add(0.0, (1.0, 2.0)) == (1.0, 2.0)
    assert m.add(0.5, (3.0, 4.0)) == (2.0, 3.0)
    assert m.add(1.0, (5.0, 6.0)) == (4.0, 5.0)        # the sample at 0.0 is a whole period old: out
    for k in range(5000):                              # a long walk: the running sums stay exact
        z = m.add(1.0 + 0.005 * (k + 1), (1.0 + (k % 7) * 1e-3, -2.0))
    assert z[1] == -2.0 and z[0] == pytest.approx(np.mean([1.0 + (k % 7) * 1e-3 for k in range(4800, 5000)]),
                                                  abs=1e-12)
    m.reset()
    assert m.add(100.0, (7.0, 8.0)) == (7.0, 8.0)


def test_cycle_mean_period_comes_from_the_walk():
    from robovie.robot_model import load_robot_model
    from robovie.walk import load_walk
    model = load_robot_model()
    walk = load_walk("default", model=model)
    est = SlopeEstimator(model, walk, load_slope_config())           # shipped: on, the walk's period
    assert est.cycle is not None and est.cycle.period_s == walk.period_s
    assert make(walking_cycle={"enabled": True, "period_s": 0.0}).cycle is None   # no walk: the thesis' path
    with pytest.raises(ValueError, match="period_s"):
        make(walking_cycle={"enabled": True, "period_s": -1.0})
