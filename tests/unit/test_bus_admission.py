"""Issue 16: the bus contract's version 2 (publisher identity), version-1 samples and
recordings still read, unknown joints refused at decoding, and the one admission check
(:class:`robovie.bus.InputGate`) the services and the in-process pipeline share."""
from __future__ import annotations

import msgpack
import pytest

from robovie import bus
from robovie.config import common_defaults

BUS = common_defaults()["bus"]
RAW = dict(acc_x_counts=0, acc_y_counts=0, acc_z_counts=1000, gyro_x_counts=0, gyro_y_counts=0, pose_status=0)


def _raw(t, seq=0, pub="usb-bridge", pub_id="a" * 16):
    return {"v": 2, "seq": seq, "t": t, "pub": pub, "pub_id": pub_id, **RAW}


# ----------------------------------------------------------------------------- the contract

def test_a_version_1_sample_still_decodes_without_a_publisher():
    """What every recording made before issue 16 holds: v=1, no pub/pub_id."""
    v1 = msgpack.packb({"v": 1, "seq": 7, "t": 12.5, **RAW})
    m = bus.decode(bus.IMU_RAW, v1)
    assert m["v"] == 1 and m["seq"] == 7 and "pub_id" not in m
    assert 1 in bus.READ_VERSIONS and bus.SCHEMA_VERSION == 2


def test_a_version_2_sample_names_its_publisher():
    bus.identify("fusion")
    try:
        m = bus.decode(bus.ORIENT, bus.encode(bus.ORIENT, dict(
            seq=0, t=1.0, quat_wxyz=[1.0, 0.0, 0.0, 0.0], roll_deg=0.0, pitch_deg=0.0,
            gyro_x_rad_s=0.0, gyro_y_rad_s=0.0, quality="ok")))
        assert m["pub"] == "fusion" and m["pub_id"] == bus.identity()[1] and len(m["pub_id"]) == 16
    finally:
        bus.identify("robovie")


def test_offsets_naming_an_unknown_joint_are_refused_at_decoding():
    payload = msgpack.packb({"v": 2, "seq": 0, "t": 1.0, "pub": "x", "pub_id": "b" * 16,
                             "offsets_deg": {"left_ankle_pitch": 1.0, "tail": 30.0}, "active": True, "reason": ""})
    with pytest.raises(bus.DecodeError) as ei:
        bus.decode(bus.OFFSETS, payload)
    assert ei.value.kind == "unknown_joint" and "tail" in ei.value.reason
    with pytest.raises(bus.DecodeError) as ei:       # anything else wrong is malformed
        bus.decode(bus.OFFSETS, msgpack.packb({"v": 2, "seq": "x"}))
    assert ei.value.kind == "malformed"


# ----------------------------------------------------------------------------- the gate

def test_time_sanity_future_and_stale_against_the_receivers_clock():
    g = bus.InputGate(BUS)
    assert g.check(bus.IMU_RAW, _raw(100.0), 100.01) is None
    assert g.check(bus.IMU_RAW, _raw(100.0 + 1e6, 1), 100.02) == "future"
    assert g.check(bus.IMU_RAW, _raw(100.0 + BUS["future_s"] * 0.9, 2), 100.02) is None
    assert g.check(bus.IMU_RAW, _raw(0.0, 3), 100.03) == "stale"
    assert g.check(bus.IMU_RAW, _raw(100.03 - BUS["stale_s"]["imu_raw"] * 0.9, 4), 100.03) is None
    with pytest.raises(bus.Dropped) as ei:
        g.admit(bus.OFFSETS, {"v": 2, "seq": 0, "t": 0.0, "pub": "x", "pub_id": "c" * 16}, 100.0)
    assert ei.value.reason == "stale" and "old" in ei.value.message
    assert g.counts == {"future": 1, "stale": 2}


def test_a_second_publisher_is_refused_warned_once_and_shown():
    g = bus.InputGate(BUS)
    for i in range(5):
        assert g.check(bus.IMU_RAW, _raw(100.0 + i * 0.005, i), 100.0 + i * 0.005) is None
        assert g.check(bus.IMU_RAW, _raw(100.0 + i * 0.005, 10**12 + i, "intruder", "d" * 16),
                       100.001 + i * 0.005) == "second_publisher"
    notes = g.take_notices()
    assert len(notes) == 1 and notes[0][0] == "warning" and "intruder" in notes[0][1]
    st = g.status(100.03)[bus.IMU_RAW]
    assert st["owner"] == "a" * 16 and st["publishers"]["d" * 16]["refused"] == 5
    assert g.take_notices() == []


def test_a_restarted_publisher_takes_over_once_the_old_one_is_silent():
    g = bus.InputGate(BUS)
    assert g.check(bus.IMU_RAW, _raw(100.0), 100.0) is None
    silent = BUS["owner_silence_s"]
    assert g.check(bus.IMU_RAW, _raw(100.0 + silent / 2, 0, pub_id="e" * 16), 100.0 + silent / 2) == "second_publisher"
    t = 100.0 + silent * 1.5             # the old one said nothing for longer than owner_silence_s
    assert g.check(bus.IMU_RAW, _raw(t, 0, pub_id="e" * 16), t) is None
    assert g.owner[bus.IMU_RAW] == "e" * 16
    assert any("took over" in text for _lvl, text in g.take_notices())


