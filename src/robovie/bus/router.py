"""``robovie router``: a local Zenoh router enforcing usrpwd authentication and the
access control (secure mode, docs/security.md)."""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import zenoh

from robovie.bus import security
from robovie.config import common_defaults


def router_config(listen: list[str], dictionary_file: str | None, acl_json5: str | None) -> zenoh.Config:
    """A session in router mode (``robovie router``): usrpwd against ``dictionary_file``
    and Zenoh's access control from ``acl_json5`` (issue 9; see robovie.bus.security)."""
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", "[]")
    if dictionary_file:
        c.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary_file)))
    if acl_json5:
        c.insert_json5("access_control", acl_json5)
    return c


def run_router_session(args) -> int:
    """``robovie router``: hold a router-mode session open until SIGINT/SIGTERM."""
    if getattr(args, "config", None):
        return _run_router_from_file(args)
    zcfg = common_defaults()["zenoh"]
    base = int(os.environ.get("ROBOVIE_ZENOH_PORT_BASE", zcfg["port_base"]))
    listen = args.listen or [f"tcp/{zcfg['host']}:{base + zcfg['router_slot']}"]
    sdir = args.secrets_dir or zcfg.get("secrets_dir") or security.default_secrets_dir()
    dic = security.dictionary_path(sdir)
    if not dic.exists():
        print(f"robovie router: no {dic}; run `robovie secrets init` first", file=sys.stderr)
        return 2
    acl = None if args.no_acl else (Path(args.acl).read_text() if args.acl else security.acl_text())
    cfg = router_config(listen, str(dic), acl)
    if args.print_config:
        print(cfg.to_json5() if hasattr(cfg, "to_json5") else str(cfg))
        return 0
    hint = ("\nIs another router or `robovie up --secure` running? "
            "ROBOVIE_ZENOH_PORT_BASE moves the ports.")
    return _hold_router(cfg, f"listening on {', '.join(listen)}; usrpwd {dic}; "
                        f"access control {'OFF' if acl is None else 'on'}",
                        f"listen on {', '.join(listen)}", hint)


def _hold_router(cfg: zenoh.Config, banner: str, what: str, hint: str = "") -> int:
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(flag=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    from robovie.bus.service import follow_launcher
    if not follow_launcher():           # `robovie up --secure`'s router dies with its launcher too
        return 0
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as e:  # mostly: the port is taken (another router, another `robovie up`)
        print(f"robovie router: cannot {what}: {e}{hint}", file=sys.stderr)
        return 3
    with session as s:
        print(f"robovie router {s.zid()} {banner}", file=sys.stderr, flush=True)
        while not stop["flag"]:
            time.sleep(0.1)
    return 0


def _run_router_from_file(args) -> int:
    """``robovie router --config FILE``: a complete Zenoh config, as ``zenohd --config`` takes
    it (compose runs deploy/zenoh/router.json5 this way when the router is the project's image).
    Refused with a reason (exit 2): no file, not a Zenoh config, not router mode, or a
    usrpwd dictionary it names that is not there."""
    path = Path(args.config)
    if not path.is_file():
        print(f"robovie router: no config file {path}", file=sys.stderr)
        return 2
    try:
        cfg = zenoh.Config.from_file(str(path))
    except (zenoh.ZError, ValueError) as e:
        print(f"robovie router: {path} is not a valid Zenoh config: {e}", file=sys.stderr)
        return 2

    def get(key):
        try:
            return json.loads(cfg.get_json(key))
        except Exception:  # an absent key
            return None
    if get("mode") != "router":
        print(f"robovie router: {path} sets mode {get('mode')!r}, not \"router\"", file=sys.stderr)
        return 2
    dic = get("transport/auth/usrpwd/dictionary_file")
    if dic and not Path(dic).is_file():
        print(f"robovie router: no {dic} (named by {path}); run `robovie secrets init` first", file=sys.stderr)
        return 2
    if args.print_config:
        print(cfg.to_json5() if hasattr(cfg, "to_json5") else str(cfg))
        return 0
    acl = get("access_control/enabled")
    listen = ", ".join(map(str, get("listen/endpoints") or []))
    return _hold_router(cfg, f"listening on {listen} ({path}); usrpwd {dic or 'OFF'}; "
                        f"access control {'on' if acl else 'OFF'}",
                        f"open a router from {path} (listening on {listen})")
