"""The simulated robot's body, behind a ``Body`` interface the board drives.

``KinematicBody`` (this issue): the stance foot lies flat on a plane whose tilt follows
a scenario; the torso's orientation and position follow from forward kinematics of
the joints (``robovie.kinematics.sole_in_torso``). Derivatives are finite differences
over the board's fixed body time step, so they do not depend on read jitter.

Stance foot = the LOWER sole: a foot is a valid stance if, with it flat on the plane,
the other sole is not below the plane; of the two, the one leaving the other higher
wins, with a hysteresis so double support does not chatter. (The walk's own notion of
stance is not used: RobovieMaker poses carry none, thesis §3.1 assumes it is known.)
``truth()['stance']`` reports that choice.

Contact is soft, so the torso pose is continuous (and smooth) across a change of
stance: each sole carries a load share ``w = σ((H_own − H_other) / contact_softness_m)``
(H = the torso's height over the plane if that sole touched it; the lower sole carries
the load, the two share it in double support over a band of about ±2 softness). The
torso's orientation is the load-weighted blend of the two flat-sole orientations; its
height over the plane is the load-weighted mean of the two heights (memoryless, so the
body never sinks or floats across steps); along the plane it moves so that the
load-weighted contact does not slip (an unloaded swing foot moves freely). A hard
switch of the anchor sole would instead turn the soles' relative velocity at touchdown
into a velocity step of the torso, i.e. a spike of several g in the specific force.

Servos follow the command at most at ``servo_max_speed_rad_s`` (VS-S092J 9.52 rad/s,
thesis §2.1), so offset steps do not become infinite accelerations. A physics body
(later issue) implements the same three methods.
"""
from __future__ import annotations

import math
from typing import Callable, Protocol

import numpy as np

from robovie.frames import (GRAVITY_M_S2, matrix_to_quat, matrix_to_rotvec, quat_from_roll_pitch,
                            quat_to_matrix, roll_pitch_from_quat, rotvec_to_matrix)

SIDES = ("left", "right")


class Body(Protocol):
    def step(self, t_s: float, commanded_joints_deg: dict) -> None: ...
    def imu_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """(specific force m/s², angular acceleration rad/s²), both torso frame."""
    def truth(self) -> dict: ...


def plane_matrix(pitch_rad: float, roll_rad: float) -> np.ndarray:
    """Plane (sole) frame → earth, slope convention of robovie.frames, no yaw."""
    return quat_to_matrix(quat_from_roll_pitch(roll_rad, pitch_rad))


SoleFn = Callable[[str, dict], tuple[np.ndarray, np.ndarray]]


