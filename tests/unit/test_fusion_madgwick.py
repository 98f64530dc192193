"""Orientation filter modes (SPEC §5, thesis §6.2)."""
import math

import numpy as np
import pytest
from filter_strategies import steps
from hypothesis import given, settings, strategies as st

from robovie.frames import inclination_rad, quat_from_roll_pitch, quat_to_matrix, remove_heading
from robovie.fusion import load_fusion_config
from robovie.fusion.factory import make_filter
from robovie.fusion.madgwick import MODES, OrientationFilter
from robovie.fusion.settings import filter_settings
from filter_builders import plain


def gravity_in_sensor(q):
    return quat_to_matrix(q)[2, :]


def test_full_mode_matches_ahrs_madgwick_sample_by_sample():
    from ahrs.filters import Madgwick
    rng = np.random.default_rng(1)
    beta = 0.07
    peer = Madgwick(gain=beta)
    f = plain("full", beta=beta, max_gap_s=1.0)
    f.update(0.0, [0.0, 0.0, 0.0], [0.3, -0.2, 9.7])
    q_peer = f.quat.copy()
    t = 0.0
    worst = 0.0
    for _ in range(1500):
        dt = rng.uniform(0.002, 0.012)  # jittered Δt, passed explicitly to the peer
        t += dt
        g = rng.normal(0.0, 1.5, 3)     # nonzero: ahrs skips the whole update at |ω| = 0
        a = rng.normal(0.0, 2.0, 3) + [0.0, 0.0, 9.8]
        q_peer = np.asarray(peer.updateIMU(q_peer, g, a, dt=dt), dtype=float).reshape(4)
        worst = max(worst, float(np.max(np.abs(q_peer - f.update(t, g, a)))))
    assert worst < 1e-9


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("roll,pitch", [(0.4, -0.3), (-1.2, 0.5), (2.6, 0.2)])
def test_initial_attitude_from_accelerometer(mode, roll, pitch):
    q_true = remove_heading(quat_from_roll_pitch(roll, pitch))
    f = plain(mode, beta=0.1)
    q = f.update(0.0, [0.0, 0.0, 0.0], 9.81 * gravity_in_sensor(q_true))
    assert f.status == "initialised"
    assert np.allclose(gravity_in_sensor(q), gravity_in_sensor(q_true), atol=1e-9)


@pytest.mark.parametrize("mode", MODES)
def test_converges_to_a_static_tilt_from_a_wrong_start(mode):
    q_true = remove_heading(quat_from_roll_pitch(0.5, -0.4))
    f = plain(mode, beta=0.5, max_gap_s=1.0)
    f.update(0.0, [0, 0, 0], [0.0, 0.0, 1.0])  # starts level
    for i in range(1, 2000):
        q = f.update(i * 0.005, [0, 0, 0], gravity_in_sensor(q_true))
    assert np.dot(gravity_in_sensor(q), gravity_in_sensor(q_true)) > math.cos(math.radians(0.2))


def test_thesis_mode_integrates_roll_rate():
    f = plain("thesis", beta=0.0, max_gap_s=1.0)
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    for i in range(1, 101):
        q = f.update(i * 0.01, [0.5, 0.0, 0.0], [0, 0, 1])  # β = 0: accel ignored
    assert math.isclose(inclination_rad(q), 0.5, abs_tol=1e-3)




@settings(max_examples=60, deadline=None)
@given(steps=steps, beta=st.floats(min_value=0.0, max_value=5.0))
def test_every_mode_keeps_unit_finite_quaternion(steps, beta):
    for mode in MODES:
        f = plain(mode, beta=beta, max_gap_s=0.1)
        t = 0.0
        for dt, g, a in steps:
            t += dt  # includes repeated timestamps, going back in time and gaps
            q = f.update(t, g, a)
            assert np.all(np.isfinite(q))
            assert abs(np.linalg.norm(q) - 1.0) < 1e-9
            if mode == "thesis":
                assert q[3] == 0.0  # eq. 6.15: never a heading component


