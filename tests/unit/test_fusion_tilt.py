"""Tilt EKF (mode ``tilt``, 2-axis gyro: gravity direction + the missing z rate) and the
Madgwick inertial-frame accelerometer low-pass (``filter.acc_lp_tau_s``)."""
import math

import numpy as np
import pytest
from filter_strategies import steps
from hypothesis import given, settings, strategies as st

from robovie.calibration import Calibration
from robovie.frames import quat_from_roll_pitch, quat_to_matrix, remove_heading, roll_pitch_from_quat
from robovie.fusion import load_fusion_config
from robovie.fusion.factory import make_filter
from robovie.fusion.settings import FILTER_MODES, filter_settings
from filter_builders import plain, plain_tilt
from robovie.fusion.pipeline import FusionCore, Quality
from robovie.fusion.tilt import TiltFilter


def up(q):
    return quat_to_matrix(q)[2, :]


def angle_deg(u, v):
    u, v = np.asarray(u, float), np.asarray(v, float)
    return math.degrees(math.acos(np.clip(u @ v / (np.linalg.norm(u) * np.linalg.norm(v)), -1.0, 1.0)))


def spin_about_sensor_z(q0, rate, dt, n):
    """Truth quaternions of a sensor turning about its own z axis at ``rate`` (q ⊗ [0,0,0,1])."""
    qt = np.asarray(q0, float).copy()
    out = []
    for _ in range(n):
        qt = qt + 0.5 * dt * rate * np.array([-qt[3], qt[2], -qt[1], qt[0]])
        qt = qt / np.linalg.norm(qt)
        out.append(qt.copy())
    return out


# ---- the missing z rate ------------------------------------------------------------------

def test_tilt_estimates_the_missing_z_rate_from_the_gravity_motion():
    """Tilted 40°, turning about the sensor z axis at 0.8 rad/s, no z gyro: the gravity
    direction circles in the sensor frame; the EKF learns ω_z from it and tracks g far
    better than the projected Madgwick mode, which has no z rate."""
    dt = 0.005
    truth = spin_about_sensor_z(remove_heading(quat_from_roll_pitch(math.radians(40), 0.0)), 0.8, dt, 2000)
    rng = np.random.default_rng(3)
    tilt = plain_tilt(beta=0.05, max_gap_s=1.0)
    proj = plain("projected", beta=0.05, max_gap_s=1.0)
    e_tilt, e_proj = [], []
    for i, qt in enumerate(truth):
        g_s = up(qt)
        acc = 9.81 * g_s + rng.normal(0, 0.05, 3)
        tilt.update(i * dt, [0.0, 0.0, 0.0], acc)
        proj.update(i * dt, [0.0, 0.0, 0.0], acc)
        if i > 1000:
            e_tilt.append(angle_deg(up(tilt.quat), g_s))
            e_proj.append(angle_deg(up(proj.quat), g_s))
    print(f"tilt: wz {tilt.wz:.3f}, mean/max error {np.mean(e_tilt):.2f}/{max(e_tilt):.2f} deg; "
          f"projected {np.mean(e_proj):.2f} deg")
    assert 0.3 < tilt.wz < 0.85          # the Gauss–Markov prior (wz_tau_s) pulls it towards 0
    assert max(e_tilt) < 3.0            # steady lag of that prior at 0.8 rad/s, 40° tilt: 2.3°
    assert np.mean(e_tilt) < 0.2 * np.mean(e_proj)


def test_tilt_z_rate_converges_to_the_truth_as_a_random_walk():
    dt = 0.005
    truth = spin_about_sensor_z(remove_heading(quat_from_roll_pitch(math.radians(40), 0.0)), 0.8, dt, 2000)
    f = plain_tilt(beta=0.05, max_gap_s=1.0, tilt_wz_tau_s=0.0)
    for i, qt in enumerate(truth):
        f.update(i * dt, [0.0, 0.0, 0.0], 9.81 * up(qt))
    assert abs(f.wz - 0.8) < 0.02
    assert angle_deg(up(f.quat), up(truth[-1])) < 0.1


