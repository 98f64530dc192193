"""Corrector core: joint offsets that keep the torso upright on a slope (SPEC §6, §7;
thesis §7.1.4, §8). Pure core (no bus, no I/O); defaults in ``defaults.toml`` beside this file.

* :mod:`robovie.corrector.laws` — eq. 7.2–7.4 arm saturation, eq. 7.6 smoothing, §7.1.1 raise;
  the balance terms beyond the thesis (issue 19: gyro damping, lateral balance, the stance hip's
  torso-pitch integral; every gain 0 = the thesis, bench/results/terms.md).
* :class:`Corrector` — standing and walking corrections with the safety layer.
"""
from __future__ import annotations

from pathlib import Path

from robovie.config import load_core_defaults

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


def load_corrector_config(path=None, overrides: dict | None = None) -> dict:
    """The defaults, merged with an optional TOML file and an optional dict (by section)."""
    return load_core_defaults(DEFAULTS_PATH, path, overrides)


from robovie.corrector.laws import (Smoother, arm_pitch_deg, arm_roll_left_deg,  # noqa: E402
                                    arm_roll_right_deg, raise_height_m)
from robovie.corrector.corrector import Corrector, CorrectorOutput  # noqa: E402

__all__ = ["DEFAULTS_PATH", "load_corrector_config", "Smoother", "arm_pitch_deg",
           "arm_roll_left_deg", "arm_roll_right_deg", "raise_height_m", "Corrector",
           "CorrectorOutput"]
