"""Issue 18 step 6: the corrector's tick and the walk's command without numpy on small vectors
(the orientation's checks and norm in float math, the safety layer's clamps as the comparisons
builtins min/max make, the walk's spline as plain-float Horner), against the Python they
replaced (tests/unit/corrector_reference.py), bit for bit: every CorrectorOutput by repr, every
tick, and the state after."""
import math
from types import SimpleNamespace

import numpy as np
import pytest

import corrector_reference as ref
from corrector_walks import _model_and_walk
from robovie import frames
from robovie.corrector import Corrector, load_corrector_config
from robovie.walk import load_walk


def _walks():
    model, synthetic = _model_and_walk()
    return model, {"synthetic": synthetic, "default": load_walk("default", model)}


def test_spline_values_at_is_numpy_horner_bit_for_bit():
    """Walk.joints_deg_at's plain-float Horner against numpy's on the coefficient arrays: every
    value and the sign of every zero, at times in and out of the period, on knots, negative,
    ±0, tiny and huge."""
    _model, walks = _walks()
    rng = np.random.default_rng(3)
    for walk in walks.values():
        sp = walk.spline
        starts = np.array(sp._starts)
        ts = np.concatenate([rng.uniform(-40.0, 40.0, 3000), rng.uniform(0.0, sp.period_s, 3000),
                             starts, -starts, starts + sp.period_s, np.nextafter(starts, -1.0),
                             [0.0, -0.0, 5e-324, -5e-324, 1e-300, sp.period_s, -sp.period_s, 1e9 + 0.3]])
        for t in ts.tolist():
            want = sp(t).tolist()
            got = sp.values_at(t)
            assert repr(got) == repr(want), t
            assert walk.joints_deg_at(t) == dict(zip(walk.joint_names, want))


def test_quat_dot_is_numpy_dot_summed_in_order():
    """The corrector's norm of a list quaternion sums w² + x² + y² + z² left to right, which is
    what numpy's 4-element dot gave on the arrays before (checked here, so a BLAS that sums
    another way shows up as a failure, not as silently different offsets)."""
    rng = np.random.default_rng(7)
    q = rng.normal(size=(50000, 4)) * np.exp(rng.uniform(-8.0, 8.0, (50000, 1)))
    q /= np.max(np.abs(q), axis=1, keepdims=True)
    for row in q:
        w, x, y, z = row.tolist()
        assert float(row @ row) == w * w + x * x + y * y + z * z


def _orient_forms(rng, k, q):
    """The orientation in the forms a caller may pass: the bus's list (the fast path), a tuple,
    a numpy array, ints, scaled far up or down, and bad ones."""
    kind = k % 13
    if kind == 0:
        return np.asarray(q)                         # numpy path
    if kind == 1:
        return tuple(q)
    if kind == 2:
        return [v * 1e300 for v in q]                # the pre-scale keeps the norm finite
    if kind == 3:
        return [v * 1e-310 for v in q]               # subnormal components
    if kind == 4:
        return [1, 0, 0, 0]                          # ints: numpy's path
    if kind == 5 and k % 2:
        return [math.nan, 0.0, 0.0, 1.0]
    if kind == 6 and k % 3 == 0:
        return [0.0, -0.0, 0.0, 0.0]                 # no direction
    if kind == 7 and k % 5 == 0:
        return [math.inf, 0.0, 0.0, 0.0]
    if kind == 8 and k % 7 == 0:
        return [1.0, 0.0, 0.0]                       # wrong length
    return list(q)


