"""Issue 16 in the recorder: version-1 recordings stay readable (rec info, export, replay),
``seq`` is accounted per publisher (a foreign publisher's own seq values are its stream,
not a loss of billions), and replay-pipeline's clock does not follow a sample from the future."""
from __future__ import annotations

import msgpack

from robovie import bus
from robovie.recorder import McapRecorder, SeqTracker, format_summary, iter_decoded, rec_info
from robovie.recorder.offline import replay_pipeline
from robovie.stages.pipeline import FunctionStage, Pipeline

T0 = 50 * 10**9
RAW = dict(acc_x_counts=1, acc_y_counts=0, acc_z_counts=1000, gyro_x_counts=0, gyro_y_counts=0, pose_status=0)


def _v1(seq, t):
    """A robovie/imu/raw payload as a build before issue 16 wrote it (schema version 1)."""
    return msgpack.packb({"v": 1, "seq": seq, "t": t, **RAW})


def _v2(seq, t, pub="usb-bridge", pub_id="a" * 16):
    return bus.encode(bus.IMU_RAW, {"seq": seq, "t": t, "pub": pub, "pub_id": pub_id, **RAW})


def _fusion(key, msg):
    return [(bus.ORIENT, dict(quat_wxyz=[1.0, 0.0, 0.0, 0.0], roll_deg=0.0, pitch_deg=msg["acc_x_counts"] / 10,
                              gyro_x_rad_s=0.0, gyro_y_rad_s=0.0, quality="ok"))]


def _make(**kw):
    return Pipeline([FunctionStage(_fusion, [bus.IMU_RAW], [bus.ORIENT], name="fusion")], **kw)


def test_a_version_1_recording_reads_and_replays(tmp_path):
    p = tmp_path / "v1.mcap"
    with McapRecorder(p) as rec:
        for i in range(100):
            t = T0 + i * 5_000_000
            assert rec.record(bus.IMU_RAW, _v1(i, t / 1e9), t)       # decodes: stored, not invalid
    info = rec_info(p)
    k = info["keys"][bus.IMU_RAW]
    assert (k["count"], k["lost"], k["invalid"]) == (100, 0, 0)
    assert list(k["publishers"]) == ["v1"]
    msgs = list(iter_decoded(p))
    assert len(msgs) == 100 and msgs[0][2]["v"] == 1
    r = replay_pipeline(p, tmp_path / "out.mcap", _make)
    assert r["outputs"] == {bus.ORIENT: 100} and r["dropped"] == {}
    out = rec_info(tmp_path / "out.mcap")["keys"][bus.ORIENT]["publishers"]
    assert [v["pub"] for v in out.values()] == ["fusion"]               # written at version 2


def test_a_foreign_publishers_seq_is_its_own_stream():
    """The issue's `rec info`: LOST 140000959103 sample(s) in 316 gap(s), from one foreign
    publisher's seq values interleaved with the bridge's."""
    tr = SeqTracker()
    for i in range(300):
        tr.observe(bus.IMU_RAW, i, T0 + i * 5_000_000, "a" * 16, "usb-bridge")
        if i % 10 == 0:
            tr.observe(bus.IMU_RAW, 140000959103 + i // 10, T0 + i * 5_000_000 + 1, "b" * 16, "intruder")
    s = tr.summary()
    k = s["keys"][bus.IMU_RAW]
    assert k["lost"] == 0 and k["gaps"] == 0 and k["restarts"] == 0 and s["lost"] == 0
    by = {p["pub"]: p for p in k["publishers"].values()}
    assert by["usb-bridge"]["count"] == 300 and by["intruder"]["count"] == 30
    assert "by intruder" in format_summary(s)


def test_a_new_id_under_a_known_name_is_a_restart():
    tr = SeqTracker()
    for i in range(50):
        tr.observe(bus.IMU_RAW, i, i, "a" * 16, "usb-bridge")
    for i in range(3, 20):                        # restarted; its seqs 0..2 went by while we listened
        tr.observe(bus.IMU_RAW, i, 100 + i, "c" * 16, "usb-bridge")
    k = tr.summary()["keys"][bus.IMU_RAW]
    assert (k["restarts"], k["lost_at_restart"], k["lost"], k["gaps"]) == (1, 3, 3, 0)


def test_replay_does_not_follow_a_sample_from_the_future(tmp_path):
    """A recording holding one IMU sample stamped t = now + 1e6 s: the replay's clock stays
    on the recording's (it does not tick through a million seconds), the sample is refused
    as `future` by the stage's gate, every other one goes through."""
    p = tmp_path / "attack.mcap"
    with McapRecorder(p) as rec:
        for i in range(200):
            t = T0 + i * 5_000_000
            rec.record(bus.IMU_RAW, _v2(i, t / 1e9), t)
            if i == 100:
                rec.record(bus.IMU_RAW, _v2(0, t / 1e9 + 1e6, "intruder", "b" * 16), t + 1)
                rec.record(bus.IMU_RAW, _v2(1, 0.5, "intruder", "b" * 16), t + 2)
    ticks = []
    r = replay_pipeline(p, tmp_path / "out.mcap",
                        lambda **kw: (pp := _make(**kw), pp.every(0.01, lambda t: ticks.append(t)))[0])
    assert r["outputs"] == {bus.ORIENT: 200}
    assert r["dropped"] == {"fusion future": 1, "fusion stale": 1}
    assert max(ticks) - min(ticks) < 2.0               # the recording's 1 s, not 1e6 s
