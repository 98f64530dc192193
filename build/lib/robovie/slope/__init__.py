"""Slope core: ground inclination under the robot (SPEC §6, §7; thesis §7.1.4, §8.3).

Pure core (no bus, no I/O). Defaults live in ``defaults.toml`` beside this file.

* :func:`measure_slope` — plane = torso orientation ⊗ sole orientation predicted by FK of the
  commanded joints (walk/standing value + offsets in force), §7.1.4.
* :class:`RestInitializer`, :class:`SlopeKalman` — the §8.3 Kalman filter (A = C = I) and its
  200-sample initialisation at rest.
* :class:`SlopeEstimator` — the two above with modes, freshness and bad-input handling.
"""
from __future__ import annotations

from pathlib import Path

from robovie.config import load_core_defaults

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


def load_slope_config(path=None, overrides: dict | None = None) -> dict:
    """The defaults, merged with an optional TOML file and an optional dict (by section)."""
    return load_core_defaults(DEFAULTS_PATH, path, overrides)


from robovie.slope.kalman import RestInitializer, SlopeKalman  # noqa: E402
from robovie.slope.measure import measure_slope, sole_quats_in_torso  # noqa: E402
from robovie.slope.estimator import SlopeEstimate, SlopeEstimator  # noqa: E402

__all__ = ["DEFAULTS_PATH", "load_slope_config", "RestInitializer", "SlopeKalman",
           "measure_slope", "sole_quats_in_torso", "SlopeEstimate", "SlopeEstimator"]
