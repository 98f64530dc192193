"""The MuJoCo body of a simulated board (the board itself is built by
:func:`robovie.sim.factory.build_board`, for both bodies)."""
from __future__ import annotations

import numpy as np

from robovie.physics.body import PhysicsBody
from robovie.physics.mjcf import load_physics_config
from robovie.physics.scenarios import floor_for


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


def physics_body(scenario: dict, seed: int | None, model, physics_cfg: dict | None = None,
                 robot: str = "spread", randomisation_cfg: dict | None = None, hold_s: float = 0.0):
    """(PhysicsBody on the scenario's floor, the rate the board steps it at).

    ``scenario``: a normalised dict (:func:`robovie.physics.scenarios.scenario_dict`);
    ``robot``: ``nominal``, ``spread`` (issue 8: servo offsets, strength, friction) or
    ``randomised`` (issue 19: randomisation.toml) of ``seed``; ``seed=None`` = nominal.
    The body's ``robot_params`` says which robot it is (every drawn value). ``hold_s``: the
    experimenter's hand until then (:class:`~robovie.physics.body.PhysicsBody`)."""
    from robovie.physics.mjcf import link_names
    from robovie.physics.randomisation import check_robot, draw_robot, load_randomisation_config, robot_report

    check_robot(robot)
    pcfg = physics_cfg or load_physics_config()
    floor, tilt_fn = floor_for(scenario, pcfg)
    kind = "nominal" if seed is None else robot
    if kind == "randomised":
        pert = draw_robot(randomisation_cfg or load_randomisation_config(), seed, model.joints, link_names())
    elif kind == "spread":
        pert = make_perturbation(pcfg, len(model.joints), seed)
    else:
        pert = None
    body = PhysicsBody(model, pcfg, floor, tilt_fn=tilt_fn, perturb=pert, hold_s=hold_s)
    if kind == "spread":     # by joint, as the randomised robot's
        pert = {k: (dict(zip(model.joints, v.tolist())) if isinstance(v, np.ndarray) else v) for k, v in pert.items()}
    # the bus jitter is the in-process loop's (the lockstep adds it when it runs with it), not the body's
    shown = {k: v for k, v in (pert or {}).items() if not k.startswith("bus_")}
    body.robot_params = robot_report(kind, None if kind == "nominal" else seed, shown, body)
    return body, float(pcfg["sim"]["body_rate_hz"])
