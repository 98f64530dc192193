"""Tilt EKF for a 2-axis gyro (mode ``tilt``): gravity direction + the missing z rate.

The inclination only depends on the gravity direction in the sensor frame, ``g`` ("up",
unit, the third row of ``quat_to_matrix(q)``), which moves as ``ġ = −ω × g``. The board has
no z gyro, but ω_z moves ``g`` by ``−ω_z (e_z × g) = ω_z (g_y, −g_x, 0)``: whenever the sensor
is tilted, the accelerometer sees the z rate, and where it does not (upright) ω_z does not
move the inclination either. This filter estimates both, as a small extended Kalman filter:

* state ``g`` on the unit sphere (error: a sensor-frame rotation vector δ, ``g_true = g + δ × g``;
  its component along ``g`` is meaningless and projected out of the covariance) and ``ω_z``
  (a first-order Gauss–Markov process: random walk ``wz_noise`` with decay ``wz_tau_s``);
* prediction with the measured x/y rates and the estimated ω_z; the x/y gyro error density is
  β/√¾ (Madgwick 2010 defines β = √¾·ω̃_β, the gyro measurement error), so β keeps its meaning:
  a larger β trusts the accelerometer more (the pipeline's standing/walking β switch, §6.2.5);
* measurement: the normalised accelerometer (optionally low-passed in the almost-inertial
  frame of a strapdown integration with the estimated ω_z, ``acc_lp_tau_s``), noise density
  ``acc_noise`` inflated by ``1 + acc_dev_gain·| |a|/g − 1 |`` (linear acceleration changes |a|);
  with ``acc_vector_mean`` the residual is taken from a/g instead of the direction a/|a|, so
  each sample counts in proportion to |a|: the filter then converges to the direction of the
  mean specific force (gravity, when the linear acceleration averages out over a step), not
  to the mean of the directions, which is biased when |a| and direction are correlated (a
  heel strike's vertical spike comes with its fore-aft lobe).

The output quaternion is heading-free (a pure swing, as in ``projected``). Everything else
(per-sample Δt, gaps, input checks, rest detection with gyro-bias learning, the fast initial
gain ramp — here a factor on the accelerometer information) is the :class:`OrientationFilter`'s.
Pure core, no I/O.
"""
from __future__ import annotations

import numpy as np

from robovie.fusion.madgwick import (F_ACC_REJ, F_G, F_WZ, P_T_ACCN, P_T_DEVG, P_T_REJ, P_T_VMEAN, P_T_WZMAX,
                                     P_T_WZN, P_T_WZTAU, _STEPS, OrientationFilter)
from robovie.fusion.settings import FilterSettings
# the EKF's compiled arithmetic (its only source), importable from here as before
from robovie.fusion.tilt_ekf import _ERRORS, _advance_kernel, _project, _rodrigues, _tangent_basis  # noqa: F401


class TiltFilter(OrientationFilter):
    """EKF on (gravity direction, sensor-z rate) for a gyro without a z axis; mode ``tilt``.

    From the ``tilt_*`` settings: ``acc_noise`` (rad·√s): accelerometer direction noise density;
    ``wz_noise`` (rad/s/√s): ω_z random-walk density; ``wz_tau_s``: ω_z decays to 0 with this time
    constant where the accelerometer cannot see it (0 = pure random walk); ``acc_dev_gain``:
    measurement-noise inflation per unit of | |a|/g − 1 |; ``wz_max_rad_s``: bound on |ω_z|;
    ``acc_vector_mean``: weigh each accelerometer sample by |a|/g (module docstring). The gyro's
    z input is ignored (the board has none). The shared settings: :class:`OrientationFilter`.

    The update is OrientationFilter's compiled one (mode code tilt: the EKF step of
    tilt_ekf.py, the fast initial ramp only ever raising β, the strapdown low-pass turning
    with the estimated ω_z); this class checks and stores the tilt keys.
    """

    def __init__(self, settings: FilterSettings):
        """Every parameter from ``settings`` (the ``tilt_*`` keys and the shared ones of
        defaults.toml [filter]); build it with ``robovie.fusion.factory.make_filter``."""
        s = settings
        if s.mode != "tilt":
            raise ValueError(f"TiltFilter is mode tilt, not {s.mode!r}")
        for k in ("gravity_rate_gain", "bias_gain_zeta"):      # the Madgwick modes' keys
            if getattr(s, k):
                raise ValueError(f"{k} is not used by the tilt mode")
        self.acc_noise = s.tilt_acc_noise
        self.wz_noise = s.tilt_wz_noise
        self.wz_tau_s = s.tilt_wz_tau_s
        self.acc_dev_gain = s.tilt_acc_dev_gain
        self.wz_max_rad_s = s.tilt_wz_max_rad_s
        self.acc_reject_dev = s.tilt_acc_reject_dev
        self.acc_vector_mean = s.tilt_acc_vector_mean
        if not self.acc_reject_dev >= 0.0:
            raise ValueError("acc_reject_dev must be finite and >= 0")
        if not (self.acc_noise > 0.0 and self.wz_noise >= 0.0 and self.wz_tau_s >= 0.0
                and self.acc_dev_gain >= 0.0 and self.wz_max_rad_s > 0.0):
            raise ValueError("acc_noise > 0; wz_noise, wz_tau_s, acc_dev_gain >= 0; wz_max_rad_s > 0 (finite)")
        self._configure(s, s.tilt_acc_lp_tau_s)
        FP = self._FP
        FP[P_T_ACCN], FP[P_T_WZN], FP[P_T_WZTAU] = self.acc_noise, self.wz_noise, self.wz_tau_s
        FP[P_T_DEVG], FP[P_T_WZMAX], FP[P_T_REJ] = self.acc_dev_gain, self.wz_max_rad_s, self.acc_reject_dev
        FP[P_T_VMEAN] = 1.0 if self.acc_vector_mean else 0.0
        self._step = _STEPS["projected"]      # the gyro-only step (ζ is refused above, so unused)
        self.reset()
        self._built = True

    # -- state: g (unit, sensor frame), ω_z, covariance P (4x4: δ, ω_z) --
    @property
    def _g(self):
        return tuple(self._F[F_G:F_G + 3].tolist())

    @property
    def gravity(self) -> np.ndarray:
        """Estimated up direction in the sensor frame (unit)."""
        return self._F[F_G:F_G + 3].copy()

    @property
    def wz(self) -> float:
        return float(self._F[F_WZ])

    @wz.setter
    def wz(self, value: float) -> None:
        self._F[F_WZ] = float(value)

    @property
    def acc_rejected(self) -> int:
        return int(self._F[F_ACC_REJ])
