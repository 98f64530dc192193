"""Visual gyroscope fusion: a delayed absolute orientation as the drift-free reference."""
import math

import numpy as np
import pytest

from robovie.frames import quat_conjugate, quat_multiply, quat_to_matrix
from filter_builders import plain
from robovie.fusion.vgyro import VisualGyroFilter

DT = 0.005


def true_motion(n):
    """Smooth 3-D rotation; returns quats (n,4) and body rates (n,3)."""
    t = np.arange(n) * DT
    w = np.stack([0.6 * np.sin(0.7 * t), 0.4 * np.cos(0.5 * t), 0.3 + 0.2 * np.sin(0.3 * t)], axis=1)
    q = np.empty((n, 4))
    q[0] = [1, 0, 0, 0]
    for i in range(1, n):
        th = np.linalg.norm(w[i]) * DT
        dq = np.concatenate([[math.cos(th / 2)], math.sin(th / 2) * w[i] / np.linalg.norm(w[i])])
        q[i] = quat_multiply(q[i - 1], dq)
        q[i] /= np.linalg.norm(q[i])
    return t, q, w


def angle_deg(a, b):
    e = quat_multiply(a, quat_conjugate(b))
    return math.degrees(2 * math.acos(min(1.0, abs(e[0]))))


def run(n, bias, visual=True, latency_s=0.05, period_s=1 / 15, gain=0.3, bias_gain=0.05):
    t, q, w = true_motion(n)
    f = VisualGyroFilter(plain("full", beta=0.02, max_gap_s=1.0), gain=gain, bias_gain=bias_gain)
    pending = []
    next_cap = 0.0
    errs = []
    for i in range(n):
        acc = quat_to_matrix(q[i])[2, :]
        qe = f.update(t[i], w[i] + bias, acc)
        if visual:
            if t[i] >= next_cap:                 # capture now, arrives latency_s later
                pending.append((t[i] + latency_s, t[i], q[i].copy()))
                next_cap += period_s
            while pending and pending[0][0] <= t[i]:
                _, tc, qv = pending.pop(0)
                f.visual_update(tc, qv)
        errs.append(angle_deg(f.quat, q[i]))
    return np.array(errs), f


def test_visual_reference_removes_gyro_bias_error():
    bias = np.array([0.02, -0.015, 0.04])       # rad/s; the z part makes heading drift
    n = 12000                                    # 60 s
    e_without, _ = run(n, bias, visual=False)
    e_with, f = run(n, bias, visual=True)
    assert e_without[-1000:].mean() > 5.0        # heading drifts away without a reference
    assert e_with[-1000:].mean() < 0.1 * e_without[-1000:].mean()
    assert np.linalg.norm(f.bias_rad_s - bias) < 0.5 * np.linalg.norm(bias)  # bias learnt, roughly


@pytest.mark.parametrize("latency_s", [0.0, 0.05, 0.15])
def test_latency_does_not_destabilise(latency_s):
    bias = np.array([0.0, 0.0, 0.03])
    e, f = run(8000, bias, visual=True, latency_s=latency_s)
    assert np.all(np.isfinite(e))
    assert e[-2000:].max() < 1.5
    assert np.all(np.abs(f.bias_rad_s) < 0.1)


def test_without_visual_updates_the_filter_is_unchanged():
    t, q, w = true_motion(500)
    bare = plain("projected", beta=0.1, max_gap_s=1.0)
    wrapped = VisualGyroFilter(plain("projected", beta=0.1, max_gap_s=1.0))
    for i in range(500):
        acc = quat_to_matrix(q[i])[2, :]
        assert np.array_equal(bare.update(t[i], w[i], acc), wrapped.update(t[i], w[i], acc))


def test_bad_visual_input_is_refused():
    f = VisualGyroFilter(plain("full", beta=0.1))
    assert not f.visual_update(0.0, [1, 0, 0, 0])          # not initialised
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    f.update(0.01, [0, 0, 0], [0, 0, 1])
    assert not f.visual_update(0.005, [np.nan, 0, 0, 0])
    assert not f.visual_update(-5.0, [1, 0, 0, 0])          # older than the history
    assert f.visual_update(0.01, [1, 0, 0, 0])