@settings(max_examples=40, deadline=None)
@given(steps=steps)
def test_projected_mode_never_has_a_heading(steps):
    f = plain("projected", beta=0.2, max_gap_s=0.1)
    t = 0.0
    for dt, g, a in steps:
        t += dt
        q = f.update(t, g, a)
        assert abs(q[3]) < 1e-12
        assert np.allclose(remove_heading(q), q, atol=1e-9)


@pytest.mark.parametrize("mode", MODES)
def test_gap_and_repeated_timestamp_reinitialise_from_accel(mode):
    f = plain(mode, beta=0.1, max_gap_s=0.1)
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    f.update(0.01, [1.0, 0, 0], [0, 0, 1])
    assert f.status == "ok"
    a_tilt = [0.0, math.sin(0.7), math.cos(0.7)]
    q = f.update(0.01, [0, 0, 0], a_tilt)           # repeated timestamp
    assert f.status == "reinitialised"
    assert np.allclose(gravity_in_sensor(q), a_tilt, atol=1e-9)
    f.update(5.0, [0, 0, 0], [0, 0, 1])             # gap
    assert f.status == "reinitialised"


@pytest.mark.parametrize("mode", MODES)
def test_zero_or_nonfinite_accel_skips_correction_and_nonfinite_gyro_is_rejected(mode):
    f = plain(mode, beta=1.0, max_gap_s=1.0)
    f.update(0.0, [0, 0, 0], [0, 0, 1])
    q0 = f.quat
    q1 = f.update(0.01, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert f.status == "no_correction" and np.allclose(q0, q1)
    f.update(0.02, [0.0, 0.0, 0.0], [np.nan, 0.0, 1.0])
    assert f.status == "no_correction"
    q2 = f.update(0.03, [np.nan, 0.0, 0.0], [0.0, 1.0, 0.0])
    assert f.status == "rejected" and np.array_equal(q2, q1)


def test_no_valid_accel_yet_keeps_initialising():
    f = plain("projected", beta=0.1)
    f.update(0.0, [0.1, 0, 0], [0, 0, 0])
    assert f.status == "initialising" and not f.initialised


def test_projected_keeps_inclination_under_heading_motion_where_thesis_zeroing_does_not():
    """Sensor x vertical (90° pitch), gyro about x = pure heading rotation in the earth:
    the inclination must not change. The swing–twist projection keeps it; zeroing q4
    (the thesis' constraint) turns it into spurious roll. This is why `projected` is default."""
    q_true = remove_heading(quat_from_roll_pitch(0.0, math.radians(80)))
    res = {}
    for mode in ("projected", "thesis"):
        f = plain(mode, beta=0.0, max_gap_s=1.0)
        f.update(0.0, [0, 0, 0], gravity_in_sensor(q_true))
        g_s = gravity_in_sensor(q_true)
        w = 1.0 * g_s  # rotation about the vertical, seen in the sensor frame, no z part...
        w[2] = 0.0     # ...minus the missing Z gyro: the 2-axis board sees the x part only
        for i in range(1, 201):
            q = f.update(i * 0.005, w, g_s)
        res[mode] = math.degrees(math.acos(np.clip(gravity_in_sensor(q) @ g_s, -1, 1)))
    assert res["projected"] < 0.5 * res["thesis"]


def test_gravity_rate_estimate_recovers_missing_z_rotation():
    """Tilted 50°, spinning about the sensor z axis at 1 rad/s with no z gyro: the
    gravity vector's motion carries that rate; the projected mode's estimate uses it."""
    q = remove_heading(quat_from_roll_pitch(math.radians(50), 0.0))
    dt = 0.004
    errs = {}
    for gain in (0.0, 1.0):
        f = plain("projected", beta=0.05, max_gap_s=1.0, gravity_rate_gain=gain, gravity_rate_tau_s=0.02)
        qt = q.copy()
        e = []
        for i in range(1000):
            qt = qt + 0.5 * dt * np.array([-qt[3], qt[2], -qt[1], qt[0]]) * 1.0  # q ⊗ [0,0,0,1]
            qt = qt / np.linalg.norm(qt)
            g_s = gravity_in_sensor(qt)
            qe = f.update(i * dt, [0.0, 0.0, 0.0], g_s)
            if i > 100:
                e.append(math.acos(np.clip(gravity_in_sensor(qe) @ g_s, -1, 1)))
        errs[gain] = float(np.mean(e))
    assert errs[1.0] < 0.3 * errs[0.0]


def test_factory_uses_defaults_and_rejects_bad_mode():
    cfg = load_fusion_config()
    f = make_filter(filter_settings(cfg))
    assert f.mode == cfg["filter"]["mode"] and f.beta == cfg["filter"]["beta"]
    for mode in MODES:
        assert type(make_filter(filter_settings(cfg, mode=mode))) is OrientationFilter
    with pytest.raises(ValueError, match="filter.mode"):
        plain("yawless", beta=0.1)


def test_zeta_learns_a_constant_gyro_bias_at_rest():
    bias = np.array([0.03, -0.02, 0.0])
    err = {}
    for zeta in (0.0, 0.2):
        f = plain("full", beta=0.02, max_gap_s=1.0, bias_gain_zeta=zeta)
        for i in range(6000):
            q = f.update(i * 0.005, bias, [0.0, 0.0, 1.0])
        err[zeta] = inclination_rad(q)
    assert np.allclose(f.gyro_bias_rad_s[:2], bias[:2], atol=2e-3)
    assert err[0.2] < err[0.0]


# ---- one settings structure: defaults.toml [filter] only, strictly -----------------------------

def test_settings_are_exactly_the_filter_section_and_loading_is_strict():
    import dataclasses
    from robovie.config import ConfigError
    from robovie.fusion.settings import FilterSettings
    section = load_fusion_config()["filter"]
    assert [f.name for f in dataclasses.fields(FilterSettings)] == list(section)
    # no field has a default of its own: the numbers are defaults.toml's
    assert all(f.default is dataclasses.MISSING for f in dataclasses.fields(FilterSettings))
    missing = {k: v for k, v in section.items() if k != "rest_tau_s"}
    with pytest.raises(ConfigError, match="filter.rest_tau_s"):
        FilterSettings.from_section(missing)
    with pytest.raises(ConfigError, match="filter.betta"):
        FilterSettings.from_section({**section, "betta": 0.1})
    with pytest.raises(ConfigError, match="filter.tilt_acc_nois"):
        filter_settings(tilt_acc_nois=0.2)
    with pytest.raises(ConfigError, match="filter.beta"):
        filter_settings(beta="0.1")
    s = filter_settings(mode="full", beta=0.2)
    assert (s.mode, s.beta, s.rest_gyro_rad_s) == ("full", 0.2, section["rest_gyro_rad_s"])
    # the classes have no defaults of their own either: one parameter, the settings
    import inspect
    from robovie.fusion.tilt import TiltFilter
    for cls in (OrientationFilter, TiltFilter):
        params = list(inspect.signature(cls.__init__).parameters.values())[1:]
        assert [p.name for p in params] == ["settings"] and params[0].default is inspect.Parameter.empty


def test_fusion_core_reads_its_sections_strictly():
    from robovie.calibration import Calibration
    from robovie.config import ConfigError
    from robovie.fusion.pipeline import FusionCore
    cal = Calibration([0, 0, 0], [1000, 1000, 1000], [0, 0], [5, 5])
    cfg = load_fusion_config()
    for sec, key in (("rest", "max_acc_drift_counts"), ("bias", "walking_leak_tau_s"),
                     ("conditioning", "adc_max_counts"), ("filter", "max_step_s")):
        broken = {**cfg, sec: {k: v for k, v in cfg[sec].items() if k != key}}
        with pytest.raises(ConfigError, match=f"{sec}.{key}"):
            FusionCore(cal, config=broken)
    with pytest.raises(ConfigError, match="rest.windw_samples"):
        FusionCore(cal, config={**cfg, "rest": {**cfg["rest"], "windw_samples": 3}})
    assert FusionCore(cal, config=cfg).filter.settings == filter_settings(cfg)
