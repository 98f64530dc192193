"""The board behind a Unix socket and the pyusb socket backend: find, transfers,
unplug/replug, one client at a time; and the real robot model + walk on the board."""
import errno
import math

import pytest
import usb.core

from robovie import protocol as p
from robovie.bridge import BridgeCore, Disconnected, LinkTimeout, OffsetWriter, UsbLink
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
    # the board's thread shares this process: a loaded machine can keep it from answering
    # within the shipped 50 ms, and this test is about what is answered, not when
    usb_cfg = {**USB["usb"], "read_timeout_ms": 5000}
    link = UsbLink(usb_cfg, backend=get_backend(path, usb_cfg), clock=clock.now_s)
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


def _in_thread(fn, join_s: float = 30.0):
    """Run ``fn`` in a thread; (finished, result or exception). The join is a hang detector, not
    a time limit: each call below returns at once when it works and never when it does not."""
    import threading
    out = {}

    def run():
        try:
            out["value"] = fn()
        except BaseException as e:        # noqa: BLE001 — handed to the test
            out["error"] = e
    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(join_s)
    return not t.is_alive(), out


def test_connect_to_a_board_that_accepts_nothing_fails_instead_of_hanging(tmp_path):
    """A listener that accepts no one (a sim busy or stuck) with three earlier attempts in its
    backlog: a closed client leaves its place there, so a blocking connect waited for good and
    the bridge could not stop on SIGTERM. The connect now fails like an absent board."""
    import socket
    path = str(tmp_path / "stuck.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(path)
    listener.listen(2)
    try:
        for _ in range(3):                # earlier attempts, given up, still in the backlog
            s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            s.connect(path)
            s.close()
        link = UsbLink(USB["usb"], backend=get_backend(path, USB["usb"]))
        finished, out = _in_thread(link.connect)
        assert finished, "connect to a listener that accepts nothing did not return"
        assert isinstance(out.get("error"), Disconnected) and not link.connected
    finally:
        listener.close()


def test_a_write_the_board_does_not_take_times_out_and_keeps_the_link(tmp_path):
    """A board that takes no packet in (its socket buffer full): the write times out after
    the configured write timeout, as libusb's does, instead of blocking the bridge's loop; it
    is a lost cycle (LinkTimeout), not an unplugged board."""
    import socket
    path = str(tmp_path / "deaf.sock")
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(path)
    listener.listen(1)
    held = []
    try:
        import threading
        link = UsbLink(USB["usb"], backend=get_backend(path, USB["usb"]))
        connecting = threading.Thread(target=link.connect, daemon=True)
        connecting.start()
        conn, _ = listener.accept()
        conn.send(b"OK")
        held.append(conn)                                  # accepted, greeted, never read
        connecting.join(30.0)
        assert link.connected

        def write_until_refused():
            for n in range(1, 200_000):
                link.write_var(90, n % 100)
            return n
        finished, out = _in_thread(write_until_refused)
        assert finished, "a write to a board that takes nothing in blocked"
        assert isinstance(out.get("error"), LinkTimeout)
        assert link.connected and link.counters["write_timeouts"] == 1
    finally:
        for c in held:
            c.close()
        listener.close()


def test_a_client_that_reads_nothing_does_not_stall_the_board(served):
    """The client sends and never reads: once its socket buffer is full the board's replies
    are dropped and counted (an IN endpoint the host does not poll), the board goes on
    handling packets and the server stops on request; a blocking send held the board's lock
    for good, which also blocked the sim's stop."""
    import socket
    server, board, path, clock = served
    client = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    client.connect(path)
    assert client.recv(16) == b"OK"
    client.settimeout(1.0)
    try:
        sent, refused = 0, 0
        while server.counters.get("replies_dropped", 0) < 10 and sent < 200_000 and refused < 5:
            try:
                client.send(p.read_imu_packet())
                sent, refused = sent + 1, 0
            except TimeoutError:          # the server took nothing in for 1 s
                refused += 1
        assert server.counters.get("replies_dropped", 0) >= 10, f"{sent} sent, then the server stopped reading"
        finished, out = _in_thread(server.truth)          # the board's lock is free
        assert finished and "error" not in out
        finished, _ = _in_thread(server.stop)
        assert finished and not server._thread.is_alive()
    finally:
        client.close()
