"""Corrector core: joint offsets that keep the torso upright on a slope (SPEC §6, §7;
thesis §7.1.4, §8). Pure core (no bus, no I/O); defaults in ``defaults.toml`` beside this file.

* :mod:`robovie.corrector.laws` — eq. 7.2–7.4 arm saturation, eq. 7.6 smoothing, §7.1.1 raise.
* :class:`Corrector` — standing and walking corrections with the safety layer.
"""
from __future__ import annotations

import copy
import tomllib
from pathlib import Path

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


def _merge(base: dict, extra: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_corrector_config(path=None, overrides: dict | None = None) -> dict:
    """The defaults, merged with an optional TOML file and an optional dict (by section)."""
    with open(DEFAULTS_PATH, "rb") as fh:
        cfg = tomllib.load(fh)
    if path is not None:
        with open(path, "rb") as fh:
            cfg = _merge(cfg, tomllib.load(fh))
    if overrides:
        cfg = _merge(cfg, overrides)
    return cfg


from robovie.corrector.laws import (Smoother, arm_pitch_deg, arm_roll_left_deg,  # noqa: E402
                                    arm_roll_right_deg, raise_height_m)
from robovie.corrector.corrector import Corrector, CorrectorOutput  # noqa: E402

__all__ = ["DEFAULTS_PATH", "load_corrector_config", "Smoother", "arm_pitch_deg",
           "arm_roll_left_deg", "arm_roll_right_deg", "raise_height_m", "Corrector",
           "CorrectorOutput"]
