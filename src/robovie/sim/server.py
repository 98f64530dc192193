"""The simulated board as a separate process: serves 64-byte packets on a Unix
SOCK_SEQPACKET socket (one packet per message), one client at a time.

* On accept the server sends ``OK`` (or ``BUSY`` and closes, if a client holds the
  board); then every message from the client is one packet to the board, and every
  reply the board produces goes back as one message.
* ``set_plugged(False)`` = pulling the cable: the client's link is closed and the socket
  file removed (``usb.core.find`` then returns None); ``set_plugged(True)`` re-creates it.
* Hooks for a process wrapper (bus publishing, commands): ``truth()``,
  ``set_plugged(bool)``, ``set_scenario(params)``. No bus code here.
* ``fault`` (first contact with a real board, issue 21): what a lab's first hour can
  meet, for ``robovie doctor``'s tests: ``"permission"`` refuses every client as a device
  node without a udev rule does (EACCES), ``"stall"`` takes packets and never answers,
  ``"foreign"`` answers every packet with one that is no reply to it (another device, other
  firmware). ``"none"``: the board as it should be.
"""
from __future__ import annotations

import os
import select
import socket
import threading

from robovie import protocol as proto
from robovie.sim.scenarios import make_scenario
from robovie.sim.usb_backend import HELLO_BUSY, HELLO_DENIED, HELLO_OK

POLL_S = 0.02   # longest the loop blocks, so plug/stop requests are served promptly


FAULTS = ("none", "permission", "stall", "foreign")


def foreign_reply(packet: bytes) -> bytes:
    """A packet that answers nothing the PC asked: a variable reply for another variable
    after a variable read, a variable reply after an IMU read."""
    try:
        req = proto.parse_request(packet)
    except proto.ProtocolError:
        req = ("imu", 0)
    if req[0] == "read":
        other = req[1] + 1 if req[1] < proto.USER_RW_MAX else proto.USER_RW_MIN
        return proto.var_reply_packet(other, 0)
    return proto.var_reply_packet(proto.USER_RW_MIN, 0)


class SimServer:
    def __init__(self, board, socket_path: str, fault: str = "none"):
        if fault not in FAULTS:
            raise ValueError(f"fault must be one of {', '.join(FAULTS)}, got {fault!r}")
        self.fault = fault
        self.board = board
        self.socket_path = str(socket_path)
        self._lock = threading.Lock()          # board is touched by the loop and by hooks
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._plugged = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.counters = {"clients": 0, "busy_refusals": 0, "packets": 0, "replies_dropped": 0}

    # --- hooks ------------------------------------------------------------------------
    def truth(self) -> dict:
        with self._lock:
            self.board.update()
            return self.board.truth()

    def set_plugged(self, plugged: bool) -> None:
        with self._lock:
            self._plugged = bool(plugged)
            if plugged:
                self._listen()
            else:
                self._drop_client()
                self._unlisten()

    @property
    def plugged(self) -> bool:
        return self._plugged

    def set_scenario(self, params) -> None:
        scenario = make_scenario(params)      # validate before touching the board
        with self._lock:
            self.board.body.scenario = scenario

    # --- socket -----------------------------------------------------------------------
    def _listen(self) -> None:
        if self._listener is not None:
            return
        if os.path.exists(self.socket_path):
            os.unlink(self.socket_path)         # a stale file from a dead server
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        s.bind(self.socket_path)
        s.listen(2)
        self._listener = s

    def _unlisten(self) -> None:
        if self._listener is not None:
            self._listener.close()
            self._listener = None
            try:
                os.unlink(self.socket_path)
            except FileNotFoundError:
                pass

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def start(self) -> "SimServer":
        with self._lock:
            if self._plugged:
                self._listen()
        self._thread = threading.Thread(target=self.serve_forever, name="sim-board-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            self._drop_client()
            self._unlisten()

    def serve_forever(self) -> None:
        while not self._stop.is_set():
            self.serve_once(POLL_S)

    def serve_once(self, timeout_s: float) -> None:
        with self._lock:
            socks = [s for s in (self._listener, self._client) if s is not None]
        if not socks:
            self._stop.wait(timeout_s)
            return
        try:
            ready, _, _ = select.select(socks, [], [], timeout_s)
        except (OSError, ValueError):           # a socket closed by set_plugged meanwhile
            return
        with self._lock:
            for s in ready:
                if s is self._listener and self._listener is not None:
                    self._accept()
                elif s is self._client and self._client is not None:
                    self._serve_client()

    def _accept(self) -> None:
        conn, _ = self._listener.accept()
        if self._client is not None:
            self.counters["busy_refusals"] += 1
            self._greet_and_close(conn, HELLO_BUSY)
            return
        if self.fault == "permission":
            self.counters["denied"] = self.counters.get("denied", 0) + 1
            self._greet_and_close(conn, HELLO_DENIED)
            return
        try:
            conn.send(HELLO_OK)
        except OSError:        # gone before the greeting (a connect timed out under load)
            conn.close()
            self.counters["hung_up"] = self.counters.get("hung_up", 0) + 1
            return             # the server goes on: the next connect gets the board
        self._client = conn
        self.counters["clients"] += 1

    def _greet_and_close(self, conn, hello: bytes) -> None:
        try:
            conn.send(hello)
        except OSError:
            pass               # gone already: nothing to tell it
        finally:
            conn.close()

    def _serve_client(self) -> None:
        try:
            data = self._client.recv(proto.PACKET_SIZE * 2)
        except OSError:
            data = b""
        if not data:                            # client went away
            self._drop_client()
            return
        self.counters["packets"] += 1
        if self.fault == "stall":
            return
        try:
            if self.fault == "foreign":          # not our board: nothing reaches its memory
                self._reply(foreign_reply(data))
                return
            for reply in self.board.handle(data):
                self._reply(reply)
        except OSError:
            self._drop_client()

    def _reply(self, packet: bytes) -> None:
        """Send without waiting. A client that reads nothing fills its socket buffer (hundreds
        of replies): a board's IN endpoint holds what the host has not fetched and the firmware
        goes on, so the reply is dropped and counted. A blocking send would stall the board,
        its lock and the sim's stop behind a client that stopped reading."""
        try:
            self._client.send(packet, socket.MSG_DONTWAIT)
        except BlockingIOError:
            self.counters["replies_dropped"] += 1
