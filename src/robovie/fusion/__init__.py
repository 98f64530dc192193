"""Fusion core: IMU conditioning, orientation filter, visual gyroscope, offline orient.

Pure cores only (no bus, no I/O except the offline CSV command). Defaults live in
``defaults.toml`` beside this file (SPEC §4–§5, thesis §6.1.3, §6.2, §8.2).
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


def load_fusion_config(path=None, overrides: dict | None = None) -> dict:
    """The defaults, merged with an optional TOML file and an optional dict (by section)."""
    with open(DEFAULTS_PATH, "rb") as fh:
        cfg = tomllib.load(fh)
    if path is not None:
        with open(path, "rb") as fh:
            cfg = _merge(cfg, tomllib.load(fh))
    if overrides:
        cfg = _merge(cfg, overrides)
    return cfg


__all__ = ["DEFAULTS_PATH", "load_fusion_config"]
