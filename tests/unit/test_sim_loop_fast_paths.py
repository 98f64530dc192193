"""issue 18 step 7: the in-process loop's cuts deliver, refuse and compute what they did.

* the pipeline packs a payload only while a tap takes one (observers take none): the same
  deliveries, the same refusals and errors with and without a tap;
* the fusion stage sets the bias mode when it changes, not on every sample: the same outputs
  and the same filter parameters as setting it on every sample;
* the offset writer reuses a joint's units when its offset repeats, the slope estimator reads a
  list of four floats directly: what the paths they skip gave.
"""
import math

import numpy as np
import pytest

from robovie import bus
from robovie.stages.config import service_config
from robovie.stages.fusion import FusionStage
from robovie.stages.pipeline import FunctionStage, Pipeline, PipelineError


def _orient(i, ok=True):
    return dict(quat_wxyz=[1.0, 0.0, 0.0, 0.0] if ok else [1.0, 1.0, 0.0, 0.0], roll_deg=0.1 * i,
                pitch_deg=math.inf if i % 7 == 3 else -0.2 * i, gyro_x_rad_s=0.0, gyro_y_rad_s=0.0,
                quality="ok", mode="tilt", vgyro_used=False)


def _pipeline(tap: bool, strict=False):
    got = []
    src = FunctionStage(lambda k, m: [(bus.ORIENT, _orient(int(m["i"]), m["i"] % 5 != 1))], ["x/in"],
                        [bus.ORIENT], name="fusion")
    a = FunctionStage(lambda k, m: got.append(("a", m["t"], m["seq"], m["roll_deg"])), [bus.ORIENT], name="slope")
    b = FunctionStage(lambda k, m: got.append(("b", m["t"], m["seq"], m["pitch_deg"])), [bus.ORIENT], name="corr")
    p = Pipeline([src, a, b], bus_delay_s=0.001, strict=strict)
    seen = []
    p.observers.append(lambda t, k, m: seen.append(("obs", t, k, m["seq"])))
    if tap:
        p.taps.append(lambda t, k, m, payload: seen.append(("tap", t, k, m["seq"], type(payload).__name__)))
    for i in range(40):
        p.inject("x/in", {"i": i, "t": 1000.0 + 0.005 * i, "seq": i, "pub": "rec", "pub_id": "0123456789abcdef"},
                 t=1000.0 + 0.005 * i)
    return p, got, seen


def test_the_same_deliveries_and_refusals_with_and_without_a_tap():
    p0, got0, seen0 = _pipeline(False)
    p1, got1, seen1 = _pipeline(True)
    p0.run_until(1001.0)
    p1.run_until(1001.0)
    assert got0 == got1 and len(got0) > 20
    assert p0.refused == p1.refused and p0.refused["fusion robovie/orient"]["count"] > 5
    assert p0.published == p1.published and p0.seq == p1.seq
    # the observers see each publication first, then the taps with the packed payload
    assert [s for s in seen1 if s[0] == "obs"] == seen0
    assert seen1[0][0] == "obs" and seen1[1][0] == "tap" and {s[4] for s in seen1 if s[0] == "tap"} == {"bytes"}
    msgs = []
    p1.taps.append(lambda t, k, m, payload: msgs.append((m, payload)))
    p1.inject("x/in", {"i": 100, "t": 1001.5, "seq": 100, "pub": "rec", "pub_id": "0123456789abcdef"}, t=1001.5)
    p1.run_until(1002.0)
    (m, payload), = msgs
    assert bus.decode(bus.ORIENT, payload)["roll_deg"] == m["roll_deg"]


def test_strict_raises_the_same_error_with_and_without_a_tap():
    errs = []
    for tap in (False, True):
        p, _got, _seen = _pipeline(tap, strict=True)
        with pytest.raises(PipelineError) as e:
            p.run_until(1001.0)
        errs.append(str(e.value))
    assert errs[0] == errs[1] and "invalid robovie/orient" in errs[0]


def _raw(t, status, k):
    return dict(t=t, acc_x_counts=14 + k % 9, acc_y_counts=-22 + k % 5, acc_z_counts=31 - 1000 + k % 13,
                gyro_x_counts=3 - k % 7, gyro_y_counts=-2 + k % 3, pose_status=status)


def _every_sample(st):
    """The stage as it was: set_bias_mode on every sample."""
    def choose(t, pose_status):
        if st.cfg["bias_mode"] != "auto":
            return
        if st._last_status is not None and pose_status != st._last_status:
            st._pose_changes.append(t)
        st._last_status = pose_status
        while st._pose_changes and t - st._pose_changes[0] > st.cfg["walking_hold_s"]:
            st._pose_changes.popleft()
        st.core.set_bias_mode("walking" if len(st._pose_changes) >= 2 else "standing")
    st._choose_bias_mode = choose
    return st


