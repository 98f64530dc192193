"""`robovie sim`: the simulated board as a process of its own, plus `robovie vgyro-sim`.

The board (robovie.sim) answers the real USB protocol on a Unix socket, which the bridge
reaches through a pyusb backend, so the bridge's code path is the one used on the robot.
This shell adds the bus: ground truth on ``robovie/sim/truth`` and the commands
``robovie/@cmd/sim/{unplug,replug,scenario,var,hold}`` (tests pull the cable with them;
``scenario`` takes ``{"scenario": SPEC, "ramp_s": S}``, S > 0 tilting the plane there smoothly; ``hold``
turns the held robot to an orientation, :class:`HeldBody`, for the calibration wizard; ``var``
reads one board variable, ``{"index": N}`` → ``{"index": N, "value": V}``).
"""
from __future__ import annotations

import collections
import math
from importlib import resources

import numpy as np

from . import bus
from .config import ConfigError, require
from .frames import quat_conjugate, quat_from_roll_pitch, quat_multiply, quat_normalize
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
    try:
        imu_quirks(s)
    except ValueError as e:
        raise ConfigError("sim.imu_quirks_off", str(e)) from None
    require(cfg, "sim.imu_quirks_off", s["body"] == "kinematic" or not s["imu_quirks_off"],
            "only the kinematic body takes it")


def imu_quirks(s: dict):
    """``sim.imu_quirks_off`` (quirk names, or ["all"]) over the board config's quirks;
    None = the board config's own."""
    off = s["imu_quirks_off"]
    if not off:
        return None
    from dataclasses import fields

    from .sim.config import load_board_config
    from .sim.imu_model import ImuQuirks
    known = [f.name for f in fields(ImuQuirks)]
    bad = [n for n in off if n != "all" and n not in known]
    if bad:
        raise ValueError(f"unknown IMU quirk(s) {bad}; known: {known} or 'all'")
    base = load_board_config(s["board"])["imu"].get("quirks", {})
    return ImuQuirks.from_dict({**base, **{n: False for n in (known if "all" in off else off)}})


def add_arguments(p) -> None:
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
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
    if getattr(args, "log_level", None):
        argv += ["--log-level", args.log_level]
    return argv


class DelayedStart:
    """A walk that begins after ``start_s`` of the erect pose, with status 0 meanwhile (the
    walk program has not started): how a session on the real robot begins (§7.1.2: the
    PC initialises on the robot at rest). The first ``blend_s`` of the walk are blended
    from the erect pose, as a pose transition would, so the servos do not jump."""

    def __init__(self, walk, erect_deg: dict, start_s: float, blend_s: float):
        self.walk, self.erect_deg = walk, dict(erect_deg)
        self.start_s, self.blend_s = start_s, blend_s

    def joints_deg_at(self, t_s: float) -> dict:
        if t_s < self.start_s:
            return dict(self.erect_deg)
        w = self.walk.joints_deg_at(t_s - self.start_s)
        x = (t_s - self.start_s) / self.blend_s if self.blend_s > 0 else 1.0
        if x >= 1.0:
            return w
        k = x * x * (3.0 - 2.0 * x)  # smoothstep: no step in velocity at either end
        return {n: self.erect_deg.get(n, v) + k * (v - self.erect_deg.get(n, v)) for n, v in w.items()}

    def pose_at(self, t_s: float):
        return (-1, t_s) if t_s < self.start_s else self.walk.pose_at(t_s - self.start_s)

    def status_of(self, pose_index: int) -> int:
        return 0 if pose_index == -1 else self.walk.status_of(pose_index)


def build_board(s: dict):
    from .robot_model import load_robot_model
    from .sim.config import load_board_config
    from .walk import load_walk

    scenario = parse_scenario(s["scenario"])
    model = load_robot_model()
    walk = load_walk(s["walk"] or load_board_config(s["board"])["board"]["walk"], model=model)
    if s["walk_start_s"] > 0:
        walk = DelayedStart(walk, model.erect_pose_deg, s["walk_start_s"], s["walk_blend_s"])
    if s["body"] == "physics":
        from .physics.body import build_physics_board
        return build_physics_board(scenario=scenario, seed=s["seed"], board=s["board"], walk=walk)
    from .sim.factory import build_sim_board
    return build_sim_board(board=s["board"], walk=walk, scenario=scenario, seed=s["seed"], model=model,
                           quirks=imu_quirks(s))


