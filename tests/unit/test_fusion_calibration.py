"""Calibration file and maths (thesis §6.1.3)."""
from pathlib import Path

import numpy as np
import pytest

from robovie.calibration import (Calibration, accel_constants, check_still, compare_calibrations,
                                 gyro_axis_constants, load_calibration, plot_gyro_calibration,
                                 save_calibration, turn_extent)
from robovie.fusion import load_fusion_config

CFG = load_fusion_config()["calibration"]
NOMINAL = Path(__file__).resolve().parents[2] / "src/robovie/data/calibration/sim_default.toml"


def test_save_load_roundtrip(tmp_path):
    cal = Calibration([1.5, -2, 3], [970, 1030, 1000], [2.5, -1.5], [4.8, 5.25],
                      meta={"date": "2024-01-01", "source": "unit test"})
    p = tmp_path / "cal.toml"
    save_calibration(cal, p)
    assert load_calibration(p) == cal


def test_missing_key_is_reported(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[accel]\nzero_counts = [0, 0, 0]\n")
    with pytest.raises(ValueError, match="one_g_counts"):
        load_calibration(p)


@pytest.mark.skipif(not NOMINAL.exists(), reason="simulated board's nominal calibration not present")
def test_loads_the_simulated_boards_nominal_calibration():
    cal = load_calibration(NOMINAL)
    assert len(cal.acc_zero_counts) == 3 and len(cal.gyro_scale_deg_per_count_s2) == 2


def test_accel_constants_from_three_gravity_captures():
    rng = np.random.default_rng(0)
    zero = np.array([14.0, -22.0, 31.0])
    one_g = np.array([968.0, 1034.0, 1000.0])
    caps = {}
    for i, a in enumerate("xyz"):
        g = np.zeros(3)
        g[i] = 1.0 if a != "z" else -1.0   # sign does not matter: one_g is a magnitude
        caps[a] = zero + one_g * g + rng.normal(0, 3, (400, 3))
    z, o = accel_constants(caps)
    assert np.allclose(z, zero, atol=0.5) and np.allclose(o, one_g, atol=0.8)


def _gyro_phase_signal(offset, c_p, fs=200.0, angle=90.0):
    t = np.arange(0, 6.0, 1 / fs)
    t0, t1, t2, t3 = 0.0, 2.0, 4.0, 6.0
    # angle profile: smooth 90° over [t1, t2]; angular acceleration = its 2nd derivative
    s = np.clip((t - t1) / (t2 - t1), 0, 1)
    theta = angle * (s - np.sin(2 * np.pi * s) / (2 * np.pi))
    alpha = np.gradient(np.gradient(theta, t), t)
    return t, offset + alpha / c_p, (t0, t1, t2, t3)


def test_gyro_axis_constants_recover_offset_and_scale():
    t, counts, marks = _gyro_phase_signal(offset=2.6, c_p=4.8)
    r = gyro_axis_constants(t, counts, *marks)
    assert r.offset_counts == pytest.approx(2.6, abs=0.02)
    assert r.scale_deg_per_count_s2 == pytest.approx(4.8, rel=0.02)
    with pytest.raises(ValueError):
        gyro_axis_constants(t, counts, 2.0, 1.0, 3.0)


def _late_turn(delay_s, offset=2.6, c_p=4.8, fs=200.0, seed=0):
    """The sim's held turn (smoothstep, 90° in 1 s; the acceleration jumps at both ends),
    started ``delay_s`` after its mark at 1.5 s, with 2 counts of noise."""
    t = np.arange(0, 4.5, 1 / fs)
    t_on, T = 1.5 + delay_s, 1.0
    x = np.clip((t - t_on) / T, 0, 1)
    inside = (x > 0) & (x < 1)
    alpha = np.where(inside, 90.0 * (6 - 12 * x) / T ** 2, 0.0)
    return t, offset + alpha / c_p + np.random.default_rng(seed).normal(0, 2.0, t.size)


def test_turn_extent_finds_a_late_turn_and_its_marks_keep_c_p():
    t0, t1, t3 = 0.05, 1.5, 4.45
    t2 = t1 + 1.0 + 0.3                        # the wizard's nominal marks (1.5 s still, 1 s turn)
    t, g = _late_turn(0.5)                     # the hand started 0.5 s late
    start, end = turn_extent(t, g, t0, t1)
    assert start == pytest.approx(2.0, abs=0.01) and end == pytest.approx(3.0, abs=0.01)
    cut = gyro_axis_constants(t, g, t0, t1, t2, t3, shift_correction=True)
    kept = gyro_axis_constants(t, g, t0, min(t1, start - 0.02), max(t2, end + 0.05), t3, shift_correction=True)
    assert abs(cut.scale_deg_per_count_s2 / 4.8 - 1) > 0.04     # the nominal marks cut the turn's end
    assert kept.scale_deg_per_count_s2 == pytest.approx(4.8, rel=0.02)
    assert kept.offset_counts == pytest.approx(2.6, abs=0.4)


def test_turn_extent_none_when_still_and_ignores_a_zero_dropout():
    t = np.arange(0, 3.0, 1 / 200.0)
    g = 2.6 + np.random.default_rng(1).normal(0, 2.0, t.size)
    assert turn_extent(t, g, 0.05, 1.5) is None
    g[300] = 0.0                               # a failed read (§6.1.3) is not a turn
    assert turn_extent(t, g, 0.05, 1.5) is None


def test_stillness_check_rejects_motion_with_a_reason():
    rng = np.random.default_rng(2)
    still = rng.normal([10, -20, 1000], 3, (300, 3))
    assert check_still(still, CFG["still_max_std_counts"], CFG["still_max_drift_counts"]).ok
    moved = still.copy()
    moved[150:, 1] += 200                       # tipped halfway through
    r = check_still(moved, CFG["still_max_std_counts"], CFG["still_max_drift_counts"], names="xyz")
    assert not r.ok and "y" in r.reason
    ramp = still + np.linspace(0, 60, 300)[:, None] * [1, 0, 0]  # slow drift, small std
    r = check_still(ramp, 1e9, CFG["still_max_drift_counts"])
    assert not r.ok and "shifted" in r.reason


def test_compare_flags_only_the_constant_that_moved():
    old = Calibration([14, -22, 31], [968, 1034, 1000], [2.6, -1.8], [4.8, 5.3])
    new = Calibration([15, -22, 31], [968, 1034, 1000], [2.6, -1.8], [6.0, 5.3])
    flagged = [(k, i) for k, i, _o, _n, _r, f in compare_calibrations(new, old, CFG["compare_rel_tol"]) if f]
    assert flagged == [("gyro_scale_deg_per_count_s2", 0)]


def test_plot_writes_a_png(tmp_path):
    t, counts, marks = _gyro_phase_signal(offset=2.6, c_p=4.8)
    p = tmp_path / "fig64.png"
    plot_gyro_calibration(t, counts, marks, p)
    assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _min_jerk_turn(gap_s: float, at: float, T: float = 0.6, cp: float = 5.3, off: float = 10.0):
    """A 90° min-jerk turn over T s from 1 s, read as angular acceleration counts at 200 Hz,
    with the samples of ``gap_s`` from ``at`` (share of the turn) lost."""
    t = np.arange(0.0, 4.0, 0.005)
    s = np.clip((t - 1.0) / T, 0.0, 1.0)
    alpha = 90.0 * (60 * s - 180 * s ** 2 + 120 * s ** 3) / T ** 2 * ((t >= 1.0) & (t <= 1.0 + T))
    g = alpha / cp + off
    tg = 1.0 + at * T
    keep = ~((t > tg) & (t < tg + gap_s))
    return t[keep], g[keep]


def test_a_pause_during_the_turn_costs_c_p_and_is_seen():
    """The gyro wizard's gap check (calibrate --max-turn-gap-s): a 90 ms pause at the turn's
    acceleration peak takes c_p several per cent off; 30 ms (the default) well under 1 %; the
    largest gap is measured inside the turn's marks, their edges included."""
    from robovie.calibration import largest_gap_s
    errs = {}
    for gap in (0.0, 0.03, 0.09):
        t, g = _min_jerk_turn(gap, 0.05)
        cp = gyro_axis_constants(t, g, 0.05, 0.98, 1.9, 3.9, 90.0).scale_deg_per_count_s2
        errs[gap] = abs(cp / 5.3 - 1.0)
        seen = largest_gap_s(t, 0.95, 1.65)
        assert max(0.005, gap) - 1e-6 <= seen <= max(0.005, gap) + 0.005 + 1e-6, (gap, seen)
    assert errs[0.0] < 0.001 and errs[0.03] < 0.01 and errs[0.09] > 0.05, errs
    assert largest_gap_s([0.0, 1.0], 0.2, 0.5) == pytest.approx(0.3)     # nothing inside: the span
