"""Small helpers the service shells share."""
from __future__ import annotations

import copy
from pathlib import Path

from robovie.config import load_toml


def service_defaults(*layers) -> dict:
    """Compose a service's shipped defaults from the cores' defaults and the service's own
    config.toml (dicts or paths): later layers may add keys, section by section."""
    out: dict = {}
    for layer in layers:
        d = load_toml(layer) if isinstance(layer, (str, Path)) else layer
        out = _add(out, d)
    return out


def _add(base: dict, extra: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in extra.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _add(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out
