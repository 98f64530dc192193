"""Zenoh session configuration: peer on loopback (a port slot per process), client of a
router, or secure client with its own credentials (see :mod:`robovie.bus.security`), and
the command-line flags every bus process shares.

The one place a bus process opens its session (:func:`open_session`). A peer's open
returns once it holds the declarations of every peer listening on one of its connect
endpoints at that moment (:func:`wait_for_listening_peers`), not after Zenoh's fixed
``scouting/delay``."""
from __future__ import annotations

import argparse
import errno
import json
import logging
import os
import socket
import time
from dataclasses import dataclass, field

import zenoh

from robovie import bus
from robovie.bus import security
from robovie.config import common_defaults

log = logging.getLogger("robovie.bus.session")


def zenoh_config(zcfg: dict, slot_name: str | None) -> zenoh.Config:
    """Build the session config from the ``[zenoh]`` section (see config/common.toml)."""
    path = _config_path(zcfg)
    if path:
        return zenoh.Config.from_file(path)
    base = port_base(zcfg)
    host = zcfg["host"]
    slots = zcfg["slots"]
    listen, connect = list(zcfg["listen"]), list(zcfg["connect"])
    mode = zcfg["mode"]
    creds = None
    if security.secure_enabled(zcfg):  # issue 9: a client of the router, with our own password
        creds = security.resolve_credentials(zcfg, slot_name)
        mode, listen = "client", []
        if not connect:
            connect = [f"tcp/{host}:{base + zcfg.get('router_slot', 0)}"]
    if mode == "peer":
        if not listen and slot_name in slots:
            listen = [f"tcp/{host}:{base + slots[slot_name]}"]
        if not connect:
            connect = [f"tcp/{host}:{base + s}" for n, s in slots.items() if n != slot_name]
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    # an endpoint not up yet (the simulated robot starts last, a service restarts) is retried
    # in the background; cap the back-off so a late peer is reached within a second or so
    c.insert_json5("connect/retry", json.dumps({"period_init_ms": int(zcfg["connect_retry_init_ms"]),
                                                "period_max_ms": int(zcfg["connect_retry_max_ms"]),
                                                "period_increase_factor": 2}))
    # Zenoh's open would wait up to scouting/delay for every connect endpoint, and the whole
    # delay when one has no listener (most runs: a slot per process, many empty); open_session
    # waits instead for the ones that are listening now (a client's open connects to its router
    # before it returns, and a client's queries are routed by the router)
    c.insert_json5("scouting/delay", "0")
    if creds is not None:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(creds[0]))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(creds[1]))
    return c


PORT_BASE_ENV = "ROBOVIE_ZENOH_PORT_BASE"
PORT_BASE_HINT = f"choose another base with `robovie up --port-base N` or {PORT_BASE_ENV}=N"


def port_base(zcfg: dict | None = None) -> int:
    """The peer ports' base: ``ROBOVIE_ZENOH_PORT_BASE`` or ``[zenoh] port_base``."""
    if zcfg is None:
        zcfg = common_defaults()["zenoh"]
    return int(os.environ.get(PORT_BASE_ENV, zcfg["port_base"]))


def ports_in_use(host: str, ports) -> list[int]:
    """The ports of ``ports`` something on ``host`` is bound to now. A bind test, not a
    connect: a running pipeline sees nothing of the check. SO_REUSEADDR as a listener
    has, so a closed connection's TIME_WAIT is not taken for a running pipeline."""
    import socket
    busy = []
    for port in ports:
        with socket.socket() as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host, port))
            except OSError:
                busy.append(port)
    return busy


class ListenError(SystemExit):
    """A listen endpoint is taken: one line on stderr and exit status 3, not a traceback
    (a second pipeline on the same port base, a stale process)."""

    EXIT_CODE = 3

    def __init__(self, who: str, endpoints: list[str], error: str):
        self.line = (f"{who}: cannot listen on {', '.join(endpoints) or 'its endpoint'}: address already "
                     f"in use (another pipeline on this port base?); {PORT_BASE_HINT}")
        super().__init__(self.EXIT_CODE)
        self.detail = error


FREE_PORTS_ENV = "ROBOVIE_FREE_PORTS"   # "LOW-HIGH": where free_port_base looks (one pytest-xdist worker's share)


def free_port_base(span: int = 16, tries: int = 200, low: int | None = None, high: int | None = None) -> int:
    """A ``ROBOVIE_ZENOH_PORT_BASE`` whose ports ``base`` … ``base + span - 1`` are free on
    loopback now: tests and benchmarks run a private bus there, never another run's.

    ``base`` itself is the secure router's (``router_slot`` 0). The range stays below Linux's
    ephemeral ports (32768–60999), so an outgoing connection cannot take one of the ports
    between this check and the bind. ``low``/``high`` default to ``ROBOVIE_FREE_PORTS``
    ("LOW-HIGH", set per worker by the test suite's conftest so that two workers never draw
    the same range between one's check and its processes' binds), else 20000–32768."""
    import random
    import socket
    if low is None or high is None:
        lo_env, _, hi_env = os.environ.get(FREE_PORTS_ENV, "20000-32768").partition("-")
        low = int(lo_env) if low is None else low
        high = int(hi_env) if high is None else high
    for _ in range(tries):
        base = random.randrange(low, high - span + 1, span)
        try:
            for port in range(base, base + span):
                with socket.socket() as s:
                    s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
    raise RuntimeError(f"no free range of {span} loopback ports in {tries} tries")