def _inputs(n, seed, tilt_deg=4.0, slope_deg=(6.0, -3.0), rates=True, bad=True, stale_every=0):
    """A deterministic stream of (now, orient, slope, pose) as the stage passes them."""
    rng = np.random.default_rng(seed)
    out = []
    t = 100.0
    for k in range(n):
        t += 0.02 if k % 17 else 0.031                 # an off-grid tick now and then
        ph = 2 * math.pi * k / 25.0
        roll = math.radians(tilt_deg * math.sin(ph) + rng.normal(0, 0.3))
        pitch = math.radians(tilt_deg * math.cos(0.5 * ph) + rng.normal(0, 0.3))
        if k % 97 == 50:
            pitch = math.radians(60.0)                 # a fall, then clear again
        q = frames.quat_from_roll_pitch(roll, pitch, rng.normal(0, 0.2)).tolist()
        q = _orient_forms(rng, k, q) if bad else q
        t_o = t - (0.5 if stale_every and k % stale_every == 3 else 0.004)
        if rates:
            rate = (rng.normal(0, 0.4), rng.normal(0, 0.4)) if k % 11 else (math.nan, 0.1)
            orient = (q, t_o, rate)
        else:
            orient = (q, t_o)
        ready = k > 12
        sp, sr = slope_deg[0] + rng.normal(0, 0.5), slope_deg[1] + rng.normal(0, 0.5)
        if bad and k % 41 == 20:
            sp = math.nan
        slope = (SimpleNamespace(slope_pitch_deg=sp, slope_roll_deg=sr, ready=ready), t - 0.01)
        pose = None if k < 20 or k % 150 > 140 else ((k // 12) % 4, (k % 12) * 0.02)
        if bad and k % 53 == 7:
            pose = (1, math.inf)
        if bad and k % 89 == 30:
            orient = None
        if bad and k % 71 == 40:
            slope = None
        out.append((t, orient, slope, pose))
    return out


CASES = {
    "shipped": {},
    "thesis": dict(gyro_ankle_pitch_rad_per_rad_s=0.0, gyro_ankle_roll_rad_per_rad_s=0.0),
    "balance_and_phase": dict(gyro_hip_pitch_rad_per_rad_s=0.05, gyro_hip_roll_rad_per_rad_s=0.05,
                              lateral_ankle_roll_deg_per_deg=0.2, lateral_hip_roll_deg_per_deg=0.1,
                              sagittal_ankle_pitch_deg_per_deg=0.1, torso_pitch_integral_deg_per_deg_s=0.5,
                              gait_slow_s_per_deg_s=0.05, gait_double_support_s=0.05, gait_steep_deg=2.0,
                              wide_stance_deg_per_deg=0.3),
    "fast_follow": dict(c_walking_fast=0.3, c_walking_band_deg=0.5, c_walking_roll_ratio=0.5),
    "slope_rate": dict(walking_slope_rate_deg_s=5.0),
    "arms_from_slope": dict(arm_input="slope"),
}


@pytest.mark.parametrize("walk_name", ["synthetic", "default"])
@pytest.mark.parametrize("case", list(CASES))
def test_tick_equals_the_python_it_replaced(walk_name, case):
    model, walks = _walks()
    walk = walks[walk_name]
    cfg = load_corrector_config()
    for k, v in CASES[case].items():
        cfg["limits" if k in cfg["limits"] else "safety" if k in cfg["safety"] else "gains"][k] = v
    new = Corrector(model, walk, cfg)
    old = ref.Corrector(model, ref.NumpyWalk(walk), cfg)
    streams = [_inputs(700, 1), _inputs(300, 2, tilt_deg=12.0, slope_deg=(25.0, 18.0)),      # limits and clamps
               _inputs(300, 3, rates=False, bad=False, stale_every=29),
               _inputs(200, 4, slope_deg=(-40.0, -30.0))]
    for s, stream in enumerate(streams):
        if s == 2:
            new.set_enabled(False)
            old.set_enabled(False)
        if s == 3:
            new.set_enabled(True)
            old.set_enabled(True)
            new.reset()
            old.reset()
        for k, (now, orient, slope, pose) in enumerate(stream):
            a = new.tick(now, orient, slope, pose)
            b = old.tick(now, orient, slope, pose)
            assert repr(a) == repr(b), (case, s, k)
        assert repr(new._out) == repr(old._out) and repr(new._held) == repr(old._held)
        assert repr(new._smooth.y) == repr(old._smooth.y)
        assert (new._envelope, new._rate_budget, new._lag_s, new._pitch_integral_deg, new.falls) == \
            (old._envelope, old._rate_budget, old._lag_s, old._pitch_integral_deg, old.falls)


def test_the_streams_reach_the_branches_compared():
    """The comparison above is only as good as its inputs: they hit the fast and the numpy
    orientation paths, invalid and stale inputs, a fall, clamped offsets, a failed correction
    and the walking and standing modes."""
    model, walks = _walks()
    c = Corrector(model, walks["default"], load_corrector_config())
    reasons, limited, modes, falls = set(), 0, set(), 0
    for now, orient, slope, pose in _inputs(700, 1) + _inputs(300, 2, tilt_deg=12.0, slope_deg=(25.0, 18.0)):
        o = c.tick(now, orient, slope, pose)
        reasons.add(o.reason.split(" (")[0].split(";")[0])
        limited += bool(o.limited)
        modes.add(o.mode)
        falls += o.fall_event
    assert {"orientation invalid", "no orientation", "slope invalid", "no slope", "pose invalid"} <= reasons
    assert any(r.startswith("fall") for r in reasons)
    assert limited > 0 and falls > 0 and modes == {"standing", "walking"}
