"""What the usb-bridge reports about its own timing (its status): the watchdog's latest ramp
and the latest connect attempts, in the bridge's clock. The integration tests judge the
watchdog and the reconnects from these, so a paused process cannot make them pass or fail;
here the record itself is checked, on the simulated board in process (a manual clock),
with a cycle that stalls 150 ms as a paused process would."""
from __future__ import annotations

from robovie.stages.config import service_config

JOINT = "left_ankle_pitch"


def rig():
    from robovie.sim.clock import ManualClock
    from robovie.sim.factory import build_board, default_spec
    from robovie.sim.usb_backend import get_inprocess_backend
    from robovie.stages.bridge import BridgeStage
    cfg = service_config("usb-bridge", ())
    clock = ManualClock(1000.0)
    board = build_board(default_spec(scenario="flat", walk="standing"), clock)
    backend = get_inprocess_backend(board, cfg["usb"])
    stage = BridgeStage(cfg, model=board.model, backend=backend, clock=clock.now_s)
    return stage, board, backend, clock, cfg["bridge"]


def cycles(stage, clock, seconds: float, dt: float = 0.005, stall_at: float | None = None, stall_s: float = 0.15):
    t0 = clock.now_s()
    while clock.now_s() - t0 < seconds:
        stalled = stall_at is not None and clock.now_s() - t0 < stall_at <= clock.now_s() + dt - t0
        clock.advance(dt + (stall_s if stalled else 0.0))
        stage.cycle()


def test_the_watchdog_record_brackets_its_hold_and_its_ramp_with_cycles():
    stage, board, _, clock, b = rig()
    timeout_s, ramp_s = b["offset_timeout_s"], b["offset_ramp_s"]
    cycles(stage, clock, 0.05)
    assert stage.status()["watchdog"] is None
    t_off = clock.now_s()
    stage.on_offsets({"t": t_off, "offsets_deg": {JOINT: 6.0}})
    cycles(stage, clock, timeout_s + ramp_s + 0.4, stall_at=timeout_s + 0.5 * ramp_s)   # stalls mid-ramp
    wd = stage.status()["watchdog"]
    assert wd["offsets_t"] == t_off
    assert wd["held_t"] - t_off <= timeout_s < wd["start_t"] - t_off
    assert wd["ramping_t"] - wd["start_t"] < ramp_s <= wd["zero_t"] - wd["start_t"]
    assert board.var(board.model.offset_var_of(JOINT)) == 0


def test_a_stalled_start_is_seen_as_a_late_cycle_not_as_an_early_ramp():
    stage, _, _, clock, b = rig()
    cycles(stage, clock, 0.05)
    t_off = clock.now_s()
    stage.on_offsets({"t": t_off, "offsets_deg": {JOINT: 6.0}})
    cycles(stage, clock, b["offset_timeout_s"] + b["offset_ramp_s"] + 0.4, stall_at=b["offset_timeout_s"] - 0.001)
    wd = stage.status()["watchdog"]
    assert wd["start_t"] - wd["held_t"] > 0.15       # the stall sits between the last hold and the start
    assert wd["held_t"] - t_off <= b["offset_timeout_s"] < wd["start_t"] - t_off


def test_connect_attempts_are_recorded_with_their_wait_and_the_cycle_gap():
    stage, _, backend, clock, b = rig()
    retry_s = b["reconnect_interval_s"]
    cycles(stage, clock, 0.05)
    first = stage.status()["reconnect_attempts"]
    assert len(first) == 1 and first[0]["ok"] and first[0]["waited_s"] is None
    cycles(stage, clock, 2 * retry_s)
    backend.set_plugged(False)
    t_unplug = clock.now_s()
    cycles(stage, clock, 2.5 * retry_s, stall_at=retry_s + 0.005)   # as the 2nd attempt falls due
    backend.set_plugged(True)
    t_replug = clock.now_s()
    cycles(stage, clock, 1.5 * retry_s)
    st = stage.status()
    since = [a for a in st["reconnect_attempts"] if a["t"] > t_unplug]
    assert [a["ok"] for a in since] == [False] * (len(since) - 1) + [True] and len(since) >= 3
    assert all(a["t"] < t_replug for a in since[:-1]) and since[-1]["t"] > t_replug
    for a in since[1:]:      # every retry on the first cycle it was due, the stalled one too
        assert a["waited_s"] - a["cycle_gap_s"] < retry_s <= a["waited_s"]
    assert any(a["cycle_gap_s"] > 0.15 for a in since)
    assert st["core"]["connect_attempts"] == len(st["reconnect_attempts"])
    assert st["core"]["connect_failures"] == len(since) - 1
    assert st["connected"]
