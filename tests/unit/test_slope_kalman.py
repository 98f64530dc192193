"""§8.3 Kalman filter and its rest initialisation."""
import numpy as np
import pytest

from robovie.slope import RestInitializer, SlopeKalman


def scalar_kalman(x0, p0, q, r, zs):
    """Closed-form scalar recursion, A = C = 1: the reference for each axis."""
    x, p, out = x0, p0, []
    for z in zs:
        p = p + q                 # predict
        k = p / (p + r)           # gain
        x = x + k * (z - x)       # update
        p = (1 - k) * p
        out.append((x, p))
    return out


def test_two_state_filter_matches_scalar_recursion_per_axis():
    rng = np.random.default_rng(1)
    q, r = 0.01, 0.5
    kf = SlopeKalman(q, r)
    x0, p0 = np.array([1.0, -2.0]), np.array([0.3, 0.05])
    kf.initialise(x0, p0)
    zs = rng.normal([4.0, -7.0], 1.0, size=(60, 2))
    ref = [scalar_kalman(x0[i], p0[i], q, r, zs[:, i]) for i in range(2)]
    for k, z in enumerate(zs):
        kf.predict()
        kf.update(z)
        for i in range(2):
            assert kf.x[i] == pytest.approx(ref[i][k][0], rel=1e-12, abs=1e-12)
            assert kf.var[i] == pytest.approx(ref[i][k][1], rel=1e-12)
    # the axes are independent: no cross-covariance appears
    assert kf.P[0, 1] == pytest.approx(0.0, abs=1e-15)


def test_same_numbers_as_filterpy_kalman_filter():
    """The scalar form is filterpy's KalmanFilter (F = H = I₂, Q, R diagonal) step for step,
    including a change of noise and predictions without a measurement."""
    from filterpy.kalman import KalmanFilter
    rng = np.random.default_rng(3)
    ref = KalmanFilter(dim_x=2, dim_z=2)
    ref.F, ref.H = np.eye(2), np.eye(2)
    kf = SlopeKalman(0.01, 0.5)
    ref.Q, ref.R = np.eye(2) * 0.01, np.eye(2) * 0.5
    kf.initialise([1.0, -2.0], [0.3, 0.05])
    ref.x, ref.P = np.array([[1.0], [-2.0]]), np.diag([0.3, 0.05])
    for k in range(300):
        if k == 100:
            kf.set_noise(1e-4, 2.0)
            ref.Q, ref.R = np.eye(2) * 1e-4, np.eye(2) * 2.0
        kf.predict()
        ref.predict()
        if k % 7:
            z = rng.normal([4.0, -7.0], 1.0)
            kf.update(z)
            ref.update(z.reshape(2, 1))
        assert np.allclose(kf.x, ref.x.ravel(), rtol=1e-13, atol=0.0)
        assert np.allclose(kf.P, ref.P, rtol=1e-13, atol=1e-300)


def test_predict_only_grows_variance_by_q_and_keeps_state():
    kf = SlopeKalman(0.02, 1.0)
    kf.initialise([3.0, 4.0], [0.1, 0.2])
    for k in range(1, 6):
        kf.predict()
        assert list(kf.x) == [3.0, 4.0]
        assert kf.var == pytest.approx([0.1 + 0.02 * k, 0.2 + 0.02 * k])


def test_init_state_is_sample_mean_and_p0_the_sample_variances():
    rng = np.random.default_rng(2)
    samples = rng.normal([2.0, -5.0], [0.2, 0.1], size=(200, 2))
    ini = RestInitializer(200, max_range_deg=1.5, ddof=1)
    results = [ini.add(*s) for s in samples]
    assert all(r is None for r in results[:-1])
    mean, var = results[-1]
    assert mean == pytest.approx(samples.mean(axis=0))
    assert var == pytest.approx(samples.var(axis=0, ddof=1))
    kf = SlopeKalman(1e-4, 0.1)
    kf.initialise(mean, var)
    assert np.allclose(kf.P, np.diag(samples.var(axis=0, ddof=1)))


def test_stillness_check_rejects_a_moving_batch_and_restarts():
    ini = RestInitializer(50, max_range_deg=1.0)
    moving = np.linspace(0, 3.0, 50)            # 3° drift on roll: robot moved
    assert all(ini.add(m, 0.0) is None for m in moving)
    assert ini.rejections == 1 and ini.count == 0
    out = [ini.add(0.5, 0.1 * (k % 2)) for k in range(50)]
    assert out[-1] is not None and ini.rejections == 1
    assert out[-1][0] == pytest.approx([0.5, 0.05])


def test_bad_noise_values_are_refused():
    with pytest.raises(ValueError, match="r_deg2"):
        SlopeKalman(0.1, 0.0)
    with pytest.raises(ValueError, match="q_deg2"):
        SlopeKalman(float("nan"), 1.0)