def test_tilt_ignores_the_z_gyro_input():
    a = plain_tilt(beta=0.05, max_gap_s=1.0)
    b = plain_tilt(beta=0.05, max_gap_s=1.0)
    acc = 9.81 * up(remove_heading(quat_from_roll_pitch(0.3, -0.2)))
    for i in range(200):
        qa = a.update(i * 0.005, [0.1, -0.05, 0.0], acc)
        qb = b.update(i * 0.005, [0.1, -0.05, 5.0], acc)
    assert np.array_equal(qa, qb)


def test_upright_z_rate_is_unobservable_and_decays():
    """Upright, ω_z does not move g: the estimate has nothing to learn and decays to 0."""
    f = plain_tilt(beta=0.05, max_gap_s=1.0, tilt_wz_tau_s=0.5)
    f.update(0.0, [0, 0, 0], [0, 0, 9.81])
    f.wz = 2.0
    for i in range(1, 800):
        f.update(i * 0.005, [0, 0, 0], [0, 0, 9.81])
    assert abs(f.wz) < 0.01
    assert angle_deg(up(f.quat), [0, 0, 1]) < 1e-6


# ---- gains, convergence ------------------------------------------------------------------

@pytest.mark.parametrize("roll,pitch", [(0.4, -0.3), (-1.2, 0.5), (2.6, 0.2)])
def test_initial_attitude_from_accelerometer_and_no_heading(roll, pitch):
    q_true = remove_heading(quat_from_roll_pitch(roll, pitch))
    f = plain_tilt()
    q = f.update(0.0, [0.0, 0.0, 0.0], 9.81 * up(q_true))
    assert f.status == "initialised" and f.mode == "tilt"
    assert np.allclose(up(q), up(q_true), atol=1e-9)
    assert q[3] == 0.0


def test_larger_beta_trusts_the_accelerometer_more():
    """β is Madgwick's gyro error (√¾·ω̃_β): a larger β converges faster from a wrong start."""
    q_true = remove_heading(quat_from_roll_pitch(0.5, -0.4))
    err = {}
    for beta in (0.02, 0.3):
        f = plain_tilt(beta=beta, max_gap_s=1.0)
        f.update(0.0, [0, 0, 0], [0.0, 0.0, 1.0])   # starts level
        for i in range(1, 200):
            q = f.update(i * 0.005, [0, 0, 0], up(q_true))
        err[beta] = angle_deg(up(q), up(q_true))
    assert err[0.3] < 0.5 * err[0.02]
    f = plain_tilt(beta=0.3, max_gap_s=1.0)
    f.update(0.0, [0, 0, 0], [0.0, 0.0, 1.0])
    for i in range(1, 3000):
        q = f.update(i * 0.005, [0, 0, 0], up(q_true))
    assert angle_deg(up(q), up(q_true)) < 0.2


def test_gyro_only_propagation_follows_a_roll_rate():
    f = plain_tilt(beta=0.0, max_gap_s=1.0, tilt_acc_noise=1e6)   # accelerometer practically ignored
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    for i in range(1, 101):
        q = f.update(i * 0.01, [0.5, 0.0, 0.0], [0, 0, 1])
    # 0.5 rad/s for 1 s about x: g_s = (0, sin 0.5, cos 0.5)
    assert angle_deg(up(q), [0.0, math.sin(0.5), math.cos(0.5)]) < 0.05


def test_setting_q_moves_the_gravity_estimate():
    """The visual-gyro wrapper corrects the filter by assigning ``q``."""
    f = plain_tilt()
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    q = remove_heading(quat_from_roll_pitch(0.3, 0.1))
    f.q = tuple(q.tolist())
    assert np.allclose(f.gravity, up(q), atol=1e-12)
    assert np.allclose(f.quat, q, atol=1e-12)


