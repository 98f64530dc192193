"""Player: due-time schedule at rate 1 and 2, max speed, key filters, window, loop, and
the sleeping driver (fake clock)."""
import itertools

import msgpack
import pytest

from robovie import bus
from robovie.recorder import McapRecorder
from robovie.recorder.replay import Player, key_matches, run
from robovie.recorder.synth import sample_payload

T0 = 1_000 * 10**9


@pytest.fixture()
def rec_path(tmp_path):
    """imu/raw every 10 ms and orient every 20 ms, for 1 s; plus one invalid payload."""
    p = tmp_path / "r.mcap"
    rec = McapRecorder(p)
    for i in range(100):
        t = T0 + i * 10_000_000
        rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, i, t / 1e9), t)
        if i % 2 == 0:
            rec.record(bus.ORIENT, sample_payload(bus.ORIENT, i // 2, t / 1e9), t + 1)
    rec.record(bus.ORIENT, b"\xc1bad", T0 + 999 * 10**6)
    rec.close()
    return p


def test_rate_1_reproduces_the_recorded_timing_and_bytes(rec_path):
    out = list(Player(rec_path))
    assert len(out) == 150                      # the invalid payload is not replayed
    imu = [(d, due) for k, d, due in out if k == bus.IMU_RAW]
    assert [msgpack.unpackb(d)["seq"] for d, _ in imu] == list(range(100))
    assert imu[0][0] == sample_payload(bus.IMU_RAW, 0, T0 / 1e9)   # exact bytes
    assert [due for _, due in imu] == pytest.approx([i * 0.01 for i in range(100)])
    dues = [due for _, _, due in out]
    assert dues == sorted(dues)


def test_rate_2_halves_every_interval(rec_path):
    one = [due for _, _, due in Player(rec_path)]
    two = [due for _, _, due in Player(rec_path, rate=2.0)]
    assert two == pytest.approx([d / 2 for d in one])
    assert two[-1] == pytest.approx(0.495, abs=1e-6)


def test_max_speed_makes_everything_due_now(rec_path):
    assert {due for _, _, due in Player(rec_path, max_speed=True)} == {0.0}


@pytest.mark.parametrize("expr,key,hit", [
    ("robovie/imu/raw", "robovie/imu/raw", True),
    ("robovie/*", "robovie/orient", True),
    ("robovie/*", "robovie/imu/raw", False),
    ("robovie/**", "robovie/imu/raw", True),
    ("robovie/**/raw", "robovie/imu/raw", True),
    ("**", "robovie/sim/truth", True),
    ("robovie/imu/**", "robovie/imu", True),       # ** matches zero chunks
    ("robovie/i*", "robovie/imu", True),
    ("robovie/**", "robovie/@cmd/x", False),       # verbatim chunks need verbatim
    ("robovie/@cmd/*", "robovie/@cmd/x", True),
])
def test_key_expressions(expr, key, hit):
    assert key_matches(expr, key) is hit


def test_key_filter_selects_keys(rec_path):
    keys = {k for k, _, _ in Player(rec_path, keys=["robovie/imu/*"])}
    assert keys == {bus.IMU_RAW}
    with pytest.raises(ValueError):
        Player(rec_path, keys=["robovie//x"])
    with pytest.raises(TypeError):
        Player(rec_path, keys="robovie/**")


def test_start_end_window_counts_due_from_start(rec_path):
    out = [(k, msgpack.unpackb(d)["seq"], due)
           for k, d, due in Player(rec_path, keys=[bus.IMU_RAW], start_s=0.25, end_s=0.5)]
    assert [s for _, s, _ in out] == list(range(25, 50))
    assert out[0][2] == pytest.approx(0.0) and out[-1][2] == pytest.approx(0.24)


def test_loop_repeats_with_a_continuing_cadence(rec_path):
    p = Player(rec_path, keys=[bus.IMU_RAW], loop=True)
    out = list(itertools.islice(p, 250))
    seqs = [msgpack.unpackb(d)["seq"] for _, d, _ in out]
    assert seqs == list(range(100)) * 2 + list(range(50))
    dues = [due for _, _, due in out]
    assert dues == pytest.approx([i * 0.01 for i in range(250)])


def test_bad_options_are_refused(rec_path, tmp_path):
    for kw in (dict(rate=0), dict(rate=float("nan")), dict(start_s=2, end_s=1),
               dict(start_s=-1)):
        with pytest.raises(ValueError):
            Player(rec_path, **kw)
    with pytest.raises(FileNotFoundError):
        Player(tmp_path / "missing.mcap")


def test_run_sleeps_until_due_and_never_drops_late_messages():
    now = [10.0]
    sleeps, sent = [], []

    def sleep(s):
        sleeps.append(s)
        now[0] += s

    def publish(k, d):
        sent.append((k, now[0]))
        if k == "slow":
            now[0] += 0.5          # this publish takes long: the next ones are late

    sched = [("a", b"", 0.0), ("b", b"", 0.1), ("slow", b"", 0.2), ("c", b"", 0.3),
             ("d", b"", 1.0)]
    assert run(sched, publish, clock=lambda: now[0], sleep=sleep) == 5
    assert [k for k, _ in sent] == ["a", "b", "slow", "c", "d"]
    assert [t for _, t in sent] == pytest.approx([10.0, 10.1, 10.2, 10.7, 11.0])
    assert all(s > 0 for s in sleeps) and len(sleeps) == 3


def test_run_starts_the_clock_at_the_first_message_not_at_the_call():
    """Reading up to a --start window takes time: the first message must not be late
    (and then the following ones burst out to catch up)."""
    now = [10.0]
    sent = []

    def slow_player():
        now[0] += 2.0              # parsing the part of the file before the window
        yield "a", b"", 0.0
        yield "b", b"", 0.1

    def sleep(s):
        now[0] += s

    run(slow_player(), lambda k, d: sent.append((k, now[0])), clock=lambda: now[0], sleep=sleep)
    assert [t for _, t in sent] == pytest.approx([12.0, 12.1])


def test_prefetch_keeps_order_and_hands_on_the_readers_error():
    from robovie.recorder.replay import prefetch
    assert list(prefetch(range(1000), depth=7)) == list(range(1000))

    def broken():
        yield 1
        raise ValueError("chunk CRC mismatch")

    it = prefetch(broken())
    assert next(it) == 1
    with pytest.raises(ValueError, match="CRC"):
        next(it)
    with pytest.raises(ValueError):
        prefetch([], depth=0).__next__()
