"""The slope estimator's compiled update (robovie.slope.kernel, issue 18 step 4) against the Python
it replaced (tests/unit/slope_reference.py), bit for bit, and its batch path against the
per-sample path."""
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from robovie import frames, kinematics
from robovie import kinematics_kernel as kk
from robovie.robot_model import load_robot_model
from robovie.slope import SlopeEstimator, load_slope_config, measure_slope
from robovie.slope.estimator import CycleMean
from robovie.walk import load_walk

sys.path.insert(0, str(Path(__file__).parent))
import slope_reference as ref  # noqa: E402

MODEL = load_robot_model()
WALK = load_walk("default", model=MODEL)
NAMES = list(WALK.joint_names)


def torso_only(q, joints):
    roll, pitch = frames.roll_pitch_from_quat(q)
    return pitch, roll


def inputs(seed, n, bad=False, explicit=False, shaky_start=False):
    """(t, q, joints, kwargs) per sample: rest, a walk with sway and changing offsets, rest
    again; ``bad``: every kind of bad input now and then."""
    rng = np.random.default_rng(seed)
    off = {}
    for k in range(n):
        t = k * 0.005
        now = t + rng.uniform(0, 0.003)
        walking = 300 <= k < n - 400
        pose = None
        if walking:
            pose = WALK.pose_at((k - 300) * 0.005)
        elif k >= n - 400 and rng.random() < 0.5:
            pose = (0, 0.3)
        if k % 4 == 0 and k > 250:
            off = {nm: float(rng.normal(0, 2)) for nm in rng.choice(NAMES, 5, replace=False)}
        sway = 3.0 * math.sin(2 * math.pi * t) if walking else 0.0
        noise = 2.0 if shaky_start and k < 400 else 0.2
        q = frames.quat_from_roll_pitch(math.radians(rng.normal(1.0 + sway, noise)),
                                        math.radians(rng.normal(-4.0, noise)))
        kw = dict(now_s=now, pose=pose, offsets_deg=dict(off))
        jd = {a: b + 1.0 for a, b in WALK.joints_deg_at(t).items()} if explicit and k % 3 == 0 else None
        if bad and rng.random() < 0.08:
            c = int(rng.integers(0, 14))
            if c == 0:
                q = [math.nan, 0, 0, 1]
            elif c == 1:
                q = None
            elif c == 2:
                q = [0, 0, 0, 0]
            elif c == 3:
                kw["now_s"] = t + 0.5
            elif c == 4:
                t = t - 0.02
            elif c == 5:
                kw["offsets_deg"] = None
            elif c == 6:
                kw["offsets_deg"] = {"left_knee": math.nan}
            elif c == 7:
                kw["pose"] = (99, 0.1)
            elif c == 8:
                kw["pose"] = (1, math.inf)
            elif c == 9:
                kw["pose"] = (1, math.nan)
            elif c == 10:
                jd = {"left_knee": math.inf}
            elif c == 11:
                jd = {"head_yaw": 0.0}
            elif c == 12:
                q = [1e300, 1e300, 0, 0]
            else:
                t = math.nan
        yield t, q, jd, kw


CASES = {
    "walk": ({}, dict(seed=0, n=2600)),
    "no_cycle_left_foot": ({"walking_cycle": {"enabled": False}, "measurement": {"feet": "left"}},
                           dict(seed=1, n=2000)),
    "walking_right_foot_long_window": ({"mode": {"mode": "walking"}, "measurement": {"feet": "right"},
                                        "walking_cycle": {"period_s": 3.0}}, dict(seed=2, n=3000)),
    "bad_inputs": ({}, dict(seed=3, n=2600, bad=True)),
    "bad_inputs_explicit_joints": ({}, dict(seed=5, n=2600, bad=True, explicit=True)),
    "standing_small_batches": ({"mode": {"mode": "standing"}, "init": {"samples": 50}},
                               dict(seed=6, n=1200, bad=True)),
    "rejected_first_batches": ({}, dict(seed=8, n=1500, shaky_start=True)),
}


