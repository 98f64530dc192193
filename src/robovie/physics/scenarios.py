"""Physics scenarios: the thesis' three tests (§8.6) as floors.

A scenario is a name or a dict ``{"kind": ..., ...}`` (degrees, seconds, metres):

* ``flat`` / ``fixed`` (``pitch_deg``, ``roll_deg``): a static floor tilted in the XML;
* ``incline_uphill`` / ``incline_downhill`` / ``incline_sideways`` (``slope_deg``):
  presets of ``fixed`` (uphill = negative slope pitch, robovie.frames; sideways = left
  side higher, positive roll);
* ``hand_tilt`` and ``ramp``: the sim scenarios of the same name
  (``robovie.sim.scenarios``) driving a floor on a mocap body, tilted about
  ``[floor] pivot_m`` during the walk; ``hand_tilt`` defaults here to the thesis' test,
  uphill (pitch) from 1 s into the walk; pass ``slope_deg`` for its target;
* ``flat_then_incline`` (``pitch_deg``, ``roll_deg``, ``edge_x_m``; or ``slope_deg`` =
  uphill): two floor boxes, flat then inclined from ``edge_x_m`` on (the sim's
  time-based ``change_s``/``transition_s`` do not apply: the robot walks onto it).
"""
from __future__ import annotations

import math

from robovie.physics.mjcf import Floor
from robovie.sim.scenarios import make_scenario

BENCH_FAMILIES = ("incline_uphill", "incline_downhill", "incline_sideways", "hand_tilt", "flat_then_incline")
PRESETS = ("incline_uphill", "incline_downhill", "incline_sideways")   # fixed planes by their slope_deg


def scenario_dict(scenario, slope_deg: float | None = None, walk_start_s: float = 0.0) -> dict:
    """Normalise a name/dict (and an optional slope) to a full scenario dict."""
    d = {"kind": scenario} if isinstance(scenario, str) else dict(scenario)
    kind = d.get("kind")
    if kind is None:
        raise ValueError(f"scenario needs a 'kind', got {scenario!r}")
    if "slope_deg" in d:
        slope_deg = float(d.pop("slope_deg"))
    s = 0.0 if slope_deg is None else float(slope_deg)
    if kind == "flat":
        return {"kind": "fixed", "pitch_deg": 0.0, "roll_deg": 0.0}
    if kind == "incline_uphill":
        return {"kind": "fixed", "pitch_deg": -s, "roll_deg": 0.0}
    if kind == "incline_downhill":
        return {"kind": "fixed", "pitch_deg": s, "roll_deg": 0.0}
    if kind == "incline_sideways":
        return {"kind": "fixed", "pitch_deg": 0.0, "roll_deg": s}
    if kind == "hand_tilt":
        out = {"kind": "hand_tilt", "pitch_deg": -12.0, "roll_deg": 0.0, "start_s": walk_start_s + 1.0,
               "duration_s": 3.0, "wobble_deg": 0.5, "wobble_hz": 1.3}
        if slope_deg is not None:
            out["pitch_deg"] = -s
        out.update({k: v for k, v in d.items() if k != "kind"})
        return out
    if kind == "flat_then_incline":
        out = {"kind": "flat_then_incline", "pitch_deg": -5.0, "roll_deg": 0.0}
        if slope_deg is not None:
            out["pitch_deg"] = -s
        out.update({k: v for k, v in d.items() if k not in ("kind", "change_s", "transition_s")})
        return out
    if kind in ("fixed", "ramp"):
        return d
    raise ValueError(f"unknown physics scenario {kind!r}; known: flat, fixed, ramp, hand_tilt, "
                     f"flat_then_incline, incline_uphill, incline_downhill, incline_sideways")


def floor_for(scenario: dict, cfg: dict):
    """(Floor, tilt_fn or None) of a normalised scenario dict."""
    kind = scenario["kind"]
    if kind == "fixed":
        p = make_scenario(scenario)
        return Floor.fixed(p.pitch_rad, p.roll_rad), None
    if kind in ("hand_tilt", "ramp"):
        return Floor.moving(), make_scenario(scenario).tilt_at
    if kind == "flat_then_incline":
        edge = float(scenario.get("edge_x_m", cfg["floor"]["edge_x_m"]))
        return Floor.flat_then_incline(math.radians(float(scenario.get("pitch_deg", 0.0))),
                                       math.radians(float(scenario.get("roll_deg", 0.0))), edge), None
    raise ValueError(f"scenario {scenario!r} has no floor")
