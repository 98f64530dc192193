"""Offline pipeline: stages chain like a bus, outputs are recorded with raw and truth,
and a failing stage is reported clearly without losing the output file."""
import json

import pytest

from robovie import bus
from robovie.recorder import McapRecorder, build_metadata, read_messages
from robovie.recorder.offline import PipelineError, replay_pipeline
from robovie.recorder.synth import sample_payload
from robovie.stages.pipeline import FunctionStage, Pipeline

T0 = 50 * 10**9


@pytest.fixture()
def rec_path(tmp_path):
    p = tmp_path / "in.mcap"
    rec = McapRecorder(p, metadata=build_metadata({"fusion": {"beta": 0.1}}, "k = 1\n"))
    for i in range(200):                              # 1 s of 200 Hz raw
        t = T0 + i * 5_000_000
        rec.record(bus.IMU_RAW, sample_payload(bus.IMU_RAW, i, t / 1e9), t)
        if i % 4 == 0:
            rec.record(bus.SIM_TRUTH, sample_payload(bus.SIM_TRUTH, i // 4, t / 1e9), t + 1)
            rec.record(bus.ORIENT, sample_payload(bus.ORIENT, i // 4, t / 1e9), t + 2)
    rec.close()
    return p


def fake_fusion(key, msg):
    """imu/raw → orient with pitch = acc_x counts / 10."""
    if key != bus.IMU_RAW:
        return []
    return [(bus.ORIENT, dict(quat_wxyz=[1.0, 0.0, 0.0, 0.0], roll_deg=0.0,
                              pitch_deg=msg["acc_x_counts"] / 10, gyro_x_rad_s=0.0,
                              gyro_y_rad_s=0.0, quality="ok"))]


def fake_slope(key, msg):
    """orient → slope with pitch = 2 × torso pitch (proves the chain)."""
    if key != bus.ORIENT:
        return []
    return [(bus.SLOPE, dict(slope_pitch_deg=2 * msg["pitch_deg"], slope_roll_deg=0.0,
                             var_pitch_deg2=0.0, var_roll_deg2=0.0, mode="walking",
                             ready=True))]


def stages(*fns):
    """A pipeline of plain functions (each subscribes to what it reads), as a lab's own."""
    keys = {"fake_fusion": [bus.IMU_RAW], "fake_slope": [bus.ORIENT], "downstream": [bus.SLOPE]}
    return lambda **kw: Pipeline([FunctionStage(f, keys.get(f.__name__, [bus.IMU_RAW])) for f in fns], **kw)


def test_stages_chain_and_output_holds_raw_truth_and_recomputed(rec_path, tmp_path):
    out = tmp_path / "out.mcap"
    rep = replay_pipeline(rec_path, out, stages(fake_fusion, fake_slope))
    assert rep["inputs"] == {bus.IMU_RAW: 200, bus.SIM_TRUTH: 50}
    assert rep["outputs"] == {bus.ORIENT: 200, bus.SLOPE: 200}
    assert rep["duration_s"] == pytest.approx(0.995) and rep["speed_x_realtime"] > 0
    res = read_messages(out, roles=["json"])
    by_key = {}
    for m in res.messages:
        by_key.setdefault(m.key, []).append(json.loads(m.data))
    assert len(by_key[bus.IMU_RAW]) == 200 and len(by_key[bus.SIM_TRUTH]) == 50
    orient = by_key[bus.ORIENT]                     # recomputed ones only, not the input's 50
    assert len(orient) == 200 and [o["seq"] for o in orient] == list(range(200))
    for raw, o, s in zip(by_key[bus.IMU_RAW], orient, by_key[bus.SLOPE]):
        assert o["pitch_deg"] == raw["acc_x_counts"] / 10 and o["t"] == raw["t"]
        assert s["slope_pitch_deg"] == 2 * o["pitch_deg"]
    raw_in = [m.data for m in read_messages(rec_path, roles=["raw"]).messages
              if m.key == bus.IMU_RAW]
    raw_out = [m.data for m in read_messages(out, roles=["raw"]).messages
               if m.key == bus.IMU_RAW]
    assert raw_in == raw_out                         # exact bytes kept
    assert json.loads(res.metadata["config/fusion"]["json"]) == {"beta": 0.1}
    assert "offline" in res.metadata


def test_a_stage_emitting_an_invalid_message_is_named_and_output_stays_readable(
        rec_path, tmp_path):
    def broken(key, msg):
        if key == bus.IMU_RAW and msg["seq"] == 100:
            return [(bus.SLOPE, dict(slope_pitch_deg=1e9))]
        return []

    out = tmp_path / "out.mcap"
    with pytest.raises(PipelineError, match=r"stage broken .*seq=100"):
        replay_pipeline(rec_path, out, stages(broken), strict=True)
    res = read_messages(out, roles=["raw"])
    assert not res.cut_short and len([m for m in res.messages if m.key == bus.IMU_RAW]) == 101


def test_by_default_a_message_the_bus_refuses_is_dropped_and_counted_like_a_live_publisher(
        rec_path, tmp_path):
    seen = []

    def broken(key, msg):
        if key == bus.IMU_RAW and msg["seq"] in (100, 101):
            return [(bus.SLOPE, dict(slope_pitch_deg=1e9))]
        return []

    def downstream(key, msg):
        seen.append(key)
        return []

    out = tmp_path / "out.mcap"
    rep = replay_pipeline(rec_path, out, stages(broken, downstream))
    assert rep["refused"]["broken robovie/slope"]["count"] == 2
    assert "seq=100" in rep["refused"]["broken robovie/slope"]["first"]
    assert bus.SLOPE not in seen and bus.SLOPE not in rep["outputs"]
    res = read_messages(out, roles=["raw"])
    assert not res.cut_short and not [m for m in res.messages if m.key == bus.SLOPE]
    assert len([m for m in res.messages if m.key == bus.IMU_RAW]) == rep["inputs"][bus.IMU_RAW]


def test_a_recording_without_raw_imu_is_a_clear_error(tmp_path):
    p = tmp_path / "in.mcap"
    rec = McapRecorder(p)
    rec.record(bus.ORIENT, sample_payload(bus.ORIENT, 0, 1.0), 1)
    rec.close()
    with pytest.raises(PipelineError, match="no robovie/imu/raw"):
        replay_pipeline(p, tmp_path / "out.mcap", stages(fake_fusion))
    assert not (tmp_path / "out.mcap").exists()
