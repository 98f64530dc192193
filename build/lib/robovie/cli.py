"""The one `robovie` command. Subcommands import their module only when used, so
`robovie --help` and the bus tools start fast."""
from __future__ import annotations

import argparse
import importlib
import sys

# name: (module, add-arguments function, run function, help)
COMMANDS = {
    "up": ("robovie.launcher", "add_arguments", "run",
           "start the whole pipeline (simulated robot by default)"),
    "echo": ("robovie.bustools", "add_echo_arguments", "run_echo", "print decoded samples of a key"),
    "hz": ("robovie.bustools", "add_hz_arguments", "run_hz", "rate, jitter and gaps of a key"),
    "status": ("robovie.bustools", "add_status_arguments", "run_status", "every live service's status"),
    "sim": ("robovie.simproc", "add_arguments", "run",
            "run the simulated Robovie-X board (what `up` starts by default)"),
    "vgyro-sim": ("robovie.simproc", "add_vgyro_arguments", "run_vgyro",
                  "a simulated visual gyroscope publishing robovie/vgyro from the sim truth"),
    "orient": ("robovie.fusion.offline", "add_orient_arguments", "run_orient",
               "offline orientation from a CSV of IMU samples"),
    "calibrate": ("robovie.calibrate_cli", "add_arguments", "run",
                  "calibration wizard: `calibrate accel` or `calibrate gyro`"),
    "slope": ("robovie.commands", "add_slope_arguments", "run_slope", "slope estimator commands (reset)"),
    "corrector": ("robovie.commands", "add_corrector_arguments", "run_corrector",
                  "switch corrections on/off, change gains at run time"),
    "record": ("robovie.recorder.cli", "add_record_arguments", "run_record", "record the bus to MCAP"),
    "rec": ("robovie.recorder.cli", "add_rec_arguments", "run_rec", "inspect (info) or export a recording"),
    "play": ("robovie.recorder.cli", "add_play_arguments", "run_play", "replay a recording on the bus"),
    "plot": ("robovie.recorder.cli", "add_plot_arguments", "run_plot", "thesis-style PNG plots of a recording"),
    "replay-pipeline": ("robovie.recorder.cli", "add_replay_pipeline_arguments", "run_replay_pipeline",
                        "re-run fusion → slope → corrector in-process on a recording"),
    # issue 9 (secure bus, docs/security.md)
    "secrets": ("robovie.security", "add_secrets_arguments", "run_secrets",
                "generate the per-service Zenoh credentials: `secrets init [--dir DIR]`"),
    "router": ("robovie.security", "add_router_arguments", "run_router",
               "a local Zenoh router enforcing authentication and the access control (secure mode)"),
}


def build_parser(argv: list[str]) -> tuple[argparse.ArgumentParser, str | None]:
    p = argparse.ArgumentParser(prog="robovie", description="robovie-stab: walk stabilisation for the Robovie-X")
    from . import __version__
    p.add_argument("--version", action="version", version=f"robovie-stab {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    wanted = next((a for a in argv if not a.startswith("-")), None)
    for name, (mod, add, _run, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        if name == wanted:  # only the chosen subcommand's module is imported
            getattr(importlib.import_module(mod), add)(sp)
            if name in ("echo", "hz", "status"):
                from .runtime import add_zenoh_arguments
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