def test_a_stray_publisher_does_not_win_the_key_through_a_pause():
    """The machine (or the bridge) pauses for 1.5 s; a foreign publisher's sample comes
    first after it: it stays refused, the owner's next sample is accepted."""
    g = bus.InputGate(BUS)
    assert g.check(bus.IMU_RAW, _raw(100.0), 100.0) is None
    t = 100.0 + BUS["owner_silence_s"] * 1.5
    assert g.check(bus.IMU_RAW, _raw(t, 5, "intruder", "d" * 16), t) == "second_publisher"
    assert g.check(bus.IMU_RAW, _raw(t, 1), t + 0.001) is None
    t = 100.0 + BUS["handover_s"] + 5     # the owner gone for good: another name may take over, loudly
    assert g.check(bus.IMU_RAW, _raw(t, 6, "intruder", "d" * 16), t) is None
    assert any(lvl == "warning" and "took over" in text for lvl, text in g.take_notices())


def test_version_1_publishers_are_one_stream():
    g = bus.InputGate(BUS)
    m = bus.decode(bus.IMU_RAW, msgpack.packb({"v": 1, "seq": 0, "t": 5.0, **RAW}))
    assert g.check(bus.IMU_RAW, m, 5.0) is None and g.status(5.0)[bus.IMU_RAW]["owner"] == "v1"


def test_source_clock_judges_a_replay_by_its_own_time():
    """clock = "source" (a service fed `robovie play`): an old recording is not stale, a jump
    within it is; the same file played again (seq back to the start) starts a new clock."""
    g = bus.InputGate({**BUS, "clock": "source"})
    for i in range(10):
        assert g.check(bus.IMU_RAW, _raw(50.0 + i * 0.005, i), 1e9 + i * 0.0005) is None   # 10x real time
    assert g.check(bus.IMU_RAW, _raw(50.05 + 1e6, 10), 1e9 + 0.006) == "future"
    assert g.check(bus.IMU_RAW, _raw(1.0, 11), 1e9 + 0.007) == "stale"
    assert g.check(bus.IMU_RAW, _raw(50.0, 0), 1e9 + 0.008) is None                       # played again
    # a gap in the recording (the stream paused 1.2 s): refused once, then the clock moves on
    assert g.check(bus.IMU_RAW, _raw(51.2, 1), 1e9 + 0.009) == "future"
    assert g.check(bus.IMU_RAW, _raw(51.205, 2), 1e9 + 0.010) is None
    assert g.check(bus.IMU_RAW, _raw(51.210, 3), 1e9 + 0.011) is None


def test_bad_bus_config_is_refused():
    from robovie.config import ConfigError
    with pytest.raises(ConfigError):
        bus.InputGate({**BUS, "clock": "wall"})
    with pytest.raises(ConfigError):
        bus.InputGate({**BUS, "future_s": 0})


# ----------------------------------------------------------------------------- the in-process loop

def test_the_in_process_pipeline_gates_on_its_simulated_clock():
    """The pipeline's stages see what the services' would: a sample from the future (on
    the loop's clock, which is far from wall time) or stale is refused and counted."""
    from robovie.stages.pipeline import FunctionStage, Pipeline
    seen = []
    p = Pipeline([FunctionStage(lambda k, m: seen.append(m["t"]), [bus.IMU_RAW], name="probe")], t0_s=1000.0)
    p.inject(bus.IMU_RAW, _raw(1000.0), 1000.0)
    p.inject(bus.IMU_RAW, _raw(1000.0 + 1e6, 1), 1000.001)
    p.inject(bus.IMU_RAW, _raw(1.0, 2), 1000.002)
    p.inject(bus.IMU_RAW, _raw(1000.003, 3, "other", "f" * 16), 1000.003)
    p.run_until(1001.0)
    assert seen == [1000.0]
    assert p.dropped == {"probe future": 1, "probe stale": 1, "probe second_publisher": 1}
    assert any(lvl == "warning" for _s, lvl, _t in p.notices)


def test_in_process_stages_publish_with_an_identity_each():
    from robovie.stages.pipeline import FunctionStage, Pipeline
    got = []
    a = FunctionStage(lambda k, m: [(bus.ORIENT, dict(quat_wxyz=[1.0, 0, 0, 0], roll_deg=0.0, pitch_deg=0.0,
                                                      gyro_x_rad_s=0.0, gyro_y_rad_s=0.0, quality="ok"))],
                      [bus.IMU_RAW], [bus.ORIENT], name="my_fusion")
    b = FunctionStage(lambda k, m: got.append(m), [bus.ORIENT], name="reader")
    p = Pipeline([a, b])
    p.inject(bus.IMU_RAW, _raw(p.now()), p.now())
    p.run_for(0.1)
    assert got and got[0]["pub"] == "my-fusion" and got[0]["pub_id"] == bus.derived_id("my-fusion")


def test_a_flood_of_made_up_ids_costs_a_bounded_table_and_keeps_the_owner():
    g = bus.InputGate(BUS)
    assert g.check(bus.IMU_RAW, _raw(100.0), 100.0) is None
    for i in range(200):
        assert g.check(bus.IMU_RAW, _raw(100.0, i, "flood", f"{i:016x}"), 100.0 + 1e-4 * i) == "second_publisher"
    assert len(g.publishers[bus.IMU_RAW]) == bus.MAX_PUBLISHERS_TRACKED
    assert g.owner[bus.IMU_RAW] == "a" * 16 and "a" * 16 in g.publishers[bus.IMU_RAW]
    assert g.check(bus.IMU_RAW, _raw(100.03, 1), 100.03) is None