@pytest.mark.parametrize("mode", ["tilt", "full"])
def test_the_bias_mode_set_on_change_gives_what_setting_it_every_sample_gave(mode):
    cfg = service_config("fusion", [f"fusion:filter.mode={mode}"])
    new, old = FusionStage(cfg), _every_sample(FusionStage(cfg))
    hold = cfg["fusion"]["walking_hold_s"]
    statuses = [0] * 100 + [1 + (i // 25) % 8 for i in range(600)] + [3] * int(hold / 0.005 + 80) \
        + [1 + (i // 20) % 8 for i in range(300)] + [0] * 50
    modes = set()
    for i, s in enumerate(statuses):
        t = 1000.0 + i * 0.005
        a, b = new.on_raw(_raw(t, s, i)), old.on_raw(_raw(t, s, i))
        assert a == b
        fa, fb = new.core.filter, old.core.filter
        assert (new.core.bias_mode, fa.beta, fa.roll_beta_ratio, new.core.gyro.leak_tau_s) == \
            (old.core.bias_mode, fb.beta, fb.roll_beta_ratio, old.core.gyro.leak_tau_s)
        assert np.array_equal(new.core._CP, old.core._CP)
        modes.add(new.core.bias_mode)
    assert modes == {"standing", "walking"}


class _EveryTime(__import__("robovie.bridge", fromlist=["OffsetWriter"]).OffsetWriter):
    """The offset writer as it was: every offset through to_units."""

    def submit(self, offsets_deg, t_s):
        for name, deg in offsets_deg.items():
            units = self.to_units(name, deg)
            self._pending[self.model.offset_var_of(name)] = units
        self.submitted += 1


def test_the_offset_writer_repeating_a_joints_float_gives_what_to_units_gave():
    """issue 18 step 7: a joint's offset equal to its previous float reuses its units; the
    pending writes, the clamp counts and the refusals are those of to_units on every offset."""
    import random

    from robovie.bridge import OffsetWriter
    from robovie.robot_model import load_robot_model
    model = load_robot_model()
    names = list(model.joints)
    rng = random.Random(3)
    new, old = OffsetWriter(model, 50.0), _EveryTime(model, 50.0)
    values = [0.0, -0.0, 1.5, -1.5, 400.0, -400.0, 1e9, 3, True, 0.1 + 0.2, 0.30000000000000004]
    for k in range(3000):
        offs = {n: (rng.choice(values) if rng.random() < 0.5 else rng.uniform(-200, 200))
                for n in rng.sample(names, rng.randint(0, len(names)))}
        if k % 50 == 7:
            offs[rng.choice(names)] = rng.choice([math.nan, math.inf, "x", None])
        if k % 97 == 5:
            offs["no_such_joint"] = 1.0
        res = []
        for w in (new, old):
            try:
                w.submit(offs, 0.01 * k)
                res.append("ok")
            except ValueError as e:
                res.append(str(e))
        assert res[0] == res[1]
        assert new._pending == old._pending and new.clamped_counts == old.clamped_counts
        assert new.submitted == old.submitted
        if k % 10 == 0:
            w_new, w_old = new.due_writes(0.01 * k), old.due_writes(0.01 * k)
            assert w_new == w_old
            new.mark_written(w_new, 0.01 * k)
            old.mark_written(w_old, 0.01 * k)
    assert sum(new.clamped_counts.values()) > 100


def test_the_slope_estimator_takes_a_list_of_four_floats_as_the_array_path_does():
    """issue 18 step 7: _quat reads a list of four floats directly; anything else as before."""
    from robovie.slope.estimator import SlopeEstimator
    est = SlopeEstimator.__new__(SlopeEstimator)
    for q in ([1.0, 0.0, 0.0, 0.0], [0.5, -0.5, 0.5, -0.5], [-0.0, 1e-300, 1e300, math.nan],
              [1, 0.0, 0.0, 0.0], [True, 0.0, 0.0, 0.0], (1.0, 0.0, 0.0, 0.0), [1.0, 0.0, 0.0],
              np.array([1.0, 0.0, 0.0, 0.0]), [np.float64(1.0), 0.0, 0.0, 0.0]):
        a = np.asarray(q, dtype=float)
        want = (True, *a.tolist()) if a.shape == (4,) else (False, 0.0, 0.0, 0.0, 0.0)
        got = est._quat(q)
        assert repr(got) == repr(want) and all(type(v) is type(w) for v, w in zip(got, want))
