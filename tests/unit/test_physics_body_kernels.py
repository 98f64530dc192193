"""The physics body's fall check and height (robovie.physics.body.fall_k / height_k, issue 18
step 5) against the frames helpers and numpy expression they replaced, bit for bit, and bodies
stepped to a fall with each."""
import math

import numpy as np
import pytest

from robovie.frames import inclination_rad, matrix_to_quat, quat_from_roll_pitch, quat_to_matrix
from robovie.physics.body import PhysicsBody, fall_k, height_k
from robovie.physics.mjcf import Floor, load_physics_config
from robovie.robot_model import load_robot_model
from robovie.sim.body import plane_matrix
from robovie.walk import load_walk


def reference_height(R_plane, p, origin):
    """PhysicsBody.imu_height_m before the kernel: numpy's dot of the plane's normal."""
    return float(R_plane[:, 2] @ (p - origin))


def reference_fallen(xmat_row, R_plane, p, origin, tilt_max, h_min):
    q = matrix_to_quat(xmat_row.reshape(3, 3))
    return inclination_rad(q) > tilt_max or reference_height(R_plane, p, origin) < h_min


def _rotations(rng, n):
    """Random rotations, every Shepperd branch (trace > 0, and each diagonal the largest)."""
    for k in range(n):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ang = (rng.uniform(0, 0.6), rng.uniform(2.8, math.pi))[k % 2]
        if k % 5 == 4:
            axis = np.eye(3)[k % 3]           # a rotation by ~π about one axis: that diagonal leads
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        yield np.eye(3) + math.sin(ang) * K + (1 - math.cos(ang)) * K @ K


def test_height_equals_numpy_dot():
    rng = np.random.default_rng(0)
    for _ in range(20000):
        R = quat_to_matrix(quat_from_roll_pitch(*rng.uniform(-0.5, 0.5, 2)))
        xpos = rng.normal(0, 1, (4, 3)) * rng.uniform(0, 5)
        origin = (np.zeros(3), rng.normal(size=3))[int(rng.integers(2))]
        h = height_k(xpos, 2, np.ascontiguousarray(R[:, 2]), origin)
        assert h == reference_height(R, xpos[2], origin)


def test_fall_check_equals_the_helpers():
    rng = np.random.default_rng(1)
    branches = set()
    for R in _rotations(rng, 6000):
        xmat = rng.normal(size=(3, 9))
        xmat[1] = R.reshape(9)
        xpos = rng.normal(0, 0.2, (3, 3))
        Rp = plane_matrix(*rng.uniform(-0.2, 0.2, 2))
        origin = rng.normal(0, 0.1, 3)
        tilt = inclination_rad(matrix_to_quat(R))
        h = reference_height(Rp, xpos[1], origin)
        tr = R[0, 0] + R[1, 1] + R[2, 2]
        branches.add(-1 if tr > 0 else int(np.argmax(np.diag(R))))
        # thresholds at, just below and above the actual values
        for tmax, hmin in ((tilt, h), (np.nextafter(tilt, 0), h), (tilt, np.nextafter(h, 9)), (1.0, 0.0), (3.5, -9.0)):
            got = fall_k(xmat, xpos, 1, np.ascontiguousarray(Rp[:, 2]), origin, tmax, hmin)
            assert got == int(reference_fallen(xmat[1], Rp, xpos[1], origin, tmax, hmin))
    assert branches == {-1, 0, 1, 2}


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_fall_check_on_a_matrix_without_quaternion(bad):
    xmat = np.zeros((2, 9))
    xmat[1, 0] = bad
    assert fall_k(xmat, np.zeros((2, 3)), 1, np.array([0.0, 0.0, 1.0]), np.zeros(3), 1.0, 0.1) == -1
    with pytest.raises(ValueError, match="cannot normalise"):
        matrix_to_quat(xmat[1].reshape(3, 3))
    # a zero matrix has one (Shepperd's last branch): no error, the same verdict as the helpers
    z = np.zeros((2, 9))
    assert fall_k(z, np.zeros((2, 3)), 1, np.array([0.0, 0.0, 1.0]), np.zeros(3), 1.0, 0.1) == int(
        reference_fallen(z[1], np.eye(3), np.zeros(3), np.zeros(3), 1.0, 0.1))


MODEL = load_robot_model()
WALK = load_walk("default", model=MODEL)


