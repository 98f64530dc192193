"""``PhysicsBody``: the simulated board's ``Body`` backed by MuJoCo (issue 8).

Implements ``robovie.sim.body.Body`` (``step``, ``imu_inputs``, ``truth``) so the
simulated board, the bridge and every service run unchanged on top of it.

* Servos (VS-S092J): the board's command is held between servo updates
  (``[sim] servo_update_hz``, 50 Hz, thesis §2.1); each physics step a P controller on
  (command + per-servo calibration offset − sensed position) gives a torque saturated at
  the stall torque; the joint's damping (stall / no-load speed, in the MJCF) is the
  motor's back-EMF, so the torque falls to zero at the no-load speed.  Options: a
  deadband (error below it gives no torque) and backlash (the sensed position lags the
  output inside the gear play).
* IMU: the accelerometer is MuJoCo's accelerometer at the IMU site (specific force,
  torso frame), averaged over the physics steps since the last board step (the ADC's
  anti-alias); the VS-IX001 "gyro" input is the angular acceleration, by differencing
  the site's angular velocity between board steps.  The board feeds both through the
  VS-IX001 quirk model (``robovie.sim.imu_model``) unchanged.
* The experimenter's hand (``hold_s`` > 0): a backstop behind the placed robot until board
  time ``hold_s``. It pushes (a torque on the torso, ``[hold]``) only when the torso tips
  further from vertical than it was placed, so it never stands the robot up: the
  corrections must, and at ``hold_s`` the hand lets go (issue 19, placing the robot on a
  slope; §8.6: the thesis' robot stood still on its incline before the walk).
* ``truth()``: torso orientation, plane tilt under the robot, commanded and actual
  joints, fallen (and when), torso position, forward progress, heading, foot contacts.
"""
from __future__ import annotations

import math

import mujoco
import numpy as np

from robovie import kinematics
from robovie.frames import GRAVITY_M_S2, inclination_rad, matrix_to_quat, roll_pitch_from_quat
from robovie.jit import load as load_kernels
from robovie.jit import njit, numba
from robovie.kinematics_kernel import matrix_to_quat_k, normalized4_k
from robovie.physics.mjcf import Floor, build_mjcf, load_physics_config
from robovie.sim.body import plane_matrix

SIDES = ("left", "right")

_A1 = numba.float64[::1]
_A2 = numba.float64[:, ::1]
_F8 = numba.float64
_I8 = numba.int64


@njit(numba.void(_A1, numba.int32[::1], _A1, _A1, _A1, _A1, _A1, _F8, _F8, _A1, numba.int64[::1]))
def servo_ctrl_k(qpos, qadr, sensed, target, cal_offset, kp, tau_max, deadband, backlash, ctrl, act):
    """The servos' torques for one physics step, into MuJoCo's ``ctrl`` (issue 18: one compiled
    call instead of a dozen numpy operations on 17 values): the sensed position (inside the
    gear play of the output's, ``backlash``), the error command + calibration − sensed, the
    deadband, and the P law saturated at the stall torque. Each operation rounds as the numpy
    expression it replaced (np.clip is max-then-min, np.sign 0 at 0)."""
    half = 0.5 * backlash
    for i in range(sensed.shape[0]):
        q = qpos[qadr[i]]
        if backlash > 0:
            lo, hi = q - half, q + half
            v = sensed[i]
            v = v if v > lo or math.isnan(v) else lo          # np.clip(v, lo, hi)
            v = v if v < hi or math.isnan(v) else hi
            sensed[i] = v
        else:
            sensed[i] = q
        e = target[i] + cal_offset[i] - sensed[i]
        if deadband > 0:
            sign = 1.0 if e > 0 else (-1.0 if e < 0 else (0.0 if e == 0 else e))
            m = abs(e) - deadband
            m = m if m >= 0.0 or math.isnan(m) else 0.0       # np.maximum(m, 0.0)
            e = sign * m
        u = kp[i] * e
        lo, hi = -tau_max[i], tau_max[i]
        u = u if u > lo or math.isnan(u) else lo
        u = u if u < hi or math.isnan(u) else hi
        ctrl[act[i]] = u


