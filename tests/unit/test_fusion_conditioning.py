"""VS-IX001 conditioning stages (SPEC §4, thesis §6.1.3, §8.2.2)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from robovie.fusion import load_fusion_config
from robovie.fusion.conditioning import (DropCounter, GyroIntegrator, MovingAverageBias, check_mapping,
                                         condition_accel, map_to_torso, valid_mask)

THR = load_fusion_config()["conditioning"]["drop_threshold_counts"]


def test_valid_mask_drops_failed_reads_but_keeps_zeros():
    v = np.array([0, 6000, -6000, 6001, -32767, 32767, 123, np.nan])
    assert valid_mask(v, THR).tolist() == [True, True, True, False, False, False, True, False]


def test_drop_counter_counts_per_axis():
    c = DropCounter(["ax", "gy"])
    assert c.check("ax", 32767, THR) is False
    assert c.check("ax", 10, THR) is True
    assert c.check("gy", -32767, THR) is False
    assert c.check("gy", -7000, THR) is False
    assert c.counts == {"ax": 1, "gy": 2}


def test_condition_accel_removes_zeros_and_rescales_to_z():
    zero = np.array([14.0, -22.0, 31.0])
    one_g = np.array([968.0, 1034.0, 1000.0])
    g_vec = np.array([0.3, -0.5, 0.81])              # in g, per axis
    raw = zero + one_g * g_vec
    out = condition_accel(raw, zero, one_g)
    assert np.allclose(out, one_g[2] * g_vec)          # every axis in Z's counts per g


def test_gyro_integrator_one_integration_with_own_dt():
    rng = np.random.default_rng(3)
    off = np.array([2.6, -1.8])
    c_p = np.array([4.8, 5.3])
    alpha_deg_s2 = np.array([10.0, -4.0])            # constant angular acceleration
    integ = GyroIntegrator(off, c_p)
    t = 0.0
    integ.update(t, off + alpha_deg_s2 / c_p)
    for _ in range(300):
        t += rng.uniform(0.003, 0.008)               # jittered sample times
        w = integ.update(t, off + alpha_deg_s2 / c_p)
    assert np.allclose(w, alpha_deg_s2 * t, rtol=1e-9)


def test_gyro_integrator_holds_dropped_axis_and_ignores_bad_dt():
    integ = GyroIntegrator([0.0, 0.0], [1.0, 1.0], max_gap_s=0.1)
    integ.update(0.0, [0, 0])
    w = integ.update(0.01, [100.0, 100.0], valid=[True, False])
    assert np.allclose(w, [1.0, 0.0])
    assert np.allclose(integ.update(0.01, [100.0, 100.0]), w)   # Δt = 0
    assert np.allclose(integ.update(5.0, [100.0, 100.0]), w)    # gap


def test_gyro_integrator_bounds_the_time_one_sample_is_integrated_over():
    """max_dt_s: a sample after a stall (60 ms, under max_gap_s) adds α·max_dt_s, not α·Δt;
    the leak still runs over the whole Δt."""
    bounded = GyroIntegrator([0.0, 0.0], [1.0, 1.0], max_gap_s=0.1, max_dt_s=0.01)
    plain = GyroIntegrator([0.0, 0.0], [1.0, 1.0], max_gap_s=0.1)
    for integ in (bounded, plain):
        integ.update(0.0, [0, 0])
    assert np.allclose(bounded.update(0.06, [100.0, -50.0]), [1.0, -0.5])
    assert np.allclose(plain.update(0.06, [100.0, -50.0]), [6.0, -3.0])
    assert np.allclose(bounded.update(0.065, [100.0, 0.0]), [1.5, -0.5])    # a normal Δt: all of it
    leaky = GyroIntegrator([0.0, 0.0], [1.0, 1.0], max_gap_s=0.1, max_dt_s=0.01, leak_tau_s=0.1)
    leaky.update(0.0, [0, 0])
    leaky.update(0.005, [1000.0, 0.0])
    w0 = leaky.omega_deg_s[0]
    assert leaky.update(0.085, [0.0, 0.0])[0] == pytest.approx(w0 * np.exp(-0.8))
    with pytest.raises(ValueError):
        GyroIntegrator([0.0, 0.0], [1.0, 1.0], max_dt_s=-1.0)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(min_value=1, max_value=12),
       xs=st.lists(st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3)), min_size=1, max_size=60))
def test_moving_average_running_sum_equals_naive_mean(n, xs):
    b = MovingAverageBias(n, n_axes=2)
    arr = np.array(xs)
    for k in range(len(arr)):
        out = b.update(arr[k])
        naive = arr[k] - np.mean(arr[max(0, k - n + 1):k + 1], axis=0)
        assert np.allclose(out, naive, atol=1e-9)


def test_moving_average_removes_an_offset_from_an_oscillation():
    n = 200                                            # one full period of the oscillation
    b = MovingAverageBias(n, n_axes=1)
    k = np.arange(2000)
    sig = np.sin(2 * np.pi * k / n)
    out = np.array([b.update([s + 0.7])[0] for s in sig])
    assert np.max(np.abs(out[n:] - sig[n:])) < 0.02    # the 0.7 bias is gone after one window
    with pytest.raises(ValueError):
        MovingAverageBias(0)


def test_vsix001_mapping_from_config():
    M = check_mapping(load_fusion_config()["imu_to_torso"]["matrix"])
    # IMU X points to the robot's left, IMU Y forward, IMU Z to the feet (§6.1.3)
    assert np.allclose(map_to_torso(M, [1, 0, 0]), [0, 1, 0])
    assert np.allclose(map_to_torso(M, [0, 1, 0]), [1, 0, 0])
    assert np.allclose(map_to_torso(M, [0, 0, 1]), [0, 0, -1])


def test_check_mapping_rejects_a_reflection():
    with pytest.raises(ValueError):
        check_mapping(np.diag([1.0, 1.0, -1.0]))


# --- TiltRateReference: the rotation part of the walking window's mean ---------------------
from robovie.fusion.conditioning import TiltRateReference  # noqa: E402


def _gravity_in_sensor(roll_rad):
    """Gravity direction in a sensor rolled about its x axis by ``roll_rad``."""
    return np.array([0.0, math.sin(roll_rad), math.cos(roll_rad)])


def test_tilt_rate_reads_a_steady_rotation_about_x_and_its_sign():
    n, dt, rate = 50, 0.005, math.radians(5.0)    # 5 deg/s
    ref = TiltRateReference(n)
    # dg/dt = −ω × g: a positive rate about x moves g = (0, 0, 1) towards +y
    out = [ref.update(k * dt, _gravity_in_sensor(rate * k * dt)) for k in range(3 * n)]
    assert np.allclose(out[2 * n - 2], 0.0)                # not enough samples yet
    assert out[-1][0] == pytest.approx(5.0, rel=1e-3)
    assert abs(out[-1][1]) < 1e-9


def test_tilt_rate_is_zero_on_a_still_tilt_and_on_a_zero_mean_oscillation_of_one_window():
    n, dt = 40, 0.005
    ref = TiltRateReference(n)
    still = [ref.update(k * dt, 980.0 * _gravity_in_sensor(0.2)) for k in range(3 * n)]
    assert np.allclose(still[-1], 0.0, atol=1e-9)
    ref.reset()
    # a sway whose period is the window: the two halves' mean directions are the same
    sway = [ref.update(k * dt, _gravity_in_sensor(0.1 * math.sin(2 * math.pi * k / n))) for k in range(4 * n)]
    assert np.all(np.abs(np.array(sway[2 * n:])) < 1e-6)


def test_tilt_rate_repeats_the_last_direction_on_a_dropped_sample_and_ignores_zero_vectors():
    n, dt = 10, 0.01
    ref = TiltRateReference(n)
    assert np.allclose(ref.update(0.0, None), 0.0)          # nothing seen yet
    for k in range(2 * n):
        ref.update(k * dt, [0.0, 0.0, 1.0] if k % 3 else None)
    out = ref.update(2 * n * dt, [0.0, 0.0, 0.0])           # a zero vector is no direction
    assert np.all(np.isfinite(out)) and np.allclose(out, 0.0)
    with pytest.raises(ValueError):
        TiltRateReference(0)
