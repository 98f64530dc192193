"""Calibration beyond the thesis' constants: the board's mounting rotation from the six
accelerometer captures, and the gyro calibration's offset-shift correction (§6.1.3)."""
import math

import numpy as np
import pytest

from robovie.calibration import (Calibration, accel_constants, accel_mounting, gyro_axis_constants,
                                 matrix_rotvec, rotvec_matrix)

ZERO = np.array([14.0, -22.0, 31.0])
ONE_G = np.array([968.0, 1034.0, 1000.0])
NAMES = ("x", "-x", "y", "-y", "z", "-z")


def six_captures(rotvec_deg, rng, noise_counts=4.5, n=300):
    """Raw counts of the six still captures with the board mounted rotated by ``rotvec_deg``."""
    R = rotvec_matrix(np.radians(rotvec_deg))
    caps = {}
    for name in NAMES:
        e = np.zeros(3)
        e["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
        caps[name] = ZERO + ONE_G * (R @ e) + rng.normal(0, noise_counts, (n, 3))
    return caps


def angle_between_deg(rv_a_deg, rv_b_deg):
    Ra, Rb = rotvec_matrix(np.radians(rv_a_deg)), rotvec_matrix(np.radians(rv_b_deg))
    return math.degrees(float(np.linalg.norm(matrix_rotvec(Ra.T @ Rb))))


@pytest.mark.parametrize("rotvec_deg", [(2.0, -3.0, 1.5), (0.0, 0.0, 0.0), (-6.0, 4.0, -8.0)])
def test_mounting_recovered_from_six_noisy_captures(rotvec_deg):
    rng = np.random.default_rng(7)
    caps = six_captures(rotvec_deg, rng)
    rv = accel_mounting(caps, ZERO, ONE_G)
    assert angle_between_deg(rv, rotvec_deg) < 0.1


def test_mounting_with_constants_from_the_same_captures():
    """The wizard's path: zeros and 1 g from the captures themselves, then the mounting."""
    rng = np.random.default_rng(8)
    true = (3.0, -2.0, 4.0)
    caps = six_captures(true, rng)
    pos = {a: caps[a] for a in "xyz"}
    horiz = {a: [caps[b] for b in NAMES if b[-1] != a] for a in "xyz"}
    zero, one_g = accel_constants(pos, horiz)
    assert np.allclose(zero, ZERO, atol=2.0)
    rv = accel_mounting(caps, zero, one_g)
    assert angle_between_deg(rv, true) < 0.3


def test_correction_maps_measured_back_to_nominal_and_two_axes_suffice():
    rng = np.random.default_rng(9)
    true = (-4.0, 1.0, 2.5)
    caps = six_captures(true, rng)
    rv = accel_mounting({k: caps[k] for k in ("z", "x")}, ZERO, ONE_G)   # two non-parallel captures
    assert angle_between_deg(rv, true) < 0.2
    cal = Calibration(ZERO, ONE_G, [0, 0], [1, 1], acc_mounting_rotvec_deg=rv)
    u = (np.mean(caps["y"], axis=0) - ZERO) / ONE_G
    nominal = cal.mounting_correction() @ (u / np.linalg.norm(u))
    assert math.degrees(math.acos(min(1.0, nominal[1]))) < 0.2          # back along +y


def test_mounting_needs_two_different_axes():
    rng = np.random.default_rng(10)
    caps = six_captures((1.0, 1.0, 1.0), rng)
    with pytest.raises(ValueError):
        accel_mounting({"z": caps["z"], "-z": caps["-z"]}, ZERO, ONE_G)


def test_signs_override_names():
    rng = np.random.default_rng(11)
    true = (2.0, 2.0, -1.0)
    caps = six_captures(true, rng)
    renamed = {"erect": caps["-z"], "side": caps["x"]}
    rv = accel_mounting(renamed, ZERO, ONE_G, signs={"erect": (2, -1.0), "side": (0, 1.0)})
    assert angle_between_deg(rv, true) < 0.2


# ---- gyro: the offset shift between the two still phases --------------------------------

def shifted_gyro_signal(offset, shift, c_p, rng, fs=200.0, angle=90.0, noise_counts=0.5):
    """Still [0,2], 90° turn over [2,4], still [4,6]; the offset moves by ``shift`` as the
    board turns (gravity direction changes: in proportion to the angle turned)."""
    t = np.arange(0, 6.0, 1 / fs)
    t1, t2 = 2.0, 4.0
    s = np.clip((t - t1) / (t2 - t1), 0, 1)
    frac = s - np.sin(2 * np.pi * s) / (2 * np.pi)
    theta = angle * frac
    alpha = np.gradient(np.gradient(theta, t), t)
    counts = offset + shift * frac + alpha / c_p + rng.normal(0, noise_counts, t.size)
    return t, counts, (0.0, t1, t2, 6.0)


def test_shift_correction_recovers_c_p_when_the_offset_shifts():
    rng = np.random.default_rng(12)
    t, counts, marks = shifted_gyro_signal(offset=2.6, shift=1.0, c_p=4.8, rng=rng)
    plain = gyro_axis_constants(t, counts, *marks)
    corr = gyro_axis_constants(t, counts, *marks, shift_correction=True)
    err_plain = abs(plain.scale_deg_per_count_s2 / 4.8 - 1.0)
    err_corr = abs(corr.scale_deg_per_count_s2 / 4.8 - 1.0)
    assert err_plain > 0.025                     # the thesis' method is off by the shift
    assert err_corr < 0.01
    assert corr.offset_counts == pytest.approx(2.6, abs=0.02)   # still the pre-turn offset
    # the corrected velocity is back to ~0 in the last still phase
    last = t >= 4.5
    assert abs(float(np.mean(corr.velocity[last]))) < 0.05 * abs(float(np.mean(plain.velocity[last])))


def test_shift_correction_changes_nothing_without_a_shift():
    rng = np.random.default_rng(13)
    t, counts, marks = shifted_gyro_signal(offset=-1.8, shift=0.0, c_p=5.3, rng=rng)
    a = gyro_axis_constants(t, counts, *marks)
    b = gyro_axis_constants(t, counts, *marks, shift_correction=True)
    assert b.scale_deg_per_count_s2 == pytest.approx(a.scale_deg_per_count_s2, rel=0.005)
    assert b.scale_deg_per_count_s2 == pytest.approx(5.3, rel=0.01)


def test_shift_correction_needs_the_last_still_phase():
    rng = np.random.default_rng(14)
    t, counts, marks = shifted_gyro_signal(offset=2.6, shift=1.0, c_p=4.8, rng=rng)
    with pytest.raises(ValueError):
        gyro_axis_constants(t, counts, *marks[:3], shift_correction=True)
