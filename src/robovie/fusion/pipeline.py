"""FusionCore: one raw VS-IX001 sample in, torso orientation out (pure, no bus).

Input dict (counts as read from the board, §4.2.3; ``t`` in seconds, any monotonic clock)::

    {"t", "acc_x_counts", "acc_y_counts", "acc_z_counts", "gyro_x_counts", "gyro_y_counts"}

Output dict (torso frame, ``robovie.frames`` conventions)::

    {"t", "quat_wxyz" (list of 4), "roll_deg", "pitch_deg", "gyro_x_rad_s", "gyro_y_rad_s",
     "quality", "drops" (per-axis drop counts so far)}

``quality`` (:class:`Quality`): ``ok``; ``initialising`` (no usable accelerometer sample
yet: the quaternion is the identity, do not act on it); ``reinitialised`` (Δt ≤ 0 or a gap
over ``max_gap_s``: attitude retaken from the accelerometer; walking, a gap up to
``bias.walking_hold_gap_s`` holds the attitude instead, rate restarted from 0, quality ``ok``);
``dropped_sample`` (one or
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
from robovie.frames import roll_pitch_from_quat
from robovie import jit
from robovie.fusion import conditioning, madgwick
from robovie.fusion import core_kernel as K
from robovie.fusion import load_fusion_config
from robovie.fusion.conditioning import GyroIntegrator, MovingAverageBias, RestDetector, TiltRateReference, check_mapping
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


class _Drops:
    """Per-axis drop counts so far (``counts``: a dict), read from the kernel's state."""

    def __init__(self, S):
        self._S = S

    @property
    def counts(self) -> dict:
        return {k: int(v) for k, v in zip(ACC_KEYS + GYRO_KEYS, self._S[K.C_DROPS:K.C_DROPS + 5].tolist())}


_AXES = ACC_KEYS + GYRO_KEYS
_QUALITIES = (Quality.OK, Quality.INITIALISING, Quality.REINITIALISED, Quality.DROPPED_SAMPLE, Quality.REJECTED)


