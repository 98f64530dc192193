"""One settings structure for the orientation filters (model: x-io Fusion's FusionAhrsSettings).

:class:`FilterSettings` holds every key of defaults.toml's ``[filter]`` section and nothing
else; it has no default values of its own: the numbers live in defaults.toml only, and a
section with a missing or an unknown key is refused with a message that names the key.
``robovie.fusion.factory.make_filter(settings)`` builds the filter from it.
Pure core: no I/O beyond reading the package's own defaults.toml (``filter_settings``).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from robovie.config import ConfigError

# thesis / projected / full: robovie.fusion.madgwick.OrientationFilter; tilt: robovie.fusion.tilt.TiltFilter
FILTER_MODES = ("thesis", "projected", "full", "tilt")


@dataclass(frozen=True)
class FilterSettings:
    """defaults.toml ``[filter]``, one field per key (units; the provenance is in defaults.toml)."""

    mode: str                      # thesis | projected | full | tilt (FILTER_MODES)
    beta: float                    # Madgwick gain β (rad/s; √¾·gyro error, Madgwick 2010), walking / offline
    beta_standing: float           # β while standing (FusionCore, bias mode standing; Madgwick modes)
    max_gap_s: float               # s: a Δt above this (or ≤ 0) re-initialises from the accelerometer
    max_step_s: float              # s: FusionCore runs a longer Δt (under max_gap_s) in substeps (0 = off)
    init_acc_norm_tol: float       # share of 1 g: FusionCore (re)initialises only within | |a|/g − 1 | ≤ this (0 = any)
    gravity_rate_gain: float       # projected: share of the gravity vector's motion used as the missing z rate (0 = off)
    gravity_rate_tau_s: float      # s: low-pass time constant of that accelerometer derivative
    bias_gain_zeta: float          # 1/s: Madgwick ζ gyro-bias learning (0 = off; Madgwick modes only)
    gravity_norm: float            # |g| in the accelerometer's unit; 0 = |a| at initialisation, refined at rest
    beta_init: float               # β at (re)initialisation, ramped down to β (x-io Fusion's initialisation gain)
    init_s: float                  # s: length of that ramp (0 = off)
    acc_norm_tol: float            # share of g: |a|-deviation gate on the correction (0 = off)
    rest_gyro_rad_s: float         # rad/s: filter-level rest threshold on the low-passed gyro (0 = rest detection off)
    rest_acc_dev: float            # share of g: rest needs |a − low-passed a| below this
    rest_min_s: float              # s: rest conditions held this long
    rest_tau_s: float              # s: low-pass time constant of the rest detector's gyro and accelerometer
    rest_bias_tau_s: float         # s: at rest the gyro bias follows the low-passed gyro with this time constant
    acc_lp_tau_s: float            # s: full mode: accelerometer low-pass in the strapdown frame (0 = off)
    tilt_beta_standing: float      # tilt: β while standing (FusionCore)
    tilt_beta_walking: float       # tilt: β while walking (FusionCore)
    tilt_beta_walking_roll_ratio: float  # tilt: while walking, the roll (torso x) axis' β as a share of tilt_beta_walking
    tilt_acc_noise: float          # tilt: accelerometer direction noise density (rad·√s)
    tilt_wz_noise: float           # tilt: z-rate random-walk density (rad/s/√s)
    tilt_wz_tau_s: float           # s: tilt: the z rate decays to 0 with this time constant (0 = never)
    tilt_acc_dev_gain: float       # tilt: accelerometer noise × (1 + gain·| |a|/g − 1 |) (0 = off)
    tilt_wz_max_rad_s: float       # rad/s: tilt: bound on the estimated z rate
    tilt_acc_reject_dev: float     # share of g: tilt: no correction beyond | |a|/g − 1 | > this (0 = off)
    tilt_acc_vector_mean: bool     # tilt: residual from a/g (weighs samples by |a|) instead of a/|a|
    tilt_acc_lp_tau_s: float       # s: tilt: strapdown-frame accelerometer low-pass with the estimated z rate (0 = off)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            key = f"filter.{f.name}"
            if f.type == "bool":
                if not isinstance(v, bool):
                    raise ConfigError(key, f"expected a bool, got {v!r}")
            elif f.type == "str":
                if not isinstance(v, str):
                    raise ConfigError(key, f"expected a string, got {v!r}")
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ConfigError(key, f"expected a finite number, got {v!r}")
                object.__setattr__(self, f.name, float(v))
        if self.mode not in FILTER_MODES:
            raise ConfigError("filter.mode", f"must be one of {FILTER_MODES}, not {self.mode!r}")

    @classmethod
    def from_section(cls, section: dict) -> "FilterSettings":
        """The ``[filter]`` table, strictly: every field present, nothing else."""
        names = [f.name for f in dataclasses.fields(cls)]
        missing = [k for k in names if k not in section]
        if missing:
            raise ConfigError(f"filter.{missing[0]}", "missing (every [filter] key is required: "
                              "src/robovie/fusion/defaults.toml)")
        _check_known(section)
        return cls(**{k: section[k] for k in names})

    @classmethod
    def from_config(cls, config: dict) -> "FilterSettings":
        """The ``[filter]`` section of a whole fusion config (``load_fusion_config()``)."""
        if "filter" not in config:
            raise ConfigError("filter", "missing section")
        return cls.from_section(config["filter"])

    def changed(self, **changes) -> "FilterSettings":
        """A copy with ``changes``; a name that is not a [filter] key is refused."""
        _check_known(changes)
        return dataclasses.replace(self, **changes)


def _check_known(keys) -> None:
    names = {f.name for f in dataclasses.fields(FilterSettings)}
    unknown = [k for k in keys if k not in names]
    if unknown:
        raise ConfigError(f"filter.{unknown[0]}", "unknown key (not in defaults.toml [filter])")


_TILT_KEYS = tuple(f.name for f in dataclasses.fields(FilterSettings) if f.name.startswith("tilt_"))


def ignored_keys(mode: str) -> dict[str, str]:
    """``{[filter] key: why}`` for the keys the live fusion stage in ``mode`` does not read,
    so `robovie up --print-config` can say that an override of one changes nothing."""
    if mode not in FILTER_MODES:
        raise ConfigError("filter.mode", f"must be one of {FILTER_MODES}, not {mode!r}")
    if mode == "tilt":
        out = {"beta": "tilt uses tilt_beta_walking", "beta_standing": "tilt uses tilt_beta_standing",
               "acc_lp_tau_s": "tilt uses tilt_acc_lp_tau_s"}
        out.update({k: "Madgwick modes only (must be 0 in tilt)" for k in ("gravity_rate_gain", "bias_gain_zeta")})
        out["gravity_rate_tau_s"] = "projected mode only"
        return out
    out = {k: "tilt mode only" for k in _TILT_KEYS}
    if mode != "projected":
        out.update({k: "projected mode only" for k in ("gravity_rate_gain", "gravity_rate_tau_s")})
    if mode != "full":
        out["acc_lp_tau_s"] = "full mode only"
    return out


def filter_settings(config: dict | None = None, **changes) -> FilterSettings:
    """``[filter]`` of ``config`` (default: the shipped defaults.toml) with ``changes``."""
    if config is None:
        from robovie.fusion import load_fusion_config
        config = load_fusion_config()
    return FilterSettings.from_config(config).changed(**changes)


__all__ = ["FILTER_MODES", "FilterSettings", "filter_settings", "ignored_keys"]
