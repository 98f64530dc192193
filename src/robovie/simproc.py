"""`robovie sim`: the simulated board as a process of its own, plus `robovie vgyro-sim`.

The board (robovie.sim) answers the real USB protocol on a Unix socket, which the bridge
reaches through a pyusb backend, so the bridge's code path is the one used on the robot.
This shell adds the bus: ground truth on ``robovie/sim/truth`` and the commands
``robovie/@cmd/sim/{unplug,replug,scenario}`` (tests pull the cable with them).
"""
from __future__ import annotations

import collections
import math
from importlib import resources

import numpy as np

from . import bus
from .config import ConfigError, require
from .frames import quat_from_roll_pitch, quat_multiply, quat_normalize
from .runtime import Service

DEFAULTS = resources.files("robovie").joinpath("config/sim.toml")


def parse_scenario(spec: str) -> dict:
    """``flat`` | ``KIND`` | ``KIND:key=value,key=value`` → a robovie.sim scenario dict."""
    if spec == "flat":
        return {"kind": "fixed", "pitch_deg": 0.0, "roll_deg": 0.0}
    kind, _, rest = spec.partition(":")
    out: dict = {"kind": kind}
    for item in filter(None, rest.split(",")):
        k, eq, v = item.partition("=")
        if not eq:
            raise ValueError(f"scenario parameter {item!r} must be key=value")
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise ValueError(f"scenario parameter {k}: {v!r} is not a number") from None
    return out


def truth_message(t_s: float, truth: dict) -> dict:
    """The board's truth dict → a robovie/sim/truth message (degrees, bus field names)."""
    q = quat_normalize(truth["torso_quat"])
    return dict(t=t_s, torso_quat_wxyz=[float(x) for x in q],
                torso_roll_deg=math.degrees(truth["torso_roll_rad"]),
                torso_pitch_deg=math.degrees(truth["torso_pitch_rad"]),
                plane_pitch_deg=math.degrees(truth["plane_pitch_rad"]),
                plane_roll_deg=math.degrees(truth["plane_roll_rad"]),
                joints_deg={k: float(v) for k, v in truth["commanded_joints_deg"].items()},
                pose_index=int(truth.get("pose_index") or 0),
                **({"fallen": bool(truth["fallen"])} if "fallen" in truth else {}))


def _validate(cfg: dict) -> None:
    s = cfg["sim"]
    require(cfg, "sim.body", s["body"] in ("kinematic", "physics"), "must be kinematic or physics")
    require(cfg, "sim.truth_hz", 0 < s["truth_hz"] <= 1000, "must be in (0, 1000]")
    try:
        parse_scenario(s["scenario"])
    except ValueError as e:
        raise ConfigError("sim.scenario", str(e)) from None


def add_arguments(p) -> None:
    p.add_argument("--socket", help="Unix socket path (default: config sim.socket)")
    p.add_argument("--body", choices=("kinematic", "physics"))
    p.add_argument("--scenario", help="flat | KIND[:key=value,...] (kinds: fixed, ramp, hand_tilt, flat_then_incline)")
    p.add_argument("--seed", type=int)
    p.add_argument("--walk", help="walk name or file (default: the board's)")
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[])
    from .runtime import add_zenoh_arguments
    add_zenoh_arguments(p)


def _argv_from(args) -> list[str]:
    argv = []
    for flag, key in (("socket", "socket"), ("body", "body"), ("scenario", "scenario"),
                      ("seed", "seed"), ("walk", "walk")):
        v = getattr(args, flag, None)
        if v is not None:
            argv += ["--set", f"sim.{key}={v!r}" if isinstance(v, str) else f"sim.{key}={v}"]
    for s in args.set or []:
        argv += ["--set", s]
    if args.config:
        argv += ["--config", args.config]
    for k in ("connect", "listen"):
        for e in getattr(args, k, None) or []:
            argv += [f"--{k}", e]
    if getattr(args, "mode", None):
        argv += ["--mode", args.mode]
    return argv


def build_board(s: dict):
    scenario = parse_scenario(s["scenario"])
    walk = s["walk"] or None
    if s["body"] == "physics":
        from .physics.body import build_physics_board
        return build_physics_board(scenario=scenario, seed=s["seed"], board=s["board"], walk=walk)
    from .sim.factory import build_sim_board
    return build_sim_board(board=s["board"], walk=walk, scenario=scenario, seed=s["seed"])


def run(args) -> int:
    from .sim.server import SimServer

    svc = Service("sim", DEFAULTS, __doc__, validate=_validate)
    cfg = svc.configure(_argv_from(args))
    s = cfg["sim"]
    server = SimServer(build_board(s), s["socket"]).start()
    truth_pub = svc.publisher(bus.SIM_TRUTH)
    svc.log.info("simulated Robovie-X (%s body, scenario %s) on %s", s["body"], s["scenario"], s["socket"])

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
        server.set_scenario(parse_scenario(spec))
        return {"scenario": spec}

    svc.command("unplug", unplug)
    svc.command("replug", replug)
    svc.command("scenario", scenario)
    svc.every(1.0 / s["truth_hz"], publish_truth)
    svc.status_extra = lambda: {"plugged": server.plugged, **server.counters,
                                "board": dict(server.board.counters)}
    svc.on_stop(server.stop)
    return svc.run()


# ----------------------------------------------------------------------------- vgyro-sim

class VisualGyroSim:
    """A camera-like absolute orientation from the simulator's truth (pure): sampled at
    ``rate_hz``, delivered ``latency_s`` later with ``noise_deg`` of error, stamped with
    its capture time."""

    def __init__(self, rate_hz: float, latency_s: float, noise_deg: float, seed: int):
        self.period_s, self.latency_s = 1.0 / rate_hz, latency_s
        self.noise_rad = math.radians(noise_deg)
        self.rng = np.random.default_rng(seed)
        self._next_capture = None
        self._pending: collections.deque = collections.deque()

    def on_truth(self, t_s: float, quat_wxyz) -> None:
        if self._next_capture is None:
            self._next_capture = t_s
        if t_s >= self._next_capture:
            self._next_capture += self.period_s * max(1, math.floor((t_s - self._next_capture) / self.period_s) + 1)
            e = self.rng.normal(0.0, self.noise_rad, 2)
            noisy = quat_multiply(quat_from_roll_pitch(e[0], e[1]), quat_normalize(quat_wxyz))
            self._pending.append((t_s, noisy / np.linalg.norm(noisy)))

    def due(self, now_s: float) -> list[tuple[float, list[float]]]:
        out = []
        while self._pending and self._pending[0][0] + self.latency_s <= now_s:
            t, q = self._pending.popleft()
            out.append((t, [float(x) for x in q]))
        return out


def add_vgyro_arguments(p) -> None:
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[])
    from .runtime import add_zenoh_arguments
    add_zenoh_arguments(p)


def run_vgyro(args) -> int:
    svc = Service("vgyro-sim", DEFAULTS, "simulated visual gyroscope (robovie/sim/truth → robovie/vgyro)")
    argv = [x for s in args.set for x in ("--set", s)] + (["--config", args.config] if args.config else [])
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
