"""The one constructor of the orientation filters: ``make_filter(settings)``.

FusionCore, ``robovie orient`` (every mode), the benches and the tests build their filter
here, from one :class:`~robovie.fusion.settings.FilterSettings` (defaults.toml [filter]).
Living apart from madgwick.py and tilt.py, it keeps their imports one-way (tilt → madgwick).
"""
from __future__ import annotations

from robovie.fusion.madgwick import OrientationFilter
from robovie.fusion.settings import FilterSettings
from robovie.fusion.tilt import TiltFilter


def make_filter(settings: FilterSettings) -> OrientationFilter:
    """A :class:`TiltFilter` for mode ``tilt`` (2-axis gyro EKF), else an :class:`OrientationFilter`."""
    if not isinstance(settings, FilterSettings):
        raise TypeError(f"make_filter takes a FilterSettings, not {type(settings).__name__}")
    if settings.mode == "tilt":
        return TiltFilter(settings)
    return OrientationFilter(settings)


__all__ = ["make_filter"]
