"""The one board builder: a simulated Robovie-X board from the shipped configs.

Every caller that needs a simulated robot goes through :func:`build_board`: ``robovie sim``
(and so ``robovie up``), the in-process pipeline (:mod:`robovie.stages.pipeline`: the
kinematic loop and the physics lockstep), the tests and the benches. A :class:`BoardSpec`
says which robot: the body (``kinematic``: stance foot flat on a plane; ``physics``:
MuJoCo), the scenario, the seed, the walk and its erect start, the IMU quirks switched
off. The clock is the caller's: the wall clock for a live board, a
:class:`robovie.sim.clock.ManualClock` for lockstep.

The defaults are the ``[sim]`` section of ``robovie/config/sim.toml`` (the ``robovie sim``
service's own config), so a board built in process is the board ``robovie up`` runs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from importlib import resources

import numpy as np

from robovie.config import ConfigError, layered, load_toml, require
from robovie.sim.board import OffsetMap, SimBoard
from robovie.sim.config import load_board_config
from robovie.sim.imu_model import ImuQuirks, Vsix001Model
from robovie.sim.motion import StandThenWalk
from robovie.sim.scenarios import make_scenario, parse_scenario

SIM_DEFAULTS = resources.files("robovie").joinpath("config/sim.toml")
BODIES = ("kinematic", "physics")


@dataclass(frozen=True)
class BoardSpec:
    """Which simulated robot (``[sim]`` keys of config/sim.toml, same names)."""

    body: str
    scenario: str                  # flat | KIND[:key=value,...] (robovie.sim.scenarios.parse_scenario)
    seed: int
    walk: str                      # walk name or file; "" = the board config's
    stand_s: float                 # erect and still before the walk (§7.1.2)
    blend_s: float                 # erect pose → the walk's first command
    board: str                     # robovie/data/boards/<board>.toml
    imu_quirks_off: tuple = ()     # IMU quirk names, or ("all",)
    robot: str = "spread"          # physics: nominal | spread (issue 8) | randomised (issue 19) robot of the seed
    slope_deg: float | None = None  # physics bench presets (incline_uphill, ...): their slope
    servo_units_per_deg: float = 0.0  # the servos' true scale for every joint; 0 = the robot model's
    hold_s: float = 0.0            # physics: the experimenter's hand behind the placed robot until this board time
                                   # (at most stand_s: the hand is gone before the blend and the walk)

    def with_(self, **kw) -> "BoardSpec":
        return replace(self, **kw)


def sim_config(overrides=()) -> dict:
    """config/sim.toml with ``section.key=value`` overrides, validated."""
    return layered(load_toml(SIM_DEFAULTS), None, list(overrides), validate_sim_config)


def board_spec_from_config(s: dict, **kw) -> BoardSpec:
    """The ``[sim]`` section → a BoardSpec; ``kw`` replaces fields."""
    names = {f.name for f in fields(BoardSpec)}
    d = {k: v for k, v in s.items() if k in names}
    d["imu_quirks_off"] = tuple(d.get("imu_quirks_off", ()))
    d.update(kw)
    return BoardSpec(**d)


def default_spec(**kw) -> BoardSpec:
    """The shipped ``[sim]`` defaults with ``kw`` replaced (tests, benches, the lockstep)."""
    return board_spec_from_config(sim_config()["sim"], **kw)


def imu_quirks(spec: BoardSpec) -> ImuQuirks | None:
    """The board config's IMU quirks less ``spec.imu_quirks_off``; None = the board's own."""
    off = list(spec.imu_quirks_off)
    if not off:
        return None
    known = [f.name for f in fields(ImuQuirks)]
    bad = [n for n in off if n != "all" and n not in known]
    if bad:
        raise ValueError(f"unknown IMU quirk(s) {bad}; known: {known} or 'all'")
    base = load_board_config(spec.board)["imu"].get("quirks", {})
    return ImuQuirks.from_dict({**base, **{n: False for n in (known if "all" in off else off)}})


def validate_sim_config(cfg: dict) -> None:
    s = cfg["sim"]
    require(cfg, "sim.body", s["body"] in BODIES, f"must be one of {BODIES}")
    from robovie.physics.randomisation import ROBOTS
    require(cfg, "sim.robot", s["robot"] in ROBOTS, f"must be one of {', '.join(ROBOTS)}")
    require(cfg, "sim.truth_hz", 0 < s["truth_hz"] <= 1000, "must be in (0, 1000]")
    require(cfg, "sim.stand_s", s["stand_s"] >= 0, "must be >= 0")
    require(cfg, "sim.blend_s", s["blend_s"] >= 0, "must be >= 0")
    require(cfg, "sim.hold_s", 0 <= s["hold_s"] < math.inf, "must be a time >= 0 s (0: no hand)")
    require(cfg, "sim.servo_units_per_deg", s["servo_units_per_deg"] >= 0, "must be >= 0 (0: the robot model's)")
    from robovie.sim.server import FAULTS
    require(cfg, "sim.usb_fault", s["usb_fault"] in FAULTS, f"must be one of {', '.join(FAULTS)}")
    try:
        spec = board_spec_from_config(s)
        _scenario(spec)
    except ValueError as e:
        raise ConfigError("sim.scenario", str(e)) from None
    try:
        imu_quirks(spec)
    except ValueError as e:
        raise ConfigError("sim.imu_quirks_off", str(e)) from None


def _scenario(spec: BoardSpec) -> dict:
    """The scenario as a dict, for either body (physics presets normalised there)."""
    from robovie.physics.scenarios import PRESETS
    from robovie.sim.scenarios import SCENARIOS
    sc = parse_scenario(spec.scenario)
    if sc["kind"] not in SCENARIOS and sc["kind"] not in PRESETS:
        raise ValueError(f"unknown scenario {sc['kind']!r}; known: flat, {', '.join(SCENARIOS)}, "
                         f"{', '.join(PRESETS)} (robovie sim --list-scenarios)")
    if spec.slope_deg is not None:
        sc = {**sc, "slope_deg": float(spec.slope_deg)}
    if spec.body == "kinematic":
        from robovie.physics.scenarios import PRESETS, scenario_dict
        if sc["kind"] in PRESETS:
            sc = scenario_dict(sc)
        elif "slope_deg" in sc:      # hand_tilt, flat_then_incline: the slope uphill, as in the physics
            sc = {**{k: v for k, v in sc.items() if k != "slope_deg"}, "pitch_deg": -sc["slope_deg"]}
        make_scenario(sc)          # validates
    else:
        from robovie.physics.scenarios import scenario_dict
        sc = scenario_dict(sc, walk_start_s=spec.stand_s + spec.blend_s)
    return sc


def build_motion(spec: BoardSpec, model):
    """What the board plays: ``stand_s`` erect, ``blend_s`` of blend, then the walk."""
    from robovie.walk import load_walk
    w = load_walk(spec.walk or load_board_config(spec.board)["board"]["walk"], model=model)
    return StandThenWalk(w, model.erect_pose_deg, spec.stand_s, spec.blend_s)


def offset_map(spec: BoardSpec, model) -> OffsetMap:
    """The model's offset variables; the servo scale the spec's, when it gives one."""
    m = OffsetMap.from_model(model)
    if spec.servo_units_per_deg:
        m = OffsetMap(m.var_of, {n: float(spec.servo_units_per_deg) for n in m.var_of})
    return m


def build_board(spec: BoardSpec, clock=None, model=None) -> SimBoard:
    """The simulated board of ``spec`` on ``clock`` (None: the wall clock).

    ``board.walk_motion`` is the :class:`StandThenWalk` it plays, ``board.scenario`` the
    scenario dict, ``board.spec`` the spec; with the physics body ``board.physics`` is the
    :class:`robovie.physics.body.PhysicsBody`."""
    from robovie.robot_model import load_robot_model

    model = model or load_robot_model()
    cfg = load_board_config(spec.board)
    motion = build_motion(spec, model)
    sc = _scenario(spec)
    imu = Vsix001Model(cfg["imu"], np.random.default_rng(spec.seed), imu_quirks(spec))
    if spec.body == "physics":
        from robovie.physics.factory import physics_body
        body, body_rate_hz = physics_body(sc, spec.seed, model, robot=spec.robot,
                                          hold_s=min(spec.hold_s, spec.stand_s))   # let go before the walk
        b = SimBoard(cfg["board"], imu, body, motion, offset_map(spec, model),
                     status_var=model.status_var, clock=clock, body_rate_hz=body_rate_hz)
        b.physics = body
    else:
        from robovie.sim.body import KinematicBody
        body = KinematicBody.from_model(model, make_scenario(sc),
                                        servo_max_speed_rad_s=cfg["board"]["servo_max_speed_rad_s"],
                                        stance_hysteresis_m=cfg["board"]["stance_hysteresis_m"],
                                        servo_time_constant_s=cfg["board"].get("servo_time_constant_s", 0.0))
        b = SimBoard(cfg["board"], imu, body, motion, offset_map(spec, model),
                     status_var=model.status_var, clock=clock)
    b.walk_motion, b.scenario, b.spec, b.model = motion, sc, spec, model
    return b