@njit(_F8(_A2, _I8, _A1, _A1))
def height_k(xpos, body, normal, origin):
    """Height of ``body``'s origin (MuJoCo's ``xpos`` row) above the plane through ``origin``
    with unit ``normal``: ``normal @ (p - origin)``, summed in numpy's order for 3 terms
    (((n0·d0) + n1·d1) + n2·d2: tests/unit/test_physics_body_kernels.py)."""
    d0, d1, d2 = xpos[body, 0] - origin[0], xpos[body, 1] - origin[1], xpos[body, 2] - origin[2]
    return (normal[0] * d0 + normal[1] * d1) + normal[2] * d2


@njit(_I8(_A2, _A2, _I8, _A1, _A1, _F8, _F8))
def fall_k(xmat, xpos, body, normal, origin, tilt_max_rad, min_height_m):
    """The fall check of one board step (issue 18 step 5: one compiled call instead of the
    frames helpers on a fresh quaternion): 1 when the torso (``xmat``/``xpos`` row ``body``)
    tilts more than ``tilt_max_rad`` from vertical (frames.inclination_rad of
    frames.matrix_to_quat: the quaternion, normalised again as inclination_rad does) or is
    lower than ``min_height_m`` above the plane (:func:`height_k`), 0 when not, -1 when the
    matrix has no quaternion (the caller lets the Python helpers raise their error)."""
    r = xmat[body]
    ok, w, x, y, z = matrix_to_quat_k(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8])
    if not ok:
        return -1
    ok, w, x, y, z = normalized4_k(w, x, y, z)
    if not ok:
        return -1
    if math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y)))) > tilt_max_rad:
        return 1
    return 1 if height_k(xpos, body, normal, origin) < min_height_m else 0


@njit(_F8(_A2, _A2, _A2, _I8, _F8, _F8, _F8))
def hand_k(xmat, cvel, xfrc, body, limit_rad, k_nm_per_rad, c_nm_s_per_rad):
    """The experimenter's backstop for one physics step (PhysicsBody._hand while held; issue 18
    step 5: one compiled call instead of numpy on 3-vectors): a spring-damper torque on
    ``body`` toward vertical only beyond ``limit_rad``, into ``xfrc`` (MuJoCo's xfrc_applied);
    returns its norm, or -1 when it does not push (the torque zeroed). Rounds as the numpy it
    replaced: Python's min/max, np.linalg.norm and ``@`` on 3-vectors summed in order
    (tests/unit/test_physics_body_kernels.py)."""
    z0, z1, z2 = xmat[body, 2], xmat[body, 5], xmat[body, 8]       # the torso's up axis in the world
    c = z2 if z2 < 1.0 else 1.0                                     # max(-1.0, min(1.0, z2))
    c = c if c > -1.0 else -1.0
    excess = math.acos(c) - limit_rad
    if excess <= 0.0:
        xfrc[body, 3], xfrc[body, 4], xfrc[body, 5] = 0.0, 0.0, 0.0
        return -1.0
    a0, a1, a2 = z1, -z0, 0.0                                       # z × world up: turns z back toward vertical
    n = math.sqrt((a0 * a0 + a1 * a1) + a2 * a2)
    n = 1e-12 if 1e-12 > n else n                                   # max(norm, 1e-12)
    a0, a1, a2 = a0 / n, a1 / n, a2 / n
    w_along = (cvel[body, 0] * a0 + cvel[body, 1] * a1) + cvel[body, 2] * a2   # the torso's angular velocity
    s = k_nm_per_rad * excess - c_nm_s_per_rad * w_along
    t0, t1, t2 = s * a0, s * a1, s * a2
    xfrc[body, 3], xfrc[body, 4], xfrc[body, 5] = t0, t1, t2
    return math.sqrt((t0 * t0 + t1 * t1) + t2 * t2)


@njit(numba.void(_A1, _I8, _A1, _I8, _A1, _A1, _A1, _F8))
def imu_sense_k(sensordata, gyr_adr, acc_sum, n, f, omega, alpha, dt_s):
    """The IMU inputs after a board step's ``n`` physics steps, in place (issue 18 step 5: one
    compiled call for the numpy on 3-vectors it replaced): ``f`` the specific force averaged
    over them (``acc_sum / n``), ``alpha`` the angular acceleration by differencing the site's
    angular velocity now with ``omega`` over ``dt_s`` (not when ``dt_s`` is NaN: the first
    step), then ``omega`` the angular velocity now; elementwise, as numpy rounds."""
    for i in range(3):
        f[i] = acc_sum[i] / n
        w = sensordata[gyr_adr + i]
        if not math.isnan(dt_s):
            alpha[i] = (w - omega[i]) / dt_s
        omega[i] = w


