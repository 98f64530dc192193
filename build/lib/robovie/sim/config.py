"""Loading the board, USB and calibration TOML files shipped in ``robovie/data``."""
from __future__ import annotations

import tomllib
from pathlib import Path

DATA_DIR = Path(__file__).resolve().parent.parent / "data"


class ConfigError(ValueError):
    """A config file is missing or lacks a key."""


def _load(kind: str, name_or_path) -> dict:
    path = Path(name_or_path)
    if path.suffix != ".toml":
        path = DATA_DIR / kind / f"{name_or_path}.toml"
    if not path.is_file():
        raise ConfigError(f"no {kind} config {name_or_path!r} (looked for {path})")
    with path.open("rb") as f:
        return tomllib.load(f)


def load_board_config(name_or_path="sim_default") -> dict:
    """The simulated board's true parameters (``[board]``, ``[imu]``)."""
    return _load("boards", name_or_path)


def load_usb_config(name_or_path="usb_default") -> dict:
    """``[usb]`` device ids, interface, endpoints, timeouts; ``[sim]`` socket path."""
    return _load("boards", name_or_path)


def load_calibration(name_or_path="sim_default") -> dict:
    """``[accel]`` zero_counts/one_g_counts, ``[gyro]`` offset_counts/scale_deg_per_count_s2."""
    return _load("calibration", name_or_path)
