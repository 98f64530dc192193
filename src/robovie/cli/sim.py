"""`robovie sim`: the simulated board as a process of its own, plus `robovie vgyro-sim`.

The board (robovie.sim) answers the real USB protocol on a Unix socket, which the bridge
reaches through a pyusb backend, so the bridge's code path is the one used on the robot.
This shell adds the bus: ground truth on ``robovie/sim/truth`` and the commands
``robovie/@cmd/sim/{unplug,replug,scenario,var,hold}`` (tests pull the cable with them;
``scenario`` takes ``{"scenario": SPEC, "ramp_s": S}``, S > 0 tilting the plane there smoothly; ``hold``
turns the held robot to an orientation, :class:`robovie.sim.held.HeldBody`, for the calibration wizard; ``var``
reads one board variable, ``{"index": N}`` → ``{"index": N, "value": V}``).
"""
from __future__ import annotations

import math

import numpy as np

from robovie import bus
from robovie.bus.service import Service
from robovie.frames import quat_from_roll_pitch, quat_normalize
from robovie.sim.factory import SIM_DEFAULTS as DEFAULTS, board_spec_from_config, build_board, validate_sim_config
from robovie.sim.held import HeldBody
from robovie.sim.scenarios import BlendedScenario, parse_scenario
from robovie.sim.truth import truth_message
from robovie.sim.vgyro import VisualGyroSim


def add_arguments(p) -> None:
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    p.add_argument("--socket", help="Unix socket path (default: config sim.socket)")
    p.add_argument("--body", choices=("kinematic", "physics"))
    p.add_argument("--scenario", help="flat | KIND[:key=value,...]; --list-scenarios shows the kinds")
    p.add_argument("--list-scenarios", action="store_true", help="list the scenario kinds and their parameters, then exit")
    p.add_argument("--seed", type=int)
    p.add_argument("--walk", help="walk name or file (default: the board's)")
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[])
    from robovie.bus.session import add_zenoh_arguments
    add_zenoh_arguments(p)


def _argv_from(args) -> list[str]:
    argv = []
    for flag, key in (("socket", "socket"), ("body", "body"), ("scenario", "scenario"),
                      ("seed", "seed"), ("walk", "walk")):
        v = getattr(args, flag, None)
        if v is not None:
            argv += ["--set", f"sim.{key}={v!r}" if isinstance(v, str) else f"sim.{key}={v}"]
    from robovie.bus.service import service_argv
    argv += service_argv(args)
    return argv


def run(args) -> int:
    if getattr(args, "list_scenarios", False):
        from robovie.sim.scenarios import describe_scenarios
        print(describe_scenarios())
        return 0
    from robovie.sim.server import SimServer

    svc = Service("sim", DEFAULTS, __doc__, validate=validate_sim_config)
    cfg = svc.configure(_argv_from(args))
    s = cfg["sim"]
    board = build_board(board_spec_from_config(s))
    board.body = HeldBody(board.body)   # `hold` command (calibration wizard, tests)
    server = SimServer(board, s["socket"], fault=s["usb_fault"]).start()
    truth_pub = svc.publisher(bus.SIM_TRUTH)
    svc.log.info("simulated Robovie-X (%s body, scenario %s) on %s%s", s["body"], s["scenario"], s["socket"],
                 "" if s["usb_fault"] == "none" else f" with the USB fault {s['usb_fault']!r}")
    if getattr(board, "physics", None) is not None:      # which robot (issue 19): every drawn value, for a dataset
        import json
        svc.log.info("robot: %s", json.dumps(board.physics.robot_params, sort_keys=True))

    def publish_truth(now: float) -> None:
        truth_pub.put(truth_message(now, server.truth()))

    def unplug(_req):
        server.set_plugged(False)
        svc.set_state("unplugged", "the simulated USB cable is out")
        return {"plugged": False}

    def replug(_req):
        server.set_plugged(True)
        svc.set_state("running")
        return {"plugged": True}

    def scenario(req):
        spec = req.get("scenario")
        if not isinstance(spec, str):
            raise ValueError("payload must be {\"scenario\": \"KIND[:key=value,...]\"}")
        ramp_s = req.get("ramp_s", 0.0)
        if isinstance(ramp_s, bool) or not isinstance(ramp_s, (int, float)) or not 0.0 <= ramp_s <= 60.0:
            raise ValueError("ramp_s must be a number of seconds in [0, 60]")
        if ramp_s > 0:
            from robovie.sim.scenarios import make_scenario
            new = make_scenario(parse_scenario(spec))      # validate before touching the board
            with server._lock:
                body = server.board.body
                body.scenario = BlendedScenario(body.scenario, new, body.t_s or 0.0, float(ramp_s))
        else:
            server.set_scenario(parse_scenario(spec))
        return {"scenario": spec, "ramp_s": ramp_s}

    def var(req):
        index = req.get("index")
        if isinstance(index, bool) or not isinstance(index, int):
            raise ValueError("payload must be {\"index\": N} (1..256)")
        with server._lock:
            return {"index": index, "value": server.board.var(index)}

    def hold(req):
        """{"roll_deg", "pitch_deg", "duration_s"} or {"quat_wxyz": [...], "duration_s"};
        {"release": true} hands the torso back to the walking body."""
        if req.get("release"):
            with server._lock:
                server.board.body.release()
            return {"held": False}
        if "quat_wxyz" in req:
            q = np.asarray(req["quat_wxyz"], float)
            if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-6:
                raise ValueError("quat_wxyz must be 4 finite numbers")
        else:
            q = quat_from_roll_pitch(math.radians(float(req.get("roll_deg", 0.0))),
                                     math.radians(float(req.get("pitch_deg", 0.0))))
        d = float(req.get("duration_s", 2.0))
        if not (math.isfinite(d) and 0.0 <= d <= 60.0):
            raise ValueError("duration_s must be in [0, 60]")
        with server._lock:
            server.board.body.hold(q, d)
        return {"held": True, "quat_wxyz": [float(x) for x in quat_normalize(q)], "duration_s": d}

    svc.command("hold", hold)
    svc.command("var", var)
    svc.command("unplug", unplug)
    svc.command("replug", replug)
    svc.command("scenario", scenario)
    svc.every(1.0 / s["truth_hz"], publish_truth)
    svc.status_extra = lambda: {"plugged": server.plugged, **server.counters,
                                "board": dict(server.board.counters)}
    svc.on_stop(server.stop)
    return svc.run()


def add_vgyro_arguments(p) -> None:
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[])
    from robovie.bus.session import add_zenoh_arguments
    add_zenoh_arguments(p)


def run_vgyro(args) -> int:
    svc = Service("vgyro-sim", DEFAULTS, "simulated visual gyroscope (robovie/sim/truth → robovie/vgyro)")
    argv = [x for s in args.set for x in ("--set", s)] + (["--config", args.config] if args.config else [])
    if args.log_level:
        argv += ["--log-level", args.log_level]
    cfg = svc.configure(argv)
    v = cfg["vgyro"]
    cam = VisualGyroSim(v["rate_hz"], v["latency_s"], v["noise_deg"], v["seed"])
    pub = svc.publisher(bus.VGYRO)
    std = math.radians(v["noise_deg"])

    def on_truth(msg, meta):
        cam.on_truth(msg["t"], msg["torso_quat_wxyz"])

    def flush(now: float) -> None:
        for t_capture, q in cam.due(now):
            pub.put(dict(t=t_capture, quat_wxyz=q, std_rad=std, source="vgyro-sim"))

    svc.subscribe(bus.SIM_TRUTH, on_truth)
    svc.every(0.005, flush)
    return svc.run()

