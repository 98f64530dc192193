"""issue 18 step 8: the in-process loop's cuts deliver and compute what they did.

* the pipeline rounds a publication's delivery time once when every subscriber gets the same
  hop: the same deliveries, at the same times, in the same order as the per-subscriber path;
* the stages' clock in the simulated loop reads the pipeline's now() without going through it;
* the lockstep monitor reads the physics body's attitude (a part of its truth), and only when
  it uses it: the same values as the whole truth, and the same summary as a traced run.
"""
import math

import pytest

from robovie import bus
from robovie.physics.lockstep import run_lockstep
from robovie.stages.pipeline import Pipeline


class _Rec:
    """A stage that logs what reaches it (when, what) and passes an orientation on."""

    tick_hz = None

    def __init__(self, name, inputs, log, out=None):
        self.name, self.inputs, self.outputs, self.log, self.out = name, tuple(inputs), (), log, out

    def on(self, key, msg, now):
        self.log.append((self.name, now, key, msg["seq"], msg["t"]))
        if self.out is not None:
            return [(self.out, dict(quat_wxyz=[1.0, 0.0, 0.0, 0.0], roll_deg=0.0, pitch_deg=0.0,
                                    gyro_x_rad_s=0.0, gyro_y_rad_s=0.0, quality="ok", mode="tilt",
                                    vgyro_used=False))]
        return []


def _run(delay, hop_fn, times):
    log = []
    stages = [_Rec("fusion", ["x/in"], log, out=bus.ORIENT), _Rec("slope", [bus.ORIENT], log),
              _Rec("corr", [bus.ORIENT], log), _Rec("third", [bus.ORIENT], log)]
    p = Pipeline(stages, bus_delay_s=delay, hop=hop_fn)
    for i, t in enumerate(times):
        p.inject("x/in", {"t": t, "seq": i, "pub": "rec", "pub_id": "0123456789abcdef"}, t=t)
    p.run_until(max(times) + 1.0)
    return log, [e[:2] for e in p._heap], p._n, dict(p.published), dict(p.dropped)


@pytest.mark.parametrize("delay", [0.0, 0.001, 0.0005, 1e-10, 0.0049999999995, 1 / 3])
def test_one_rounded_delivery_time_gives_what_rounding_per_subscriber_gave(delay):
    # awkward times: on the 1 ns grid and just off it, halfway cases, repeated and close ones
    times = sorted([1000.0 + k * 0.005 for k in range(60)] + [1000.0000000005, 1000.1234567895, 1000.2,
                   1000.2, 1000.2 + 1e-13, 1000.3000000004999, 1000.0049999999995])
    fixed = _run(delay, None, times)
    per = _run(delay, lambda t, s, k: t + delay, times)
    assert fixed == per
    log = fixed[0]
    assert len(log) > 4 * len(times) - 8
    # every subscriber of a publication got it at the one rounded time
    by_pub = {}
    for name, now, key, seq, _t in log:
        if key == bus.ORIENT:
            by_pub.setdefault(seq, set()).add(now)
    assert all(len(v) == 1 for v in by_pub.values())


def test_the_stages_clock_in_the_simulated_loop_is_the_pipelines_now():
    from robovie.sim.factory import board_spec_from_config, sim_config
    from robovie.stages.loop import sim_pipeline
    s = sim_config([])["sim"]
    p, _board = sim_pipeline(board_spec_from_config(s, body="kinematic", scenario="flat", seed=1, walk="standing"))
    bridge = p.by_name["usb-bridge"]
    seen = []
    for t_end in (1000.0, 1000.0051, 1000.3, 1000.30000000049, 1001.7):
        p.run_until(t_end)
        seen.append((bridge.clock(), p.now()))
        assert bridge.core.clock() == p.now() and bridge.core.link.clock() == p.now()
    assert all(a == b and type(a) is float for a, b in seen)
    assert seen[-1][1] == 1001.7


