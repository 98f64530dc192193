"""``build_physics_board``: the simulated board with the MuJoCo body (mirrors
``robovie.sim.factory.build_sim_board``, so ``robovie up --sim physics --scenario NAME``
only has to call this instead)."""
from __future__ import annotations

import numpy as np

from robovie.physics.body import PhysicsBody
from robovie.physics.mjcf import load_physics_config
from robovie.physics.motion import StandThenWalk
from robovie.physics.scenarios import floor_for, scenario_dict
from robovie.sim.board import OffsetMap, SimBoard
from robovie.sim.config import load_board_config
from robovie.sim.imu_model import ImuQuirks, Vsix001Model


def make_perturbation(cfg: dict, n_joints: int, seed: int | None) -> dict | None:
    """Per-seed robot spread (``[perturbation]``); None for ``seed=None`` (nominal robot)."""
    if seed is None:
        return None
    p = cfg["perturbation"]
    rng = np.random.default_rng([int(seed), 8])          # own stream, apart from the IMU's
    return {"offset_deg": rng.normal(0.0, float(p["joint_offset_sigma_deg"]), n_joints),
            "kp_scale": np.clip(1.0 + rng.normal(0.0, float(p["servo_kp_sigma_rel"]), n_joints), 0.5, 1.5),
            "torque_scale": np.clip(1.0 + rng.normal(0.0, float(p["servo_torque_sigma_rel"]), n_joints), 0.5, 1.5),
            "friction_scale": float(np.clip(1.0 + rng.normal(0.0, float(p["friction_sigma_rel"])), 0.5, 1.5))}


def build_physics_board(scenario="flat", seed=0, *, board="sim_default", walk=None, clock=None,
                        quirks: ImuQuirks | None = None, model=None, physics_cfg: dict | None = None,
                        slope_deg: float | None = None, perturb: bool = True,
                        stand_s: float | None = None, blend_s: float | None = None) -> SimBoard:
    """A :class:`robovie.sim.board.SimBoard` whose body is a :class:`PhysicsBody`.

    ``scenario``: a name or dict (see :mod:`robovie.physics.scenarios`); ``slope_deg``
    sets a preset's slope.  ``seed`` seeds the IMU noise (as ``build_sim_board``) and the
    robot's spread (servo offsets/strength, friction) unless ``perturb=False``.  ``walk``:
    a robovie.walk name/path or Motion (default: the board config's walk, played after
    ``stand_s`` erect and ``blend_s`` of blend, ``[start]`` in the physics TOML; pass a
    Motion to play it from t = 0 as is).  The board steps the body at ``[sim]
    body_rate_hz``.  ``board.physics`` is the body, ``board.walk_motion`` the Motion.
    """
    from robovie.robot_model import load_robot_model
    from robovie.walk import load_walk

    cfg = load_board_config(board)
    pcfg = physics_cfg or load_physics_config()
    model = model or load_robot_model()
    start = pcfg["start"]
    if hasattr(walk, "joints_deg_at"):
        motion = walk
    else:
        w = load_walk(walk or cfg["board"]["walk"], model)
        motion = StandThenWalk(w, model.erect_pose_deg,
                               float(start["stand_s"] if stand_s is None else stand_s),
                               float(start["blend_s"] if blend_s is None else blend_s))
    walk_start = getattr(motion, "walk_start_s", 0.0)
    sc = scenario_dict(scenario, slope_deg, walk_start_s=walk_start)
    floor, tilt_fn = floor_for(sc, pcfg)
    pert = make_perturbation(pcfg, len(model.joints), seed) if perturb else None
    body = PhysicsBody(model, pcfg, floor, tilt_fn=tilt_fn, perturb=pert)
    imu = Vsix001Model(cfg["imu"], np.random.default_rng(seed), quirks)
    b = SimBoard(cfg["board"], imu, body, motion, OffsetMap.from_model(model),
                 status_var=model.status_var, clock=clock, body_rate_hz=float(pcfg["sim"]["body_rate_hz"]))
    b.physics = body
    b.walk_motion = motion
    b.scenario = sc
    return b
