"""VS-IX001 model (SPEC §4, thesis §6.1.3): torso motion in, board counts out. Pure.

Inputs are the torso's specific force f (m/s², torso frame x fwd / y left / z up; at
rest f = +g·up) and angular acceleration α (rad/s², torso frame). Output is what the
board returns for variables 129..133: accel X, Y, Z, gyro X, Y in IMU axes, signed.

* mounting (§6.1.3): IMU Z towards the feet, X to the robot's left, Y forward;
  ``axes_in_torso`` in the board TOML; then a small misalignment rotation;
* accel counts = zero + one_g · f_imu / g + noise;
* gyro counts = offset + shift(f) + α_imu[deg/s²] / c_p + noise — proportional to
  ANGULAR ACCELERATION, not rate (§6.1.3); the offset shifts with the specific force;
* everything rounded and clipped to the 12-bit range, then per-value dropouts read
  0 or ±32767 (§6.1.3, fig 6.3).
Each quirk has a switch (``[imu.quirks]``); randomness only from the given Generator.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from robovie.frames import GRAVITY_M_S2, rotvec_to_matrix

_NO_DRAWS = np.zeros(10)         # the dropout draws' place when dropouts are off
_K = None                        # robovie.sim.imu_kernel, loaded when the first model is built


def _load_kernel():
    """numba and the compiled conversion, loaded at a model's construction (the simulated
    board's start), not at this module's import (the CLI imports it)."""
    global _K
    if _K is None:
        from robovie.jit import load
        from robovie.sim import imu_kernel
        load(imu_kernel.finite6_k, imu_kernel.convert_k)    # what convert() calls (robovie/jit.py)
        _K = imu_kernel


@dataclass(frozen=True)
class ImuQuirks:
    misalignment: bool = True
    zero_offsets: bool = True
    scale_mismatch: bool = True
    noise: bool = True
    gyro_offset: bool = True
    gyro_offset_shift: bool = True
    dropouts: bool = True

    @classmethod
    def from_dict(cls, d: dict) -> "ImuQuirks":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown IMU quirk(s) {sorted(unknown)}; known: {sorted(known)}")
        return cls(**{k: bool(v) for k, v in d.items()})

    @classmethod
    def all_off(cls) -> "ImuQuirks":
        return cls(**{f.name: False for f in fields(cls)})


def _vec(d: dict, key: str, n: int) -> np.ndarray:
    try:
        v = np.asarray(d[key], dtype=float)
    except KeyError:
        raise ValueError(f"IMU parameters lack {key!r}") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"IMU parameter {key!r} must be {n} finite numbers, got {d[key]!r}")
    return v


class Vsix001Model:
    """One VS-IX001 with its true parameters (``imu`` table of a board TOML)."""

    def __init__(self, imu_cfg: dict, rng: np.random.Generator, quirks: ImuQuirks | None = None):
        if not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy.random.Generator (seeded, for reproducibility)")
        self.rng = rng
        self.quirks = quirks if quirks is not None else ImuQuirks.from_dict(imu_cfg.get("quirks", {}))
        q = self.quirks
        acc, gyr, drop = imu_cfg["accel"], imu_cfg["gyro"], imu_cfg.get("dropouts", {})
        axes = np.asarray(imu_cfg["axes_in_torso"], dtype=float)
        if axes.shape != (3, 3) or not np.allclose(axes @ axes.T, np.eye(3)) or np.linalg.det(axes) < 0:
            raise ValueError("axes_in_torso must be a proper rotation (rows = IMU axes in torso frame)")
        mis = rotvec_to_matrix(np.radians(_vec(acc, "misalignment_deg", 3))) if q.misalignment else np.eye(3)
        self.imu_from_torso = mis @ axes          # v_imu = imu_from_torso @ v_torso
        self.nominal_imu_from_torso = axes
        self.adc_min_counts = int(imu_cfg["adc_min_counts"])
        self.adc_max_counts = int(imu_cfg["adc_max_counts"])
        self.full_scale_counts = int(imu_cfg["dropout_full_scale_counts"])

        one_g = _vec(acc, "one_g_counts", 3)
        if np.any(one_g <= 0):
            raise ValueError("one_g_counts must be positive")
        self.accel_one_g_counts = one_g if q.scale_mismatch else np.full(3, one_g[2])
        self.accel_zero_counts = _vec(acc, "zero_counts", 3) if q.zero_offsets else np.zeros(3)
        self.accel_noise_counts = _vec(acc, "noise_counts", 3) if q.noise else np.zeros(3)

        c_p = _vec(gyr, "scale_deg_per_count_s2", 2)
        if np.any(c_p <= 0):
            raise ValueError("scale_deg_per_count_s2 must be positive")
        self.gyro_scale_deg_per_count_s2 = c_p if q.scale_mismatch else np.full(2, c_p[0])
        self.gyro_offset_counts = _vec(gyr, "offset_counts", 2) if q.gyro_offset else np.zeros(2)
        sens = np.asarray(gyr["g_sensitivity_counts_per_g"], dtype=float)
        if sens.shape != (2, 3):
            raise ValueError("g_sensitivity_counts_per_g must be 2x3")
        self.gyro_g_sensitivity = sens if q.gyro_offset_shift else np.zeros((2, 3))
        self.gyro_noise_counts = _vec(gyr, "noise_counts", 2) if q.noise else np.zeros(2)
        self.upright_f_imu_g = axes @ np.array([0.0, 0.0, 1.0])  # specific force at rest, upright

        _load_kernel()
        self._out = (np.empty(5), np.empty(5, dtype=np.int64))   # the kernel's outputs, reused
        self.zero_prob = float(drop.get("zero_prob", 0.0)) if q.dropouts else 0.0
        self.full_prob = float(drop.get("full_scale_prob", 0.0)) if q.dropouts else 0.0
        if not (0 <= self.zero_prob and 0 <= self.full_prob and self.zero_prob + self.full_prob <= 1):
            raise ValueError("dropout probabilities must be in [0, 1] and sum to at most 1")

    def _kernel_params(self) -> np.ndarray:
        """The true parameters as the kernel's one vector (built at the first conversion,
        as the Python before it cached them: later changes to the attributes are not seen)."""
        c = self.__dict__.get("_params")
        if c is None:
            c = self._params = _K.params_vector(
                self.imu_from_torso, self.accel_zero_counts, self.accel_one_g_counts, self.accel_noise_counts,
                self.gyro_offset_counts, self.gyro_g_sensitivity, self.upright_f_imu_g,
                self.gyro_scale_deg_per_count_s2, self.gyro_noise_counts, self.adc_min_counts,
                self.adc_max_counts, self.zero_prob, self.full_prob, self.full_scale_counts)
        return c

    def convert(self, specific_force_torso_m_s2, angular_accel_torso_rad_s2) -> tuple[int, ...]:
        """One conversion: (acc_x, acc_y, acc_z, gyro_x, gyro_y) signed counts, IMU axes.

        The arithmetic is one compiled call (:func:`robovie.sim.imu_kernel.convert_k`); the
        noise and dropout draws are this Generator's, in the same order as always: 3 then 2
        standard normals, then (dropouts on) 5 uniforms for which value and 5 for the sign."""
        f = np.ascontiguousarray(specific_force_torso_m_s2, dtype=np.float64)
        a = np.ascontiguousarray(angular_accel_torso_rad_s2, dtype=np.float64)
        k = _K
        if f.shape != (3,) or a.shape != (3,) or not k.finite6_k(f, a):
            raise ValueError("specific force and angular acceleration must be finite 3-vectors")
        P = self._kernel_params()
        # standard_normal(5) is standard_normal(3) then (2), random(10) random(5) twice: the
        # Generator fills arrays draw by draw (tests/unit/test_sim_imu_kernel.py checks the state)
        n = self.rng.standard_normal(5)
        dropouts = bool(self.zero_prob or self.full_prob)
        u = self.rng.random(10) if dropouts else _NO_DRAWS
        vals, out = self._out
        if not k.convert_k(f, a, n[:3], n[3:], u[:5], u[5:], dropouts, P, vals, out):
            for v in vals.tolist():
                round(v)               # a non-finite count: Python's own error, as before
        return tuple(out.tolist())

    def nominal_calibration(self) -> dict:
        """What a perfect §6.1.3 calibration of this board finds, in the calibration-file
        format (``[accel]``, ``[gyro]``). Misalignment and the offset shift are not in it."""
        return {
            "accel": {"zero_counts": self.accel_zero_counts.tolist(),
                      "one_g_counts": self.accel_one_g_counts.tolist()},
            "gyro": {"offset_counts": self.gyro_offset_counts.tolist(),
                     "scale_deg_per_count_s2": self.gyro_scale_deg_per_count_s2.tolist()},
        }


def accel_counts_to_torso_g(counts_xyz, calibration: dict, axes_in_torso) -> np.ndarray:
    """Calibrated accelerometer reading in g, torso axes (helper for tests and tools)."""
    c = np.asarray(counts_xyz, dtype=float)
    acc = calibration["accel"]
    f_imu = (c - np.asarray(acc["zero_counts"])) / np.asarray(acc["one_g_counts"])
    return np.asarray(axes_in_torso, dtype=float).T @ f_imu
