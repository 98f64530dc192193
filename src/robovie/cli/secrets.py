"""``robovie secrets`` and ``robovie router`` (secure bus, docs/security.md)."""
from __future__ import annotations

import sys
from pathlib import Path

from robovie.bus.security import SecretsError, default_secrets_dir, init_secrets



def add_secrets_arguments(p) -> None:
    sub = p.add_subparsers(dest="secrets_command", metavar="ACTION", required=True)
    i = sub.add_parser("init", help="generate one random password per identity and the router's dictionary")
    i.add_argument("--dir", help=f"where (default: $ROBOVIE_SECRETS_DIR or {default_secrets_dir()})")
    i.add_argument("--force", action="store_true", help="regenerate every password (restart everything after)")
    s = sub.add_parser("path", help="print the secrets directory in use")
    s.add_argument("--dir")


def run_secrets(args) -> int:
    if args.secrets_command == "path":
        print(Path(args.dir).expanduser() if args.dir else default_secrets_dir())
        return 0
    try:
        r = init_secrets(args.dir, force=args.force)
    except (SecretsError, OSError) as e:
        print(f"robovie secrets: {e}", file=sys.stderr)
        return 2
    print(f"secrets in {r['dir']} (mode 0700): created {len(r['created'])}"
          f"{' (' + ', '.join(r['created']) + ')' if r['created'] else ''}, kept {len(r['kept'])}; "
          f"router dictionary {r['dictionary']}")
    return 0


def add_router_arguments(p) -> None:
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="default: tcp/127.0.0.1:<port_base + router slot> (loopback only)")
    p.add_argument("--secrets-dir", help="where the router's dictionary is (default: the secrets dir)")
    p.add_argument("--acl", help="a JSON5 access_control object (default: robovie/config/acl.json5)")
    p.add_argument("--no-acl", action="store_true", help="authenticate only (for debugging the rules)")
    p.add_argument("--print-config", action="store_true", help="print the router's Zenoh config and exit")
    p.add_argument("--config", metavar="FILE",
                   help="a complete Zenoh router config (JSON5) instead of the options above, e.g. "
                        "deploy/zenoh/router.json5 (the compose router's, as `zenohd --config` reads it)")


def run_router(args) -> int:
    from robovie.bus.router import run_router_session
    return run_router_session(args)
