"""Fusion core: IMU conditioning, orientation filter, visual gyroscope, offline orient.

Pure cores only (no bus, no file I/O beyond the package's own defaults and a config file
named by the caller). Defaults live in ``defaults.toml`` beside this file (SPEC §4–§5,
thesis §6.1.3, §6.2, §8.2); the filters are built by ``robovie.fusion.factory.make_filter``
from ``robovie.fusion.settings.FilterSettings``.
"""
from __future__ import annotations

from pathlib import Path

from robovie.config import load_toml, merge

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


def load_fusion_config(path=None, overrides: dict | None = None) -> dict:
    """The defaults, merged with an optional TOML file and an optional dict (by section).

    Strict (``robovie.config.merge``): a key that is not in defaults.toml, or a value of the
    wrong type, raises ``robovie.config.ConfigError`` naming the key."""
    cfg = load_toml(DEFAULTS_PATH)
    if path is not None:
        cfg = merge(cfg, load_toml(path))
    if overrides:
        cfg = merge(cfg, overrides)
    return cfg


__all__ = ["DEFAULTS_PATH", "load_fusion_config"]
