"""Ground-plane tilt scenarios (thesis §8.6): each has ``tilt_at(t_s) -> (pitch_rad,
roll_rad)`` of the plane, in the slope convention of ``robovie.frames`` (a frame fixed
to a flat sole; facing uphill reads negative pitch; left side higher = positive roll).
Parameters come from a dict (``{"kind": ..., ...}``), degrees and seconds."""
from __future__ import annotations

import math


def _params(d: dict, defaults: dict, kind: str) -> dict:
    unknown = set(d) - set(defaults) - {"kind"}
    if unknown:
        raise ValueError(f"scenario {kind!r}: unknown parameter(s) {sorted(unknown)}; known: {sorted(defaults)}")
    out = {**defaults, **{k: v for k, v in d.items() if k != "kind"}}
    for k, v in out.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"scenario {kind!r}: {k} must be a finite number, got {v!r}")
    return out


def _smoothstep(x: float) -> float:
    """0→1 over x∈[0,1] with zero slope at both ends (no step in angular acceleration
    would be nicer, but a C¹ ramp keeps finite differences bounded)."""
    x = min(1.0, max(0.0, x))
    return x * x * (3.0 - 2.0 * x)


class Fixed:
    """A plane at constant tilt (thesis §8.6 'inclined plane')."""
    DEFAULTS = {"pitch_deg": 0.0, "roll_deg": 0.0}

    def __init__(self, params: dict | None = None):
        p = _params(params or {}, self.DEFAULTS, "fixed")
        self.pitch_rad, self.roll_rad = math.radians(p["pitch_deg"]), math.radians(p["roll_deg"])

    def tilt_at(self, t_s: float) -> tuple[float, float]:
        return self.pitch_rad, self.roll_rad


class Ramp:
    """Linear change from (0, 0) at start_s to the target at start_s + duration_s, then hold."""
    DEFAULTS = {"pitch_deg": 0.0, "roll_deg": 10.0, "start_s": 1.0, "duration_s": 5.0}

    def __init__(self, params: dict | None = None):
        p = _params(params or {}, self.DEFAULTS, "ramp")
        if p["duration_s"] <= 0:
            raise ValueError("scenario 'ramp': duration_s must be > 0")
        self.p = p

    def tilt_at(self, t_s: float) -> tuple[float, float]:
        x = min(1.0, max(0.0, (t_s - self.p["start_s"]) / self.p["duration_s"]))
        return math.radians(self.p["pitch_deg"]) * x, math.radians(self.p["roll_deg"]) * x


class HandTilt:
    """A plane tilted by hand during the walk (thesis §8.6): smooth rise to the target
    over duration_s, plus a wobble of wobble_deg at wobble_hz while moving
    and after (a hand never holds still)."""
    DEFAULTS = {"pitch_deg": 0.0, "roll_deg": 12.0, "start_s": 1.0, "duration_s": 3.0,
                "wobble_deg": 0.5, "wobble_hz": 1.3}

    def __init__(self, params: dict | None = None):
        p = _params(params or {}, self.DEFAULTS, "hand_tilt")
        if p["duration_s"] <= 0:
            raise ValueError("scenario 'hand_tilt': duration_s must be > 0")
        self.p = p

    def tilt_at(self, t_s: float) -> tuple[float, float]:
        p = self.p
        x = _smoothstep((t_s - p["start_s"]) / p["duration_s"])
        on = _smoothstep((t_s - p["start_s"]) / min(0.5, p["duration_s"]))  # wobble fades in
        phase = 2 * math.pi * p["wobble_hz"] * (t_s - p["start_s"])
        wobble = math.radians(p["wobble_deg"]) * on
        # a hand wobbles both axes; the off-axis one at half amplitude, another frequency
        return (math.radians(p["pitch_deg"]) * x + 0.5 * wobble * math.sin(1.7 * phase),
                math.radians(p["roll_deg"]) * x + wobble * math.sin(phase))


class FlatThenIncline:
    """Flat ground until the robot reaches the incline at change_s, then the incline's
    tilt over transition_s (thesis §8.6 'from flat onto an inclined plane'). Facing uphill
    reads a negative slope pitch, so the default climbs 5°."""
    DEFAULTS = {"pitch_deg": -5.0, "roll_deg": 0.0, "change_s": 4.0, "transition_s": 0.6}

    def __init__(self, params: dict | None = None):
        p = _params(params or {}, self.DEFAULTS, "flat_then_incline")
        if p["transition_s"] <= 0:
            raise ValueError("scenario 'flat_then_incline': transition_s must be > 0")
        self.p = p

    def tilt_at(self, t_s: float) -> tuple[float, float]:
        x = _smoothstep((t_s - self.p["change_s"]) / self.p["transition_s"])
        return math.radians(self.p["pitch_deg"]) * x, math.radians(self.p["roll_deg"]) * x


SCENARIOS = {"fixed": Fixed, "ramp": Ramp, "hand_tilt": HandTilt, "flat_then_incline": FlatThenIncline}


def make_scenario(params: dict | str):
    """``make_scenario({"kind": "ramp", "roll_deg": 8})`` or ``make_scenario("fixed")``."""
    if isinstance(params, str):
        params = {"kind": params}
    if not isinstance(params, dict) or "kind" not in params:
        raise ValueError(f"scenario must be a dict with a 'kind' (one of {sorted(SCENARIOS)}), got {params!r}")
    try:
        cls = SCENARIOS[params["kind"]]
    except KeyError:
        raise ValueError(f"unknown scenario {params['kind']!r}; known: {sorted(SCENARIOS)}") from None
    return cls(params)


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



def describe_scenarios() -> str:
    """``robovie sim --list-scenarios``: every kind with its parameters and defaults."""
    lines = ["flat                      level ground (fixed, 0°, 0°)"]
    for name, cls in SCENARIOS.items():
        params = ", ".join(f"{k}={v:g}" for k, v in cls.DEFAULTS.items())
        lines.append(f"{name:<25} {params}")
    lines += ["incline_uphill            slope_deg=S: fixed plane, facing uphill (pitch −S)",
              "incline_downhill          slope_deg=S: fixed plane, facing downhill (pitch +S)",
              "incline_sideways          slope_deg=S: fixed plane, left side higher (roll +S)",
              "",
              "Spell one as KIND[:key=value,...], e.g. --scenario incline_uphill:slope_deg=6 or "
              "--scenario hand_tilt:roll_deg=8,duration_s=5. With --body physics, hand_tilt and "
              "flat_then_incline take the physics' own defaults (robovie.physics.scenarios)."]
    return "\n".join(lines)
