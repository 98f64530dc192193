"""Issues 5 and 6 acceptance, walking on a 10° slope, every service its own process:
the slope estimate while walking (corrector off), the torso's mean attitude with the
corrections on, and the offsets ramping to zero within 0.6 s when the fusion service is
killed mid-walk (corrector on).

The corrector starts switched off (``stage.enabled=false``): the first version switched it
off by command once every service answered, and on a loaded machine the slope estimate
was ready before that, so the corrector was briefly active during the estimate's rest
initialisation; the walking Kalman filter (τ ≈ 2 s) then carried that start (≈ 20° on
the 10° plane, mean 12.7° over the record).
"""
from __future__ import annotations

import collections
import os
import signal
import time

import numpy as np
import pytest

from conftest import private_bus, wait_for
from robovie import bus
from test_closed_loop import Loop

pytestmark = pytest.mark.integration

# The bridge's clamps with the shipped (tuned) values on the 10° plane: the feet following the
# plane's pitch (corrector foot_follow_pitch 1.05, bench/results/tuned.md) straighten a knee more
# than 5° beyond the walk's command for a few ticks of some steps, and the bridge bounds an offset
# by the joint's own range (it does not know the command: bridge.OffsetWriter.to_units). Knees only.
KNEES = {"left_knee", "right_knee"}


@pytest.fixture(scope="module")
def walk_loop(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("walk_loop")
    with private_bus(tmp) as (procs, probe):
        lp = Loop(procs, probe, tmp, "default", "fixed:pitch_deg=10", corr_sets=("stage.enabled=false",),
                  listen=(bus.SIM_TRUTH, bus.SLOPE, bus.OFFSETS, bus.ORIENT))
        lp.wait_ready()
        yield lp


def test_slope_while_walking_on_10_deg_mean_within_1_deg_std_under_1(walk_loop):
    lp = walk_loop
    wait_for(lambda: (m := lp.drain(bus.SLOPE)) and m[-1]["mode"] == "walking", 15, 0.2, "walking mode")
    time.sleep(1.0)     # warm-up: the walk's first second is blended in from the erect pose
    rec = lp.record(6.0)
    truth = rec[bus.SIM_TRUTH]
    assert len({m["pose_index"] for m in truth}) >= 6             # the walk plays
    s = [m for m in rec[bus.SLOPE] if m["ready"]]
    assert len(s) > 800
    p = np.array([m["slope_pitch_deg"] for m in s])
    r = np.array([m["slope_roll_deg"] for m in s])
    print(f"walking slope: pitch mean {p.mean():.2f} std {p.std():.2f}, roll mean {r.mean():.2f} std {r.std():.2f}")
    assert abs(p.mean() - 10.0) < 1.0 and abs(r.mean()) < 1.0, (p.mean(), r.mean())
    assert p.std() < 1.0 and r.std() < 1.0, (p.std(), r.std())


def test_torso_upright_while_walking_on_10_deg_with_corrections(walk_loop):
    """Issue 6: walking on the 10° slope with the corrections on, the torso's mean
    inclination (pitch and roll, over several steps) stays within 1° of vertical."""
    lp = walk_loop
    lp.corrector(True)
    wait_for(lambda: any(m["active"] for m in lp.drain(bus.OFFSETS)), 10, 0.1, "active offsets")
    # the corrections ramp in, then the walking smoothing (eq. 7.6 with gains.c_walking per
    # 50 Hz tick, τ = tick / c) settles: wait four time constants
    gains = lp.probe.status("corrector")["config"]["gains"]
    tau_s = lp.probe.status("corrector")["config"]["safety"]["tick_s"] / gains["c_walking"]
    time.sleep(0.5 + 4 * tau_s)
    rec = lp.record(5.0, keys=(bus.SIM_TRUTH, bus.OFFSETS, bus.ORIENT, bus.SLOPE))
    tr = rec[bus.SIM_TRUTH]
    assert len({m["pose_index"] for m in tr}) >= 6
    pitch = np.array([m["torso_pitch_deg"] for m in tr])
    roll = np.array([m["torso_roll_deg"] for m in tr])
    active = np.mean([m["active"] for m in rec[bus.OFFSETS]])
    # which stage holds a miss: the fusion's mean error against the truth, the slope's mean
    est = np.array([(m["pitch_deg"], m["roll_deg"]) for m in rec[bus.ORIENT]])
    slope = np.array([(m["slope_pitch_deg"], m["slope_roll_deg"]) for m in rec[bus.SLOPE] if m["ready"]])
    print(f"walking torso: pitch mean {pitch.mean():.2f} (std {pitch.std():.2f}), roll mean {roll.mean():.2f} "
          f"(std {roll.std():.2f}); offsets active {active:.0%} of the ticks; fusion mean pitch "
          f"{est[:, 0].mean():.2f} roll {est[:, 1].mean():.2f} (error {est[:, 0].mean() - pitch.mean():+.2f}, "
          f"{est[:, 1].mean() - roll.mean():+.2f}); slope mean pitch {slope[:, 0].mean():.2f} roll {slope[:, 1].mean():.2f}")
    reasons = collections.Counter(m["reason"] for m in rec[bus.OFFSETS] if not m["active"])
    assert abs(pitch.mean()) < 1.0 and abs(roll.mean()) < 1.0, (pitch.mean(), roll.mean(),
                                                                 "inactive ticks:", reasons.most_common(5))
    assert set(lp.probe.status("usb-bridge")["extra"]["clamped_by_joint"]) <= KNEES


def test_killing_fusion_mid_walk_ramps_offsets_to_zero_within_0_6_s(walk_loop):
    lp = walk_loop
    lp.corrector(True)
    wait_for(lambda: any(m["active"] and max(abs(v) for v in m["offsets_deg"].values()) > 1.0
                         for m in lp.drain(bus.OFFSETS)), 10, 0.1, "active offsets")
    pid = lp.probe.status("fusion")["pid"]
    lp.drain(bus.OFFSETS)
    lp.drain(bus.ORIENT)
    os.kill(pid, signal.SIGKILL)
    t_kill = time.time()
    time.sleep(1.5)
    orient = lp.drain(bus.ORIENT)
    last_orient_t = max((m["t"] for m in orient), default=t_kill)
    off = lp.drain(bus.OFFSETS)
    zero = next((m for m in off if max(abs(v) for v in m["offsets_deg"].values()) < 1e-9), None)
    assert zero is not None, [round(max(abs(v) for v in m["offsets_deg"].values()), 2) for m in off]
    assert zero["t"] - last_orient_t <= 0.6, zero["t"] - last_orient_t
    assert not zero["active"] and "stale" in zero["reason"]
    assert all(max(abs(v) for v in m["offsets_deg"].values()) < 1e-9 for m in off if m["t"] >= zero["t"])
    # and they are zero on the board too
    wait_for(lambda: max(abs(v) for v in lp.board_offsets_deg().values()) < 1e-9, 2, 0.1, "board offsets zero")
    assert set(lp.probe.status("usb-bridge")["extra"]["clamped_by_joint"]) <= KNEES
