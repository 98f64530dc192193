"""`robovie slope reset`, `robovie corrector on|off|set KEY=VALUE ...`, `robovie bridge
arm|disarm`: commands sent to a running service through its
robovie/@cmd/<service>/<command> queryable."""
from __future__ import annotations

import json
import tomllib


def _send(args, service: str, command: str, payload: dict | None = None) -> int:
    from robovie import bus
    from robovie.bus.tools import query_json
    from robovie.bus.session import tool_session
    with tool_session(args) as s:
        replies = query_json(s, bus.cmd_key(service, command), payload or {}, timeout_s=args.timeout)
    if not replies:
        print(f"no reply from {service} (is it running?)")
        return 1
    rep = replies[0]
    rep.pop("_key", None)
    print(json.dumps(rep, indent=2))
    return 0 if rep.get("ok") else 2


def _common(p) -> None:
    from robovie.bus.session import add_zenoh_arguments
    p.add_argument("--timeout", type=float, default=2.0)
    add_zenoh_arguments(p)


def add_slope_arguments(p) -> None:
    p.add_argument("action", choices=("reset",), help="reset: re-run the rest initialisation (200 samples)")
    _common(p)


def run_slope(args) -> int:
    return _send(args, "slope-estimator", args.action)


def add_corrector_arguments(p) -> None:
    p.add_argument("action", choices=("on", "off", "set"))
    p.add_argument("params", nargs="*", metavar="KEY=VALUE", help="for set: e.g. c=0.1 c_b=0.6")
    _common(p)


def parse_params(items: list[str]) -> dict:
    out = {}
    for it in items:
        k, eq, v = it.partition("=")
        if not eq:
            raise SystemExit(f"{it!r}: expected KEY=VALUE")
        try:
            out[k] = tomllib.loads(f"x = {v}")["x"]
        except tomllib.TOMLDecodeError:
            out[k] = v
    return out


def run_corrector(args) -> int:
    if args.action == "set":
        if not args.params:
            raise SystemExit("corrector set needs KEY=VALUE ...")
        return _send(args, "corrector", "set", parse_params(args.params))
    return _send(args, "corrector", args.action)


def add_bridge_arguments(p) -> None:
    p.add_argument("action", choices=("arm", "disarm"),
                   help="arm: write the corrector's offsets (ramping in, bridge.arm_ramp_s); "
                        "disarm: back to shadow mode (zero written)")
    _common(p)


def run_bridge(args) -> int:
    return _send(args, "usb-bridge", args.action)
