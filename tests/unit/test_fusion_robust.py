"""Robustness features of the fusion core: rest detector, gain ramp, integrator bounds,
ADC-rail rejection (beyond the thesis' §6.1.3 / §6.2 path; each behind a config key)."""
import math

import numpy as np
import pytest

from robovie.calibration import Calibration
from robovie.frames import quat_from_roll_pitch, quat_to_matrix, remove_heading
from robovie.fusion import load_fusion_config
from robovie.fusion.conditioning import GyroIntegrator, RestDetector
from robovie.fusion.pipeline import FusionCore, Quality
from filter_builders import plain

CFG = load_fusion_config()
REST = CFG["rest"]
FS = 200.0
ONE_G = 1000.0


def detector(**over):
    r = {**REST, **over}
    return RestDetector(r["window_samples"], r["max_acc_std_counts"], r["max_gyro_std_counts"],
                        r["max_norm_dev"], ONE_G, r["max_acc_drift_counts"])


def acc_for_tilt(roll_deg, pitch_deg=0.0):
    return ONE_G * quat_to_matrix(quat_from_roll_pitch(math.radians(roll_deg), math.radians(pitch_deg)))[2, :]


def feed(det, acc_seq, gyr_seq):
    return [det.update(a, g) for a, g in zip(acc_seq, gyr_seq)]


# ---- rest detector --------------------------------------------------------------------

def noise(rng, n, acc_sd=4.5, gyr_sd=2.0):
    return rng.normal(0, acc_sd, (n, 3)), rng.normal(0, gyr_sd, (n, 2))


def test_rest_declared_on_a_still_signal_after_one_window():
    rng = np.random.default_rng(0)
    n = 3 * REST["window_samples"]
    na, ng = noise(rng, n)
    out = feed(detector(), acc_for_tilt(7.0, -4.0) + na, ng)
    w = REST["window_samples"]
    assert not any(out[:w - 1])          # not before the window is full
    assert np.mean(out[w:]) > 0.95       # still, slightly tilted: rest


def test_no_rest_while_moving():
    rng = np.random.default_rng(1)
    n = 4 * REST["window_samples"]
    t = np.arange(n) / FS
    roll = 10.0 * np.sin(2 * np.pi * 1.5 * t)                 # a walking-like sway
    acc = np.array([acc_for_tilt(r) for r in roll])
    alpha = -10.0 * (2 * np.pi * 1.5) ** 2 * np.sin(2 * np.pi * 1.5 * t) / 5.0  # counts of angular accel
    na, ng = noise(rng, n)
    out = feed(detector(), acc + na, np.c_[alpha, np.zeros(n)] + ng)
    assert not any(out)


def test_no_rest_at_the_start_of_a_slow_tilt_and_the_drift_threshold_is_what_sees_it():
    """A hand tilting the plane at 3°/s: the spread stays within the noise thresholds, the
    window's mean drift does not."""
    rng = np.random.default_rng(2)
    w = REST["window_samples"]
    n = 4 * w
    t = np.arange(n) / FS
    roll = np.where(t < 2 * w / FS, 0.0, 3.0 * (t - 2 * w / FS))   # still, then 3°/s
    acc = np.array([acc_for_tilt(r) for r in roll])
    na, ng = noise(rng, n)
    out = feed(detector(), acc + na, ng)
    assert np.mean(out[w:2 * w]) > 0.95                 # still part: rest
    assert not any(out[3 * w:])                         # within one window of the start: motion
    # the same signal with the drift check off is taken for rest: the threshold matters
    out_nodrift = feed(detector(max_acc_drift_counts=math.inf), acc + na, ng)
    assert np.mean(out_nodrift[3 * w:]) > 0.5


def test_no_rest_under_steady_linear_acceleration_norm_threshold():
    rng = np.random.default_rng(3)
    n = 2 * REST["window_samples"]
    na, ng = noise(rng, n)
    scale = 1.0 + 2.0 * REST["max_norm_dev"]           # |a| off 1 g by twice the threshold
    assert not any(feed(detector(), scale * acc_for_tilt(0.0) + na, ng))
    assert any(feed(detector(max_norm_dev=3.0 * REST["max_norm_dev"]), scale * acc_for_tilt(0.0) + na, ng))


def test_gyro_spread_threshold_from_config():
    rng = np.random.default_rng(4)
    n = 2 * REST["window_samples"]
    na, _ = noise(rng, n)
    ng = rng.normal(0, 3.0 * REST["max_gyro_std_counts"], (n, 2))   # a vibrating board
    assert not any(feed(detector(), acc_for_tilt(0.0) + na, ng))


def test_rest_window_too_short_is_refused():
    with pytest.raises(ValueError):
        detector(window_samples=3)


# ---- fast initial / recovery gain ----------------------------------------------------