def add_zenoh_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("bus")
    g.add_argument("--mode", choices=("peer", "client"), help="Zenoh mode (default: peer on loopback)")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="connect to this Zenoh endpoint, e.g. tcp/192.168.1.10:7447 (repeatable)")
    g.add_argument("--listen", action="append", metavar="ENDPOINT", help="listen on this endpoint")


def apply_zenoh_arguments(cfg: dict, args: argparse.Namespace) -> dict:
    z = dict(cfg["zenoh"])
    if args.mode:
        z["mode"] = args.mode
    if args.connect:
        z["connect"] = args.connect
        if not args.mode and not args.listen:
            z["mode"] = "client"  # connecting somewhere without listening: a router client
    if args.listen:
        z["listen"] = args.listen
    return {**cfg, "zenoh": z}


def open_session(cfg: dict, slot_name: str | None = None, who: str | None = None) -> zenoh.Session:
    """Open the session; a taken listen endpoint ends the process with one line
    (:class:`ListenError`), every other Zenoh error is raised as is.

    A peer holds its session token (``robovie/@session/<zid>``) for as long as it is open
    and, with a derived config (not ``config_file``: that one's own ``scouting/delay``
    applies), returns once it holds the declarations of every peer listening on one of its
    connect endpoints now, at most ``[zenoh] open_wait_max_s`` after the open: a query or a
    publication right after the open reaches them (:func:`wait_for_listening_peers`)."""
    zcfg = cfg["zenoh"]
    zc = zenoh_config(zcfg, slot_name)
    t0 = time.monotonic()
    try:
        session = zenoh.open(zc)
    except zenoh.ZError as e:
        if "in use" not in str(e).lower():
            raise
        try:
            endpoints = json.loads(zc.get_json("listen/endpoints"))
        except Exception:
            endpoints = []
        err = ListenError(who or f"robovie-{slot_name or 'tool'}", endpoints, str(e))
        import sys
        print(err.line, file=sys.stderr, flush=True)
        raise err from None
    if _config_value(zc, "mode", "peer") == "peer":
        hold_session_token(session)
        if not _config_path(zcfg):
            wait_for_listening_peers(session, _config_value(zc, "connect/endpoints", []),
                                     float(zcfg["open_wait_max_s"]), float(zcfg["open_poll_s"]), t0)
    return session


def _config_path(zcfg: dict) -> str:
    return zcfg.get("config_file") or os.environ.get("ZENOH_CONFIG", "")


def _config_value(zc: zenoh.Config, key: str, default):
    try:
        v = json.loads(zc.get_json(key))
    except Exception:      # a key a config file leaves out
        return default
    return default if v is None else v


# -- the open's wait -------------------------------------------------------------------------

_TOKENS: dict[int, object] = {}   # id(session) -> its session token (dropping a token undeclares it)


def hold_session_token(session: zenoh.Session) -> None:
    """Declare ``robovie/@session/<zid>`` for the session's lifetime: a peer opening beside
    it counts it as connected once a liveliness query of its own is answered with it (the
    answer comes after the declarations the session sent the new peer when they connected)."""
    _TOKENS[id(session)] = session.liveliness().declare_token(bus.session_key(str(session.zid())))


_TCP_PROTOCOLS = ("tcp", "tls", "ws")      # a TCP listener under the endpoint
_UNIX_PROTOCOLS = ("unixsock-stream",)


def _probe_targets(endpoint: str) -> list[tuple[int, object]] | None:
    """The socket addresses a connect probe tries for ``endpoint`` (``proto/address[?…][#…]``),
    or None when no cheap probe can tell whether something listens there (udp, quic, serial…)."""
    proto, _, rest = endpoint.partition("/")
    addr = rest.split("#", 1)[0].split("?", 1)[0]
    proto = proto.lower()
    if proto in _UNIX_PROTOCOLS:
        return [(socket.AF_UNIX, addr)]
    if proto not in _TCP_PROTOCOLS:
        return None
    host, _, port = addr.rpartition(":")
    try:
        infos = socket.getaddrinfo(host.strip("[]"), int(port), type=socket.SOCK_STREAM)
    except (OSError, ValueError):
        return []              # not an address, or not resolvable: nothing listens there for us
    return [(fam, sa) for fam, _t, _p, _c, sa in infos]