def _pair(over, **kw):
    cfg = load_slope_config(overrides=over)
    return SlopeEstimator(MODEL, WALK, cfg, **kw), ref.SlopeEstimator(MODEL, WALK, load_slope_config(overrides=over), **kw)


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("stand_in", [False, True], ids=["fk", "stand_in_measure"])
def test_update_equals_the_python_it_replaced_bit_for_bit(case, stand_in):
    over, spec = CASES[case]
    new, old = _pair(over, **({"measure": torso_only} if stand_in else {}))
    for k, (t, q, jd, kw) in enumerate(inputs(**spec)):
        if k == 1700:
            new.reset()
            old.reset()
        a, b = new.update(t, q, jd, **kw), old.update(t, q, jd, **kw)
        assert repr(a) == repr(b), (case, k)
    assert new.bad_counts == old.bad_counts and new.mode == old.mode
    assert new.init.count == old.init.count and new.init.rejections == old.init.rejections
    if case == "rejected_first_batches":
        assert new.init.rejections > 0               # the case does what it says
    if case.startswith("bad"):
        assert all(v > 0 for v in new.bad_counts.values()) or stand_in


def test_measurement_and_fk_equal_the_python_they_replaced():
    rng = np.random.default_rng(1)
    for _ in range(300):
        j = {a: b + rng.normal(0, 5) for a, b in WALK.joints_deg_at(rng.uniform(0, 2)).items()}
        q = rng.normal(size=4)
        for feet in ("both", "left", "right"):
            assert measure_slope(MODEL, q, j, feet) == ref.measure_slope(MODEL, q, j, feet)
        for side in ("left", "right"):
            jr = kinematics.leg_joints_rad(MODEL, side, j)
            R, p = kinematics.sole_in_torso(MODEL, side, jr)
            R0, p0 = ref.sole_in_torso(MODEL, side, jr)
            assert R.tolist() == R0.tolist() and p.tolist() == p0.tolist()
            assert frames.matrix_to_quat(R).tolist() == ref.matrix_to_quat(R).tolist()
        assert frames.roll_pitch_from_quat(q) == ref.roll_pitch_from_quat(q)
        assert frames.quat_multiply(q, q[::-1]).tolist() == ref.quat_multiply(q, q[::-1]).tolist()


def test_compiled_twins_equal_frames_and_kinematics_bit_for_bit():
    """robovie.kinematics_kernel against the Python helpers it mirrors (its docstring says why twins)."""
    rng = np.random.default_rng(7)
    branches = set()
    for k in range(3000):
        q = rng.normal(size=4) * (1e-3 if k % 7 == 0 else 1.0)
        v = q.tolist()
        ok, *n = kk.normalized4_k(*v)
        assert ok and n == frames._normalized4(q)
        assert kk.roll_pitch_k(*n) == frames.roll_pitch_from_quat(q)
        b = rng.normal(size=4)
        assert list(kk.quat_multiply_k(*v, *b.tolist())) == frames.quat_multiply(q, b).tolist()
        R = frames.quat_to_matrix(q)
        ok, *m = kk.matrix_to_quat_k(*R.ravel().tolist())
        assert ok and m == frames.matrix_to_quat(R).tolist()
        r = R.ravel()
        branches.add(0 if r[0] + r[4] + r[8] > 0 else (1 if r[0] > r[4] and r[0] > r[8] else (2 if r[4] > r[8] else 3)))
    assert branches == {0, 1, 2, 3}                  # every case of Shepperd's method seen
    assert kk.normalized4_k(0.0, 0.0, 0.0, 0.0)[0] is False
    CH = np.zeros((5, 12))
    for _ in range(500):
        j = {a: b + rng.normal(0, 20) for a, b in WALK.joints_deg_at(rng.uniform(0, 2)).items()}
        for side in ("left", "right"):
            jr = kinematics.leg_joints_rad(MODEL, side, j)
            sign = kinematics.MOTOR_SIGN[side]
            G = np.array(MODEL.hip_roll_position_m(side).tolist() + [MODEL.leg.hip_roll_to_pitch_m, MODEL.leg.thigh_m,
                                                                     MODEL.leg.shank_m, MODEL.leg.ankle_to_sole_m])
            kk.leg_chain_k(G, *(sign[n] * jr[n] for n in kinematics.LEG_JOINTS), CH)
            chain = kinematics._leg_chain(MODEL, side, jr)
            assert [list(R[0]) + list(R[1]) + list(R[2]) + list(p) for R, p in chain] == CH.tolist()


def test_cycle_mean_view_equals_the_deque_over_fsum_resyncs_and_growth():
    rng = np.random.default_rng(2)
    new, old = CycleMean(2.0, capacity=4), ref.CycleMean(2.0)
    t = 0.0
    for _ in range(5000):                        # > 1024 adds (fsum), window up to ~800 rows (growth)
        t += rng.uniform(0.0, 0.005)
        z = rng.normal(size=2) * 1e3
        assert new.add(t, z) == old.add(t, z)
    assert new.ring.shape[0] > 4