def test_beta_ramp_values_and_boost():
    f = plain("projected", beta=0.05, beta_init=1.0, init_s=1.0)
    f.update(10.0, [0, 0, 0], [0, 0, 9.8])               # initialised: ramp starts here
    assert f.beta_at(10.0) == pytest.approx(1.0)
    assert f.beta_at(10.5) == pytest.approx(0.525)
    assert f.beta_at(11.0) == pytest.approx(0.05)
    assert f.beta_at(10.2) == pytest.approx(0.05)        # ramp over: base β from then on
    f.boost()
    assert f.beta_at(20.0) == pytest.approx(1.0)         # restarts at the next time asked
    assert f.beta_at(20.25) == pytest.approx(0.7625)
    off = plain("projected", beta=0.05, beta_init=1.0, init_s=0.0)
    off.update(0.0, [0, 0, 0], [0, 0, 9.8])
    off.boost()
    assert off.beta_at(0.0) == pytest.approx(0.05)


def _err_deg(q, roll_deg):
    g = quat_to_matrix(q)[2, :]
    g_true = quat_to_matrix(quat_from_roll_pitch(math.radians(roll_deg), 0.0))[2, :]
    return math.degrees(math.acos(min(1.0, float(g @ g_true))))


def _time_within(f, t0, roll_deg, limit_deg=1.0, seconds=6.0, dt=0.005):
    acc = 9.8 * quat_to_matrix(quat_from_roll_pitch(math.radians(roll_deg), 0.0))[2, :]
    last_bad = t0
    for k in range(1, int(seconds / dt) + 1):
        t = t0 + k * dt
        if _err_deg(f.update(t, [0, 0, 0], acc), roll_deg) >= limit_deg:
            last_bad = t
    return last_bad - t0


@pytest.mark.parametrize("mode", ["projected", "full"])
def test_boost_recovers_a_30_degree_error_much_faster_than_base_beta(mode):
    times = {}
    for name, init_s in (("ramp", 1.0), ("base", 0.0)):
        f = plain(mode, beta=0.05, beta_init=1.0, init_s=init_s, max_gap_s=1.0)
        f.update(0.0, [0, 0, 0], [0, 0, 9.8])
        f.q = tuple(remove_heading(quat_from_roll_pitch(math.radians(30.0), 0.0)).tolist())  # 30° off level
        f.boost()
        times[name] = _time_within(f, 0.0, 0.0)
        assert f.beta_at(f.t_s) == pytest.approx(0.05)      # base β afterwards
    assert times["ramp"] < 1.0
    assert times["base"] > 4.0 * times["ramp"]


def test_initial_ramp_converges_when_the_first_sample_is_wrong():
    """First accelerometer sample hit by a bump: the ramp after initialisation fixes it."""
    f = plain("projected", beta=0.05, beta_init=1.0, init_s=1.0, max_gap_s=1.0)
    f.update(0.0, [0, 0, 0], 9.8 * quat_to_matrix(quat_from_roll_pitch(math.radians(30.0), 0.0))[2, :])
    assert _time_within(f, 0.0, 0.0) < 1.0
    g = plain("projected", beta=0.05, max_gap_s=1.0)
    g.update(0.0, [0, 0, 0], 9.8 * quat_to_matrix(quat_from_roll_pitch(math.radians(30.0), 0.0))[2, :])
    assert _time_within(g, 0.0, 0.0) > 4.0


# ---- gyro integrator bounds ------------------------------------------------------------

def test_max_rate_rezeroes_a_broken_integration():
    integ = GyroIntegrator([0.0, 0.0], [1.0, 1.0], max_rate_deg_s=400.0)
    integ.update(0.0, [0, 0])
    w = integ.update(0.01, [30000.0, 0.0])               # +300 deg/s: kept
    assert w == pytest.approx([300.0, 0.0]) and integ.rate_resets == 0
    w = integ.update(0.02, [15000.0, 5000.0])            # would be 450 deg/s: re-zeroed, both axes
    assert w == pytest.approx([0.0, 0.0]) and integ.rate_resets == 1
    w = integ.update(0.03, [0.0, -1000.0])               # integrates again from 0
    assert w == pytest.approx([0.0, -10.0])
    off = GyroIntegrator([0.0, 0.0], [1.0, 1.0], max_rate_deg_s=0.0)
    off.update(0.0, [0, 0])
    off.update(0.01, [30000.0, 0.0])
    assert off.update(0.02, [15000.0, 0.0]) == pytest.approx([450.0, 0.0]) and off.rate_resets == 0


def test_leak_pulls_the_velocity_back_with_its_time_constant():
    tau = 0.5
    leaky = GyroIntegrator([0.0, 0.0], [1.0, 1.0], leak_tau_s=tau)
    plain = GyroIntegrator([0.0, 0.0], [1.0, 1.0])
    for g in (leaky, plain):
        g.update(0.0, [0, 0])
        g.update(0.005, [2000.0, -2000.0])                # impulse: ±10 deg/s
    t = 0.005
    for _ in range(200):                                 # 1 s of zero angular acceleration
        t += 0.005
        wl, wp = leaky.update(t, [0, 0]), plain.update(t, [0, 0])
    assert wp == pytest.approx([10.0, -10.0])
    assert wl == pytest.approx(np.array([10.0, -10.0]) * math.exp(-1.0 / tau), rel=1e-9)


