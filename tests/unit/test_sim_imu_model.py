"""VS-IX001 model (thesis §6.1.3): mounting, calibration, gyro ∝ angular acceleration,
dropouts. Every test is seeded."""
import math

import numpy as np
import pytest

from robovie.frames import GRAVITY_M_S2, quat_from_roll_pitch, quat_to_matrix
from robovie.sim.config import load_board_config, load_calibration
from robovie.sim.imu_model import ImuQuirks, Vsix001Model, accel_counts_to_torso_g

CFG = load_board_config()["imu"]


def model(quirks=None, seed=1):
    return Vsix001Model(CFG, np.random.default_rng(seed), quirks)


def specific_force(roll_rad, pitch_rad):
    R = quat_to_matrix(quat_from_roll_pitch(roll_rad, pitch_rad))  # torso → earth
    return R.T @ np.array([0.0, 0.0, GRAVITY_M_S2])


def angle_deg(a, b):
    c = np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b)
    return math.degrees(math.acos(min(1.0, max(-1.0, c))))


def test_upright_axes_as_thesis_mounts_them():
    # Z towards the feet reads -1 g at rest; X (left) and Y (forward) read 0 g.
    ax, ay, az, gx, gy = model(ImuQuirks.all_off()).convert([0, 0, GRAVITY_M_S2], [0, 0, 0])
    assert (ax, ay) == (0, 0)
    assert az == -int(CFG["accel"]["one_g_counts"][2])
    assert (gx, gy) == (0, 0)


def test_leaning_forward_and_left_show_on_imu_y_and_x():
    m = model(ImuQuirks.all_off())
    # Nose down (pitch +): "up" seen from the torso leans backwards (-x torso),
    # so the specific force reads negative on IMU Y (forward).
    _, ay, _, _, _ = m.convert(specific_force(0.0, math.radians(20)), [0, 0, 0])
    assert ay < -300
    ax, _, _, _, _ = m.convert(specific_force(math.radians(20), 0.0), [0, 0, 0])
    # Left side up (roll +): "up" leans to the left (+y torso) → IMU X (left) positive.
    assert ax > 300


@pytest.mark.parametrize("roll_deg, pitch_deg", [(10, 0), (0, 10), (-10, 0), (0, -10), (7, -7)])
def test_quirks_off_through_nominal_calibration_within_0p1_deg(roll_deg, pitch_deg):
    m = model(ImuQuirks.all_off())
    f = specific_force(math.radians(roll_deg), math.radians(pitch_deg))
    counts = m.convert(f, [0, 0, 0])[:3]
    g_torso = accel_counts_to_torso_g(counts, m.nominal_calibration(), CFG["axes_in_torso"])
    assert angle_deg(g_torso, f) < 0.1


def test_shipped_calibration_is_the_boards_nominal_calibration():
    shipped = load_calibration("sim_default")
    nominal = model().nominal_calibration()
    for table in ("accel", "gyro"):
        for key, v in nominal[table].items():
            np.testing.assert_allclose(shipped[table][key], v)


def test_shipped_calibration_undoes_zero_and_scale_with_disturbances_off():
    quirks = ImuQuirks(misalignment=False, noise=False, dropouts=False, gyro_offset_shift=False)
    m = model(quirks)
    f = specific_force(math.radians(10), math.radians(-4))
    counts = m.convert(f, [0, 0, 0])[:3]
    g_torso = accel_counts_to_torso_g(counts, load_calibration("sim_default"), CFG["axes_in_torso"])
    assert angle_deg(g_torso, f) < 0.1
    assert abs(np.linalg.norm(g_torso) - 1.0) < 0.003


def test_misalignment_tilts_the_reading_by_about_its_angle():
    m = model(ImuQuirks(noise=False, dropouts=False))
    f = specific_force(0.0, 0.0)
    g_torso = accel_counts_to_torso_g(m.convert(f, [0, 0, 0])[:3], m.nominal_calibration(), CFG["axes_in_torso"])
    err = angle_deg(g_torso, f)
    tilt_deg = math.hypot(CFG["accel"]["misalignment_deg"][0], CFG["accel"]["misalignment_deg"][1])
    assert abs(err - tilt_deg) < 0.15


