"""A stage's process paused (robovie.stages.pipeline.StallPlan): what was delivered meanwhile
reaches it when the pause ends, and its missed ticks run then as a live service's loop runs
them (robovie.bus.service.Service.run: back to back, or one after more than
runtime.max_catchup_ticks)."""
import pytest

from robovie.stages.pipeline import T0_S, FunctionStage, Pipeline, StallPlan


class Ticker:
    name, inputs, outputs, tick_hz = "ticker", ("k/in",), (), 100.0

    def __init__(self):
        self.ticks, self.seen = [], []

    def on(self, key, msg, now):
        self.seen.append((round(now - T0_S, 6), msg["i"]))
        return []

    def tick(self, now):
        self.ticks.append(round(now - T0_S, 6))
        return []


def _run(windows, until_s=0.3, tick_hz=100.0):
    t = Ticker()
    t.tick_hz = tick_hz
    src = FunctionStage(lambda k, m: [], inputs=(), outputs=("k/in",), name="src")
    p = Pipeline([src, t], bus_delay_s=0.001, encode=False,
                 stalls=StallPlan(("ticker",), windows=[(T0_S + a, T0_S + b) for a, b in windows]))
    n = iter(range(30))

    def send(now):                                        # a message every 10 ms from the source
        i = next(n, None)
        if i is not None:
            p.publish(now, "k/in", {"i": i}, "src")
    p.every(0.01, send, first_s=T0_S)
    p.run_until(T0_S + until_s)
    return t, p


def test_messages_delivered_in_a_pause_arrive_at_its_end_in_order():
    t, p = _run([(0.050, 0.095)])
    late = [(now, i) for now, i in t.seen if 0.05 <= now <= 0.095 + 1e-9]
    assert [i for _now, i in late] == [5, 6, 7, 8, 9]     # sent 50..90 ms, in order
    assert all(now == pytest.approx(0.095) for now, _i in late)
    assert [i for _now, i in t.seen] == list(range(30))
    assert p.stalled["ticker"] > 0


def test_missed_ticks_run_back_to_back_after_a_short_pause_and_once_after_a_long_one():
    t, _p = _run([(0.050, 0.095)])                        # 50..90 ms: 5 ticks missed at 100 Hz (≤ 10: caught up)
    assert t.ticks[:4] == pytest.approx([0.01, 0.02, 0.03, 0.04])
    burst = [x for x in t.ticks if 0.05 <= x < 0.1]
    assert len(burst) == 5 and all(x == pytest.approx(0.095, abs=1e-5) for x in burst)
    assert 0.1 in [round(x, 6) for x in t.ticks]          # then on the old grid again
    t, _p = _run([(0.050, 0.250)], until_s=0.3)           # 20 missed: skipped, one late tick
    burst = [x for x in t.ticks if 0.05 <= x < 0.255]
    assert burst == pytest.approx([0.25], abs=1e-5)
    assert t.ticks[t.ticks.index(burst[0]) + 1] == pytest.approx(0.26, abs=1e-5)


def test_a_plan_pauses_only_its_stages_and_is_seeded():
    a = StallPlan(("fusion",), pause_s=0.1, every_s=1.0, start_s=0.0, end_s=10.0, seed=3)
    b = StallPlan(("fusion",), pause_s=0.1, every_s=1.0, start_s=0.0, end_s=10.0, seed=3)
    assert a.windows == b.windows and 7 <= len(a.windows) <= 14
    s, e = a.windows[0]
    assert e - s == pytest.approx(0.1)
    assert a.resume_at("fusion", s + 0.05) == e and a.resume_at("fusion", e) is None
    assert a.resume_at("corrector", s + 0.05) is None
    every = StallPlan((), windows=[(1.0, 1.2)])
    assert every.resume_at("corrector", 1.1) == pytest.approx(1.2)
    with pytest.raises(ValueError):
        StallPlan(("fusion",), pause_s=0.5, every_s=0.4)
