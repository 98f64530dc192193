"""The simulator's ground truth as a ``robovie/sim/truth`` message."""
from __future__ import annotations

import math

from robovie.frames import quat_normalize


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