class KinematicBody:
    """Kinematic torso over a stance foot flat on a tilting plane.

    ``sole_fn(side, joints_deg) -> (R sole→torso, p sole origin in torso, m)``;
    ``scenario.tilt_at(t_s) -> (pitch_rad, roll_rad)``.
    """

    def __init__(self, sole_fn: SoleFn, scenario, servo_max_speed_rad_s: float,
                 stance_hysteresis_m: float = 0.001, initial_joints_deg: dict | None = None,
                 contact_softness_m: float = 0.002, servo_time_constant_s: float = 0.0):
        if servo_max_speed_rad_s <= 0:
            raise ValueError("servo_max_speed_rad_s must be > 0")
        if not servo_time_constant_s >= 0:
            raise ValueError("servo_time_constant_s must be >= 0")
        # (slope/corrector owner, closed-loop issue 6) first-order servo response on top of
        # the speed limit: 0 = a command step is executed within one body step, which turns
        # every 50 Hz offset step into an angular-acceleration doublet the 200 Hz reads alias
        self.servo_tau_s = float(servo_time_constant_s)
        self._joint_vel: dict[str, float] = {}
        if not contact_softness_m > 0:
            raise ValueError("contact_softness_m must be > 0")
        self.softness_m = contact_softness_m
        self.load = {"left": 0.5, "right": 0.5}  # load share of each sole
        self._plane_pose: tuple[np.ndarray, np.ndarray] | None = None  # torso in plane frame (Q, P)
        self._rel_prev: dict | None = None        # sole positions in the plane frame, torso-relative
        self.sole_fn = sole_fn
        self.scenario = scenario
        self.max_speed_deg_s = math.degrees(servo_max_speed_rad_s)
        self.hysteresis_m = stance_hysteresis_m
        self.joints_deg = dict(initial_joints_deg) if initial_joints_deg else None
        self.commanded_deg: dict = {}
        self.t_s: float | None = None
        self.stance: str | None = None
        self._hist: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, R_earth_torso, p)
        self._f = np.array([0.0, 0.0, GRAVITY_M_S2])
        self._alpha = np.zeros(3)
        self._omega = np.zeros(3)
        self._tilt = (0.0, 0.0)

    @classmethod
    def from_model(cls, model, scenario, servo_max_speed_rad_s: float, **kw) -> "KinematicBody":
        """Body using the robot model's forward kinematics (robovie.kinematics)."""
        from robovie import kinematics

        def sole_fn(side, joints_deg):
            R, p = kinematics.sole_in_torso(model, side, kinematics.leg_joints_rad(model, side, joints_deg))
            return np.asarray(R, dtype=float), np.asarray(p, dtype=float)
        return cls(sole_fn, scenario, servo_max_speed_rad_s, **kw)

    # --- the Body interface -------------------------------------------------------------
    def step(self, t_s: float, commanded_joints_deg: dict) -> None:
        if self.t_s is not None and t_s <= self.t_s:
            raise ValueError(f"body time must increase ({t_s} <= {self.t_s})")
        self._follow(t_s, commanded_joints_deg)
        pitch, roll = self.scenario.tilt_at(t_s)
        self._tilt = (pitch, roll)
        R_plane = plane_matrix(pitch, roll)
        soles = {s: self.sole_fn(s, self.joints_deg) for s in SIDES}
        self.stance = self._choose_stance(R_plane, soles)
        Q, P = self._contact_pose(soles)
        R_et = R_plane @ Q
        p_torso = R_plane @ P
        self._hist = (self._hist + [(t_s, R_et, p_torso)])[-3:]
        self.t_s = t_s
        self._differentiate()

    def imu_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        return self._f.copy(), self._alpha.copy()

    def truth(self) -> dict:
        if not self._hist:
            raise RuntimeError("body has not been stepped yet")
        q = matrix_to_quat(self._hist[-1][1])
        roll, pitch = roll_pitch_from_quat(q)
        return {"t_s": self.t_s, "torso_quat": q.tolist(), "torso_roll_rad": roll, "torso_pitch_rad": pitch,
                "plane_pitch_rad": self._tilt[0], "plane_roll_rad": self._tilt[1],
                "stance": self.stance, "sole_load": dict(self.load), "torso_pos_m": self._hist[-1][2].tolist(),
                "angular_velocity_rad_s": self._omega.tolist(),
                "commanded_joints_deg": dict(self.commanded_deg), "joints_deg": dict(self.joints_deg)}

    # --- internals ----------------------------------------------------------------------
    def _contact_pose(self, soles: dict) -> tuple[np.ndarray, np.ndarray]:
        """Torso pose in the plane frame (Q torso→plane, P torso origin) under the soft
        two-sole contact described in the module docstring."""
        # each sole flat on the plane: torso orientation (plane frame) = R_sole→torso^T
        Qs = {s: soles[s][0].T for s in SIDES}
        H = {s: float(-(Qs[s] @ soles[s][1])[2]) for s in SIDES}   # torso height if s touched
        x = (H["left"] - H["right"]) / self.softness_m
        w_left = 1.0 / (1.0 + math.exp(-x)) if x > -700 else 0.0   # the lower sole carries it
        load = {"left": w_left, "right": 1.0 - w_left}
        Q = Qs["right"] @ rotvec_to_matrix(w_left * matrix_to_rotvec(Qs["right"].T @ Qs["left"]))
        rel = {s: Q @ soles[s][1] for s in SIDES}                   # sole − torso, plane frame
        height = -sum(load[s] * rel[s][2] for s in SIDES)
        if self._plane_pose is None:                                # loaded soles at the origin
            xy = -sum(load[s] * rel[s][:2] for s in SIDES)
        else:
            # no slip of the load-weighted contact (mid-step loads): Δ(torso) = −Σ w Δ(sole − torso)
            xy = self._plane_pose[1][:2] - sum(
                0.5 * (load[s] + self.load[s]) * (rel[s][:2] - self._rel_prev[s][:2]) for s in SIDES)
        P = np.array([xy[0], xy[1], height])
        self.load, self._rel_prev, self._plane_pose = load, rel, (Q, P)
        return Q, P

    def _follow(self, t_s: float, cmd: dict) -> None:
        self.commanded_deg = dict(cmd)
        if self.joints_deg is None or self.t_s is None:
            self.joints_deg = {**(self.joints_deg or {}), **cmd}
            return
        dt = t_s - self.t_s
        vmax = self.max_speed_deg_s
        if self.servo_tau_s <= 0 or dt <= 0:
            lim = vmax * max(dt, 0.0)
            for name, target in cmd.items():
                cur = self.joints_deg.get(name, target)
                self.joints_deg[name] = cur + max(-lim, min(lim, target - cur))
            return
        # A servo with inertia: critically damped second order (ωn = 1/τ) under the speed
        # limit, integrated semi-implicitly. Velocity stays continuous, so a 50 Hz command
        # staircase gives a bounded, piecewise-smooth angular acceleration that the
        # 200 Hz IMU reads can integrate, as the real body's mass and servo dynamics do.
        wn = 1.0 / self.servo_tau_s
        for name, target in cmd.items():
            cur = self.joints_deg.get(name, target)
            vel = self._joint_vel.get(name, 0.0)
            acc = wn * wn * (target - cur) - 2.0 * wn * vel
            vel = max(-vmax, min(vmax, vel + acc * dt))
            self._joint_vel[name] = vel
            self.joints_deg[name] = cur + vel * dt

    def _choose_stance(self, R_plane: np.ndarray, soles: dict) -> str:
        clearance = {}
        for s in SIDES:
            other = SIDES[1 - SIDES.index(s)]
            R_ts, p_s = soles[s]
            # other sole's height above the plane, in the stance sole's frame (its z = normal)
            clearance[s] = float((R_ts.T @ (soles[other][1] - p_s))[2])
        best = max(SIDES, key=lambda s: clearance[s])
        if self.stance is not None and clearance[self.stance] >= clearance[best] - self.hysteresis_m \
                and clearance[self.stance] > -self.hysteresis_m:
            return self.stance
        return best

    def _differentiate(self) -> None:
        h = self._hist
        R_now = h[-1][1]
        g = np.array([0.0, 0.0, GRAVITY_M_S2])
        if len(h) < 2:
            self._f, self._alpha, self._omega = R_now.T @ g, np.zeros(3), np.zeros(3)
            return
        dt1 = h[-1][0] - h[-2][0]
        w1 = matrix_to_rotvec(h[-2][1].T @ R_now) / dt1          # torso-frame rate over the last step
        if len(h) < 3:
            self._f, self._alpha, self._omega = R_now.T @ g, np.zeros(3), w1
            return
        dt0 = h[-2][0] - h[-3][0]
        w0 = matrix_to_rotvec(h[-3][1].T @ h[-2][1]) / dt0
        w0_now = (h[-2][1].T @ R_now).T @ w0             # previous rate in the current frame
        dt_mid = 0.5 * (dt0 + dt1)
        self._omega = w1
        self._alpha = (w1 - w0_now) / dt_mid
        v1 = (h[-1][2] - h[-2][2]) / dt1
        v0 = (h[-2][2] - h[-3][2]) / dt0
        a_world = (v1 - v0) / dt_mid
        self._f = R_now.T @ (a_world + g)                # specific force, torso frame
