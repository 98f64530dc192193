"""The simulated board as a separate process: serves 64-byte packets on a Unix
SOCK_SEQPACKET socket (one packet per message), one client at a time.

* On accept the server sends ``OK`` (or ``BUSY`` and closes, if a client holds the
  board); then every message from the client is one packet to the board, and every
  reply the board produces goes back as one message.
* ``set_plugged(False)`` = pulling the cable: the client's link is closed and the socket
  file removed (``usb.core.find`` then returns None); ``set_plugged(True)`` re-creates it.
* Hooks for a process wrapper (bus publishing, commands): ``truth()``,
  ``set_plugged(bool)``, ``set_scenario(params)``. No bus code here.
"""
from __future__ import annotations

import argparse
import os
import select
import socket
import threading

from robovie import protocol as proto
from robovie.sim.scenarios import make_scenario
from robovie.sim.usb_backend import HELLO_BUSY, HELLO_OK

POLL_S = 0.02   # longest the loop blocks, so plug/stop requests are served promptly


class SimServer:
    def __init__(self, board, socket_path: str):
        self.board = board
        self.socket_path = str(socket_path)
        self._lock = threading.Lock()          # board is touched by the loop and by hooks
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._plugged = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.counters = {"clients": 0, "busy_refusals": 0, "packets": 0}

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
            try:
                conn.send(HELLO_BUSY)
            finally:
                conn.close()
            return
        conn.send(HELLO_OK)
        self._client = conn
        self.counters["clients"] += 1

    def _serve_client(self) -> None:
        try:
            data = self._client.recv(proto.PACKET_SIZE * 2)
        except OSError:
            data = b""
        if not data:                            # client went away
            self._drop_client()
            return
        self.counters["packets"] += 1
        try:
            for reply in self.board.handle(data):
                self._client.send(reply)
        except OSError:
            self._drop_client()


def main(argv=None) -> None:
    """``python -m robovie.sim.server``: a board playing a walk on a scenario."""
    from robovie.sim.config import load_usb_config
    from robovie.sim.factory import build_sim_board

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--socket", default=load_usb_config()["sim"]["socket_path"])
    ap.add_argument("--board", default="sim_default")
    ap.add_argument("--walk", default=None, help="walk name (default: the board config's)")
    ap.add_argument("--scenario", default="fixed")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    board = build_sim_board(board=a.board, walk=a.walk, scenario=a.scenario, seed=a.seed)
    server = SimServer(board, a.socket).start()
    print(f"simulated Robovie-X board on {a.socket}", flush=True)
    try:
        server._thread.join()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


if __name__ == "__main__":
    main()