class FusionCore:
    """One raw sample in, torso orientation out (module docstring).

    ``process(sample)`` is a thin adapter: the dict's numbers in, one call of the compiled
    per-sample kernel (robovie.fusion.core_kernel.process_k), the result dict out.
    ``process_batch`` runs the same kernel over arrays. The state lives in arrays this
    object owns; the stage objects (``filter``, ``gyro``, ``bias``, ``standing_bias``,
    ``tilt_rate``, ``rest``) are views over them.
    """

    def __init__(self, calibration: Calibration, imu_to_torso=None, config: dict | None = None):
        # what process() and reset() call from Python, loaded at the start (robovie/jit.py);
        # process_batch's kernel at its first call (offline)
        jit.load(K.process_k, madgwick.filter_quat, madgwick.filter_reset, conditioning.mavg_reset,
                 conditioning.tilt_rate_reset, conditioning.rest_reset)
        self.config = config or load_fusion_config()
        _check_sections(self.config)      # strict: the defaults live in defaults.toml only
        self.settings = FilterSettings.from_config(self.config)
        self.calibration = calibration
        M = self.config["imu_to_torso"]["matrix"] if imu_to_torso is None else imu_to_torso
        self.imu_to_torso = check_mapping(M)
        cond = self.config["conditioning"]
        b = self.config["bias"]
        r = self.config["rest"]
        nb, ns, nr = int(b["window_samples"]), int(b["standing_window_samples"]), int(r["window_samples"])
        for key, n in (("bias.window_samples", nb), ("bias.standing_window_samples", ns)):
            if n < 1:
                raise ValueError(f"{key} must be >= 1")
        self._S = np.zeros(K.S_SIZE)
        self._CP = np.zeros(K.CP_SIZE)
        self._BUF = np.zeros((K.buffer_rows(nb, ns, max(nr, 4)), 5))
        CP, S, BUF = self._CP, self._S, self._BUF
        self.drop_threshold_counts = float(cond["drop_threshold_counts"])
        self.adc_rail = ((float(cond["adc_min_counts"]), float(cond["adc_max_counts"]))
                         if cond["reject_adc_rail"] else None)
        CP[K.K_DROP_THR] = self.drop_threshold_counts
        CP[K.K_REJECT_RAIL] = 1.0 if self.adc_rail else 0.0
        CP[K.K_ADC_MIN], CP[K.K_ADC_MAX] = float(cond["adc_min_counts"]), float(cond["adc_max_counts"])
        # mounting correction (calibration [accel] mounting_rotvec_deg), applied to both
        # sensors of the board before the IMU → torso mapping
        self._imu_to_torso_corr = self.imu_to_torso @ calibration.mounting_correction()
        CP[K.K_M:K.K_M + 9] = self._imu_to_torso_corr.reshape(9)
        CP[K.K_ZERO:K.K_ZERO + 3] = np.asarray(calibration.acc_zero_counts, dtype=float)
        CP[K.K_ONEG:K.K_ONEG + 3] = np.asarray(calibration.acc_one_g_counts, dtype=float)
        self.filter = make_filter(self.settings)
        # a Δt longer than this (a USB stall under max_gap_s) advances the filter in equal
        # substeps with the sample held: one normalised-gradient step of 2β·Δt would
        # overshoot the accelerometer (β 0.3, a 60 ms stall: 2° on a still robot)
        self.max_step_s = self.settings.max_step_s
        self._max_gap_s = float(self.filter.max_gap_s)
        CP[K.K_MAX_STEP], CP[K.K_MAX_GAP] = self.max_step_s, self._max_gap_s
        # a (re)initialisation takes the attitude from one accelerometer sample: only from
        # one whose |a| is within this share of 1 g (a zero-Z dropout, §6.1.3, reads 0.2 g)
        self.init_acc_norm_tol = self.settings.init_acc_norm_tol
        self._one_g_counts = abs(float(calibration.acc_one_g_counts[2]))
        CP[K.K_INIT_TOL], CP[K.K_ONE_G] = self.init_acc_norm_tol, self._one_g_counts
        self.gyro = GyroIntegrator(calibration.gyro_offset_counts, calibration.gyro_scale_deg_per_count_s2,
                                   max_gap_s=self.filter.max_gap_s, leak_tau_s=b["leak_tau_s"],
                                   max_rate_deg_s=b["max_rate_deg_s"], max_dt_s=b["max_integration_dt_s"],
                                   state=S[K.S_GY:K.S_GY + K.GY_SIZE], params=CP[K.K_GY:K.K_GY + K.GYP_SIZE])
        # walking, a gap between max_gap_s and this holds the attitude instead of re-initialising
        # (core_kernel.process_k); 0 = off, every gap re-initialises
        if not b["walking_hold_gap_s"] >= 0.0:
            raise ValueError("bias.walking_hold_gap_s must be >= 0 (0: off)")
        CP[K.K_HOLD_GAP] = float(b["walking_hold_gap_s"])
        self.bias = MovingAverageBias(nb, n_axes=2, state=S[K.S_MB:K.S_MS], buffer=BUF[0:nb, :2])
        # walking: give back the part of the window mean that the accelerometer sees as rotation
        r_tr = nb + ns
        self.tilt_rate = (TiltRateReference(nb, state=S[K.S_TR:K.S_RS], buffer=BUF[r_tr:r_tr + 2 * nb, :4])
                          if b["keep_tilt_rate"] else None)
        self.standing_removal = bool(b["standing_removal"])
        self.standing_bias = MovingAverageBias(ns, n_axes=2, state=S[K.S_MS:K.S_TR], buffer=BUF[nb:nb + ns, :2])
        r_rs = r_tr + 2 * nb
        self.rest = (RestDetector(r["window_samples"], r["max_acc_std_counts"], r["max_gyro_std_counts"],
                                  r["max_norm_dev"], abs(calibration.acc_one_g_counts[2]),
                                  r["max_acc_drift_counts"], state=S[K.S_RS:K.C_OM],
                                  params=CP[K.K_RS:K.K_RS + K.RSP_SIZE], buffer=BUF[r_rs:r_rs + nr, :5])
                     if r["enabled"] else None)
        self.recover_error_rad = math.radians(float(r["recover_error_deg"]))
        # a zero-valued accelerometer axis is a dropout (§6.1.3), not a reading: the thesis leaves
        # it to the Madgwick step's bounded correction; the tilt EKF's correction is linear in the
        # residual, so one such sample (|a| ≈ 0.16 g) would move it by degrees. Skipped (counted).
        self.skip_zero_accel = bool(cond["skip_zero_accel"])
        CP[K.K_SKIP_ZERO] = 1.0 if self.skip_zero_accel else 0.0
        CP[K.K_STANDING_REMOVAL] = 1.0 if self.standing_removal else 0.0
        CP[K.K_RECOVER] = self.recover_error_rad
        CP[K.K_HAS_TR] = 1.0 if self.tilt_rate is not None else 0.0
        CP[K.K_HAS_REST] = 1.0 if self.rest is not None else 0.0
        CP[K.K_NB], CP[K.K_NS], CP[K.K_NR] = nb, ns, nr
        # the walk's own torso acceleration, subtracted from the accelerometer before the filter
        # (conditioning.walk_accel_comp; the caller that knows the walk's phase sets it per sample,
        # set_walk_accel; robovie.stages.fusion)
        self.walk_accel_comp = bool(cond["walk_accel_comp"])
        CP[K.K_ACC_COMP] = 1.0 if self.walk_accel_comp else 0.0
        self.drops = _Drops(S)
        # the visual gyroscope (robovie.stages.fusion): its bias is removed before the filter,
        # and it keeps the history of the filter's estimates (attach_vgyro)
        self.vgyro = None
        n_hist = math.ceil(self._max_gap_s / self.max_step_s) + 2 if self.max_step_s > 0.0 else 2
        self._OUT = np.zeros(K.O_HIST + K.O_HIST_ROW * n_hist)
        self._bias_mode = "standing"
        self.set_bias_mode(self.config["bias"]["mode"])
        self._last = None
        self._built = True

    # copied into the kernel's arrays (or handed to it) at construction: replacing one afterwards
    # would change nothing the kernel computes, so it is refused
    _FIXED = frozenset({"config", "settings", "calibration", "imu_to_torso", "drop_threshold_counts", "adc_rail",
                        "filter", "max_step_s", "init_acc_norm_tol", "gyro", "bias", "tilt_rate", "standing_removal",
                        "standing_bias", "rest", "recover_error_rad", "skip_zero_accel", "drops",
                        "walk_accel_comp"})

    def __setattr__(self, name, value):
        if name in self._FIXED and getattr(self, "_built", False):
            raise AttributeError(f"FusionCore.{name} is fixed at construction (build a FusionCore with another config)")
        object.__setattr__(self, name, value)

    @property
    def counters(self) -> dict:
        return {k: int(v) for k, v in zip(K.COUNTERS, self._S[K.C_COUNT:K.C_COUNT + 5].tolist())}

    def attach_vgyro(self, vgyro) -> None:
        """Run the filter through ``vgyro`` (a VisualGyroFilter over this core's filter)."""
        if vgyro.filter is not self.filter:
            raise ValueError("the visual gyroscope must wrap this core's filter")
        self.vgyro = vgyro
        self._CP[K.K_VG_ON] = 1.0
        self._CP[K.K_VG_HEADING_FREE] = 1.0 if vgyro.heading_free else 0.0

    def set_walk_accel(self, acc_torso_g) -> None:
        """The torso's predicted linear acceleration (torso frame, in g) for the next samples:
        subtracted from the accelerometer before the filter (conditioning.walk_accel_comp on;
        zeros = nothing subtracted). Held until set again."""
        if not self.walk_accel_comp:
            raise ValueError("conditioning.walk_accel_comp is off: nothing would be subtracted")
        a0, a1, a2 = (float(v) for v in acc_torso_g)
        g = self._one_g_counts          # the kernel's accelerometer unit (Z counts, condition_accel_k)
        self._S[K.C_ACC_COMP], self._S[K.C_ACC_COMP + 1], self._S[K.C_ACC_COMP + 2] = a0 * g, a1 * g, a2 * g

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
        self._CP[K.K_WALKING] = 1.0 if mode == "walking" else 0.0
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
            # walking, roll may trust the gyro more than pitch: the lateral sway is the largest
            # accelerometer error, a tilting plane's pitch must still be followed (issue 19)
            self.filter.roll_beta_ratio = s.tilt_beta_walking_roll_ratio if mode == "walking" else 1.0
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
        self._S[K.C_HAS_LAST] = 0.0
        self._last = None

    @property
    def at_rest(self) -> bool:
        return self.rest is not None and self.rest.at_rest

    @property
    def _omega_torso(self) -> np.ndarray:
        return self._S[K.C_OM:K.C_OM + 3].copy()

    def _result(self, t, quality):
        q = self.filter.quat
        roll, pitch = roll_pitch_from_quat(q)
        w = self._S
        return {"t": t, "quat_wxyz": q.tolist(), "roll_deg": math.degrees(roll),
                "pitch_deg": math.degrees(pitch), "gyro_x_rad_s": float(w[K.C_OM]),
                "gyro_y_rad_s": float(w[K.C_OM + 1]), "quality": quality, "drops": self.drops.counts}

    def process(self, sample: dict) -> dict:
        try:
            t = float(sample["t"])
            ax, ay, az = float(sample["acc_x_counts"]), float(sample["acc_y_counts"]), float(sample["acc_z_counts"])
            gx, gy = float(sample["gyro_x_counts"]), float(sample["gyro_y_counts"])
        except (KeyError, TypeError, ValueError):
            return self._rejected(sample)
        if not math.isfinite(t):
            return self._rejected(sample)
        vg = self.vgyro
        if vg is not None:
            self._S[K.C_VG_BIAS:K.C_VG_BIAS + 3] = vg.bias_rad_s
        f = self.filter
        OUT = self._OUT
        code = K.process_k(t, ax, ay, az, gx, gy, f._F, f._FP, f._P, self._S, self._BUF, self._CP, OUT)
        if vg is not None:
            for k in range(int(OUT[K.O_NHIST])):
                i = K.O_HIST + K.O_HIST_ROW * k
                vg.record(float(OUT[i]), OUT[i + 1:i + 5].copy())
        if code == K.Q_REJECTED:
            return self._rejected(sample)
        o = OUT[:K.O_NHIST].tolist()
        self._last = {"t": t, "quat_wxyz": o[0:4], "roll_deg": o[4], "pitch_deg": o[5],
                      "gyro_x_rad_s": o[6], "gyro_y_rad_s": o[7], "quality": _QUALITIES[code],
                      "drops": dict(zip(_AXES, map(int, o[8:13])))}
        return self._last

    def process_batch(self, t, acc_counts, gyro_counts) -> dict:
        """``process`` over arrays, in one compiled loop: ``t`` (n,), ``acc_counts`` (n, 3),
        ``gyro_counts`` (n, 2) → ``{"quat_wxyz" (n, 4), "roll_deg", "pitch_deg" (n,),
        "gyro_rad_s" (n, 2: torso x, y), "quality" (n,) codes (index into QUALITIES),
        "drops" (n, 5: per axis so far, ACC_KEYS + GYRO_KEYS)}``, sample for sample what
        ``process`` returns (a non-finite t is a rejected row, repeating the last result)."""
        if self.vgyro is not None:
            raise ValueError("process_batch runs without the visual gyroscope (a live-only input)")
        t = np.ascontiguousarray(t, dtype=float).reshape(-1)
        acc = np.ascontiguousarray(acc_counts, dtype=float)
        gyr = np.ascontiguousarray(gyro_counts, dtype=float)
        n = t.shape[0]
        if acc.shape != (n, 3) or gyr.shape != (n, 2):
            raise ValueError(f"expected acc_counts ({n}, 3) and gyro_counts ({n}, 2), got {acc.shape}, {gyr.shape}")
        out = {"quat_wxyz": np.empty((n, 4)), "roll_deg": np.empty(n), "pitch_deg": np.empty(n),
               "gyro_rad_s": np.empty((n, 2)), "quality": np.empty(n, dtype=np.int64), "drops": np.empty((n, 5))}
        K.process_batch_k(t, acc, gyr, self.filter._F, self.filter._FP, self.filter._P, self._S, self._BUF,
                          self._CP, self._OUT, out["quat_wxyz"], out["roll_deg"], out["pitch_deg"],
                          out["gyro_rad_s"], out["quality"], out["drops"])
        if n and out["quality"][-1] != K.Q_REJECTED:
            self._last = self._result(float(t[-1]), _QUALITIES[int(out["quality"][-1])])
        return out

    def _rejected(self, sample):
        t = sample.get("t") if isinstance(sample, dict) else None
        if self._last is None:
            res = self._result(t, Quality.REJECTED)
        else:
            res = dict(self._last, quality=Quality.REJECTED)
        return res


QUALITIES = _QUALITIES
