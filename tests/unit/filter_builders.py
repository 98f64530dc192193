"""Filters for the unit tests, built the way every caller builds them: defaults.toml
[filter] + named changes (``filter_settings``, which refuses an unknown key) through
``make_filter``.

``plain`` / ``plain_tilt`` switch off what defaults.toml turns on (the fast initial gain
ramp, filter-level rest detection, the accelerometer low-pass) and, for the EKF, take the
accelerometer noise and direction residual these tests were written with, so a test
that checks one mechanism sees that mechanism alone.
"""
from robovie.fusion.factory import make_filter
from robovie.fusion.settings import filter_settings

PLAIN = {"init_s": 0.0, "rest_gyro_rad_s": 0.0, "acc_lp_tau_s": 0.0}
PLAIN_TILT = {**PLAIN, "tilt_acc_noise": 0.05, "tilt_acc_vector_mean": False}


def plain(mode, **changes):
    """An OrientationFilter (thesis / projected / full): defaults.toml, PLAIN, ``changes``."""
    return make_filter(filter_settings(mode=mode, **{**PLAIN, **changes}))


def plain_tilt(**changes):
    """A TiltFilter: defaults.toml, PLAIN_TILT, ``changes`` (``tilt_*`` keys by their config names)."""
    return make_filter(filter_settings(mode="tilt", **{**PLAIN_TILT, **changes}))