def _reference_check_fall(body):
    """PhysicsBody._check_fall before the kernel."""
    if body.fallen:
        return
    pitch, roll = body.plane_tilt()
    R = plane_matrix(pitch, roll)
    if body.floor.kind == "moving":
        origin = body.pivot
    elif body.floor.kind == "flat_then_incline" and (pitch, roll) != (0.0, 0.0):
        origin = np.array([body.floor.edge_x_m, 0.0, 0.0])
    else:
        origin = np.zeros(3)
    q = matrix_to_quat(body.torso_matrix())
    if inclination_rad(q) > body.fall_tilt_rad or float(R[:, 2] @ (body.torso_pos() - origin)) < body.fall_min_height_m:
        body.fallen = True
        body.fall_t_s = body.t_s


@pytest.mark.parametrize("floor,tilt", [(Floor.fixed(math.radians(-14.0), 0.0), None),
                                        (Floor.moving(), lambda t: (math.radians(-20.0) * min(1.0, t), 0.0)),
                                        (Floor.flat_then_incline(math.radians(-12.0), 0.0, 0.02), None)])
def test_bodies_fall_at_the_same_step_with_either_check(floor, tilt):
    cfg = load_physics_config()
    a = PhysicsBody(MODEL, cfg, floor, tilt_fn=tilt)
    b = PhysicsBody(MODEL, cfg, floor, tilt_fn=tilt)
    b._check_fall = lambda: _reference_check_fall(b)
    for k in range(1, 801):
        t = k * 0.005
        a.step(t, WALK.joints_deg_at(t))
        b.step(t, WALK.joints_deg_at(t))
        assert (a.fallen, a.fall_t_s) == (b.fallen, b.fall_t_s)
        assert a.imu_height_m() == float(plane_matrix(*b.plane_tilt())[:, 2] @ (b.torso_pos() - (
            b.pivot if b.floor.kind == "moving" else np.array([b.floor.edge_x_m, 0.0, 0.0])
            if b.floor.kind == "flat_then_incline" and b.plane_tilt() != (0.0, 0.0) else np.zeros(3))))
    assert a.d.qpos.tolist() == b.d.qpos.tolist()


def reference_hand(xmat, cvel, xfrc, b, limit, k, c, torque_max):
    """PhysicsBody._hand while held, before the kernel; returns the new torque maximum."""
    z = xmat[b].reshape(3, 3)[:, 2]
    tilt = math.acos(max(-1.0, min(1.0, float(z[2]))))
    excess = tilt - limit
    if excess <= 0.0:
        xfrc[b, 3:6] = 0.0
        return torque_max
    axis = np.array([z[1], -z[0], 0.0])
    axis /= max(np.linalg.norm(axis), 1e-12)
    w = cvel[b, 0:3]
    tau = (k * excess - c * float(w @ axis)) * axis
    xfrc[b, 3:6] = tau
    return max(torque_max, float(np.linalg.norm(tau)))