class PhysicsBody:
    """The robot in MuJoCo on a floor.

    ``floor``: a :class:`robovie.physics.mjcf.Floor`; ``tilt_fn(t_s) -> (pitch, roll)``
    drives a ``moving`` floor (hand tilt).  ``perturb``: the seed's robot, or None for the
    nominal one: per servo (arrays in board order or {joint: value}) ``offset_deg``,
    ``kp_scale``, ``torque_scale``, ``damping_scale``; ``friction_scale`` (relative) or
    ``ground_friction`` (μ); ``link_mass_scale`` ({body: factor}) and
    ``torso_mass_delta_kg`` (:mod:`robovie.physics.randomisation`). ``robot_params``: what
    the run's summary reports about this robot (set by :func:`robovie.physics.factory.physics_body`).
    """

    def __init__(self, model=None, cfg: dict | None = None, floor: Floor | None = None,
                 tilt_fn=None, perturb: dict | None = None, initial_joints_deg: dict | None = None,
                 hold_s: float = 0.0):
        # what a step calls from Python, loaded at the start (robovie/jit.py)
        load_kernels(servo_ctrl_k, height_k, fall_k, hand_k, imu_sense_k)
        if model is None:
            from robovie.robot_model import load_robot_model
            model = load_robot_model()
        self.robot = model
        self.cfg = cfg = cfg or load_physics_config()
        self.floor = floor or Floor.fixed()
        if self.floor.kind == "moving" and tilt_fn is None:
            raise ValueError("a moving floor needs tilt_fn(t_s) -> (pitch_rad, roll_rad)")
        self.tilt_fn = tilt_fn
        self.xml = build_mjcf(model, cfg, self.floor)
        self.m = mujoco.MjModel.from_xml_string(self.xml)
        self.d = mujoco.MjData(self.m)
        self.names = tuple(model.joints)
        m = self.m
        self._qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in self.names])
        self._vadr = np.array([m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in self.names])
        self._act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in self.names])
        self._qadr32 = np.ascontiguousarray(self._qadr, dtype=np.int32)
        self._plane = None               # (tilt, plane normal, origin) last used by imu_height_m
        self._servo_arrays = None        # the servo kernel's arrays (_servo_prepare)
        self._fixed_R = None             # a fixed floor's plane matrix (_progress_coord)
        self._act64 = np.ascontiguousarray(self._act, dtype=np.int64)
        self._torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
        self._site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "imu")
        self._sole_site = {s: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{s}_sole") for s in SIDES}
        self._foot_geom = {s: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_foot_geom") for s in SIDES}
        self._floor_geoms = {i for i in range(m.ngeom)
                             if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, i) or "").startswith("floor")}
        self._acc_adr = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "imu_acc")])
        self._gyr_adr = int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "imu_gyro")])
        self._mocap = (m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "floor_body")]
                       if self.floor.kind == "moving" else None)
        self.pivot = np.asarray(cfg["floor"]["pivot_m"], dtype=float)

        self._apply_robot(perturb or {})
        self.robot_params: dict = {"robot": "nominal" if not perturb else "custom"}

        self.dt = float(m.opt.timestep)
        self.servo_period_s = 1.0 / float(cfg["sim"]["servo_update_hz"])
        fall = cfg["fall"]
        self.fall_tilt_rad = math.radians(float(fall["tilt_deg"]))
        self.fall_min_height_m = float(fall["min_imu_height_m"])

        erect = dict(model.erect_pose_deg)
        self._place(dict(initial_joints_deg or erect))
        self.hold_s = float(hold_s)
        if not (self.hold_s >= 0.0 and math.isfinite(self.hold_s)):
            raise ValueError(f"hold_s must be a time >= 0 s, not {hold_s}")
        h = cfg["hold"]
        self._hand_k = float(h["stiffness_nm_per_rad"])
        self._hand_c = float(h["damping_nm_s_per_rad"])
        # the hand's limit: the tilt the robot was placed at (its torso square to the plane), plus the play
        self._hand_limit_rad = inclination_rad(matrix_to_quat(self.torso_matrix())) + math.radians(
            float(h["play_deg"]))
        self.held = self.hold_s > 0.0
        self.hand_torque_max_nm = 0.0
        self.target = self._joints_rad(self.d.qpos)
        self.sensed = self.target.copy()
        self.commanded_deg = {k: float(v) for k, v in (initial_joints_deg or erect).items()}
        self.t0_s = None
        self.t_s = None
        self._steps = 0
        self._next_servo_t = None
        self._f = self.d.sensordata[self._acc_adr:self._acc_adr + 3].copy()
        self._omega = np.zeros(3)
        self._alpha = np.zeros(3)
        self.fallen = False
        self.fall_t_s = None
        self._p0 = None
        self._progress0 = None
        settle = float(cfg["start"]["settle_s"])
        for _ in range(int(round(settle / self.dt))):   # let the contacts settle before t = 0
            self._physics_step(0.0)
        self._f = self.d.sensordata[self._acc_adr:self._acc_adr + 3].copy()
        self._omega = self.d.sensordata[self._gyr_adr:self._gyr_adr + 3].copy()

    # --- set-up ---------------------------------------------------------------------------
    def _per_joint(self, v, default: float) -> np.ndarray:
        """A per-servo value as an array in board order: an array, a {joint: value} dict
        (joints it does not name keep ``default``) or nothing."""
        n = len(self.names)
        if v is None:
            return np.full(n, float(default))
        if isinstance(v, dict):
            unknown = set(v) - set(self.names)
            if unknown:
                raise ValueError(f"unknown joint(s) {sorted(unknown)}")
            return np.array([float(v.get(name, default)) for name in self.names])
        return np.asarray(v, dtype=float).reshape(n).copy()

    def _apply_robot(self, p: dict) -> None:
        """The seed's robot (:mod:`robovie.physics.randomisation`). Where each value goes, and
        why there (MuJoCo reads these mjModel fields at every step, so setting them after the
        compile takes effect; tests/unit/test_physics_randomisation.py checks each one):
        servo gain, strength and calibration offset in this body's own servo model; damping
        (back-EMF) in ``dof_damping``; friction in ``geom_friction`` of the soles and the
        floor (a contact takes the larger of its two geoms'); masses in ``body_mass`` with
        ``body_inertia`` scaled alike, then ``mj_setConst`` for the derived constants."""
        m, s = self.m, self.cfg["servo"]
        self.kp = float(s["kp_nm_per_rad"]) * self._per_joint(p.get("kp_scale"), 1.0)
        self.tau_max = float(s["stall_torque_nm"]) * self._per_joint(p.get("torque_scale"), 1.0)
        self.cal_offset = np.radians(self._per_joint(p.get("offset_deg"), 0.0))
        self.deadband = math.radians(float(s["deadband_deg"]))
        self.backlash = math.radians(float(s["backlash_deg"]))
        m.actuator_ctrlrange[self._act] = np.column_stack([-self.tau_max, self.tau_max])
        m.dof_damping[self._vadr] *= self._per_joint(p.get("damping_scale"), 1.0)
        sliding = [self._foot_geom[side] for side in SIDES] + sorted(self._floor_geoms)
        if "ground_friction" in p:
            mu = float(p["ground_friction"])
            if not (mu > 0 and math.isfinite(mu)):
                raise ValueError(f"ground friction must be > 0, not {mu}")
            m.geom_friction[sliding, 0] = mu
        else:
            m.geom_friction[sliding, 0] *= float(p.get("friction_scale", 1.0))
        scale = dict(p.get("link_mass_scale") or {})
        if p.get("torso_mass_delta_kg"):
            nominal = float(m.body_mass[self._torso])
            scale["torso"] = scale.get("torso", 1.0) * (nominal + float(p["torso_mass_delta_kg"])) / nominal
        if scale:
            for name, f in scale.items():
                b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
                if b <= 0 or m.body_mocapid[b] >= 0:
                    raise ValueError(f"no robot link named {name!r}")
                if not (f > 0 and math.isfinite(f)):
                    raise ValueError(f"mass scale of {name} must be > 0, not {f}")
                m.body_mass[b] *= f
                m.body_inertia[b] *= f
            mujoco.mj_setConst(m, self.d)

    def link_names(self) -> list[str]:
        """The robot's MuJoCo bodies (world and the floor excluded), in model order."""
        m = self.m
        return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, m.nbody)
                if m.body_mocapid[b] < 0 and m.body_rootid[b] == self._torso]

    def _joints_rad(self, qpos) -> np.ndarray:
        return np.asarray(qpos[self._qadr], dtype=float).copy()

    def _surface(self, t_s: float):
        """(R plane→earth, a point of the surface above the start point) at ``t_s``."""
        x0 = float(self.cfg["start"]["x_m"])
        if self.floor.kind == "moving":
            pitch, roll = self.tilt_fn(t_s)
            R = plane_matrix(pitch, roll)
            return R, self.pivot + R @ np.array([x0 - self.pivot[0], -self.pivot[1], 0.0])
        if self.floor.kind == "fixed":
            return plane_matrix(self.floor.pitch_rad, self.floor.roll_rad), np.array([x0, 0.0, 0.0])
        return np.eye(3), np.array([x0, 0.0, 0.0])            # flat part of a two-floor scene

    def _place(self, joints_deg: dict) -> None:
        """Robot in ``joints_deg`` with both soles flat on the surface at the start point."""
        d = self.d
        for i, name in enumerate(self.names):
            d.qpos[self._qadr[i]] = math.radians(float(joints_deg[name]))
        R_plane, point = self._surface(0.0)
        soles = [kinematics.sole_in_torso(self.robot, s, kinematics.leg_joints_rad(self.robot, s, joints_deg))
                 for s in SIDES]
        R_ts = soles[0][0]
        p_mid = 0.5 * (soles[0][1] + soles[1][1])
        R_et = R_plane @ R_ts.T
        normal = R_plane[:, 2]
        p = point - R_et @ p_mid + normal * 0.0005
        d.qpos[0:3] = p
        d.qpos[3:7] = matrix_to_quat(R_et)
        d.qvel[:] = 0.0
        if self._mocap is not None:
            self._set_mocap(0.0)
        mujoco.mj_forward(self.m, d)

    def _set_mocap(self, t_s: float) -> None:
        pitch, roll = self.tilt_fn(t_s)
        self.d.mocap_pos[self._mocap] = self.pivot
        self.d.mocap_quat[self._mocap] = matrix_to_quat(plane_matrix(pitch, roll))

    # --- physics --------------------------------------------------------------------------
    def _hand(self, t_s: float) -> None:
        """The experimenter's backstop (see the module docstring): a spring-damper torque on
        the torso toward vertical, only beyond the placed tilt, until ``hold_s``
        (:func:`hand_k`)."""
        d, b = self.d, self._torso
        if t_s >= self.hold_s:
            d.xfrc_applied[b, 3:6] = 0.0
            self.held = False
            return
        tau_nm = hand_k(d.xmat, d.cvel, d.xfrc_applied, b, self._hand_limit_rad, self._hand_k, self._hand_c)
        if tau_nm >= 0.0:
            self.hand_torque_max_nm = max(self.hand_torque_max_nm, tau_nm)

    def _physics_step(self, t_s: float) -> None:
        d = self.d
        if self.held:
            self._hand(t_s)
        if self._mocap is not None:
            self._set_mocap(t_s)
        a = self._servo_arrays
        if (a is None or a[0] is not self.sensed or a[1] is not self.target or a[2] is not self.cal_offset
                or a[3] is not self.kp or a[4] is not self.tau_max):
            a = self._servo_prepare()
        servo_ctrl_k(d.qpos, self._qadr32, a[5], a[6], a[7], a[8], a[9], self.deadband, self.backlash, d.ctrl,
                     self._act64)
        mujoco.mj_step(self.m, d)

    def _servo_prepare(self) -> tuple:
        """The kernel's per-servo arrays: float64 C arrays of what is set now (someone may have
        set any of them). Kept for the next steps, keyed on the arrays themselves, only when
        they are used as they are (a converted copy would not see a change made in place)."""
        if self.sensed.base is not None or not self.sensed.flags.c_contiguous:
            self.sensed = np.ascontiguousarray(self.sensed, dtype=float).copy()   # the kernel writes it in place
        own = (self.sensed, self.target, self.cal_offset, self.kp, self.tau_max)
        used = tuple(self._c(x) for x in own)
        a = own + used
        self._servo_arrays = a if all(u is o for u, o in zip(used, own)) else None
        return a

    @staticmethod
    def _c(a):
        """A float64 C array (what the kernel takes) of a per-servo array someone may have set."""
        return a if type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous \
            else np.ascontiguousarray(a, dtype=float)
    # --- the Body interface ---------------------------------------------------------------
    def command_due(self, t_s: float) -> bool:
        """Whether :meth:`step` at ``t_s`` reads its command: the 50 Hz servo update (zero-order
        hold) below, the same test. The simulated board builds the command only then (issue 18
        step 6: the walk's spline and the offsets at every board step, read one step in four)."""
        return self._next_servo_t is None or float(t_s) >= self._next_servo_t - 1e-9

    def step(self, t_s: float, commanded_joints_deg: dict) -> None:
        t_s = float(t_s)
        if self.t_s is not None and t_s <= self.t_s:
            raise ValueError(f"body time must increase ({t_s} <= {self.t_s})")
        if self.t0_s is None:
            self.t0_s = t_s
            self._next_servo_t = t_s
        if t_s >= self._next_servo_t - 1e-9:                    # 50 Hz servo update (ZOH)
            self.commanded_deg = {k: float(v) for k, v in commanded_joints_deg.items()}
            held = self.target.tolist() if type(self.target) is np.ndarray else self.target
            self.target = np.radians([self.commanded_deg.get(n, math.degrees(held[i]))
                                      for i, n in enumerate(self.names)])
            while self._next_servo_t <= t_s + 1e-9:
                self._next_servo_t += self.servo_period_s
        n_target = int(round((t_s - self.t0_s) / self.dt))
        n = n_target - self._steps
        if n > 0:
            acc = np.zeros(3)
            sd, a = self.d.sensordata, self._acc_adr
            for k in range(n):
                self._physics_step(self.t0_s + (self._steps + k + 1) * self.dt)
                acc += sd[a:a + 3]
            self._steps = n_target
            imu_sense_k(sd, self._gyr_adr, acc, n, self._f, self._omega, self._alpha,
                        math.nan if self.t_s is None else t_s - self.t_s)
        self.t_s = t_s
        self._check_fall()
        if self._p0 is None:
            self._p0 = self.torso_pos().copy()
            self._progress0 = self._progress_coord()

    def imu_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        return self._f.copy(), self._alpha.copy()

    # --- state ----------------------------------------------------------------------------
    def torso_pos(self) -> np.ndarray:
        return self.d.xpos[self._torso]

    def torso_matrix(self) -> np.ndarray:
        return self.d.xmat[self._torso].reshape(3, 3)

    def plane_tilt(self) -> tuple[float, float]:
        """(pitch, roll) of the surface under the robot now."""
        if self.floor.kind == "moving":
            return self.tilt_fn(self.physics_time_s())
        if self.floor.kind == "fixed":
            return self.floor.pitch_rad, self.floor.roll_rad
        soles_x = np.mean([self.d.site_xpos[self._sole_site[s]][0] for s in SIDES])
        return (self.floor.pitch_rad, self.floor.roll_rad) if soles_x > self.floor.edge_x_m else (0.0, 0.0)

    def _progress_coord(self) -> float:
        p = self.torso_pos()
        if self.floor.kind == "moving":
            R, _ = self._surface(self.physics_time_s())
            return float((R.T @ (p - self.pivot))[0])
        if self.floor.kind == "fixed":
            if self._fixed_R is None:
                self._fixed_R = plane_matrix(self.floor.pitch_rad, self.floor.roll_rad)   # a fixed floor's, once
            return float(self._fixed_R[:, 0] @ p)
        e = self.floor.edge_x_m
        if p[0] <= e:
            return float(p[0])
        return e + (p[0] - e) / math.cos(self.floor.pitch_rad)   # distance along the incline

    def physics_time_s(self) -> float:
        """Board time of the physics state (0 before the first step)."""
        return (self.t0_s or 0.0) + self._steps * self.dt

    def progress_m(self) -> float:
        return 0.0 if self._progress0 is None else self._progress_coord() - self._progress0

    def _plane_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(unit normal, a point) of the surface under the robot now, as float64 arrays (a
        fixed floor's built once)."""
        pitch, roll = self.plane_tilt()
        if self._plane is None or self._plane[0] != (pitch, roll):
            if self.floor.kind == "moving":
                origin = self.pivot
            elif self.floor.kind == "flat_then_incline" and (pitch, roll) != (0.0, 0.0):
                origin = np.array([self.floor.edge_x_m, 0.0, 0.0])
            else:
                origin = np.zeros(3)
            normal = np.ascontiguousarray(plane_matrix(pitch, roll)[:, 2])
            self._plane = ((pitch, roll), normal, np.ascontiguousarray(origin, dtype=float))
        return self._plane[1], self._plane[2]

    def imu_height_m(self) -> float:
        normal, origin = self._plane_frame()
        return height_k(self.d.xpos, self._torso, normal, origin)

    def feet_in_contact(self) -> dict:
        out = {s: False for s in SIDES}
        c = self.d.contact                       # the contacts' geom pairs as arrays (one read, not ncon objects)
        floor = self._floor_geoms
        for g1, g2 in zip(c.geom1.tolist(), c.geom2.tolist()):
            for s in SIDES:
                fg = self._foot_geom[s]
                if (g1 == fg and g2 in floor) or (g2 == fg and g1 in floor):
                    out[s] = True
        return out

    def _check_fall(self) -> None:
        if self.fallen:
            return
        normal, origin = self._plane_frame()
        fell = fall_k(self.d.xmat, self.d.xpos, self._torso, normal, origin, self.fall_tilt_rad,
                      self.fall_min_height_m)
        if fell < 0:                   # no quaternion of the torso's matrix: the helpers give their error
            fell = (inclination_rad(matrix_to_quat(self.torso_matrix())) > self.fall_tilt_rad
                    or self.imu_height_m() < self.fall_min_height_m)
        if fell:
            self.fallen = True
            self.fall_t_s = self.t_s

    def heading_rad(self) -> float:
        R = self.torso_matrix()
        return math.atan2(R[1, 0], R[0, 0])

    def attitude(self) -> dict:
        """The part of :meth:`truth` a monitor reads at every tick (robovie.physics.lockstep):
        the torso's orientation, the plane under the robot, the heading and the feet's contacts,
        the same values under the same keys, without the joints, positions and progress."""
        if self.t_s is None:
            raise RuntimeError("body has not been stepped yet")
        q = matrix_to_quat(self.torso_matrix())
        roll, pitch = roll_pitch_from_quat(q)
        plane_pitch, plane_roll = self.plane_tilt()
        return {"torso_quat": q.tolist(), "torso_roll_rad": roll, "torso_pitch_rad": pitch,
                "plane_pitch_rad": plane_pitch, "plane_roll_rad": plane_roll,
                "heading_rad": self.heading_rad(), "feet_in_contact": self.feet_in_contact()}

    def truth(self) -> dict:
        a = self.attitude()
        joints = np.degrees(self._joints_rad(self.d.qpos))
        return {"t_s": self.t_s, "torso_quat": a["torso_quat"], "torso_roll_rad": a["torso_roll_rad"],
                "torso_pitch_rad": a["torso_pitch_rad"],
                "plane_pitch_rad": a["plane_pitch_rad"], "plane_roll_rad": a["plane_roll_rad"],
                "torso_pos_m": self.torso_pos().tolist(), "progress_m": self.progress_m(),
                "heading_rad": a["heading_rad"],
                "angular_velocity_rad_s": self._omega.tolist(),
                "fallen": self.fallen, "fall_t_s": self.fall_t_s, "held": self.held,
                "feet_in_contact": a["feet_in_contact"],
                "commanded_joints_deg": dict(self.commanded_deg),
                "joints_deg": dict(zip(self.names, joints.tolist()))}

    def robot_mass_kg(self) -> float:
        return float(self.m.body_subtreemass[self._torso])

    def gravity_check(self) -> float:
        """|specific force| / g, 1 at rest (helper for tests)."""
        return float(np.linalg.norm(self._f) / GRAVITY_M_S2)
