"""The one config loader of the pipeline's services, used by the services themselves, the
in-process pipeline (replay, the kinematic loop, the physics lockstep), ``robovie up``'s
start checks and the benches.

A service's effective config is, in order (later wins, unknown keys and wrong types are
refused by :func:`robovie.config.merge` with the key's name):

1. ``config/common.toml`` (the bus, logging, the service loop);
2. its core's ``defaults.toml`` (the thesis' numbers: fusion, slope, corrector) or the
   board's USB ids (usb-bridge);
3. ``stages/defaults/<service>.toml`` (the stage's own keys), shipped inside the package,
   so a plain ``pip install`` configures every stage;
4. ``--config FILE``; 5. ``--set`` overrides; then the service's range checks.

Overrides are spelt once: ``SERVICE:section.key=value`` with the services' names (a
service's own command line also takes ``section.key=value``).
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Callable, Iterable

from robovie.config import (ConfigError, common_defaults, deep_merge, layered, load_core_defaults, load_toml, merge,
                            require, split_overrides)

PIPELINE = ("usb-bridge", "fusion", "slope-estimator", "corrector")
SERVICES = (*PIPELINE, "recorder")


def _package_file(rel: str) -> Path:
    return Path(str(resources.files("robovie").joinpath(rel)))


def _own_defaults(name: str) -> dict:
    return load_toml(_package_file(f"stages/defaults/{name}.toml"))


def _core_defaults(name: str) -> dict:
    if name == "fusion":
        from robovie.fusion import load_fusion_config
        return load_fusion_config()
    # the slope and corrector cores' defaults.toml read as their loaders do (load_core_defaults)
    # without importing the cores: `robovie up` checks every --set in well under a second,
    # not after filterpy/scipy load (5 s on a busy machine)
    if name == "slope-estimator":
        return load_core_defaults(_package_file("slope/defaults.toml"))
    if name == "corrector":
        return load_core_defaults(_package_file("corrector/defaults.toml"))
    if name == "usb-bridge":
        from robovie.sim.config import load_usb_config
        return {"usb": load_usb_config()["usb"]}
    return {}


def service_defaults(name: str) -> dict:
    """The shipped defaults of one service (layers 1-3 above)."""
    if name not in SERVICES:
        raise ConfigError(name, f"unknown service; one of {list(SERVICES)}")
    base = common_defaults()
    common = set(base)           # the common file's sections, parsed once (not once per key: issue 18 step 6)
    for layer in (_core_defaults(name), _own_defaults(name)):
        for k, v in layer.items():
            # a service may add sections and keys to its core's, not redefine the common ones
            base = merge(base, {k: v}) if k in common else deep_merge(base, {k: v})
    return base


# -- range checks a type cannot express (each service's; also run in process) -------------

def _validate_bridge(cfg: dict) -> None:
    b = cfg["bridge"]
    require(cfg, "bridge.rate_hz", 0 < b["rate_hz"] <= 240, "the board answers at most 240 Hz")
    require(cfg, "bridge.offset_rate_hz", 0 < b["offset_rate_hz"] <= b["rate_hz"], "must be in (0, rate_hz]")
    require(cfg, "usb.backend", cfg["usb"]["backend"] in ("libusb", "sim"), "libusb or sim")
    require(cfg, "bridge.offset_ramp_s", b["offset_ramp_s"] > 0, "must be > 0")
    from robovie.stages.bridge import BridgeStage
    BridgeStage.check_config(cfg)


def _validate_corrector(cfg: dict) -> None:
    require(cfg, "stage.rate_hz", 1 <= cfg["stage"]["rate_hz"] <= 200, "must be in [1, 200]")


def _validate_fusion(cfg: dict) -> None:
    f = cfg["filter"]
    require(cfg, "filter.beta", f["beta"] >= 0, "must be >= 0")
    require(cfg, "fusion.bias_mode", cfg["fusion"]["bias_mode"] in ("auto", "standing", "walking"),
            "auto, standing or walking")


VALIDATORS: dict[str, Callable[[dict], None]] = {
    "usb-bridge": _validate_bridge, "corrector": _validate_corrector, "fusion": _validate_fusion,
}


def validate_service(name: str, cfg: dict) -> None:
    from robovie.bus import check_bus_config
    check_bus_config(cfg["bus"])
    v = VALIDATORS.get(name)
    if v is not None:
        v(cfg)


def validator(name: str) -> Callable[[dict], None]:
    return lambda cfg: validate_service(name, cfg)


def service_config(name: str, overrides: Iterable[str] = (), file: str | Path | None = None) -> dict:
    """One service's effective config; ``overrides`` are ``section.key=value`` texts (or
    ``name:section.key=value``)."""
    own = split_overrides(list(overrides), [name], default=name)[name]
    return layered(service_defaults(name), file, own, validator(name))


def pipeline_configs(overrides: Iterable[str] = (), services: Iterable[str] = PIPELINE,
                     walk: str | None = None) -> dict[str, dict]:
    """``{service: effective config}`` for the in-process pipeline, from
    ``SERVICE:section.key=value`` texts (an unknown service or key raises ConfigError).
    ``walk``: the walk the board plays, given to the stages that need it (as `robovie up
    --walk` does), before the overrides."""
    names = list(services)
    per = split_overrides(list(overrides), names)
    out = {}
    for name in names:
        pre = [f'walk.name="{walk}"'] if walk and "walk" in service_defaults(name) else []
        out[name] = service_config(name, pre + per[name])
    return out
