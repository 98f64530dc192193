"""Domain randomisation of the physics robot (issue 19): which robot a seed is.

Three robots, by name (``[sim] robot`` of config/sim.toml, a :class:`BoardSpec` field):

* ``nominal`` — the thesis' robot as modelled (defaults.toml), the same for every seed;
* ``spread`` — issue 8's small per-seed spread (defaults.toml ``[perturbation]``: servo
  offsets σ 0.5°, strength ±5 %, friction ±5 %); the shipped default, the robot of the
  golden traces and of the issue-8/15 slope tables;
* ``randomised`` — the ranges of ``randomisation.toml`` beside this file: ground friction,
  link and torso masses, servo gain, damping and offsets per seed, and a jittered bus hop.

:func:`draw_robot` is pure (numpy only, no MuJoCo): same seed and config, same draw, bit
for bit. Each quantity has its own random stream (``[seed, 19, k]``), so adding one never
changes the others' draws. :class:`PhysicsBody` applies a draw (see where each goes in
:meth:`robovie.physics.body.PhysicsBody._apply_robot`); :class:`BusJitter` is the hop.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from robovie.config import ConfigError, load_core_defaults, require

RANDOMISATION_PATH = Path(__file__).with_name("randomisation.toml")
ROBOTS = ("nominal", "spread", "randomised")
_STREAM = {"friction": 0, "link_mass": 1, "torso_mass": 2, "kp": 3, "damping": 4, "offset": 5, "bus": 6}


def load_randomisation_config(path=None, overrides: dict | None = None) -> dict:
    """``randomisation.toml``, then an optional file and a dict (by section), strict and checked."""
    cfg = load_core_defaults(RANDOMISATION_PATH, path, overrides)
    validate_randomisation_config(cfg)
    return cfg


def _interval(cfg: dict, key: str, lo_min: float, hi_max: float) -> None:
    sec, name = key.split(".")
    v = cfg[sec][name]
    require(cfg, key, isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v),
            "must be an interval [lo, hi]")
    lo, hi = float(v[0]), float(v[1])
    require(cfg, key, lo_min <= lo <= hi <= hi_max, f"must satisfy {lo_min} <= lo <= hi <= {hi_max}")


def validate_randomisation_config(cfg: dict) -> None:
    _interval(cfg, "ground.friction", 0.05, 3.0)
    _interval(cfg, "mass.link_rel", -0.5, 0.5)
    _interval(cfg, "mass.torso_kg", -0.2, 0.2)
    _interval(cfg, "servo.kp_rel", -0.5, 0.5)
    _interval(cfg, "servo.damping_rel", -0.5, 0.5)
    require(cfg, "servo.offset_sigma_deg", 0.0 <= cfg["servo"]["offset_sigma_deg"] <= 5.0, "must be in [0, 5]")
    _interval(cfg, "bus.jitter_mean_s", 0.0, 0.05)
    require(cfg, "bus.jitter_max_s", 0.0 <= cfg["bus"]["jitter_max_s"] <= 0.05, "must be in [0, 0.05]")


def _rng(seed: int, what: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), 19, _STREAM[what]])


def _uniform(rng, interval, n=None):
    lo, hi = (float(x) for x in interval)
    return rng.uniform(lo, hi, n)


def draw_robot(cfg: dict, seed: int, joint_names, link_names, torso: str = "torso") -> dict:
    """The randomised robot of ``seed``: ``ground_friction`` (μ), ``link_mass_scale``
    ({body: factor}, the torso's from its kg delta is applied by the body), ``torso_mass_delta_kg``,
    ``kp_scale``, ``damping_scale``, ``offset_deg`` ({joint: value}), ``bus_jitter_mean_s``."""
    joints, links = list(joint_names), [n for n in link_names if n != torso]
    g, m, s, b = cfg["ground"], cfg["mass"], cfg["servo"], cfg["bus"]
    return {
        "ground_friction": float(_uniform(_rng(seed, "friction"), g["friction"])),
        "link_mass_scale": dict(zip(links, (1.0 + _uniform(_rng(seed, "link_mass"), m["link_rel"], len(links))).tolist())),
        "torso_mass_delta_kg": float(_uniform(_rng(seed, "torso_mass"), m["torso_kg"])),
        "kp_scale": dict(zip(joints, (1.0 + _uniform(_rng(seed, "kp"), s["kp_rel"], len(joints))).tolist())),
        "damping_scale": dict(zip(joints, (1.0 + _uniform(_rng(seed, "damping"), s["damping_rel"],
                                                          len(joints))).tolist())),
        "offset_deg": dict(zip(joints, _rng(seed, "offset").normal(0.0, float(s["offset_sigma_deg"]),
                                                                    len(joints)).tolist())),
        "bus_jitter_mean_s": float(_uniform(_rng(seed, "bus"), b["jitter_mean_s"])),
        "bus_jitter_max_s": float(b["jitter_max_s"]),
    }


class BusJitter:
    """One in-process bus hop of a randomised robot: ``base_s`` (config/pipeline.toml) plus
    an exponential extra of mean ``mean_s`` capped at ``max_s``, never earlier than the
    previous delivery of the same key to the same subscriber (a Zenoh publisher's order is
    kept). Deterministic per seed: the draws follow the (deterministic) event order.

    ``hop(t, subscriber, key) -> delivery time``."""

    def __init__(self, base_s: float, mean_s: float, max_s: float, seed: int):
        if not (base_s >= 0 and mean_s >= 0 and max_s >= 0 and math.isfinite(base_s + mean_s + max_s)):
            raise ValueError(f"bus jitter needs finite base, mean, max >= 0 (got {base_s}, {mean_s}, {max_s})")
        self.base_s, self.mean_s, self.max_s = float(base_s), float(mean_s), float(max_s)
        self._rng = np.random.default_rng([int(seed), 19, _STREAM["bus"], 1])
        # the draws in blocks: the Generator fills an array draw by draw, as many scalar calls
        # draw in turn (issue 18 step 8: one scalar draw was ~1 us, once per delivery); the
        # Generator is this hop's alone, so drawing ahead changes no value
        self._draws: list = []
        self._next = 0
        self._last: dict = {}
        self.extra_max_s = 0.0
        self.n = 0

    DRAW_BLOCK = 512

    def _draw(self) -> float:
        i = self._next
        if i >= len(self._draws):
            self._draws, i = self._rng.exponential(self.mean_s, self.DRAW_BLOCK).tolist(), 0
        self._next = i + 1
        return self._draws[i]

    def __call__(self, t: float, subscriber: str, key: str) -> float:
        extra = min(self._draw(), self.max_s) if self.mean_s > 0 else 0.0
        at = t + self.base_s + extra
        last = self._last.get((subscriber, key))
        if last is not None and at < last:
            at = last
        self._last[(subscriber, key)] = at
        self.extra_max_s = max(self.extra_max_s, extra)
        self.n += 1
        return at


def robot_report(kind: str, seed: int | None, draw: dict | None, body=None) -> dict:
    """What a run's summary says about its robot: the kind, the seed and every drawn value
    (JSON-ready), with the body's resulting masses when a body is given."""
    out: dict = {"robot": kind, "seed": None if seed is None else int(seed)}
    if draw:
        out.update({k: (dict(v) if isinstance(v, dict) else (np.asarray(v).tolist() if isinstance(v, np.ndarray)
                                                              else v)) for k, v in draw.items()})
    if body is not None:
        out["total_mass_kg"] = body.robot_mass_kg()
    return out


def check_robot(kind: str) -> str:
    if kind not in ROBOTS:
        raise ConfigError("sim.robot", f"must be one of {', '.join(ROBOTS)}, not {kind!r}")
    return kind
