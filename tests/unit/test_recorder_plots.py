"""Plots: PNG figures from a synthetic walk on a slope, and graceful absence."""
import math

import pytest

from robovie import bus
from robovie.recorder import McapRecorder
from robovie.recorder.plots import plot_recording, walk_start_t
from robovie.recorder.synth import sample_message


def _quat(roll_deg, pitch_deg):
    r, p = math.radians(roll_deg) / 2, math.radians(pitch_deg) / 2
    w, x, y, z = (math.cos(r) * math.cos(p), math.sin(r) * math.cos(p),
                  math.cos(r) * math.sin(p), -math.sin(r) * math.sin(p))
    return [w, x, y, z]


def write_walk(p, seconds=6.0, with_truth=True):
    """Standing 1 s, then walking up a 5° slope: a synthetic but plausible recording."""
    rec = McapRecorder(p)
    n = int(seconds * 200)
    for i in range(n):
        t = 100.0 + i / 200
        ns = int(t * 1e9)
        walking = t >= 101.0
        plane = 5.0 * min(1.0, max(0.0, (t - 101.0) / 2))
        pitch = plane * 0.8 + (1.5 * math.sin(2 * math.pi * 1.2 * t) if walking else 0.0)
        roll = 3.0 * math.sin(2 * math.pi * 0.6 * t) if walking else 0.0
        raw = sample_message(bus.IMU_RAW, i, t)
        raw["pose_status"] = (int((t - 101.0) * 4) % 8) + 1 if walking else 0
        rec.record(bus.IMU_RAW, bus.encode(bus.IMU_RAW, raw), ns)
        o = sample_message(bus.ORIENT, i, t)
        o.update(roll_deg=roll, pitch_deg=pitch, quat_wxyz=_quat(roll, pitch))
        rec.record(bus.ORIENT, bus.encode(bus.ORIENT, o), ns + 1)
        if i % 4 == 0:
            s = sample_message(bus.SLOPE, i // 4, t)
            s.update(slope_pitch_deg=plane + 0.3 * math.sin(t), slope_roll_deg=0.1,
                     ready=t > 100.5)
            rec.record(bus.SLOPE, bus.encode(bus.SLOPE, s), ns + 2)
            f = sample_message(bus.OFFSETS, i // 4, t)
            f["offsets_deg"] = {"left_ankle_pitch": plane, "right_ankle_pitch": plane,
                                "left_knee": 0.0, "left_shoulder_pitch": -0.5 * plane}
            rec.record(bus.OFFSETS, bus.encode(bus.OFFSETS, f), ns + 3)
            if with_truth:
                tr = sample_message(bus.SIM_TRUTH, i // 4, t)
                tr.update(plane_pitch_deg=plane, plane_roll_deg=0.0,
                          torso_pitch_deg=pitch + 0.2, torso_roll_deg=roll - 0.1,
                          torso_quat_wxyz=_quat(roll - 0.1, pitch + 0.2))
                rec.record(bus.SIM_TRUTH, bus.encode(bus.SIM_TRUTH, tr), ns + 4)
    rec.close()


def test_plots_are_written_as_non_empty_pngs(tmp_path):
    p = tmp_path / "walk.mcap"
    write_walk(p)
    paths = plot_recording(p, tmp_path / "fig")
    assert sorted(x.name for x in paths) == ["offsets.png", "orientation.png", "slope.png"]
    for x in paths:
        data = x.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_only_figures_with_data_are_made(tmp_path):
    p = tmp_path / "raw.mcap"
    rec = McapRecorder(p)
    rec.record(bus.IMU_RAW, bus.encode(bus.IMU_RAW, sample_message(bus.IMU_RAW, 0, 1.0)), 1)
    rec.close()
    assert plot_recording(p, tmp_path / "fig") == []


def test_walk_start_is_the_first_pose_status_change():
    raw = [dict(t=float(i), pose_status=0 if i < 3 else 2) for i in range(6)]
    assert walk_start_t(raw) == 3.0
    assert walk_start_t([dict(t=0.0, pose_status=1)]) is None
