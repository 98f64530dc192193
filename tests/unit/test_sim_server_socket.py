"""The board behind a Unix socket and the pyusb socket backend: find, transfers,
unplug/replug, one client at a time; and the real robot model + walk on the board."""
import errno
import math

import pytest
import usb.core

from robovie import protocol as p
from robovie.bridge import BridgeCore, OffsetWriter, UsbLink
from robovie.stages.config import service_defaults
from robovie.robot_model import load_robot_model
from robovie.sim.clock import ManualClock
from robovie.sim.config import load_usb_config
from robovie.sim.factory import build_board, default_spec
from robovie.sim.server import SimServer
from robovie.sim.usb_backend import get_backend

USB = {**load_usb_config(), "bridge": service_defaults("usb-bridge")["bridge"]}  # the service's settings
IDS = dict(idVendor=USB["usb"]["vendor_id"], idProduct=USB["usb"]["product_id"])


@pytest.fixture
def served(tmp_path):
    clock = ManualClock()
    board = build_board(default_spec(walk="default", scenario="fixed:roll_deg=5", seed=1, stand_s=0.0, blend_s=0.0), clock)
    path = str(tmp_path / "board.sock")
    server = SimServer(board, path).start()
    yield server, board, path, clock
    server.stop()


def open_dev(path):
    dev = usb.core.find(backend=get_backend(path, USB["usb"]), **IDS)
    assert dev is not None
    dev.set_configuration()
    return dev


def test_find_returns_a_real_device_and_transfers_work(served):
    server, board, path, clock = served
    dev = open_dev(path)
    assert isinstance(dev, usb.core.Device)
    dev.write(USB["usb"]["endpoint_out"], p.write_var_packet(90, 77), 200)
    dev.write(USB["usb"]["endpoint_out"], p.read_var_packet(90), 200)
    assert p.parse_var_reply(dev.read(USB["usb"]["endpoint_in"], 64, 500)) == (90, 77)
    dev.write(USB["usb"]["endpoint_out"], p.read_imu_packet(), 200)
    assert len(p.parse_imu_reply(dev.read(USB["usb"]["endpoint_in"], 64, 500))) == 5


def test_no_socket_means_not_found(tmp_path):
    assert usb.core.find(backend=get_backend(str(tmp_path / "none.sock"), USB["usb"]), **IDS) is None


def test_unplug_raises_usb_error_and_replug_works(served):
    server, board, path, clock = served
    dev = open_dev(path)
    dev.write(USB["usb"]["endpoint_out"], p.read_imu_packet(), 200)
    dev.read(USB["usb"]["endpoint_in"], 64, 500)
    server.set_plugged(False)
    with pytest.raises(usb.core.USBError) as e:
        dev.write(USB["usb"]["endpoint_out"], p.read_imu_packet(), 200)
        dev.read(USB["usb"]["endpoint_in"], 64, 500)
    assert e.value.errno in (errno.ENODEV, errno.EPIPE)
    assert usb.core.find(backend=get_backend(path, USB["usb"]), **IDS) is None
    server.set_plugged(True)
    dev2 = open_dev(path)
    dev2.write(USB["usb"]["endpoint_out"], p.read_var_packet(100), 200)
    assert p.parse_var_reply(dev2.read(USB["usb"]["endpoint_in"], 64, 500))[0] == 100


def test_one_client_at_a_time(served):
    server, board, path, clock = served
    dev = open_dev(path)
    dev.write(USB["usb"]["endpoint_out"], p.read_imu_packet(), 200)
    dev.read(USB["usb"]["endpoint_in"], 64, 500)
    other = usb.core.find(backend=get_backend(path, USB["usb"]), **IDS)
    with pytest.raises(usb.core.USBError) as e:
        other.write(USB["usb"]["endpoint_out"], p.read_imu_packet(), 200)
    assert e.value.errno == errno.EBUSY


def test_bridge_over_socket_with_real_walk_status_and_offsets(served):
    server, board, path, clock = served
    model = load_robot_model()
    link = UsbLink(USB["usb"], backend=get_backend(path, USB["usb"]), clock=clock.now_s)
    core = BridgeCore(link, OffsetWriter(model, USB["bridge"]["offset_rate_hz"]), model.status_var,
                      USB["bridge"]["reconnect_interval_s"], clock.now_s)
    statuses = set()
    for k in range(60):                                # 0.3 s of walk at 200 Hz
        clock.advance(1 / 200)
        if k == 10:
            core.submit({"left_ankle_roll": 2.0})
        c = core.step()
        assert c.connected and c.error is None
        statuses.add(c.status)
    walk_status = {board.motion.status_of(i) for i in range(board.motion.pose_at(0.29)[0] + 1)}
    assert statuses == walk_status and len(statuses) > 1
    var = model.offset_var_of("left_ankle_roll")
    assert board.var(var) == round(2.0 * model.joints["left_ankle_roll"].servo_units_per_deg)
    truth = server.truth()
    assert truth["commanded_joints_deg"]["left_ankle_roll"] == pytest.approx(
        board.motion.joints_deg_at(truth["t_s"])["left_ankle_roll"] + 2.0)
    assert math.isfinite(truth["torso_roll_rad"]) and truth["stance"] in ("left", "right")
    assert core.shutdown() and board.var(var) == 0


def test_a_client_gone_before_the_greeting_does_not_stop_the_server(tmp_path):
    """A bridge whose connect timed out (a loaded machine, compose) hangs up before the
    server's hello: the send fails with EPIPE, and the server must go on serving (it once
    died in its thread, leaving the bridge 'disconnected' for good)."""
    import socket
    board = build_board(default_spec(walk="default", scenario="flat", seed=1, stand_s=0.0, blend_s=0.0),
                        ManualClock())
    path = str(tmp_path / "board.sock")
    server = SimServer(board, path)
    server.set_plugged(True)                  # listening, but no thread: serve_once by hand
    try:
        quitter = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        quitter.connect(path)
        quitter.close()                       # before the server accepts and greets
        server.serve_once(1.0)
        assert server.counters["hung_up"] == 1 and server.counters["clients"] == 0
        server.start()                        # the thread serves the next one as usual
        dev = open_dev(path)
        dev.write(USB["usb"]["endpoint_out"], p.read_imu_packet(), 200)
        assert len(p.parse_imu_reply(dev.read(USB["usb"]["endpoint_in"], 64, 500))) == 5
        assert server.counters["clients"] == 1
    finally:
        server.stop()


def test_set_scenario_hook_validates(served):
    server, *_ = served
    with pytest.raises(ValueError):
        server.set_scenario({"kind": "nope"})
    server.set_scenario({"kind": "ramp", "roll_deg": 3})