def test_hand_equals_the_numpy_it_replaced():
    from robovie.physics.body import hand_k
    rng = np.random.default_rng(4)
    pushed = 0
    for i, R in enumerate(_rotations(rng, 8000)):
        xmat = rng.normal(size=(3, 9))
        xmat[2] = R.reshape(9)
        if i % 50 == 0:
            xmat[2, 2] = xmat[2, 5] = 0.0          # upright: the axis' norm is 0 (the 1e-12 floor)
            xmat[2, 8] = (1.0, -1.0, 1.0 + 1e-15, math.nan)[i // 50 % 4]
        cvel = rng.normal(0, 2, (3, 6))
        limit, k, c = rng.uniform(0, 0.5), rng.uniform(0, 5), rng.uniform(0, 0.5)
        prev = rng.uniform(0, 1)
        xa, xb = np.full((3, 6), 9.0), np.full((3, 6), 9.0)
        want = reference_hand(xmat, cvel, xa, 2, limit, k, c, prev)
        tau = hand_k(xmat, cvel, xb, 2, limit, k, c)
        got = max(prev, tau) if tau >= 0.0 else prev
        assert repr(xb.tolist()) == repr(xa.tolist()) and repr(got) == repr(want), i
        pushed += tau >= 0.0
    assert 1000 < pushed < 7000


def test_held_bodies_step_the_same_with_the_numpy_hand():
    """Bodies held on a steep floor, the kernel's hand and the numpy one: the same state."""
    import types
    cfg = load_physics_config()
    a = PhysicsBody(MODEL, cfg, Floor.fixed(math.radians(-10.0), 0.0), hold_s=2.0)
    b = PhysicsBody(MODEL, cfg, Floor.fixed(math.radians(-10.0), 0.0), hold_s=2.0)

    def numpy_hand(self, t_s):
        d, bb = self.d, self._torso
        if t_s >= self.hold_s:
            d.xfrc_applied[bb, 3:6] = 0.0
            self.held = False
            return
        self.hand_torque_max_nm = reference_hand(d.xmat, d.cvel, d.xfrc_applied, bb, self._hand_limit_rad,
                                                 self._hand_k, self._hand_c, self.hand_torque_max_nm)
    b._hand = types.MethodType(numpy_hand, b)
    for k in range(1, 601):
        t = k * 0.005
        a.step(t, WALK.joints_deg_at(t))
        b.step(t, WALK.joints_deg_at(t))
    assert a.hand_torque_max_nm == b.hand_torque_max_nm > 0 and a.held == b.held is False
    assert a.d.qpos.tolist() == b.d.qpos.tolist() and a.d.qvel.tolist() == b.d.qvel.tolist()


def test_imu_sense_equals_the_numpy_it_replaced():
    from robovie.physics.body import imu_sense_k
    rng = np.random.default_rng(5)
    for i in range(5000):
        sd = rng.normal(0, 10, 12)
        n = int(rng.integers(1, 4))
        acc = np.zeros(3)
        for _ in range(n):
            acc += rng.normal(0, 10, 3)
        w_prev = rng.normal(0, 3, 3)
        alpha_prev = rng.normal(0, 3, 3)
        dt = (0.005, 0.0025, rng.uniform(1e-4, 0.02), math.nan)[i % 4]
        f, omega, alpha = np.full(3, 7.0), w_prev.copy(), alpha_prev.copy()
        imu_sense_k(sd, 7, acc, n, f, omega, alpha, dt)
        w_ref = sd[7:10].copy()
        alpha_ref = alpha_prev if math.isnan(dt) else (w_ref - w_prev) / dt    # the first step keeps alpha
        assert repr((acc / n).tolist()) == repr(f.tolist()) and repr(w_ref.tolist()) == repr(omega.tolist())
        assert repr(alpha_ref.tolist()) == repr(alpha.tolist())


def test_feet_in_contact_as_the_loop_over_contact_objects():
    body = PhysicsBody(MODEL, load_physics_config(), Floor.fixed(math.radians(-4.0), 0.0))
    seen = set()
    for k in range(1, 401):
        t = k * 0.005
        body.step(t, WALK.joints_deg_at(t))
        d, want = body.d, {s: False for s in ("left", "right")}
        for i in range(d.ncon):
            c = d.contact[i]
            for s in want:
                fg = body._foot_geom[s]
                if (c.geom1 == fg and c.geom2 in body._floor_geoms) or (c.geom2 == fg and c.geom1 in body._floor_geoms):
                    want[s] = True
        got = body.feet_in_contact()
        assert got == want
        seen.add(tuple(got.values()))
    assert len(seen) >= 2


def test_the_body_kernels_have_their_one_signature_after_a_run():
    """Nothing compiled on the real-time path: each kernel keeps the one signature it was
    compiled with at import, after a held walk on a moving floor (robovie/jit.py)."""
    import numba

    from robovie.physics import body as B
    from robovie.sim import imu_kernel
    if numba.config.DISABLE_JIT:
        pytest.skip("NUMBA_DISABLE_JIT=1: the kernels run as Python")
    b = PhysicsBody(MODEL, load_physics_config(), Floor.moving(), tilt_fn=lambda t: (-0.05 * t, 0.02), hold_s=0.5)
    from robovie.sim.config import load_board_config
    from robovie.sim.imu_model import Vsix001Model
    imu = Vsix001Model(load_board_config()["imu"], np.random.default_rng(0))
    for k in range(1, 201):
        b.step(k * 0.005, WALK.joints_deg_at(k * 0.005))
        imu.convert(*b.imu_inputs())
    kernels = (B.fall_k, B.height_k, B.hand_k, B.imu_sense_k, B.servo_ctrl_k, imu_kernel.convert_k,
               imu_kernel.finite6_k)
    assert [len(k.signatures) for k in kernels] == [1] * len(kernels)
