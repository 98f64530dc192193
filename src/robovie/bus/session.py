"""Zenoh session configuration: peer on loopback (a port slot per process), client of a
router, or secure client with its own credentials (see :mod:`robovie.bus.security`), and
the command-line flags every bus process shares."""
from __future__ import annotations

import argparse
import json
import os

import zenoh

from robovie.bus import security
from robovie.config import common_defaults


def zenoh_config(zcfg: dict, slot_name: str | None) -> zenoh.Config:
    """Build the session config from the ``[zenoh]`` section (see config/common.toml)."""
    path = zcfg.get("config_file") or os.environ.get("ZENOH_CONFIG", "")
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
    (:class:`ListenError`), every other Zenoh error is raised as is."""
    zc = zenoh_config(cfg["zenoh"], slot_name)
    try:
        return zenoh.open(zc)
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

