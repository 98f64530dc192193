"""Fusion core: IMU conditioning, orientation filter, visual gyroscope, offline orient.

Pure cores only (no bus, no I/O except the offline CSV command). Defaults live in
``defaults.toml`` beside this file (SPEC §4–§5, thesis §6.1.3, §6.2, §8.2).
"""
from __future__ import annotations

from pathlib import Path

from robovie.config import load_core_defaults

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


def load_fusion_config(path=None, overrides: dict | None = None) -> dict:
    """The defaults, merged with an optional TOML file and an optional dict (by section)."""
    return load_core_defaults(DEFAULTS_PATH, path, overrides)


__all__ = ["DEFAULTS_PATH", "load_fusion_config"]
