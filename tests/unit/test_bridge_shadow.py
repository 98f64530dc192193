"""BridgeStage's shadow mode and first-run limit (issue 21), on the simulated board in
process (its pyusb backend, a manual clock): what the board's offset variables hold."""
from __future__ import annotations

import pytest

from robovie.config import ConfigError
from robovie.stages.config import service_config

JOINT, OTHER = "left_ankle_pitch", "right_hip_roll"


def rig(*sets: str):
    from robovie.sim.clock import ManualClock
    from robovie.sim.usb_backend import get_inprocess_backend
    from robovie.stages.bridge import BridgeStage
    from robovie.sim.factory import build_board, default_spec
    cfg = service_config("usb-bridge", sets)
    clock = ManualClock(1000.0)
    board = build_board(default_spec(scenario="flat", walk="standing"), clock)
    model = board.model
    stage = BridgeStage(cfg, model=model, backend=get_inprocess_backend(board, cfg["usb"]), clock=clock.now_s)
    return stage, board, model, clock


def run_for(stage, clock, seconds: float, offsets: dict | None = None, dt: float = 0.005):
    """Cycle for ``seconds``; fresh offsets every 20 ms when given (as the corrector sends them)."""
    n = round(seconds / dt)
    for k in range(n):
        clock.advance(dt)
        if offsets is not None and k % 4 == 0:
            stage.on_offsets({"t": clock.now_s(), "offsets_deg": offsets})
        stage.cycle()


def units(model, name, deg):
    return round(deg * model.joints[name].servo_units_per_deg)


def test_shadow_writes_zero_while_taking_the_offsets():
    stage, board, model, clock = rig("bridge.shadow=true")
    run_for(stage, clock, 0.05)                       # connect
    run_for(stage, clock, 1.0, {JOINT: 3.0, OTHER: -2.0})
    assert board.var(model.offset_var_of(JOINT)) == 0 and board.var(model.offset_var_of(OTHER)) == 0
    st = stage.status()
    assert st["offsets_mode"] == "shadow" and st["writes_zero"] and not st["armed"]
    assert st["offsets_accepted"] > 0                 # the offsets were taken, only not written


def test_arm_ramps_in_over_the_configured_time_and_disarm_back_out():
    stage, board, model, clock = rig("bridge.shadow=true", "bridge.arm_ramp_s=0.5")
    var = model.offset_var_of(JOINT)
    offsets = {JOINT: 4.0}
    run_for(stage, clock, 0.3, offsets)
    stage.arm()
    assert stage.status()["offsets_mode"] == "arming"
    run_for(stage, clock, 0.25, offsets)             # half-way through the ramp
    mid = board.var(var)
    assert 0.3 * units(model, JOINT, 4.0) < mid < 0.7 * units(model, JOINT, 4.0)
    run_for(stage, clock, 0.4, offsets)
    assert board.var(var) == units(model, JOINT, 4.0)
    assert stage.status()["offsets_mode"] == "armed" and stage.status()["gain"] == 1.0
    stage.disarm()
    run_for(stage, clock, 0.25, offsets)
    assert 0 < board.var(var) < units(model, JOINT, 4.0)
    run_for(stage, clock, 0.4, offsets)
    assert board.var(var) == 0 and stage.status()["offsets_mode"] == "shadow"


def test_the_ramp_completes_with_offsets_that_stop_changing():
    """Arming with no new offsets arriving (the same last message) still reaches them."""
    stage, board, model, clock = rig("bridge.shadow=true", "bridge.offset_timeout_s=5.0")
    run_for(stage, clock, 0.05)
    stage.on_offsets({"t": clock.now_s(), "offsets_deg": {JOINT: 2.0}})
    stage.arm()
    run_for(stage, clock, 0.7)
    assert board.var(model.offset_var_of(JOINT)) == units(model, JOINT, 2.0)


def test_armed_by_default_writes_at_once():
    stage, board, model, clock = rig()
    run_for(stage, clock, 0.2, {JOINT: 1.5})
    assert board.var(model.offset_var_of(JOINT)) == units(model, JOINT, 1.5)
    assert stage.status()["offsets_mode"] == "armed"