# ---- ADC rail rejection in FusionCore ------------------------------------------------

CAL = Calibration([14.0, -22.0, 31.0], [968.0, 1034.0, 1000.0], [2.6, -1.8], [4.8, 5.3])
LEVEL = {"acc_x_counts": 14.0, "acc_y_counts": -22.0, "acc_z_counts": 31.0 - 1000.0,
         "gyro_x_counts": 2.6, "gyro_y_counts": -1.8}   # torso level: IMU z to the feet


@pytest.mark.parametrize("key,value", [("acc_x_counts", -2048.0), ("acc_z_counts", 2047.0),
                                       ("gyro_y_counts", 2047.0), ("gyro_x_counts", -2048.0)])
def test_a_sample_at_the_adc_rail_is_counted_as_dropped(key, value):
    core = FusionCore(CAL)
    for k in range(5):
        assert core.process({"t": k * 0.005, **LEVEL})["quality"] in (Quality.OK, "ok")
    r = core.process({"t": 0.025, **LEVEL, key: value})
    assert r["quality"] == Quality.DROPPED_SAMPLE
    assert r["drops"][key] == 1 and core.counters["adc_rail"] == 1
    assert abs(r["roll_deg"]) < 0.5 and abs(r["pitch_deg"]) < 0.5     # the clipped value was not used
    # one count inside the rail is a valid read
    inside = value + (1.0 if value < 0 else -1.0)
    assert core.process({"t": 0.03, **LEVEL, key: inside})["quality"] == Quality.OK


def test_rail_rejection_off_by_config_passes_the_value():
    cfg = load_fusion_config(overrides={"conditioning": {"reject_adc_rail": False}})
    core = FusionCore(CAL, config=cfg)
    core.process({"t": 0.0, **LEVEL})
    r = core.process({"t": 0.005, **LEVEL, "acc_x_counts": -2048.0})
    assert r["quality"] == Quality.OK and core.counters["adc_rail"] == 0


# ---- filter-level rest detection with gyro-bias learning, |a| gate ------------------

def test_rest_learns_the_gyro_bias_and_stops_the_drift():
    rng = np.random.default_rng(20)
    bias = np.array([0.006, -0.004, 0.008])            # rad/s, BROAD-like
    kw = dict(beta=0.0, max_gap_s=1.0)                  # gyro only: any drift stays
    learn = plain("full", rest_gyro_rad_s=0.035, **kw)
    bare = plain("full", **kw)
    dt = 1 / 286.0
    q10 = {}
    for k in range(int(20 / dt)):
        g = bias + rng.normal(0, 0.003, 3)
        a = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.03, 3)
        learn.update(k * dt, g, a)
        bare.update(k * dt, g, a)
        if k == int(10 / dt):
            q10 = {"learn": learn.quat, "plain": bare.quat}
    assert learn.at_rest and not bare.at_rest
    assert np.allclose(learn.rest_bias_rad_s, bias, atol=5e-4)
    # drift over the last 10 s (bias learnt by then)
    drift = {n: math.degrees(2 * math.acos(min(1.0, abs(float(np.dot(q10[n], f.quat))))))
             for n, f in (("learn", learn), ("plain", bare))}
    assert drift["plain"] > 4.0 and drift["learn"] < 0.1 * drift["plain"]


def test_rest_is_not_declared_while_rotating():
    f = plain("full", beta=0.05, max_gap_s=1.0, rest_gyro_rad_s=0.035)
    dt = 0.005
    for k in range(2000):
        t = k * dt
        f.update(t, [0.3 * math.sin(2 * math.pi * 0.5 * t), 0.0, 0.0], [0.0, 0.0, 9.81])
        assert not f.at_rest
    assert f.rest_bias_rad_s == [0.0, 0.0, 0.0]


def test_acc_norm_gate_skips_the_correction_off_1g():
    q_tilt = remove_heading(quat_from_roll_pitch(math.radians(20.0), 0.0))
    for scale, moves in ((1.0, True), (1.5, False)):
        f = plain("projected", beta=0.5, max_gap_s=1.0, acc_norm_tol=0.2, gravity_norm=9.81)
        f.update(0.0, [0, 0, 0], [0, 0, 9.81])
        for k in range(1, 200):
            f.update(k * 0.005, [0, 0, 0], scale * 9.81 * quat_to_matrix(q_tilt)[2, :])
        assert (inclination_deg(f.quat) > 5.0) is moves


def inclination_deg(q):
    return math.degrees(math.acos(min(1.0, quat_to_matrix(q)[2, 2])))
