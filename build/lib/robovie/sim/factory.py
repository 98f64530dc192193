"""Assembling a simulated board from the shipped configs, robot model and walk."""
from __future__ import annotations

import numpy as np

from robovie.sim.board import OffsetMap, SimBoard
from robovie.sim.body import KinematicBody
from robovie.sim.config import load_board_config
from robovie.sim.imu_model import ImuQuirks, Vsix001Model
from robovie.sim.scenarios import make_scenario


def build_sim_board(board="sim_default", walk=None, scenario="fixed", seed=0, clock=None,
                    quirks: ImuQuirks | None = None, model=None) -> SimBoard:
    """A SimBoard with the kinematic body; ``walk`` a robovie.walk name/path or a Motion."""
    from robovie.robot_model import load_robot_model
    from robovie.walk import load_walk

    cfg = load_board_config(board)
    model = model or load_robot_model()
    motion = walk if hasattr(walk, "joints_deg_at") else load_walk(walk or cfg["board"]["walk"])
    body = KinematicBody.from_model(model, make_scenario(scenario),
                                    servo_max_speed_rad_s=cfg["board"]["servo_max_speed_rad_s"],
                                    stance_hysteresis_m=cfg["board"]["stance_hysteresis_m"],
                                    servo_time_constant_s=cfg["board"].get("servo_time_constant_s", 0.0))
    imu = Vsix001Model(cfg["imu"], np.random.default_rng(seed), quirks)
    return SimBoard(cfg["board"], imu, body, motion, OffsetMap.from_model(model),
                    status_var=model.status_var, clock=clock)
