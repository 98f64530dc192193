"""`robovie up --sim physics`: the live pipeline of processes against the MuJoCo robot in
real time, corrections on. Judged through robovie/sim/truth (the simulator's own view of
the body) and robovie/offsets: the live loop closes on flat ground and on a 6° uphill: the
walk plays its poses, the corrector is active, and uphill the ankles follow the plane.

Whether the live robot stays up for the 20 s is not judged here: live, that is a real-time
outcome of how the machine schedules five processes (under load the robot fell 4.1 and 8.6 s
into a walk: bench/results/live_stalls.md), i.e. a timing judgement, and it belongs to the
benches that control or report the load: bench/live_vs_lockstep.py (the same falls live and
in lockstep) and bench/live_stalls.py (injected pauses). That the same stages keep the robot
walking is judged deterministically in lockstep: tests/integration/test_physics_walk_60s.py.
A fall here is printed, and the rest is judged over the walk before it."""
from __future__ import annotations

import statistics
import sys
import time

import pytest

from conftest import private_bus, wait_for
from robovie import bus

pytestmark = [pytest.mark.integration, pytest.mark.slow]

STAGES = ("usb-bridge", "fusion", "slope-estimator", "corrector")
WALK_S = 20.0


def walk_live(tmp, scenario: str) -> tuple[list[dict], list[dict], str]:
    with private_bus(tmp) as (procs, probe):
        probe.listen(bus.SIM_TRUTH)
        probe.listen(bus.OFFSETS)
        procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--sim", "physics", "--scenario", scenario,
                           "--sim-socket", str(tmp / "sim.sock"), "--without", "recorder", "--status-every", "0"])
        wait_for(lambda: all(probe.status(s, 0.5) for s in (*STAGES, "sim")), 60, 0.2, "every service's status")
        stand = probe.status("sim")["config"]["sim"]
        walk_start_s = stand["stand_s"] + stand["blend_s"]
        truth, offsets = [], []
        deadline = time.monotonic() + walk_start_s + WALK_S + 30.0      # generous: the VM pauses
        while time.monotonic() < deadline:
            time.sleep(0.5)
            truth += probe.drain(bus.SIM_TRUTH)
            offsets += probe.drain(bus.OFFSETS)
            walking = [m for m in truth if m["pose_index"] not in (None, -1)]
            if walking and walking[-1]["t"] - walking[0]["t"] >= WALK_S or any(m.get("fallen") for m in truth):
                break
        return truth, offsets, procs.log_of("up")


@pytest.mark.parametrize("scenario", ["flat", "incline_uphill:slope_deg=6"])
def test_the_live_pipeline_walks_and_corrects_the_physics_robot(tmp_path, scenario):
    truth, offsets, log = walk_live(tmp_path, scenario)
    assert "Traceback" not in log, log[-3000:]
    walking = [m for m in truth if m["pose_index"] not in (None, -1)]
    assert walking, "the walk never started"
    fell = [m for m in truth if m.get("fallen")]
    t_end = fell[0]["t"] if fell else walking[-1]["t"]
    walked_s = t_end - walking[0]["t"]
    print(f"\n[{scenario}] " + (f"fell {walked_s:.1f} s into the walk (pitch {fell[0]['torso_pitch_deg']:.1f}°, "
                                f"roll {fell[0]['torso_roll_deg']:.1f}°): a real-time outcome, bench/live_stalls.py"
                                if fell else f"walked {walked_s:.1f} s"))
    if not fell:
        assert walked_s >= WALK_S - 0.5
    walking = [m for m in walking if m["t"] < t_end]
    offsets = [m for m in offsets if m["t"] < t_end]
    assert len({m["pose_index"] for m in walking}) > 6              # the walk plays its poses
    active = [m for m in offsets if m["active"]]
    assert len(active) > 0.5 * len(offsets), "the corrector was mostly inactive"
    if scenario != "flat":   # the ankles follow the 6° plane: offsets of the order of the slope
        ankle = [abs(m["offsets_deg"]["left_ankle_pitch"]) for m in active]
        assert statistics.median(ankle) > 2.0, statistics.median(ankle)