def listening_endpoints(endpoints: list[str], timeout_s: float) -> tuple[set, int]:
    """(The distinct listeners behind ``endpoints`` that accept a connection now, the number
    of endpoints no probe can tell about.)

    A non-blocking connect to every address at once, waited for at most ``timeout_s`` (on
    loopback it is answered at once: accepted or refused); the connection is closed unused.
    A listener reached by two endpoints (``localhost`` and ``127.0.0.1``, the same port) is one."""
    import select
    found: dict[int, dict[int, tuple]] = {}     # endpoint -> {its target's index: listener}
    pending: dict[socket.socket, tuple[int, int, tuple]] = {}
    unknown = 0
    for i, ep in enumerate(endpoints):
        targets = _probe_targets(ep)
        if targets is None:
            unknown += 1
            continue
        for j, (fam, sa) in enumerate(targets):
            key = (fam, sa) if fam == socket.AF_UNIX else (fam, sa[0], sa[1])
            try:
                sk = socket.socket(fam, socket.SOCK_STREAM)
            except OSError:
                continue
            sk.setblocking(False)
            err = sk.connect_ex(sa)
            if err == 0 or (fam == socket.AF_UNIX and err == errno.EAGAIN):   # a full backlog listens
                found.setdefault(i, {})[j] = key
                sk.close()
            elif err in (errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY):
                pending[sk] = (i, j, key)
            else:
                sk.close()
    deadline = time.monotonic() + timeout_s
    try:
        while pending:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            _r, writable, _x = select.select([], list(pending), [], left)
            for sk in writable:
                i, j, key = pending.pop(sk)
                if sk.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) == 0:
                    found.setdefault(i, {})[j] = key
                sk.close()
    finally:
        for sk in pending:
            sk.close()
    # an endpoint's listener: the first of its addresses (resolver order) that accepted
    return {by_target[min(by_target)] for by_target in found.values()}, unknown


@dataclass
class OpenWait:
    """What :func:`wait_for_listening_peers` found: ``listening`` endpoints (distinct
    listeners, plus those no probe can tell about), the peers (and routers) whose
    declarations the session held when it returned, and whether it stopped at the cap."""
    listening: int
    answered: set[str] = field(default_factory=set)
    capped: bool = False
    waited_s: float = 0.0


def wait_for_listening_peers(session: zenoh.Session, endpoints: list[str], max_s: float,
                             poll_s: float, start: float | None = None) -> OpenWait:
    """Wait until ``session`` holds the declarations of as many peers as ``endpoints`` have
    listeners now (:func:`listening_endpoints`; an endpoint no probe can tell about counts
    as one), at most until ``start`` + ``max_s``.

    A peer counts once it is connected (``info.peers_zid``) and a liveliness query of
    ``robovie/@session/*`` is answered with its token: the answer is sent after the
    declarations it sent this session on connecting, so a query or a publication made
    after the return reaches its queryables and subscribers; a connected transport alone
    does not mean that (an immediate query missed the peer in 7 of 200 opens). A router
    counts once a query round has completed after it was connected. Not waited for: a
    listener that is no robovie session (it never answers; the cap ends the wait, as
    Zenoh's own delay did), nor anything that starts listening after the probe (the
    connectors keep retrying it in the background, as before)."""
    start = time.monotonic() if start is None else start
    deadline = start + max_s
    if max_s <= 0 or not endpoints:
        return OpenWait(0)
    listeners, unknown = listening_endpoints(endpoints, max(0.0, deadline - time.monotonic()))
    res = OpenWait(len(listeners) + unknown)
    while res.listening:
        routers = {str(z) for z in session.info.routers_zid()}
        left = deadline - time.monotonic()
        if left <= 0:
            res.capped = True
            break
        tokens = set()
        for rep in session.liveliness().get(f"{bus.SESSION_PREFIX}/*", timeout=left):
            if rep.ok is not None:
                tokens.add(str(rep.ok.key_expr).rsplit("/", 1)[-1])
        res.answered = (tokens & {str(z) for z in session.info.peers_zid()}) | routers
        if len(res.answered) >= res.listening:
            break
        time.sleep(max(0.0, min(poll_s, deadline - time.monotonic())))
    res.waited_s = time.monotonic() - start
    if res.capped:
        log.debug("open: %d of %d listening endpoints answered in %.2f s", len(res.answered),
                  res.listening, res.waited_s)
    return res


def tool_session(args: argparse.Namespace | None = None, identity: str | None = None) -> zenoh.Session:
    """A session for CLI tools (echo, hz, status, launcher): a peer that listens nowhere
    (in secure mode a client of the router, authenticated as ``identity`` or tools)."""
    cfg = common_defaults()
    if args is not None:
        cfg = apply_zenoh_arguments(cfg, args)
    if identity:
        cfg = {**cfg, "zenoh": {**cfg["zenoh"], "user": identity}}
    return open_session(cfg, None)


def timestamp_s(sample) -> float | None:
    """Zenoh timestamp of a sample in seconds since the epoch, or None."""
    ts = sample.timestamp
    if ts is None:
        return None
    return ts.get_time().timestamp()