def _arrays(est_names, seed, n, bad):
    """The same samples as per-sample calls (kwargs) and as arrays (update_batch)."""
    rng = np.random.default_rng(seed)
    T, NOW, Q, PI, PS, OFF, calls = [], [], [], [], [], [], []
    off = np.zeros(len(est_names))
    for k in range(n):
        t = k * 0.005
        now = t + rng.uniform(0, 0.003)
        walking = 300 <= k < n - 300
        pose = WALK.pose_at((k - 300) * 0.005) if walking else None
        if k % 4 == 0 and k > 250:
            off = np.zeros(len(est_names))
            off[rng.choice(len(est_names), 5, replace=False)] = rng.normal(0, 2, 5)
        sway = 3.0 * math.sin(2 * math.pi * t) if walking else 0.0
        q = frames.quat_from_roll_pitch(math.radians(rng.normal(1.0 + sway, 0.2)), math.radians(rng.normal(-4.0, 0.2)))
        o = off.copy()
        if bad and rng.random() < 0.08:
            c = int(rng.integers(0, 6))
            if c == 0:
                q = np.array([math.nan, 0, 0, 1])
            elif c == 1:
                now = t + 0.5
            elif c == 2:
                t = t - 0.02
            elif c == 3:
                o[3] = math.nan
            elif c == 4:
                pose = (99, 0.1)
            else:
                pose = (1, math.inf)
        T.append(t), NOW.append(now), Q.append(q), OFF.append(o)
        PI.append(-1 if pose is None else pose[0]), PS.append(0.0 if pose is None else pose[1])
        calls.append((t, q, dict(now_s=now, pose=pose, offsets_deg=dict(zip(est_names, o.tolist())))))
    return (np.array(T), np.array(NOW), np.array(Q), np.array(PI), np.array(PS), np.array(OFF)), calls


@pytest.mark.parametrize("over,bad", [({}, False), ({}, True), ({"walking_cycle": {"period_s": 3.0}}, True),
                                      ({"walking_cycle": {"enabled": False}}, True)])
def test_batch_equals_per_sample(over, bad):
    live = SlopeEstimator(MODEL, WALK, load_slope_config(overrides=over))
    batch = SlopeEstimator(MODEL, WALK, load_slope_config(overrides=over))
    (T, NOW, Q, PI, PS, OFF), calls = _arrays(live.joint_names, 4, 2400, bad)
    got = {k: [] for k in ("slope_roll_deg", "slope_pitch_deg", "var_roll_deg2", "var_pitch_deg2", "t_s",
                           "measured_roll_deg", "measured_pitch_deg", "ready", "mode", "rejected", "init_count")}
    for t, q, kw in calls:
        e = live.update(t, q, **kw)
        for k in got:
            v = getattr(e, {"rejected": "rejected"}.get(k, k))
            got[k].append(v)
    # half in one batch, a few live calls on the batch's state, the rest in another batch
    h = 1100
    b1 = batch.update_batch(T[:h], Q[:h], NOW[:h], pose_index=PI[:h], pose_since_s=PS[:h], offsets_deg=OFF[:h])
    mid = [batch.update(*calls[i][:2], **calls[i][2]) for i in range(h, h + 5)]
    b2 = batch.update_batch(T[h + 5:], Q[h + 5:], NOW[h + 5:], pose_index=PI[h + 5:], pose_since_s=PS[h + 5:],
                            offsets_deg=OFF[h + 5:])
    modes = ("standing", "walking")
    reasons = ("",) + tuple(live.bad_counts)
    for k, live_values in got.items():
        def fmt(b, i):
            v = b[k][i]
            if k == "mode":
                return modes[int(v)]
            if k == "rejected":
                return reasons[int(v)]
            return bool(v) if k == "ready" else (int(v) if k == "init_count" else float(v))
        bat = ([fmt(b1, i) for i in range(h)] + [getattr(e, k) for e in mid]
               + [fmt(b2, i) for i in range(len(T) - h - 5)])
        assert repr(bat) == repr(live_values), k
    assert batch.bad_counts == live.bad_counts and repr(batch.last) == repr(live.last)
    if bad:
        assert sum(live.bad_counts.values()) > 50
