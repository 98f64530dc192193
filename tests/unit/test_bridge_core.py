"""Bridge core against the in-process pyusb backend and a simulated board."""
import numpy as np
import pytest

from robovie import protocol as p
from robovie.bridge import BridgeCore, Disconnected, LinkTimeout, OffsetWriter, UsbLink
from robovie.robot_model import load_robot_model
from robovie.sim.board import HeldPose, OffsetMap, SimBoard
from robovie.sim.body import KinematicBody
from robovie.sim.clock import ManualClock
from robovie.sim.config import load_board_config, load_usb_config
from robovie.sim.imu_model import Vsix001Model
from robovie.sim.scenarios import make_scenario
from robovie.sim.usb_backend import get_inprocess_backend
from robovie.stages.config import service_defaults

MODEL = load_robot_model()
BOARD_CFG = load_board_config()
USB = {**load_usb_config(), "bridge": service_defaults("usb-bridge")["bridge"]}  # the service's settings
RATE_HZ = USB["bridge"]["offset_rate_hz"]
KNEE = "left_knee"
KNEE_VAR = MODEL.offset_var_of(KNEE)
UNITS = MODEL.joints[KNEE].servo_units_per_deg


def flat_sole(side, joints):
    return np.eye(3), np.array([0.0, 0.03 if side == "left" else -0.03, -0.2])


@pytest.fixture
def rig():
    clock = ManualClock()
    body = KinematicBody(flat_sole, make_scenario("fixed"), 9.52)
    imu = Vsix001Model(BOARD_CFG["imu"], np.random.default_rng(0))
    board = SimBoard(BOARD_CFG["board"], imu, body, HeldPose({n: 0.0 for n in MODEL.joints}, status=7),
                     OffsetMap.from_model(MODEL), MODEL.status_var, clock)
    backend = get_inprocess_backend(board, USB["usb"])
    link = UsbLink(USB["usb"], backend=backend, clock=clock.now_s)
    writer = OffsetWriter(MODEL, RATE_HZ)
    core = BridgeCore(link, writer, MODEL.status_var, USB["bridge"]["reconnect_interval_s"], clock.now_s)
    return board, backend, link, writer, core, clock


def test_link_reads_imu_status_and_writes(rig):
    board, _, link, _, _, clock = rig
    link.connect()
    clock.advance(0.01)
    r = link.read_imu()
    assert len(r.counts) == 5 and r.t_s == pytest.approx(0.01)
    assert link.read_var(MODEL.status_var) == 7
    link.write_var(90, -321)
    assert board.var(90) == -321 and link.read_var(90) == -321


def test_link_not_found_is_disconnected(rig):
    _, backend, link, *_ = rig
    backend.set_plugged(False)
    with pytest.raises(Disconnected):
        link.connect()


def test_link_skips_foreign_replies_until_the_answer(rig):
    board, backend, link, *_ = rig
    link.connect()
    backend._queue.extend([p.imu_reply_packet(0, 0, 0, 0, 0), p.var_reply_packet(91, 5)])
    board.set_var(90, 44)
    assert link.read_var(90) == 44
    assert link.counters["stale_replies"] == 2


def test_link_read_timeout_is_not_a_disconnect(rig):
    _, backend, link, *_ = rig
    link.connect()
    link._write(p.write_var_packet(90, 1))       # writes get no reply
    with pytest.raises(LinkTimeout):
        link._read_reply(p.parse_var_reply)
    assert link.connected


def test_offset_submitted_lands_in_the_board_variable(rig):
    board, _, _, _, core, clock = rig
    core.step()
    core.submit({KNEE: 1.5})
    clock.advance(0.005)
    cycle = core.step()
    assert cycle.writes == [(KNEE_VAR, round(1.5 * UNITS))]
    assert board.var(KNEE_VAR) == round(1.5 * UNITS)
    assert cycle.status == 7 and cycle.imu is not None


def test_coalescing_keeps_only_the_latest_value(rig):
    board, _, _, _, core, clock = rig
    core.step()
    clock.advance(1.0)
    for deg in (1.0, 2.0, 3.0):
        core.submit({KNEE: deg})
    assert core.step().writes == [(KNEE_VAR, round(3.0 * UNITS))]
    assert board.counters["writes"] == 1


def test_only_changed_values_are_written():
    w = OffsetWriter(MODEL, RATE_HZ)
    w.submit({KNEE: 2.0, "left_ankle_pitch": 1.0}, 0.0)
    first = w.due_writes(0.0)
    w.mark_written(first, 0.0)
    assert len(first) == 2
    w.submit({KNEE: 2.0, "left_ankle_pitch": 1.5}, 1.0)
    assert w.due_writes(1.0) == [(MODEL.offset_var_of("left_ankle_pitch"), 15)]


