"""Fusion accuracy on the simulated robot, as real processes on a real Zenoh bus:
`robovie sim` (every VS-IX001 quirk on) → usb-bridge → the fusion service; the test
compares robovie/orient with robovie/sim/truth.

Clocks: the bridge stamps samples with its link clock (monotonic), the sim its truth with
wall time; orient times are mapped to wall time with the smallest (receive − t) seen,
i.e. clock offset plus the least latency. Truth (50 Hz) is interpolated at each orient time.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from robovie import bus
from robovie.frames import quat_conjugate, quat_multiply, quat_normalize, remove_heading
from conftest import wait_for

pytestmark = pytest.mark.integration


def inclination_error_deg(q_est, q_true) -> float:
    e = remove_heading(quat_multiply(remove_heading(q_est), quat_conjugate(remove_heading(q_true))))
    return math.degrees(2.0 * math.atan2(math.hypot(e[1], e[2]), abs(e[0])))


GAP_S, AFTER_GAP_S = 0.05, 0.5


def after_gaps(orient: list[dict]) -> tuple[set, int]:
    """Indices of the orientations within AFTER_GAP_S of a gap > GAP_S in the samples' own
    times (the VM paused the bridge or the sim: the lost gyro samples are lost angular
    velocity, which the walking filter sheds with its 0.1 s leak), and the number of gaps."""
    skip, gaps, until = set(), 0, -math.inf
    for i in range(1, len(orient)):
        if orient[i]["t"] - orient[i - 1]["t"] > GAP_S:
            gaps += 1
            until = orient[i]["t"] + AFTER_GAP_S
        if orient[i]["t"] <= until:
            skip.add(i)
    return skip, gaps


def rmse_against_truth(orient: list[dict], truth: list[dict], skip=frozenset()) -> tuple[float, int]:
    """RMSE of the inclination against the truth interpolated at each orientation's time.
    Where two truth samples are more than GAP_S apart (the VM paused the sim, whose truth
    is 50 Hz) there is no truth to interpolate: a walking torso is not a straight line
    across a 100 ms hole, so the orientations in it are not compared."""
    offset = min(o["_recv"] - o["t"] for o in orient)
    tt = np.array([m["t"] for m in truth])
    tq = np.array([m["torso_quat_wxyz"] for m in truth])
    errs = []
    for k, o in enumerate(orient):
        if k in skip:
            continue
        tw = o["t"] + offset
        if not tt[0] <= tw <= tt[-1]:
            continue
        i = int(np.searchsorted(tt, tw))
        i = max(1, min(i, len(tt) - 1))
        if tt[i] - tt[i - 1] > GAP_S:
            continue
        a = (tw - tt[i - 1]) / (tt[i] - tt[i - 1])
        q0, q1 = tq[i - 1], tq[i] if np.dot(tq[i - 1], tq[i]) >= 0 else -tq[i]
        errs.append(inclination_error_deg(np.asarray(o["quat_wxyz"]), quat_normalize((1 - a) * q0 + a * q1)))
    return float(np.sqrt(np.mean(np.square(errs)))), len(errs)


@pytest.mark.parametrize("scenario", ["fixed:roll_deg=10"])
def test_fusion_service_tracks_the_simulated_torso_within_2_deg(procs, probe, tmp_path, scenario):
    """Bound 2.0°: the shipped walking β 0.3 (robovie tune s3; the tilting planes need pitch followed
    sooner) passes more of the kinematic body's heel strikes into fusion than s2's 0.171 did: the
    same scene in process (stages.loop.ClosedLoop, 16 s, seed 0) has an RMSE of 1.55° at 0.3 against
    1.05° at 0.171, and this test measured 1.57° live (1.5° was its bound before)."""
    sock = str(tmp_path / "sim.sock")
    probe.listen(bus.ORIENT)
    probe.listen(bus.SIM_TRUTH)
    procs.service("fusion", "--set", "fusion.use_vgyro=false")
    procs.bridge_to(sock)
    # the robot stands still 4 s on the tilted plane, then walks on it
    procs.sim(sock, "--scenario", scenario, "--set", "sim.stand_s=4.0")
    wait_for(lambda: os.path.exists(sock), 10, what="the sim's socket")
    try:
        probe.collect(bus.ORIENT, 5, timeout=15)
    except AssertionError:
        raise AssertionError("no orient; fusion log:\n" + procs.log_of("fusion")[-2000:]
                             + "\nbridge log:\n" + procs.log_of("usb-bridge")[-2000:]) from None
    time.sleep(11.0)   # standing on the tilting plane, then ~8 s of walking on it
    orient, truth = [], []
    # A run here had 4 input gaps of 50-80 ms (the shared VM stalled the rig): RMSE 1.16° over
    # all samples, 0.50° without the time after each gap (0.56-0.59° in runs with none). So
    # the samples after a gap are left out, and while fewer than 1000 remain the robot walks on.
    for _ in range(4):
        orient += [o for o in probe.drain(bus.ORIENT) if o["quality"] not in ("initialising", "rejected")]
        truth += probe.drain(bus.SIM_TRUTH)
        skip, gaps = after_gaps(orient)
        rmse, n = rmse_against_truth(orient, truth, skip)
        if n > 1000:
            break
        time.sleep(5.0)
    assert len(truth) > 300, len(truth)
    walking = [m for m in truth if m["pose_index"] not in (0, -1)]
    assert walking, "the walk never started"
    assert n > 1000, f"only {n} samples outside the {gaps} input gaps: the machine was too busy to judge"
    assert max(abs(m["torso_roll_deg"]) for m in truth) > 8.0   # the plane did tilt the robot
    print(f"inclination RMSE {rmse:.2f} deg over {n} samples ({gaps} input gaps > {GAP_S} s, "
          f"{len(skip)} samples after them left out)")
    assert rmse <= 2.0, f"inclination RMSE {rmse:.2f} deg over {n} samples"