# ---- robustness --------------------------------------------------------------------------



@settings(max_examples=60, deadline=None)
@given(steps=steps, beta=st.floats(min_value=0.0, max_value=5.0))
def test_unit_finite_heading_free_quaternion_for_any_finite_input(steps, beta):
    f = plain_tilt(beta=beta, max_gap_s=0.1, rest_gyro_rad_s=0.035)
    t = 0.0
    for dt, g, a in steps:
        t += dt  # repeated timestamps, going back in time and gaps
        q = f.update(t, g, a)
        assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-9
        assert q[3] == 0.0
        assert math.isfinite(f.wz) and abs(f.wz) <= f.wz_max_rad_s
        assert np.all(np.isfinite(f._P))


def test_gap_and_repeated_timestamp_reinitialise_from_accel():
    f = plain_tilt(beta=0.1, max_gap_s=0.1)
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    f.update(0.01, [1.0, 0, 0], [0, 0, 1])
    assert f.status == "ok"
    a_tilt = [0.0, math.sin(0.7), math.cos(0.7)]
    q = f.update(0.01, [0, 0, 0], a_tilt)           # Δt = 0
    assert f.status == "reinitialised" and np.allclose(up(q), a_tilt, atol=1e-9)
    f.update(0.005, [0, 0, 0], [0, 0, 1])           # Δt < 0
    assert f.status == "reinitialised"
    f.wz = 1.0
    f.update(5.0, [0, 0, 0], [0, 0, 1])             # gap
    assert f.status == "reinitialised" and f.wz == 0.0