_ATTITUDE = ("torso_quat", "torso_roll_rad", "torso_pitch_rad", "plane_pitch_rad", "plane_roll_rad",
             "heading_rad", "feet_in_contact")


@pytest.mark.parametrize("scenario,slope", [("incline_sideways", 6.0), ("hand_tilt", 8.0),
                                            ("flat_then_incline", None)])
def test_the_physics_bodys_attitude_is_its_truths(scenario, slope):
    checked = []

    def on_tick(t, body):
        a, tr = body.attitude(), body.truth()
        assert list(a) == list(_ATTITUDE)
        assert {k: tr[k] for k in _ATTITUDE} == a
        assert all(repr(tr[k]) == repr(a[k]) for k in _ATTITUDE)      # zeros' signs, NaN
        checked.append(any(a["feet_in_contact"].values()))
    run_lockstep(scenario, 2, slope_deg=slope, duration_s=1.5, on_tick=on_tick, robot="randomised")
    assert len(checked) > 200 and any(checked)


def _summary(s):
    d = s.as_dict()
    for k in ("wall_s", "cpu_s", "build_s"):
        d.pop(k)
    d["extra"] = {k: v for k, v in d["extra"].items() if k != "trace"}
    return repr(d)      # NaN == NaN as text


@pytest.mark.parametrize("kw", [
    dict(scenario="incline_uphill", seed=0, slope_deg=6.0, duration_s=2.0),
    # falls standing, before the walk (the truth read only at the fall)
    dict(scenario="incline_sideways", seed=10, slope_deg=20.0, duration_s=2.0, robot="randomised"),
    # falls walking
    dict(scenario="incline_uphill", seed=2, slope_deg=12.0, duration_s=6.0, corrections=False,
         sim_overrides=["sim.hold_s=0"]),
    dict(scenario="hand_tilt", seed=7, slope_deg=10.0, duration_s=2.0, body="kinematic"),
])
def test_the_monitor_reading_the_attitude_when_it_uses_it_sums_up_what_the_whole_truth_did(kw):
    plain = run_lockstep(**kw)
    traced = run_lockstep(**kw, trace=True)
    assert _summary(plain) == _summary(traced)
    assert traced.extra["trace"] and "trace" not in plain.extra
    if kw["slope_deg"] >= 12.0:
        assert plain.fell and plain.extra["fall_pitch_deg"] is not None
        assert (plain.fall_t_s < 0) == (kw["scenario"] == "incline_sideways")
    assert math.isfinite(plain.tilt_mean_deg)


# -- configuration data copied without copy.deepcopy --------------------------------------------

def _same_tree(a, b, orig):
    """a and b equal, with the same types and key order throughout, and a shares no dict or list
    with orig (the data copied)."""
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert list(a) == list(b)
        assert a is not orig or not isinstance(orig, (dict, list))
        for k in a:
            _same_tree(a[k], b[k], orig.get(k) if isinstance(orig, dict) else None)
    elif isinstance(a, list):
        assert len(a) == len(b) and a is not orig
        for i, (x, y) in enumerate(zip(a, b)):
            _same_tree(x, y, orig[i] if isinstance(orig, list) and i < len(orig) else None)
    else:
        assert repr(a) == repr(b)


