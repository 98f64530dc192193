"""Property: whatever comes in, offsets stay inside the joint limits and move at most the
rate limit per tick (plus how far the commanded value itself moved, when walking)."""
import math
from types import SimpleNamespace

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robovie import frames
from robovie.corrector import Corrector
from robovie.robot_model import load_robot_model

MODEL = load_robot_model()
_WALK = None


def walk():
    global _WALK
    if _WALK is None:
        from test_corrector_core import synthetic_walk
        _WALK = synthetic_walk()
    return _WALK


anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                     st.floats(-200, 200), st.sampled_from([0.0, 89.9, -89.9, 1e9, -1e9]))
quat = st.one_of(
    st.builds(lambda r, p: frames.quat_from_roll_pitch(math.radians(r), math.radians(p)),
              st.floats(-180, 180), st.floats(-90, 90)),
    st.lists(anything, min_size=4, max_size=4), st.none())
tick = st.fixed_dictionaries({
    "dt": st.one_of(st.just(0.02), st.floats(-0.05, 0.5), st.just(math.nan)),
    "q": quat,
    "orient_age": st.one_of(st.just(0.0), st.floats(-1, 1), anything),
    "pitch": anything, "roll": anything, "ready": st.booleans(),
    "slope_age": st.one_of(st.just(0.0), st.floats(-1, 1)),
    "slope_none": st.booleans(),
    "pose": st.one_of(st.none(), st.tuples(st.integers(-2, 6), st.one_of(st.floats(0, 0.3), anything))),
    "params": st.one_of(st.none(), st.dictionaries(
        st.sampled_from(["c_b", "c_r", "c", "max_offset_deg", "rate_limit_deg_per_tick",
                         "max_slope_roll_deg", "ramp_s", "fall_tilt_deg", "bogus"]),
        st.one_of(st.floats(-1, 100), anything), max_size=3)),
    "enable": st.one_of(st.none(), st.booleans()),
})


def check_sequence(ticks, walking):
    c = Corrector(MODEL, walk() if walking else None)
    lim = {n: (j.min_deg, j.max_deg) for n, j in MODEL.joints.items()}
    t, prev, prev_cmd = 100.0, {n: 0.0 for n in lim}, dict(MODEL.erect_pose_deg)
    for tk in ticks:
        if tk["params"]:
            try:
                c.set_params(**tk["params"])
            except ValueError:
                pass
        if tk["enable"] is not None:
            c.set_enabled(tk["enable"])
        t = t + tk["dt"] if math.isfinite(tk["dt"]) else t
        now = t if math.isfinite(tk["dt"]) else math.nan
        est = SimpleNamespace(slope_pitch_deg=tk["pitch"], slope_roll_deg=tk["roll"], ready=tk["ready"])
        slope = None if tk["slope_none"] else (est, t - tk["slope_age"])
        orient = None if tk["q"] is None else (tk["q"], t - tk["orient_age"])
        pose = tk["pose"] if walking else None
        rate = c.params["rate_limit_deg_per_tick"]
        out = c.tick(now, orient, slope, pose)
        cmd = c._last_cmd
        assert set(out.offsets_deg) == set(lim)
        for n, v in out.offsets_deg.items():
            lo, hi = lim[n]
            assert math.isfinite(v), n
            assert lo - 1e-9 <= cmd[n] + v <= hi + 1e-9, (n, cmd[n], v)
            moved = abs(cmd[n] - prev_cmd[n])
            assert abs(v - prev[n]) <= rate + moved + 1e-9, (n, v, prev[n], rate)
        prev, prev_cmd = out.offsets_deg, dict(cmd)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(tick, min_size=1, max_size=40))
def test_standing_offsets_always_in_limits_and_rate_limited(ticks):
    check_sequence(ticks, walking=False)        # commanded constant: the rate limit is strict


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(tick, min_size=1, max_size=40))
def test_walking_offsets_always_in_limits_and_rate_limited(ticks):
    check_sequence(ticks, walking=True)