def test_gyro_reads_angular_acceleration_not_rate():
    m = model(ImuQuirks.all_off())
    c_p = np.asarray(CFG["gyro"]["scale_deg_per_count_s2"][0])
    alpha_torso = np.array([0.0, math.radians(500.0), 0.0])  # pitch axis = torso y = IMU X
    _, _, _, gx, gy = m.convert([0, 0, GRAVITY_M_S2], alpha_torso)
    assert gx == round(500.0 / c_p) and gy == 0
    alpha_roll = np.array([math.radians(-300.0), 0.0, 0.0])  # roll axis = torso x = IMU Y
    _, _, _, gx, gy = m.convert([0, 0, GRAVITY_M_S2], alpha_roll)
    assert gx == 0 and gy == round(-300.0 / c_p)


def test_gyro_has_no_z_axis():
    m = model(ImuQuirks.all_off())
    _, _, _, gx, gy = m.convert([0, 0, GRAVITY_M_S2], [0, 0, 50.0])
    assert (gx, gy) == (0, 0)


def test_gyro_offset_shifts_under_linear_acceleration():
    m = model(ImuQuirks(noise=False, dropouts=False, misalignment=False))
    rest = np.array(m.convert([0, 0, GRAVITY_M_S2], [0, 0, 0])[3:])
    accelerating = np.array(m.convert([0, 0, 3 * GRAVITY_M_S2], [0, 0, 0])[3:])
    assert np.array_equal(rest, np.rint(CFG["gyro"]["offset_counts"]))
    assert not np.array_equal(rest, accelerating)
    off = model(ImuQuirks(noise=False, dropouts=False, misalignment=False, gyro_offset_shift=False))
    assert off.convert([0, 0, 3 * GRAVITY_M_S2], [0, 0, 0])[3:] == tuple(rest)


def test_values_are_12_bit_except_dropouts():
    m = model(ImuQuirks(dropouts=False))
    counts = m.convert([0, 0, -5 * GRAVITY_M_S2], [0, 0, 0])
    assert counts[2] == CFG["adc_max_counts"]  # 5 g along IMU +Z saturates
    for _ in range(200):
        assert all(CFG["adc_min_counts"] <= c <= CFG["adc_max_counts"] for c in m.convert([1, 2, 9], [3, 4, 5]))


def test_dropouts_at_roughly_the_configured_rate_and_reproducible():
    n = 20000
    runs = []
    for seed in (7, 7, 8):
        m = model(seed=seed)
        runs.append(np.array([m.convert([0, 0, GRAVITY_M_S2], [0, 0, 0]) for _ in range(n)]))
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    a = runs[0]
    full = np.abs(a) == CFG["dropout_full_scale_counts"]
    zero_acc_z = a[:, 2] == 0  # Z never reads 0 legitimately at rest (≈ -1000)
    p_full, p_zero = CFG["dropouts"]["full_scale_prob"], CFG["dropouts"]["zero_prob"]
    assert abs(full.mean() - p_full) < 4 * math.sqrt(p_full / (5 * n))
    assert abs(zero_acc_z.mean() - p_zero) < 4 * math.sqrt(p_zero / n)
    assert (a == 32767).any() and (a == -32767).any()


def test_no_dropouts_when_switched_off():
    m = model(ImuQuirks(dropouts=False))
    a = np.array([m.convert([0, 0, GRAVITY_M_S2], [0, 0, 0]) for _ in range(3000)])
    assert not (np.abs(a) == 32767).any() and not (a[:, 2] == 0).any()


def test_bad_inputs():
    with pytest.raises(TypeError):
        Vsix001Model(CFG, 42)
    with pytest.raises(ValueError, match="unknown IMU quirk"):
        ImuQuirks.from_dict({"nosie": False})
    with pytest.raises(ValueError):
        model().convert([0, 0], [0, 0, 0])
    with pytest.raises(ValueError):
        model().convert([0, 0, float("nan")], [0, 0, 0])