def test_copy_data_gives_what_deepcopy_gave_on_every_shipped_toml_and_odd_values():
    import copy
    import datetime
    import tomllib
    from pathlib import Path

    import numpy as np

    import robovie
    from robovie.config import copy_data
    files = sorted(Path(robovie.__file__).parent.rglob("*.toml"))
    assert len(files) > 15
    for f in files:
        data = tomllib.loads(f.read_text(encoding="utf-8"))
        _same_tree(copy_data(data), copy.deepcopy(data), data)
    odd = {"t": (1, [2, 3]), "d": datetime.date(2026, 1, 2), "a": np.arange(3.0), "nan": math.nan, "neg0": -0.0,
           "big": 10 ** 30, "b": [True, None, "x", [[{}], []]], "sub": {"x": collections_ordered()}}
    c = copy_data(odd)
    assert repr(c) == repr(copy.deepcopy(odd))
    assert c["t"] == odd["t"] and c["t"][1] is not odd["t"][1]          # a tuple: deepcopy's copy
    assert c["a"] is not odd["a"] and np.array_equal(c["a"], odd["a"])
    assert type(c["sub"]["x"]) is type(odd["sub"]["x"]) and c["sub"]["x"] is not odd["sub"]["x"]
    c["b"][3][0][0]["new"] = 1
    assert odd["b"][3][0][0] == {}


def collections_ordered():
    import collections
    return collections.OrderedDict(a=[1], b={"c": 2.5})


def test_the_pipeline_configs_and_the_board_are_built_as_with_deepcopy(monkeypatch):
    import copy

    from robovie import config
    from robovie.robot_model import load_robot_model
    from robovie.stages.config import PIPELINE, pipeline_configs
    from robovie.walk import load_walk
    overrides = ["corrector:gains.c_walking=0.02", "fusion:filter.beta=0.05", "slope-estimator:mode.walking_from_first_pose=true"]
    new = [pipeline_configs(o, services=PIPELINE, walk="default") for o in ([], overrides)]
    walk_new, model_new = load_walk("default"), load_robot_model()
    monkeypatch.setattr(config, "copy_data", copy.deepcopy)
    import tomllib

    import robovie.robot_model
    import robovie.walk
    monkeypatch.setattr(robovie.walk, "loads_toml", tomllib.loads)           # the parse of before
    monkeypatch.setattr(robovie.robot_model, "loads_toml", tomllib.loads)
    old = [pipeline_configs(o, services=PIPELINE, walk="default") for o in ([], overrides)]
    for a, b in zip(new, old):
        _same_tree(a, b, None)
    assert new[1]["corrector"]["gains"]["c_walking"] == 0.02
    assert load_walk("default").joints_deg_at(0.37) == walk_new.joints_deg_at(0.37)
    m = load_robot_model()
    assert repr(m.joints) == repr(model_new.joints) and m.leg == model_new.leg


# -- the randomised robot's bus hop draws its exponentials in blocks ---------------------------

@pytest.mark.parametrize("mean_s,max_s", [(0.0004, 0.005), (0.004, 0.02), (1e-300, 1e-3), (3.0, 1e300), (0.0, 0.005)])
def test_the_bus_jitter_drawing_in_blocks_gives_the_scalar_draws_delays(mean_s, max_s):
    import numpy as np

    from robovie.physics.randomisation import BusJitter

    class Scalar(BusJitter):              # the hop as it drew before: one scalar draw per delivery
        def __call__(self, t, subscriber, key):
            extra = min(float(self._rng.exponential(self.mean_s)), self.max_s) if self.mean_s > 0 else 0.0
            at = t + self.base_s + extra
            last = self._last.get((subscriber, key))
            if last is not None and at < last:
                at = last
            self._last[(subscriber, key)] = at
            self.extra_max_s = max(self.extra_max_s, extra)
            self.n += 1
            return at

    rng = np.random.default_rng(7)
    new, old = BusJitter(0.001, mean_s, max_s, seed=11), Scalar(0.001, mean_s, max_s, seed=11)
    t = 1000.0
    for i in range(3 * BusJitter.DRAW_BLOCK + 77):          # across block ends
        t += float(rng.choice([0.0, 0.005, 1e-9, 0.0001]))
        sub, key = ("fusion", "slope", "corrector")[i % 3], ("a", "b")[i % 2]
        a, b = new(t, sub, key), old(t, sub, key)
        assert repr(a) == repr(b)
    assert (new.n, new.extra_max_s, new._last) == (old.n, old.extra_max_s, old._last)
