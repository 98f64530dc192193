"""A session's open waits for the peers that are there (robovie.bus.session): with one
endpoint listening and one dead, the open returns holding the live peer's declarations, so
a query right after it is answered; a listener that is no robovie session ends the wait at
the cap; a router's client needs no wait. Real Zenoh sessions on private loopback ports."""
import json
import socket

import pytest
import zenoh

from robovie import bus
from robovie.bus.session import (free_port_base, listening_endpoints, open_session,
                                 wait_for_listening_peers, zenoh_config)
from robovie.config import common_defaults


@pytest.fixture
def ports():
    base = free_port_base()
    return [base + i for i in range(16)]


def _ep(port: int, host: str = "127.0.0.1") -> str:
    return f"tcp/{host}:{port}"


def _cfg(listen=(), connect=(), **zenoh_keys) -> dict:
    cfg = common_defaults()
    return {**cfg, "zenoh": {**cfg["zenoh"], "mode": "peer", "listen": list(listen),
                             "connect": list(connect), **zenoh_keys}}


class _Server:
    """A peer listening on ``endpoint`` (opened as every robovie process opens) with a
    queryable ``test/answer`` and a liveliness token ``robovie/@alive/server``."""

    def __init__(self, endpoint: str):
        self.session = open_session(_cfg(listen=[endpoint]))
        self.queryable = self.session.declare_queryable("test/answer", lambda q: q.reply("test/answer", b"42"))
        self.token = self.session.liveliness().declare_token(bus.alive_key("server"))
        self.zid = str(self.session.zid())

    def close(self):
        self.token.undeclare()
        self.queryable.undeclare()
        self.session.close()


@pytest.fixture
def server(ports):
    s = _Server(_ep(ports[1]))
    yield s
    s.close()


def _answers(session) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get("test/answer", timeout=2.0) if r.ok is not None]


def _alive(session) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get(f"{bus.ALIVE_PREFIX}/*", timeout=2.0)
            if r.ok is not None]


def test_the_zenoh_open_itself_does_not_wait(ports):
    """The derived config leaves the wait to open_session: scouting/delay 0, peer and client."""
    z = common_defaults()["zenoh"]
    assert json.loads(zenoh_config(z, "fusion").get_json("scouting/delay")) == 0
    assert json.loads(zenoh_config({**z, "mode": "client", "connect": [_ep(ports[0])]}, None)
                      .get_json("scouting/delay")) == 0


def test_listening_endpoints_are_the_listeners_there_now(ports, tmp_path):
    live = socket.socket()
    live.bind(("127.0.0.1", ports[1]))
    live.listen()
    unix = socket.socket(socket.AF_UNIX)
    unix.bind(str(tmp_path / "z.sock"))
    unix.listen()
    try:
        listeners, unknown = listening_endpoints(
            [_ep(ports[1]), _ep(ports[1], "localhost"),        # one listener reached twice
             f"tcp/127.0.0.1:{ports[1]}#iptos=4",               # with an endpoint config
             _ep(ports[2]),                                    # nobody there
             f"unixsock-stream/{tmp_path / 'z.sock'}", f"unixsock-stream/{tmp_path / 'none.sock'}",
             f"udp/127.0.0.1:{ports[3]}",                      # no probe tells
             "tcp/not an address"], timeout_s=1.0)
    finally:
        live.close()
        unix.close()
    assert (socket.AF_INET, "127.0.0.1", ports[1]) in listeners
    assert (socket.AF_UNIX, str(tmp_path / "z.sock")) in listeners
    assert len(listeners) == 2 and unknown == 1


def test_open_beside_a_live_peer_and_a_dead_port_holds_the_live_peer(server, ports):
    """Each open returns connected to the live peer and holding its declarations: a query
    and a liveliness query right after the open are answered. A transport alone would miss
    it now and then (7 of 200 opens), so the open is repeated. The cap is raised so that a
    stalled machine cannot end a wait early: what is tested is what ends it."""
    for _ in range(60):
        with open_session(_cfg(connect=[_ep(ports[1]), _ep(ports[2])], open_wait_max_s=30.0)) as s:
            assert [str(z) for z in s.info.peers_zid()] == [server.zid]
            assert _answers(s) == [b"42"]
            assert _alive(s) == [bus.alive_key("server")]


def test_the_wait_ends_when_the_live_peers_have_answered_not_at_the_cap(server, ports):
    with zenoh.open(zenoh_config(_cfg()["zenoh"] | {"connect": [_ep(ports[1]), _ep(ports[2])]}, None)) as s:
        got = wait_for_listening_peers(s, [_ep(ports[1]), _ep(ports[1], "localhost"), _ep(ports[2])],
                                       max_s=30.0, poll_s=0.002)
        assert got.listening == 1 and got.answered == {server.zid} and not got.capped


def test_a_listener_that_is_no_robovie_session_ends_the_wait_at_the_cap(ports):
    other = socket.socket()
    other.bind(("127.0.0.1", ports[3]))
    other.listen()
    s = zenoh.open(zenoh_config(_cfg()["zenoh"] | {"connect": [_ep(ports[3])]}, None))
    try:
        got = wait_for_listening_peers(s, [_ep(ports[3])], max_s=0.2, poll_s=0.002)
    finally:
        other.close()      # first: Zenoh's handshake with it ends (else the close waits for its timeout)
        s.close()
    assert got.listening == 1 and got.answered == set() and got.capped


def test_no_endpoint_listening_means_no_wait(ports):
    with zenoh.open(zenoh_config(_cfg()["zenoh"] | {"connect": [_ep(ports[2])]}, None)) as s:
        got = wait_for_listening_peers(s, [_ep(ports[2]), _ep(ports[4])], max_s=30.0, poll_s=0.002)
    assert got.listening == 0 and not got.capped


def test_a_peer_holds_its_session_token_while_open(server, ports):
    s = open_session(_cfg(connect=[_ep(ports[1])]))
    key = bus.session_key(str(s.zid()))

    def tokens():
        return {str(r.ok.key_expr) for r in server.session.liveliness().get(f"{bus.SESSION_PREFIX}/*", timeout=2.0)
                if r.ok is not None}
    assert key in tokens()
    s.close()
    import time
    deadline = time.monotonic() + 10.0
    while key in tokens() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert key not in tokens()


def test_a_client_of_a_router_is_answered_right_after_its_open(ports):
    """Client mode (secure mode's): the open connects to the router before it returns and
    the router routes the query, so no wait is needed and none is made (no session token)."""
    from robovie.bus.router import router_config
    router = zenoh.open(router_config([_ep(ports[0])], None, None))
    try:
        server = open_session(_cfg(mode="client", connect=[_ep(ports[0])]))
        q = server.declare_queryable("test/answer", lambda q: q.reply("test/answer", b"42"))
        try:
            for _ in range(10):
                with open_session(_cfg(mode="client", connect=[_ep(ports[5]), _ep(ports[0])])) as c:
                    assert _answers(c) == [b"42"]
                    assert not [r for r in c.liveliness().get(f"{bus.SESSION_PREFIX}/*", timeout=2.0)
                                if r.ok is not None]
        finally:
            q.undeclare()
            server.close()
    finally:
        router.close()


def test_session_keys_take_only_zenoh_ids():
    assert bus.session_key("0a1b") == f"{bus.SESSION_PREFIX}/0a1b"
    for bad in ("", "XYZ", "a/b", "*", "0" * 33):
        with pytest.raises(ValueError):
            bus.session_key(bad)
