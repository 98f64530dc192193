"""The one `robovie` command. Subcommands import their module only when used, so
`robovie --help` and the bus tools start fast."""
from __future__ import annotations

import argparse
import importlib
import sys

# name: (module, add-arguments function, run function, help)
COMMANDS = {
    "up": ("robovie.cli.up", "add_arguments", "run",
           "start the whole pipeline (simulated robot by default)"),
    "echo": ("robovie.cli.bus_tools", "add_echo_arguments", "run_echo", "print decoded samples of a key"),
    "hz": ("robovie.cli.bus_tools", "add_hz_arguments", "run_hz", "rate, jitter and gaps of a key"),
    "status": ("robovie.cli.bus_tools", "add_status_arguments", "run_status", "every live service's status"),
    # issue 20: the live view
    "foxglove": ("robovie.cli.bus_tools", "add_foxglove_arguments", "run_foxglove",
                 "serve the live bus to Foxglove / Lichtblick (WebSocket, default ws://127.0.0.1:8765)"),
    "sim": ("robovie.cli.sim", "add_arguments", "run",
            "run the simulated Robovie-X board (what `up` starts by default)"),
    "sim-run": ("robovie.cli.sim_run", "add_arguments", "run",
                "the in-process closed loop (simulated board + the four stages) as fast as possible: one summary"),
    "tune": ("robovie.cli.tune", "add_arguments", "run",
             "search the gains in the physics simulation (Optuna), resumable, writing a TOML of gains"),
    "vgyro-sim": ("robovie.cli.sim", "add_vgyro_arguments", "run_vgyro",
                  "a simulated visual gyroscope publishing robovie/vgyro from the sim truth"),
    "orient": ("robovie.cli.orient", "add_orient_arguments", "run_orient",
               "offline orientation from a CSV of IMU samples"),
    "calibrate": ("robovie.cli.calibrate", "add_arguments", "run",
                  "calibration wizard: `calibrate accel`, `calibrate gyro` or `calibrate servo`"),
    "slope": ("robovie.cli.control", "add_slope_arguments", "run_slope", "slope estimator commands (reset)"),
    "corrector": ("robovie.cli.control", "add_corrector_arguments", "run_corrector",
                  "switch corrections on/off, change gains at run time"),
    # issue 21 (first contact with a real Robovie-X)
    "usb": ("robovie.cli.usb", "add_usb_arguments", "run_usb",
            "`usb list`: every USB device, the candidates for the board marked"),
    "udev-rule": ("robovie.cli.usb", "add_udev_arguments", "run_udev",
                  "print the udev rule that lets the plugdev group open the board"),
    "doctor": ("robovie.cli.doctor", "add_arguments", "run",
               "check every link to the board step by step (libusb, device, permission, reads, IMU, walk)"),
    "bridge": ("robovie.cli.control", "add_bridge_arguments", "run_bridge",
               "arm or disarm the usb-bridge's offset writes (shadow mode)"),
    "record": ("robovie.cli.rec", "add_record_arguments", "run_record", "record the bus to MCAP"),
    "rec": ("robovie.cli.rec", "add_rec_arguments", "run_rec", "inspect (info) or export a recording"),
    "play": ("robovie.cli.rec", "add_play_arguments", "run_play", "replay a recording on the bus"),
    "plot": ("robovie.cli.rec", "add_plot_arguments", "run_plot", "thesis-style PNG plots of a recording"),
    "replay-pipeline": ("robovie.cli.rec", "add_replay_pipeline_arguments", "run_replay_pipeline",
                        "re-run fusion → slope → corrector in-process on a recording"),
    # issue 9 (secure bus, docs/security.md)
    "secrets": ("robovie.cli.secrets", "add_secrets_arguments", "run_secrets",
                "generate the per-service Zenoh credentials: `secrets init [--dir DIR]`"),
    "router": ("robovie.cli.secrets", "add_router_arguments", "run_router",
               "a local Zenoh router enforcing authentication and the access control (secure mode)"),
}


def build_parser(argv: list[str]) -> tuple[argparse.ArgumentParser, str | None]:
    p = argparse.ArgumentParser(prog="robovie", description="robovie-stab: walk stabilisation for the Robovie-X")
    from robovie import __version__
    p.add_argument("--version", action="version", version=f"robovie-stab {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (mod, add, _run, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        if name == wanted:  # only the chosen subcommand's module is imported
            getattr(importlib.import_module(mod), add)(sp)
            if name in ("echo", "hz", "status"):
                from robovie.bus.session import add_zenoh_arguments
                add_zenoh_arguments(sp)
    return p, wanted


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p, wanted = build_parser(argv)
    args = p.parse_args(argv)
    if not args.command:
        p.print_help()
        return 2
    mod, _add, run, _help = COMMANDS[args.command]
    try:
        return int(getattr(importlib.import_module(mod), run)(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
