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
    stop = {"flag": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(flag=True))
    signal.signal(signal.SIGTERM, lambda *_: stop.update(flag=True))
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as e:  # mostly: the port is taken (another router, another `robovie up`)
        print(f"robovie router: cannot listen on {', '.join(listen)}: {e}\n"
              "Is another router or `robovie up --secure` running? ROBOVIE_ZENOH_PORT_BASE moves the ports.",
              file=sys.stderr)
        return 3
    with session as s:
        print(f"robovie router {s.zid()} listening on {', '.join(listen)}; usrpwd {dic}; "
              f"access control {'OFF' if acl is None else 'on'}", file=sys.stderr, flush=True)
        while not stop["flag"]:
            time.sleep(0.1)
    return 0

