"""Small helpers the service shells share."""
from __future__ import annotations

from pathlib import Path

from robovie.config import deep_merge, load_toml


def service_defaults(*layers) -> dict:
    """Compose a service's shipped defaults from the cores' defaults and the service's own
    config.toml (dicts or paths): later layers may add keys, section by section."""
    out: dict = {}
    for layer in layers:
        d = load_toml(layer) if isinstance(layer, (str, Path)) else layer
        out = deep_merge(out, d)
    return out


def stage_defaults(name: str) -> dict:
    """The shipped defaults of one pipeline service: its core's defaults.toml (the thesis'
    numbers) under its own services/<name>/config.toml. Services, the offline replay
    pipeline and lockstep simulation all configure a stage from here."""
    from robovie.launcher import SERVICES_DIR
    own = SERVICES_DIR / name / "config.toml"
    if name == "fusion":
        from robovie.fusion import load_fusion_config
        return service_defaults(load_fusion_config(), own)
    if name == "slope-estimator":
        from robovie.slope import load_slope_config
        return service_defaults(load_slope_config(), own)
    if name == "corrector":
        from robovie.corrector import load_corrector_config
        return service_defaults(load_corrector_config(), own)
    if name == "usb-bridge":
        from robovie.sim.config import load_usb_config
        return service_defaults({"usb": load_usb_config()["usb"]}, own)
    return service_defaults(own)


def stage_config(name: str, overrides=()) -> dict:
    """:func:`stage_defaults` with ``KEY=VALUE`` overrides, validated like a service's."""
    from robovie.config import common_defaults, layered, merge
    base = common_defaults()
    for k, v in stage_defaults(name).items():
        base = merge(base, {k: v}) if k in base else {**base, k: v}
    return layered(base, None, overrides)