def test_dropouts_skip_the_correction_and_nonfinite_gyro_is_rejected():
    f = plain_tilt(beta=1.0, max_gap_s=1.0)
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    q0 = f.quat
    q1 = f.update(0.01, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert f.status == "no_correction" and np.allclose(q0, q1)
    f.update(0.02, [0.0, 0.0, 0.0], [np.nan, 0.0, 1.0])
    assert f.status == "no_correction"
    q2 = f.update(0.03, [np.nan, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert f.status == "rejected" and np.array_equal(q2, q1)
    f.update(0.04, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    assert f.status == "ok"


def test_acc_reject_dev_skips_a_sample_far_from_one_g():
    q_tilt = remove_heading(quat_from_roll_pitch(math.radians(20.0), 0.0))
    moved = {}
    for scale in (1.0, 0.16):
        f = plain_tilt(beta=0.3, max_gap_s=1.0, tilt_acc_reject_dev=0.5)
        f.update(0.0, [0, 0, 0], [0, 0, 9.81])
        for i in range(1, 50):
            q = f.update(i * 0.005, [0, 0, 0], 9.81 * scale * up(q_tilt))
        moved[scale] = angle_deg(up(q), [0, 0, 1])
    assert moved[1.0] > 1.0 and moved[0.16] == 0.0
    assert f.acc_rejected == 49


def test_bad_parameters_are_refused():
    for kw in ({"tilt_acc_noise": 0.0}, {"tilt_wz_noise": -1.0}, {"tilt_wz_tau_s": math.nan},
               {"tilt_wz_max_rad_s": 0.0}, {"gravity_rate_gain": 0.5}, {"bias_gain_zeta": 0.01},
               {"tilt_acc_reject_dev": -0.1}):
        with pytest.raises(ValueError):
            plain_tilt(**kw)


def test_rest_learns_the_x_y_gyro_bias():
    rng = np.random.default_rng(5)
    bias = np.array([0.006, -0.004, 0.0])
    f = plain_tilt(beta=0.05, max_gap_s=1.0, rest_gyro_rad_s=0.035)
    dt = 1 / 286.0
    for k in range(int(15 / dt)):
        f.update(k * dt, bias + rng.normal(0, 0.003, 3), np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.03, 3))
    assert f.at_rest
    assert np.allclose(f.rest_bias_rad_s[:2], bias[:2], atol=5e-4)


# ---- configuration and the pipeline --------------------------------------------------------

def test_factory_builds_the_tilt_filter_with_its_keys():
    cfg = load_fusion_config()
    assert "tilt" in FILTER_MODES
    f = make_filter(filter_settings(cfg, mode="tilt"))
    assert isinstance(f, TiltFilter) and f.mode == "tilt"
    fc = cfg["filter"]
    assert f.acc_noise == fc["tilt_acc_noise"] and f.wz_noise == fc["tilt_wz_noise"]
    assert f.wz_tau_s == fc["tilt_wz_tau_s"] and f.beta == fc["beta"]
    assert f.acc_lp_tau_s == fc["tilt_acc_lp_tau_s"]
    # the Madgwick inertial low-pass only where a z gyro makes the strapdown frame inertial
    assert make_filter(filter_settings(cfg, mode="full")).acc_lp_tau_s == fc["acc_lp_tau_s"]
    assert make_filter(filter_settings(cfg, mode="projected")).acc_lp_tau_s == 0.0


CAL = Calibration([14.0, -22.0, 31.0], [968.0, 1034.0, 1000.0], [2.6, -1.8], [4.8, 5.3])
TILTED = {"acc_x_counts": 14.0 + 0.17 * 968.0, "acc_y_counts": -22.0, "acc_z_counts": 31.0 - 985.0,
          "gyro_x_counts": 2.6, "gyro_y_counts": -1.8}


@pytest.mark.parametrize("mode", ["tilt", "projected"])
def test_pipeline_skips_the_correction_from_a_zero_valued_accelerometer_axis(mode):
    cfg = load_fusion_config(overrides={"filter": {"mode": mode}})
    core = FusionCore(CAL, config=cfg)
    for k in range(40):
        r = core.process({"t": k * 0.005, **TILTED})
    before = (r["roll_deg"], r["pitch_deg"])
    r = core.process({"t": 0.2, **TILTED, "acc_z_counts": 0.0})      # the VS-IX001 zero dropout
    assert r["quality"] == Quality.OK and core.counters["acc_zero"] == 1
    assert abs(r["roll_deg"] - before[0]) < 1e-6 and abs(r["pitch_deg"] - before[1]) < 1e-6
    off = FusionCore(CAL, config=load_fusion_config(
        overrides={"filter": {"mode": mode}, "conditioning": {"skip_zero_accel": False}}))
    for k in range(40):
        r = off.process({"t": k * 0.005, **TILTED})
    r2 = off.process({"t": 0.2, **TILTED, "acc_z_counts": 0.0})
    assert max(abs(r2["roll_deg"] - r["roll_deg"]), abs(r2["pitch_deg"] - r["pitch_deg"])) > 1e-3


# ---- Madgwick: accelerometer low-passed in the strapdown frame ------------------------------

def _oscillating_translation(f, seconds=20.0, dt=0.005, amp=3.0):
    """Level sensor, rocking about x (0.3 rad, 0.5 Hz) while shaken sideways (amp m/s², 0.5 Hz)."""
    errs = []
    for k in range(int(seconds / dt)):
        t = k * dt
        ang, rate = 0.3 * math.sin(math.pi * t), 0.3 * math.pi * math.cos(math.pi * t)
        g_s = np.array([0.0, math.sin(ang), math.cos(ang)])        # rotation about x by ang
        lin_e = np.array([amp * math.sin(math.pi * t), 0.0, 0.0])   # earth x, ⊥ the rotation axis
        acc = 9.81 * g_s + lin_e                                    # earth-x stays sensor-x
        q = f.update(t, [rate, 0.0, 0.0], acc)
        if t > 5.0:
            errs.append(angle_deg(up(q), g_s))
    return float(np.sqrt(np.mean(np.square(errs))))


def test_inertial_lowpass_rejects_linear_acceleration_without_lagging_the_rotation():
    bare = _oscillating_translation(plain("full", beta=0.2, max_gap_s=1.0))
    lp = _oscillating_translation(plain("full", beta=0.2, max_gap_s=1.0, acc_lp_tau_s=3.0))
    assert lp < 0.3 * bare              # measured 1.34° vs 6.59°
    # pure rotation (no shaking): the low-passed direction follows the rotation (rotated with the
    # gyro, not delayed by τ); what is left is the Euler integration's (gyro only, β 0: 0.17°)
    still = _oscillating_translation(plain("full", beta=0.2, max_gap_s=1.0, acc_lp_tau_s=3.0), amp=0.0)
    still_bare = _oscillating_translation(plain("full", beta=0.2, max_gap_s=1.0), amp=0.0)
    assert still < 0.5 and still < 2.0 * still_bare        # measured 0.30° vs 0.21°


def test_inertial_lowpass_off_is_the_plain_update():
    rng = np.random.default_rng(9)
    a = plain("full", beta=0.07, max_gap_s=1.0)
    b = plain("full", beta=0.07, max_gap_s=1.0, acc_lp_tau_s=0.0)
    t = 0.0
    for _ in range(300):
        t += rng.uniform(0.002, 0.012)
        g, acc = rng.normal(0, 1.0, 3), rng.normal(0, 2.0, 3) + [0, 0, 9.8]
        assert np.array_equal(a.update(t, g, acc), b.update(t, g, acc))
    with pytest.raises(ValueError):
        plain("full", acc_lp_tau_s=-1.0, beta=0.1)


def test_pipeline_standing_and_walking_beta_are_mode_specific():
    """The tilt EKF takes filter.tilt_beta_standing / tilt_beta_walking (its β is a noise
    density, the correction proportional); the Madgwick modes keep beta_standing / beta."""
    for mode, stand, walk in (("tilt", "tilt_beta_standing", "tilt_beta_walking"),
                              ("projected", "beta_standing", "beta")):
        cfg = load_fusion_config(overrides={"filter": {"mode": mode}})
        core = FusionCore(CAL, config=cfg)
        core.set_bias_mode("standing")
        assert core.filter.beta == cfg["filter"][stand]
        core.set_bias_mode("walking")
        assert core.filter.beta == cfg["filter"][walk]
    fc = load_fusion_config()["filter"]
    assert fc["tilt_beta_standing"] != fc["beta_standing"] and fc["tilt_beta_walking"] != fc["beta"]


def _converge_from_level(f, roll_rad, pitch_rad, n=100, dt=0.005):
    """Settled level for 10 s, then an accelerometer tilted for 0.5 s with no gyro (the
    steady-state gain, not the initial covariance's): the (roll, pitch) reached, deg."""
    for i in range(2000):
        f.update(i * dt, [0, 0, 0], [0.0, 0.0, 1.0])
    q_true = remove_heading(quat_from_roll_pitch(roll_rad, pitch_rad))
    for i in range(2000, 2000 + n):
        q = f.update(i * dt, [0, 0, 0], up(q_true))
    r, p = roll_pitch_from_quat(q)
    return math.degrees(r), math.degrees(p)


def test_roll_beta_ratio_slows_roll_only():
    """The roll (torso x) axis' β as a share of β: below 1 the roll follows the accelerometer
    more slowly, the pitch as before; 1 is the isotropic filter, bit for bit."""
    tilt = math.radians(8.0)
    iso = _converge_from_level(plain_tilt(beta=0.3, max_gap_s=1.0), tilt, tilt)
    f = plain_tilt(beta=0.3, max_gap_s=1.0)
    assert f.roll_beta_ratio == 1.0
    f.roll_beta_ratio = 1.0
    assert _converge_from_level(f, tilt, tilt) == iso          # × 1.0 changes nothing
    assert abs(iso[0] - iso[1]) < 0.05                         # isotropic: both axes alike
    f = plain_tilt(beta=0.3, max_gap_s=1.0)
    f.roll_beta_ratio = 0.3
    slow = _converge_from_level(f, tilt, tilt)
    assert slow[0] < 0.8 * iso[0]                              # roll lags
    assert abs(slow[1] - iso[1]) < 0.1 * iso[1]                # pitch ~ as before
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError):
            f.roll_beta_ratio = bad


def test_pipeline_roll_ratio_applies_while_walking_only():
    """filter.tilt_beta_walking_roll_ratio: walking only; standing both axes take the standing β."""
    cfg = load_fusion_config(overrides={"filter": {"tilt_beta_walking_roll_ratio": 0.4}})
    core = FusionCore(CAL, config=cfg)
    core.set_bias_mode("walking")
    assert core.filter.roll_beta_ratio == 0.4
    core.set_bias_mode("standing")
    assert core.filter.roll_beta_ratio == 1.0
    core.set_bias_mode("walking")
    assert core.filter.roll_beta_ratio == 0.4


def test_fusion_core_applies_the_roll_ratio_end_to_end():
    """Through FusionCore's one compiled kernel (core_kernel → madgwick → tilt_ekf, three files):
    walking on a plane tilted in roll and pitch alike, a roll share of 0.3 leaves roll behind
    pitch. (Before robovie.jit keyed its cache by every kernel source, an edit of tilt_ekf.py
    left FusionCore on the old machine code in a developer's tree: this failed there.)"""
    from fusion_samples import raw_sample, up_for
    out = {}
    for ratio in (1.0, 0.3):
        cfg = load_fusion_config(overrides={"filter": {"tilt_beta_walking_roll_ratio": ratio}})
        core = FusionCore(CAL, config=cfg)
        core.set_bias_mode("walking")
        level, tilted = up_for(0.0, 0.0), up_for(6.0, 6.0)
        for i in range(2000):
            core.process(raw_sample(i * 0.005, level))
        for i in range(2000, 2060):
            r = core.process(raw_sample(i * 0.005, tilted))
        out[ratio] = (r["roll_deg"], r["pitch_deg"])
    assert abs(out[1.0][0] - out[1.0][1]) < 0.3
    assert out[0.3][0] < 0.8 * out[1.0][0]
    assert abs(out[0.3][1] - out[1.0][1]) < 0.1 * abs(out[1.0][1])


def _heel_strikes(f, n=4000, dt=0.005):
    """Gravity straight up plus a zero-mean linear acceleration whose vertical and fore-aft
    parts move together (a heel strike: 0.5 g up with 0.25 g forward, then the reverse)."""
    for k in range(n):
        s = 1.0 if k % 2 else -1.0
        q = f.update(k * dt, [0, 0, 0], 9.81 * np.array([0.25 * s, 0.0, 1.0 + 0.5 * s]))
    return angle_deg(up(q), [0, 0, 1])


def test_vector_mean_follows_the_mean_specific_force_not_the_mean_direction():
    # mean direction: (atan(0.25/1.5) - atan(0.25/0.5)) / 2 = -9.6°; mean vector: 0°
    assert _heel_strikes(plain_tilt(beta=0.05, max_gap_s=1.0)) > 5.0
    assert _heel_strikes(plain_tilt(beta=0.05, max_gap_s=1.0, tilt_acc_vector_mean=True)) < 0.5


def test_vector_mean_is_the_plain_update_at_one_g():
    q_tilt = remove_heading(quat_from_roll_pitch(math.radians(20.0), math.radians(-5.0)))
    fs = [plain_tilt(beta=0.3, max_gap_s=1.0, tilt_acc_vector_mean=vm) for vm in (False, True)]
    for f in fs:
        f.update(0.0, [0, 0, 0], [0, 0, 9.81])
        for i in range(1, 100):
            f.update(i * 0.005, [0.1, -0.05, 0], 9.81 * up(q_tilt))
    assert np.allclose(fs[0].q, fs[1].q, atol=1e-9)
    assert angle_deg(up(fs[0].q), [0, 0, 1]) > 1.0      # it did move


def test_config_switches_the_vector_mean():
    cfg = load_fusion_config()
    assert make_filter(filter_settings(cfg, mode="tilt")).acc_vector_mean == cfg["filter"]["tilt_acc_vector_mean"]
    off = load_fusion_config(overrides={"filter": {"tilt_acc_vector_mean": False}})
    assert make_filter(filter_settings(off, mode="tilt")).acc_vector_mean is False


def test_the_initial_ramp_never_lowers_beta():
    f = plain_tilt(beta=1.5, beta_init=1.0, init_s=1.0, max_gap_s=1.0)
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    assert f.beta_at(0.1) == 1.5
    g = plain_tilt(beta=0.05, beta_init=1.0, init_s=1.0, max_gap_s=1.0)
    g.update(0.0, [0, 0, 0], [0, 0, 1])
    assert g.beta_at(0.0) == 1.0                       # the ramp starts at its first use
    assert g.beta_at(0.5) == pytest.approx(0.525)      # and still lowers towards a small base β


def test_walking_leak_is_switched_with_the_bias_mode():
    cfg = load_fusion_config(overrides={"bias": {"leak_tau_s": 0.0, "walking_leak_tau_s": 0.1}})
    core = FusionCore(CAL, config=cfg)
    core.set_bias_mode("walking")
    assert core.gyro.leak_tau_s == 0.1
    core.set_bias_mode("standing")
    assert core.gyro.leak_tau_s == 0.0
    # walking: a step in the integrated rate (a lost sample's Δω) decays with the leak
    core.set_bias_mode("walking")
    core.gyro.reset([20.0, -20.0])
    core.gyro.t_s = 0.0
    for k in range(1, 61):      # 0.3 s of zero angular acceleration at 200 Hz
        w = core.gyro.update(k * 0.005, [CAL.gyro_offset_counts[0], CAL.gyro_offset_counts[1]])
    assert np.allclose(w, [20.0 * math.exp(-3.0), -20.0 * math.exp(-3.0)])


def test_physics_walking_roll_ratio_trades_roll_tracking_for_less_sway():
    """MuJoCo, the slope table's function: randomised seed 3 walking on flat ground (β walking 0.3,
    corrections off). A roll share of 0.3 passes less of the walk's lateral sway into fusion's
    roll (its wander about the torso's true roll while walking is smaller) and leaves the pitch
    error within a tenth of a degree."""
    from robovie.physics.lockstep import run_lockstep

    def errors(ratio):
        r = run_lockstep("flat", 3, corrections=False, duration_s=6.0, robot="randomised", trace=True,
                         overrides=["fusion:filter.tilt_beta_walking=0.3",
                                    f"fusion:filter.tilt_beta_walking_roll_ratio={ratio}"])
        rows = [x for x in r.extra["trace"] if x["walk_t"] is not None and x["walk_t"] >= 2.0]
        assert len(rows) > 100 and not r.fell
        rms = lambda a, b: math.sqrt(sum((x[a] - x[b]) ** 2 for x in rows) / len(rows))  # noqa: E731
        return rms("fusion_roll_deg", "torso_roll_deg"), rms("fusion_pitch_deg", "torso_pitch_deg")

    (roll_1, pitch_1), (roll_03, pitch_03) = errors(1.0), errors(0.3)
    print(f"fusion roll rms error {roll_1:.2f} -> {roll_03:.2f} deg, pitch {pitch_1:.2f} -> {pitch_03:.2f} deg")
    assert roll_03 < 0.9 * roll_1
    assert abs(pitch_03 - pitch_1) < 0.1