def test_clamp_to_joint_limits_is_counted_per_joint():
    w = OffsetWriter(MODEL, RATE_HZ)
    j = MODEL.joints[KNEE]
    w.submit({KNEE: j.max_deg + 50.0}, 0.0)
    w.submit({KNEE: j.min_deg - 50.0, "left_ankle_pitch": 0.5}, 0.1)
    assert w.due_writes(0.1) == sorted([(KNEE_VAR, round(j.min_deg * UNITS)),
                                        (MODEL.offset_var_of("left_ankle_pitch"), 5)])
    assert w.clamped_counts == {KNEE: 2}


def test_bad_offsets_are_clear_errors():
    w = OffsetWriter(MODEL, RATE_HZ)
    with pytest.raises(ValueError, match="unknown joint"):
        w.submit({"tail": 1.0}, 0.0)
    with pytest.raises(ValueError, match="finite"):
        w.submit({KNEE: float("nan")}, 0.0)
    with pytest.raises(ValueError):
        OffsetWriter(MODEL, 0.0)


def test_rate_limit():
    w = OffsetWriter(MODEL, RATE_HZ)
    w.submit({KNEE: 1.0}, 0.0)
    w.mark_written(w.due_writes(0.0), 0.0)
    w.submit({KNEE: 2.0}, 0.001)
    assert w.due_writes(0.5 / RATE_HZ) == []
    assert w.due_writes(1.0 / RATE_HZ) == [(KNEE_VAR, 20)]


def test_write_rate_over_a_second_at_200hz_cycles(rig):
    board, _, _, _, core, clock = rig
    for k in range(200):
        core.submit({KNEE: (k % 7) * 0.1})
        core.step()
        clock.advance(1 / 200)
    assert board.counters["writes"] <= RATE_HZ + 1
    assert board.counters["writes"] >= RATE_HZ * 0.8


def test_disconnect_forgets_and_no_stale_write_after_reconnect(rig):
    board, backend, link, writer, core, clock = rig
    core.step()
    clock.advance(1.0)
    core.submit({KNEE: 1.0})
    core.step()
    assert board.var(KNEE_VAR) == 10
    backend.set_plugged(False)
    clock.advance(1.0)
    core.submit({KNEE: 4.0})                     # link still believed up: queued...
    cycle = core.step()                          # ...the read fails: disconnect, forget
    assert not cycle.connected and not link.connected
    core.submit({KNEE: 5.0})                     # while disconnected: dropped
    clock.advance(1.0)
    assert not core.step().connected
    backend.set_plugged(True)
    clock.advance(1.0)
    cycle = core.step()
    assert cycle.connected and cycle.writes == []
    assert board.var(KNEE_VAR) == 10             # neither 4.0 nor 5.0 was written
    core.submit({KNEE: 1.0})                     # same as before the unplug: written again
    clock.advance(1.0)
    assert core.step().writes == [(KNEE_VAR, 10)]


def test_reconnect_attempts_are_rate_limited(rig):
    _, backend, link, _, core, clock = rig
    backend.set_plugged(False)
    core.step()
    backend.set_plugged(True)
    clock.advance(0.5 * USB["bridge"]["reconnect_interval_s"])
    assert not core.step().connected
    clock.advance(USB["bridge"]["reconnect_interval_s"])
    assert core.step().connected


def test_zero_on_exit(rig):
    board, _, link, _, core, clock = rig
    core.step()
    clock.advance(1.0)
    core.submit({KNEE: 2.0, "right_ankle_roll": -1.0})
    core.step()
    assert board.var(KNEE_VAR) == 20
    assert core.shutdown()
    assert all(board.var(j.offset_var) == 0 for j in MODEL.joints.values())
    assert not link.connected


def test_zero_on_exit_is_confirmed_by_the_board_not_by_a_late_status_reply(rig, monkeypatch):
    """A status read that timed out in the last cycle leaves its late reply in the pipe; on
    exit a status read would take it for the answer and call writes confirmed that the board
    never got. The exit's confirmation is the last zeroed variable read back."""
    board, backend, link, _, core, clock = rig
    core.step()
    clock.advance(1.0)
    core.submit({n: 1.0 for n in MODEL.joints})
    core.step()
    last = max(j.offset_var for j in MODEL.joints.values())
    assert board.var(last) != 0
    backend._queue.append(p.var_reply_packet(MODEL.status_var, 7))    # the late status reply
    monkeypatch.setattr(link, "write_var", lambda var, value: None)   # the writes never land
    assert core.shutdown() is False
    assert board.var(last) != 0


def test_zero_on_exit_with_a_late_status_reply_waiting(rig):
    board, backend, link, _, core, clock = rig
    core.step()
    clock.advance(1.0)
    core.submit({KNEE: 2.0})
    core.step()
    backend._queue.append(p.var_reply_packet(MODEL.status_var, 7))
    assert core.shutdown() is True
    assert all(board.var(j.offset_var) == 0 for j in MODEL.joints.values())


def test_shutdown_while_unplugged_returns_false(rig):
    _, backend, _, _, core, _ = rig
    core.step()
    backend.set_plugged(False)
    assert core.shutdown() is False