class BlendedScenario:
    """(slope/corrector owner, closed-loop tests) the `scenario` command's ``ramp_s``: the
    plane goes from the old scenario's tilt to the new one's over ``ramp_s`` (smoothstep,
    from body time ``t0_s``), as a plane tilted by hand does. A step of the plane instead
    turns the kinematic torso within one body step: an angular-acceleration doublet far
    past the IMU's range (the ADC clips it), which a real plane never produces."""

    def __init__(self, old, new, t0_s: float, ramp_s: float):
        self.old, self.new, self.t0_s, self.ramp_s = old, new, t0_s, ramp_s

    def tilt_at(self, t_s: float) -> tuple[float, float]:
        x = min(1.0, max(0.0, (t_s - self.t0_s) / self.ramp_s))
        if x >= 1.0:
            return self.new.tilt_at(t_s)
        k = x * x * (3.0 - 2.0 * x)
        (p0, r0), (p1, r1) = self.old.tilt_at(t_s), self.new.tilt_at(t_s)
        return p0 + k * (p1 - p0), r0 + k * (r1 - r0)


class HeldBody:
    """The robot held in someone's hands (calibration, §6.1.3): wraps the board's body; once
    ``hold(t, quat, duration_s)`` is called, the torso turns from where it is to ``quat``
    (sensor → earth) along the shortest way over ``duration_s`` (smoothstep, so ω starts
    and ends at 0), then stays there, at a fixed position; the inner body keeps running
    underneath. ``release()`` hands back to it (an orientation jump: a tool, not a motion)."""

    def __init__(self, inner):
        self.inner = inner
        self._hold = None          # (t_start, q0, axis_body, angle_rad, duration_s)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def __setattr__(self, name, value):
        # (slope/corrector owner) attributes other than our own go to the inner body, so
        # the `scenario` command (server.set_scenario sets body.scenario) still tilts it
        if name in ("inner", "_hold"):
            object.__setattr__(self, name, value)
        else:
            setattr(self.inner, name, value)

    def _state(self, t_s: float):
        t0, q0, k, th, T = self._hold
        x = min(1.0, max(0.0, (t_s - t0) / T)) if T > 0 else 1.0
        s, ds, dds = x * x * (3 - 2 * x), (6 * x - 6 * x * x) / T if T > 0 else 0.0, \
            (6 - 12 * x) / T ** 2 if 0 < x < 1 and T > 0 else 0.0
        a = th * s
        q = quat_multiply(q0, np.concatenate([[math.cos(a / 2)], math.sin(a / 2) * k]))
        return quat_normalize(q), k * th * ds, k * th * dds

    def hold(self, quat_wxyz, duration_s: float) -> None:
        t = self.inner.t_s
        q0 = quat_normalize(self._state(t)[0] if self._hold else self.inner.truth()["torso_quat"])
        e = quat_multiply(quat_conjugate(q0), quat_normalize(quat_wxyz))   # body-frame turn
        e = e if e[0] >= 0 else -e
        sn = float(np.linalg.norm(e[1:]))
        k = e[1:] / sn if sn > 1e-12 else np.array([1.0, 0.0, 0.0])
        self._hold = (t, q0, k, 2.0 * math.atan2(sn, e[0]), float(duration_s))

    def release(self) -> None:
        self._hold = None

    def step(self, t_s, joints):
        self.inner.step(t_s, joints)

    def imu_inputs(self):
        if self._hold is None:
            return self.inner.imu_inputs()
        from .frames import GRAVITY_M_S2, quat_to_matrix
        q, _w, alpha = self._state(self.inner.t_s)
        return quat_to_matrix(q).T @ np.array([0.0, 0.0, GRAVITY_M_S2]), alpha

    def truth(self):
        tr = self.inner.truth()
        if self._hold is None:
            return tr
        from .frames import roll_pitch_from_quat
        q, w, _a = self._state(self.inner.t_s)
        roll, pitch = roll_pitch_from_quat(q)
        return {**tr, "torso_quat": q.tolist(), "torso_roll_rad": roll, "torso_pitch_rad": pitch,
                "angular_velocity_rad_s": w.tolist(), "held": True}


def run(args) -> int:
    from .sim.server import SimServer

    svc = Service("sim", DEFAULTS, __doc__, validate=_validate)
    cfg = svc.configure(_argv_from(args))
    s = cfg["sim"]
    board = build_board(s)
    board.body = HeldBody(board.body)   # `hold` command (calibration wizard, tests)
    server = SimServer(board, s["socket"]).start()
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
        ramp_s = req.get("ramp_s", 0.0)
        if isinstance(ramp_s, bool) or not isinstance(ramp_s, (int, float)) or not 0.0 <= ramp_s <= 60.0:
            raise ValueError("ramp_s must be a number of seconds in [0, 60]")
        if ramp_s > 0:
            from .sim.scenarios import make_scenario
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
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    p.add_argument("--config")
    p.add_argument("--set", action="append", default=[])
    from .runtime import add_zenoh_arguments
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
