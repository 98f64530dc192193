"""The VS-IX001 model's compiled conversion (robovie.sim.imu_kernel, issue 18 step 5) against
the Python it replaced in Vsix001Model.convert, bit for bit: the same counts and the same
Generator state afterwards, every quirk switch, dropouts, clipping, rounding ties, and the
same errors for bad input."""
import math

import numpy as np
import pytest

from robovie.frames import GRAVITY_M_S2
from robovie.sim.config import load_board_config
from robovie.sim.imu_model import ImuQuirks, Vsix001Model

CFG = load_board_config()["imu"]


def reference_convert(self, specific_force_torso_m_s2, angular_accel_torso_rad_s2):
    """Vsix001Model.convert before the kernel (test reference only)."""
    f = np.asarray(specific_force_torso_m_s2, dtype=float)
    a = np.asarray(angular_accel_torso_rad_s2, dtype=float)
    if f.shape != (3,) or a.shape != (3,):
        raise ValueError("specific force and angular acceleration must be finite 3-vectors")
    f, a = f.tolist(), a.tolist()
    if not all(map(math.isfinite, f + a)):
        raise ValueError("specific force and angular acceleration must be finite 3-vectors")
    M, zero, one_g, acc_noise, g_off, g_sens, up, g_scale, g_noise = (
        self.imu_from_torso.tolist(), self.accel_zero_counts.tolist(), self.accel_one_g_counts.tolist(),
        self.accel_noise_counts.tolist(), self.gyro_offset_counts.tolist(),
        self.gyro_g_sensitivity.tolist(), self.upright_f_imu_g.tolist(),
        self.gyro_scale_deg_per_count_s2.tolist(), self.gyro_noise_counts.tolist())
    f_imu_g = [(r[0] * f[0] + r[1] * f[1] + r[2] * f[2]) / GRAVITY_M_S2 for r in M]
    alpha_deg_s2 = [math.degrees(r[0] * a[0] + r[1] * a[1] + r[2] * a[2]) for r in M[:2]]
    n3 = self.rng.standard_normal(3).tolist()
    acc = [zero[i] + one_g[i] * f_imu_g[i] + acc_noise[i] * n3[i] for i in range(3)]
    df = [f_imu_g[i] - up[i] for i in range(3)]
    n2 = self.rng.standard_normal(2).tolist()
    gyro = [g_off[i] + (g_sens[i][0] * df[0] + g_sens[i][1] * df[1] + g_sens[i][2] * df[2])
            + alpha_deg_s2[i] / g_scale[i] + g_noise[i] * n2[i] for i in range(2)]
    lo, hi = self.adc_min_counts, self.adc_max_counts
    out = [int(min(max(float(round(v)), lo), hi)) for v in acc + gyro]
    if self.zero_prob or self.full_prob:
        u = self.rng.random(5).tolist()
        neg = self.rng.random(5).tolist()
        zp, fp, fs = self.zero_prob, self.full_prob, self.full_scale_counts
        out = [0 if u[i] < zp else ((-fs if neg[i] < 0.5 else fs) if u[i] < zp + fp else out[i])
               for i in range(5)]
    return tuple(out)


def _cfg(**drop):
    c = {**CFG, "dropouts": {**CFG.get("dropouts", {}), **drop}}
    return c


QUIRKS = [None, ImuQuirks.all_off(), ImuQuirks(noise=False), ImuQuirks(dropouts=False, misalignment=False),
          ImuQuirks(scale_mismatch=False, gyro_offset_shift=False)]


def _inputs(rng, n):
    for k in range(n):
        scale = (1.0, 30.0, 1e3, 1e-300)[k % 4]
        f = rng.normal(0, 1, 3) * scale + (np.array([0.0, 0.0, GRAVITY_M_S2]) if k % 2 else 0.0)
        a = rng.normal(0, 50, 3) * scale
        if k % 7 == 0:
            f[k % 3] = -0.0
        yield f, a


@pytest.mark.parametrize("qi", range(len(QUIRKS)))
@pytest.mark.parametrize("drop", [{}, {"zero_prob": 0.2, "full_scale_prob": 0.3}, {"zero_prob": 0.0, "full_scale_prob": 1.0}])
def test_convert_equals_the_python_it_replaced(qi, drop):
    a_m = Vsix001Model(_cfg(**drop), np.random.default_rng(7), QUIRKS[qi])
    b_m = Vsix001Model(_cfg(**drop), np.random.default_rng(7), QUIRKS[qi])
    for f, a in _inputs(np.random.default_rng(qi), 600):
        got = a_m.convert(f, a)
        want = reference_convert(b_m, f, a)
        assert got == want and all(type(v) is int for v in got)
        assert a_m.rng.bit_generator.state == b_m.rng.bit_generator.state


def test_rounding_ties_and_clipping_as_python():
    """Values exactly on .5 (half to even, as Python's round) and far outside the ADC range."""
    m = Vsix001Model(CFG, np.random.default_rng(0), ImuQuirks.all_off())
    r = Vsix001Model(CFG, np.random.default_rng(0), ImuQuirks.all_off())
    one_g = float(m.accel_one_g_counts[0])
    for counts in (0.5, 1.5, 2.5, -0.5, -1.5, 1e6, -1e6):
        f = np.linalg.solve(m.imu_from_torso, np.array([counts, counts, counts]) / one_g * GRAVITY_M_S2)
        assert m.convert(f, [0.0, 0.0, 0.0]) == reference_convert(r, f, [0.0, 0.0, 0.0])
    # lists and int inputs, as the old np.asarray(dtype=float) took them
    assert m.convert([0, 0, 10], (1, 2, 3)) == reference_convert(r, [0, 0, 10], (1, 2, 3))


@pytest.mark.parametrize("f,a", [([0, 0, math.nan], [0, 0, 0]), ([0, 0, 9.8], [math.inf, 0, 0]),
                                 ([0, 0], [0, 0, 0]), ([0, 0, 9.8], [[0, 0, 0]]), (5.0, [0, 0, 0])])
def test_bad_input_same_error_and_no_draw(f, a):
    m = Vsix001Model(CFG, np.random.default_rng(3))
    state = m.rng.bit_generator.state
    with pytest.raises(ValueError, match="finite 3-vectors"):
        m.convert(f, a)
    r = Vsix001Model(CFG, np.random.default_rng(3))
    with pytest.raises(ValueError, match="finite 3-vectors"):
        reference_convert(r, f, a)
    assert m.rng.bit_generator.state == state


def test_overflowing_counts_raise_as_python_round_did():
    m = Vsix001Model(CFG, np.random.default_rng(3))
    r = Vsix001Model(CFG, np.random.default_rng(3))
    f = [1e308, 1e308, 1e308]
    with pytest.raises(OverflowError) as want:
        reference_convert(r, f, [0.0, 0.0, 0.0])
    with pytest.raises(OverflowError) as got:
        m.convert(f, [0.0, 0.0, 0.0])
    assert str(got.value) == str(want.value)
