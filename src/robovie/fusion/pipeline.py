"""FusionCore: one raw VS-IX001 sample in, torso orientation out (pure, no bus).

Input dict (counts as read from the board, §4.2.3; ``t`` in seconds, any monotonic clock)::

    {"t", "acc_x_counts", "acc_y_counts", "acc_z_counts", "gyro_x_counts", "gyro_y_counts"}

Output dict (torso frame, ``robovie.frames`` conventions)::

    {"t", "quat_wxyz" (list of 4), "roll_deg", "pitch_deg", "gyro_x_rad_s", "gyro_y_rad_s",
     "quality", "drops" (per-axis drop counts so far)}

``quality`` (:class:`Quality`): ``ok``; ``initialising`` (no usable accelerometer sample
yet: the quaternion is the identity, do not act on it); ``reinitialised`` (Δt ≤ 0 or a gap
over ``max_gap_s``: attitude retaken from the accelerometer); ``dropped_sample`` (one or
more axes were failed reads, > 6000 counts, §6.1.3: gyro axes hold their velocity, a
dropped accelerometer axis skips the correction, the estimate is gyro-propagated);
``rejected`` (non-finite time or missing keys: nothing changed, last estimate repeated).

Config (``load_fusion_config()``): every key of the ``filter`` (as
:class:`~robovie.fusion.settings.FilterSettings`), ``conditioning``, ``bias`` and ``rest``
sections, read strictly (a missing key is an error: no defaults in code), and
``imu_to_torso.matrix`` (overridden by the ``imu_to_torso`` arg).
"""
from __future__ import annotations

import math
from enum import Enum

import numpy as np

from robovie.calibration import Calibration
from robovie.frames import quat_to_matrix, roll_pitch_from_quat
from robovie.fusion import load_fusion_config
from robovie.fusion.conditioning import (DropCounter, GyroIntegrator, MovingAverageBias, RestDetector,
                                         TiltRateReference, adc_rail_ok, check_mapping, condition_accel)
from robovie.fusion.factory import make_filter
from robovie.fusion.settings import FilterSettings

ACC_KEYS = ("acc_x_counts", "acc_y_counts", "acc_z_counts")
GYRO_KEYS = ("gyro_x_counts", "gyro_y_counts")
BIAS_MODES = ("standing", "walking")


class Quality(str, Enum):
    OK = "ok"
    INITIALISING = "initialising"
    REINITIALISED = "reinitialised"
    DROPPED_SAMPLE = "dropped_sample"
    REJECTED = "rejected"

    def __str__(self):
        return self.value


# the sections FusionCore reads besides [filter] (FilterSettings): every key of defaults.toml
# required, no other (a fallback in code would be a second default)
_SECTIONS = ("conditioning", "bias", "rest")


def _check_sections(config: dict) -> None:
    from robovie.config import ConfigError, load_toml
    from robovie.fusion import DEFAULTS_PATH
    shipped = load_toml(DEFAULTS_PATH)
    for sec in _SECTIONS + ("imu_to_torso",):
        if sec not in config:
            raise ConfigError(sec, "missing section")
    for sec in _SECTIONS:
        missing = [k for k in shipped[sec] if k not in config[sec]]
        unknown = [k for k in config[sec] if k not in shipped[sec]]
        if missing:
            raise ConfigError(f"{sec}.{missing[0]}", "missing (every key of defaults.toml is required)")
        if unknown:
            raise ConfigError(f"{sec}.{unknown[0]}", "unknown key (not in defaults.toml)")


