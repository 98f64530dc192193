"""The physics body's servo model (robovie.physics.body.servo_ctrl_k, issue 18 step 4) against the
numpy expression it replaced in PhysicsBody._physics_step, bit for bit, and the body stepping
with it."""
import math

import numpy as np
import pytest

from robovie.physics.body import PhysicsBody, servo_ctrl_k
from robovie.physics.mjcf import Floor, load_physics_config
from robovie.robot_model import load_robot_model
from robovie.walk import load_walk


def numpy_servo(qpos, qadr, sensed, target, cal_offset, kp, tau_max, deadband, backlash, ctrl, act):
    """PhysicsBody._physics_step's servo model before the kernel (reference only)."""
    q = qpos[qadr]
    if backlash > 0:
        half = 0.5 * backlash
        sensed = np.clip(sensed, q - half, q + half)
    else:
        sensed = q
    e = target + cal_offset - sensed
    if deadband > 0:
        e = np.sign(e) * np.maximum(np.abs(e) - deadband, 0.0)
    ctrl[act] = np.clip(kp * e, -tau_max, tau_max)
    return sensed


@pytest.mark.parametrize("deadband,backlash", [(0.0, 0.0), (0.004, 0.0), (0.0, 0.009), (0.004, 0.009)])
def test_servo_kernel_equals_the_numpy_it_replaced(deadband, backlash):
    rng = np.random.default_rng(0)
    n = 17
    qadr = rng.permutation(np.arange(7, 7 + n)).astype(np.int32)
    act = rng.permutation(n).astype(np.int64)
    for k in range(400):
        qpos = rng.normal(0, 0.5, 7 + n)
        sensed = qpos[qadr] + rng.normal(0, 0.01, n)
        target = qpos[qadr] + rng.normal(0, 0.02, n) * (k % 3)          # every third: exact zero error
        cal = rng.normal(0, 0.01, n) * (k % 2)
        if k % 5 == 0:
            target[3], target[4] = math.nan, -0.0
        kp = rng.uniform(1.0, 20.0, n)
        tau = rng.uniform(0.05, 0.3, n)
        ctrl_ref, ctrl = np.full(n, 7.0), np.full(n, 7.0)
        s_ref = numpy_servo(qpos, qadr, sensed.copy(), target, cal, kp, tau, deadband, backlash, ctrl_ref, act)
        s = sensed.copy()
        servo_ctrl_k(qpos, qadr, s, target, cal, kp, tau, deadband, backlash, ctrl, act)
        assert np.array_equal(s, s_ref, equal_nan=True)
        assert repr(ctrl.tolist()) == repr(ctrl_ref.tolist()), k     # the same bits, zeros' signs included


def test_body_state_after_stepping_is_what_the_numpy_servo_model_gives():
    """A body stepped with the kernel and one whose physics step is the numpy model: the same
    MuJoCo state bit for bit after 2 s of the walk (deadband and backlash on)."""
    model = load_robot_model()
    walk = load_walk("default", model=model)
    cfg = load_physics_config()
    cfg["servo"]["deadband_deg"], cfg["servo"]["backlash_deg"] = 0.3, 0.5
    a = PhysicsBody(model, cfg, Floor.fixed(math.radians(-6.0), 0.0))
    b = PhysicsBody(model, cfg, Floor.fixed(math.radians(-6.0), 0.0))

    def numpy_step(t_s, body=b):
        import mujoco
        d = body.d
        body.sensed = numpy_servo(d.qpos, body._qadr, body.sensed, body.target, body.cal_offset, body.kp,
                                  body.tau_max, body.deadband, body.backlash, d.ctrl, body._act)
        mujoco.mj_step(body.m, d)

    b._physics_step = numpy_step
    for k in range(1, 401):
        t = k * 0.005
        a.step(t, walk.joints_deg_at(t))
        b.step(t, walk.joints_deg_at(t))
    assert a.d.qpos.tolist() == b.d.qpos.tolist() and a.d.qvel.tolist() == b.d.qvel.tolist()
    assert [v.tolist() for v in a.imu_inputs()] == [v.tolist() for v in b.imu_inputs()]
