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
    base = int(os.environ.get("ROBOVIE_ZENOH_PORT_BASE", zcfg["port_base"]))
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


def free_port_base(span: int = 16, tries: int = 200, low: int = 20000, high: int = 32768) -> int:
    """A ``ROBOVIE_ZENOH_PORT_BASE`` whose ports ``base`` … ``base + span - 1`` are free on
    loopback now: tests and benchmarks run a private bus there, never another run's.

    ``base`` itself is the secure router's (``router_slot`` 0). The range stays below Linux's
    ephemeral ports (32768–60999), so an outgoing connection cannot take one of the ports
    between this check and the bind."""
    import random
    import socket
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


def open_session(cfg: dict, slot_name: str | None = None) -> zenoh.Session:
    return zenoh.open(zenoh_config(cfg["zenoh"], slot_name))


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