class FusionCore:
    def __init__(self, calibration: Calibration, imu_to_torso=None, config: dict | None = None):
        self.config = config or load_fusion_config()
        _check_sections(self.config)      # strict: the defaults live in defaults.toml only
        self.settings = FilterSettings.from_config(self.config)
        self.calibration = calibration
        M = self.config["imu_to_torso"]["matrix"] if imu_to_torso is None else imu_to_torso
        self.imu_to_torso = check_mapping(M)
        cond = self.config["conditioning"]
        self.drop_threshold_counts = float(cond["drop_threshold_counts"])
        self.adc_rail = ((float(cond["adc_min_counts"]), float(cond["adc_max_counts"]))
                         if cond["reject_adc_rail"] else None)
        # mounting correction (calibration [accel] mounting_rotvec_deg), applied to both
        # sensors of the board before the IMU → torso mapping
        self._imu_to_torso_corr = self.imu_to_torso @ calibration.mounting_correction()
        self.filter = make_filter(self.settings)
        # a Δt longer than this (a USB stall under max_gap_s) advances the filter in equal
        # substeps with the sample held: one normalised-gradient step of 2β·Δt would
        # overshoot the accelerometer (β 0.3, a 60 ms stall: 2° on a still robot)
        self.max_step_s = self.settings.max_step_s
        self._max_gap_s = float(self.filter.max_gap_s)
        # a (re)initialisation takes the attitude from one accelerometer sample: only from
        # one whose |a| is within this share of 1 g (a zero-Z dropout, §6.1.3, reads 0.2 g)
        self.init_acc_norm_tol = self.settings.init_acc_norm_tol
        self._one_g_counts = abs(float(calibration.acc_one_g_counts[2]))
        b = self.config["bias"]
        self.gyro = GyroIntegrator(calibration.gyro_offset_counts, calibration.gyro_scale_deg_per_count_s2,
                                   max_gap_s=self.filter.max_gap_s, leak_tau_s=b["leak_tau_s"],
                                   max_rate_deg_s=b["max_rate_deg_s"])
        self.bias = MovingAverageBias(b["window_samples"], n_axes=2)
        # walking: give back the part of the window mean that the accelerometer sees as rotation
        self.tilt_rate = TiltRateReference(b["window_samples"]) if b["keep_tilt_rate"] else None
        self.standing_removal = bool(b["standing_removal"])
        self.standing_bias = MovingAverageBias(b["standing_window_samples"], n_axes=2)
        r = self.config["rest"]
        self.rest = (RestDetector(r["window_samples"], r["max_acc_std_counts"], r["max_gyro_std_counts"],
                                  r["max_norm_dev"], abs(calibration.acc_one_g_counts[2]),
                                  r["max_acc_drift_counts"])
                     if r["enabled"] else None)
        self.recover_error_rad = math.radians(float(r["recover_error_deg"]))
        # a zero-valued accelerometer axis is a dropout (§6.1.3), not a reading: the thesis leaves
        # it to the Madgwick step's bounded correction; the tilt EKF's correction is linear in the
        # residual, so one such sample (|a| ≈ 0.16 g) would move it by degrees. Skipped (counted).
        self.skip_zero_accel = bool(cond["skip_zero_accel"])
        self.counters = {"rest_samples": 0, "recoveries": 0, "adc_rail": 0, "acc_zero": 0, "init_refused": 0}
        self.drops = DropCounter(ACC_KEYS + GYRO_KEYS)
        self._bias_mode = "standing"
        self.set_bias_mode(self.config["bias"]["mode"])
        self._last = None

    # -- mode switch (§8.2.2: walking needs the moving-average bias removal) --
    @property
    def bias_mode(self) -> str:
        return self._bias_mode

    def set_bias_mode(self, mode: str) -> None:
        if mode not in BIAS_MODES:
            raise ValueError(f"bias mode must be one of {BIAS_MODES}")
        # both moving averages run on every sample, so a switch is seamless (a fresh
        # window would high-pass the first samples after it to nothing)
        self._bias_mode = mode
        # §6.2.5: the thesis raised β for the irregular VS-IX001 gyro. Standing there is no
        # moving-average removal to bound the integrated rate, so USB stalls leave a rate
        # error that only a stronger accelerometer pull holds (filter.beta_standing);
        # walking keeps the low β, which rejects the step accelerations.
        s = self.settings
        walking_beta, standing_beta = s.beta, s.beta_standing
        if s.mode == "tilt":
            # in the tilt EKF β is a noise density (proportional correction), not Madgwick's bounded
            # correction rate: the same rate error needs a wider band to leave a small offset
            standing_beta, walking_beta = s.tilt_beta_standing, s.tilt_beta_walking
        self.filter.beta = walking_beta if mode == "walking" else standing_beta
        b = self.config["bias"]
        self.gyro.leak_tau_s = float(b["walking_leak_tau_s"] if mode == "walking" else b["leak_tau_s"])

    def reset(self) -> None:
        self.filter.reset()
        self.gyro.reset()
        self.bias.reset()
        self.standing_bias.reset()
        if self.tilt_rate is not None:
            self.tilt_rate.reset()
        if self.rest is not None:
            self.rest.reset()
        self._last = None

    @property
    def at_rest(self) -> bool:
        return self.rest is not None and self.rest.at_rest

    def _result(self, t, quality):
        q = self.filter.quat
        roll, pitch = roll_pitch_from_quat(q)
        w = self._omega_torso
        return {"t": t, "quat_wxyz": q.tolist(), "roll_deg": math.degrees(roll),
                "pitch_deg": math.degrees(pitch), "gyro_x_rad_s": float(w[0]),
                "gyro_y_rad_s": float(w[1]), "quality": quality, "drops": dict(self.drops.counts)}

    _omega_torso = np.zeros(3)

    def process(self, sample: dict) -> dict:
        try:
            t = float(sample["t"])
            acc = [float(sample[k]) for k in ACC_KEYS]
            gyr = [float(sample[k]) for k in GYRO_KEYS]
        except (KeyError, TypeError, ValueError):
            return self._rejected(sample)
        if not math.isfinite(t):
            return self._rejected(sample)
        thr = self.drop_threshold_counts
        acc_ok = [self._check(k, v, thr) for k, v in zip(ACC_KEYS, acc)]
        gyr_ok = [self._check(k, v, thr) for k, v in zip(GYRO_KEYS, gyr)]
        dropped = not (all(acc_ok) and all(gyr_ok))
        a_imu = (condition_accel(acc, self.calibration.acc_zero_counts, self.calibration.acc_one_g_counts)
                 if all(acc_ok) else None)

        # rest detector (accelerometer samples with an exact-zero dropout left out)
        if self.rest is not None and a_imu is not None and all(gyr_ok) and all(v != 0.0 for v in acc):
            self.rest.update(a_imu, gyr)
        at_rest = self.at_rest

        # gyro: offset, one integration (§6.1.3), moving-average bias removal (§8.2.2:
        # walking; standing too unless standing_removal is off, the thesis' path)
        omega_deg_s = self.gyro.update(t, [v if ok else 0.0 for v, ok in zip(gyr, gyr_ok)], valid=gyr_ok)
        if at_rest:   # still: the true rate is 0, whatever the integration accumulated
            self.gyro.reset(np.zeros(2))
            self.gyro.t_s = t
            omega_deg_s = np.zeros(2)
            self.counters["rest_samples"] += 1
        w_walk = self.bias.update(omega_deg_s)
        if self.tilt_rate is not None:
            a_dir = a_imu if a_imu is not None and all(v != 0.0 for v in acc) else None
            w_walk = w_walk + self.tilt_rate.update(t, a_dir)
        w_stand = self.standing_bias.update(omega_deg_s)
        if self._bias_mode == "walking":
            omega_deg_s = w_walk
        elif self.standing_removal:
            omega_deg_s = w_stand
        if at_rest:
            omega_deg_s = np.zeros(2)
        omega_imu = np.radians([omega_deg_s[0], omega_deg_s[1], 0.0])
        self._omega_torso = self._imu_to_torso_corr @ omega_imu

        if a_imu is not None and self.skip_zero_accel and any(v == 0.0 for v in acc):
            self.counters["acc_zero"] += 1
            a_imu = None      # no correction from this sample, gyro propagation only
        if a_imu is not None:
            a_torso = self._imu_to_torso_corr @ a_imu
        else:
            a_torso = (0.0, 0.0, 0.0)  # zero norm: the filter skips the correction
        if at_rest and self.recover_error_rad > 0.0 and self.filter.initialised and a_imu is not None:
            # recovery: at rest the accelerometer is the truth; far from it → fast gain again
            g_est = quat_to_matrix(self.filter.quat)[2, :]
            n = float(np.linalg.norm(a_torso))
            if n > 0 and math.acos(max(-1.0, min(1.0, float(g_est @ a_torso) / n))) > self.recover_error_rad:
                if getattr(self.filter, "_boost_t0", None) is None:
                    self.filter.boost()
                    self.counters["recoveries"] += 1
        self._update_filter(t, self._omega_torso, a_torso)
        st = self.filter.status
        if st == "rejected":
            return self._rejected(sample)
        if st == "initialising":
            quality = Quality.INITIALISING
        elif st == "reinitialised":
            quality = Quality.REINITIALISED
            self.gyro.reset()     # the integrated velocity is meaningless across a gap
            self.bias.reset()
            self.standing_bias.reset()
            if self.tilt_rate is not None:
                self.tilt_rate.reset()
        elif dropped:
            quality = Quality.DROPPED_SAMPLE
        else:
            quality = Quality.OK
        self._last = self._result(t, quality)
        return self._last

    def _update_filter(self, t: float, omega_torso, a_torso) -> None:
        t0 = self.filter.t_s if self.filter.initialised else None
        gap = t0 is None or not 0.0 < t - t0 <= self._max_gap_s
        if gap and self.init_acc_norm_tol > 0.0:
            n = float(np.linalg.norm(a_torso)) / self._one_g_counts
            if n > 0.0 and not abs(n - 1.0) <= self.init_acc_norm_tol:
                # not from this one: the filter holds its estimate (or keeps initialising)
                a_torso = (0.0, 0.0, 0.0)
                self.counters["init_refused"] += 1
        h = self.max_step_s
        if h > 0.0 and not gap and t - t0 > h:
            n_steps = math.ceil((t - t0) / h)
            for k in range(1, n_steps):
                self.filter.update(t0 + (t - t0) * k / n_steps, omega_torso, a_torso)
        self.filter.update(t, omega_torso, a_torso)

    def _check(self, axis: str, value: float, thr: float) -> bool:
        ok = self.drops.check(axis, value, thr)
        if ok and self.adc_rail is not None and not adc_rail_ok(value, *self.adc_rail):
            self.drops.counts[axis] += 1
            self.counters["adc_rail"] += 1
            return False
        return ok

    def _rejected(self, sample):
        t = sample.get("t") if isinstance(sample, dict) else None
        if self._last is None:
            res = self._result(t, Quality.REJECTED)
        else:
            res = dict(self._last, quality=Quality.REJECTED)
        return res