def test_first_run_limit_clamps_below_the_joint_limits():
    stage, board, model, clock = rig("bridge.max_offset_deg=2.0")
    run_for(stage, clock, 0.2, {JOINT: 7.0, OTHER: -9.0})
    assert board.var(model.offset_var_of(JOINT)) == units(model, JOINT, 2.0)
    assert board.var(model.offset_var_of(OTHER)) == units(model, OTHER, -2.0)
    assert stage.status()["offsets_limited"] > 0
    # inside the limit: untouched
    run_for(stage, clock, 0.2, {JOINT: 1.25, OTHER: 0.0})
    assert board.var(model.offset_var_of(JOINT)) == units(model, JOINT, 1.25)


def test_commands_arm_and_disarm():
    stage, _board, _model, _clock = rig("bridge.shadow=true")
    cmds = stage.commands()
    assert set(cmds) == {"arm", "disarm"}
    assert cmds["arm"]({})["armed"] is True
    assert cmds["disarm"]({})["armed"] is False


@pytest.mark.parametrize("bad", ["bridge.max_offset_deg=-1.0", "bridge.arm_ramp_s=0.0"])
def test_bad_shadow_config_is_refused(bad):
    from robovie.stages.bridge import BridgeStage
    with pytest.raises(ConfigError) as e:
        BridgeStage.check_config(service_config("usb-bridge", [bad]))
    assert bad.split("=")[0] in str(e.value)


# -- robovie/bridge/arming: what the bridge writes of the offsets, for the slope estimator ------
def run_ticks(stage, clock, seconds: float, offsets: dict | None = None, dt: float = 0.005) -> list:
    """As run_for, through the stage protocol's tick: every robovie/bridge/arming it returns."""
    from robovie import bus
    out, n = [], round(seconds / dt)
    for k in range(n):
        clock.advance(dt)
        if offsets is not None and k % 4 == 0:
            stage.on_offsets({"t": clock.now_s(), "offsets_deg": offsets})
        out += [m for key, m in stage.tick(clock.now_s()) if key == bus.BRIDGE_ARMING]
    return out


def test_a_bridge_that_writes_the_offsets_whole_publishes_no_arming_state():
    stage, board, model, clock = rig()
    assert run_ticks(stage, clock, 3.0, {JOINT: 2.0}) == []


def test_shadow_mode_publishes_its_state_repeatedly_and_each_change_of_it():
    """Shadow: at the first tick and every arming_every_s; arm: at once, the ramp's ends in the
    bridge's clock; the ramp's end: once more (gain 1, no limit), then nothing."""
    from robovie import bus
    stage, board, model, clock = rig("bridge.shadow=true", "bridge.arming_every_s=0.5", "bridge.arm_ramp_s=0.4")
    first = run_ticks(stage, clock, 1.2, {JOINT: 2.0})
    assert len(first) == 3 and [m["gain_to"] for m in first] == [0.0] * 3
    assert first[1]["t"] - first[0]["t"] == pytest.approx(0.5, abs=0.006)    # the next 5 ms tick
    for m in first:
        bus.encode(bus.BRIDGE_ARMING, {**m, "seq": 0})        # what the bus contract takes
        assert bus.arming_gain(m, m["t"]) == 0.0
    t_arm = clock.now_s()
    stage.arm()
    during = run_ticks(stage, clock, 0.2, {JOINT: 2.0})
    assert len(during) == 1
    m = during[0]
    assert (m["gain_from"], m["gain_to"]) == (0.0, 1.0)
    assert m["ramp_start_t"] == pytest.approx(t_arm) and m["ramp_end_t"] == pytest.approx(t_arm + 0.4)
    assert bus.arming_gain(m, t_arm + 0.1) == pytest.approx(0.25) and bus.arming_gain(m, t_arm + 1.0) == 1.0
    after = run_ticks(stage, clock, 2.0, {JOINT: 2.0})
    assert len(after) == 1 and bus.arming_gain(after[0], 0.0) == 1.0 and after[0]["max_offset_deg"] == 0.0


def test_a_first_run_limit_is_published_with_the_state():
    stage, board, model, clock = rig("bridge.max_offset_deg=1.5")
    msgs = run_ticks(stage, clock, 1.1, {JOINT: 4.0})
    assert len(msgs) == 2 and msgs[0]["max_offset_deg"] == 1.5 and bus_gain(msgs[0]) == 1.0


def bus_gain(m):
    from robovie import bus
    return bus.arming_gain(m, m["t"])


def test_arming_every_s_must_be_positive():
    with pytest.raises(ConfigError, match="arming_every_s"):
        rig("bridge.arming_every_s=0")
