"""The corrector's Python before issue 18 step 6 (robovie/corrector/corrector.py at eb2cca9), kept
here as the reference the current corrector is compared with (tests/unit/test_corrector_fast.py),
and nowhere else; with :class:`NumpyWalk`, the walk's command as it was evaluated then (numpy's
Horner on the spline's coefficient arrays)."""
# ruff: noqa
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from robovie import frames
from robovie.corrector import load_corrector_config
from robovie.corrector.laws import (Smoother, arm_pitch_deg, arm_roll_left_deg,
                                    arm_roll_right_deg, clamp_abs, dead_band, lateral_balance_deg,
                                    gait_lag_step, raise_height_m, rate_damping_deg, stance_sides,
                                    torso_pitch_integral_step)

SIDES = ("left", "right")
BEFORE_SLOPE_READY = ("wait", "orientation")   # the thesis | stand up from the orientation (issue 19)
NUMERIC_PARAMS = ("c_b", "c_r", "c", "c_walking", "c_walking_roll_ratio", "c_walking_fast", "c_walking_band_deg",
            "walking_slope_rate_deg_s",
            "c_before_slope", "foot_follow_pitch",
            "max_slope_roll_deg", "max_slope_pitch_deg", "max_offset_deg", "rate_limit_deg_per_tick", "max_age_s", "ramp_s", "ramp_in_s", "fall_tilt_deg",
            "fall_clear_deg", "tick_s",
            # balance terms beyond the thesis (issue 19); 0 = the thesis
            "gyro_ankle_pitch_rad_per_rad_s", "gyro_hip_pitch_rad_per_rad_s", "gyro_ankle_roll_rad_per_rad_s",
            "gyro_hip_roll_rad_per_rad_s", "lateral_ankle_roll_deg_per_deg", "lateral_hip_roll_deg_per_deg",
            "lateral_deadband_deg", "balance_max_deg", "max_rate_rad_s", "torso_pitch_integral_deg_per_deg_s",
            "torso_pitch_deadband_deg", "stance_tolerance_m", "wide_stance_deg_per_deg", "wide_stance_max_deg",
            "sagittal_ankle_pitch_deg_per_deg", "sagittal_deadband_deg",
            # phase modulation through the offsets (issue 19); 0 = the thesis
            "gait_slow_s_per_deg_s", "gait_slow_deadband_deg", "gait_double_support_s", "gait_steep_deg",
            "gait_catch_up", "gait_lag_max_s")
# the balance terms' gains: each drives one joint kind of both legs from one input
_BALANCE_GAINS = {"gyro_ankle_pitch_rad_per_rad_s": ("ankle_pitch", "rate_y"),
                  "gyro_hip_pitch_rad_per_rad_s": ("hip_pitch", "rate_y"),
                  "gyro_ankle_roll_rad_per_rad_s": ("ankle_roll", "rate_x"),
                  "gyro_hip_roll_rad_per_rad_s": ("hip_roll", "rate_x"),
                  "lateral_ankle_roll_deg_per_deg": ("ankle_roll", "roll"),
                  "lateral_hip_roll_deg_per_deg": ("hip_roll", "roll"),
                  "sagittal_ankle_pitch_deg_per_deg": ("ankle_pitch", "pitch")}


@dataclass(frozen=True, slots=True)
class CorrectorOutput:
    offsets_deg: dict            # all 17 joints, deg, motor convention
    active: bool                 # computed from fresh, valid inputs this tick
    reason: str                  # why inactive or limited ("" when fully active)
    fall: bool                   # a fall is in progress (hysteresis state)
    fall_event: bool             # the fall was detected on this tick
    envelope: float              # 0..1 share of the corrections applied
    mode: str                    # standing (pose None) | walking
    tilt_deg: float              # torso tilt from vertical (nan if no valid orientation)
    raised_side: str | None      # the uphill leg being raised
    raise_m: float
    limited: tuple               # joints cut by the rate limit or the joint limits this tick
    orient_t: float              # time of the orientation used (nan if none)


def _num(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise TypeError
    return float(v)


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


class Corrector:
    """``tick(now_s, orient, slope, pose=None) -> CorrectorOutput``.

    * ``orient``: ``(torso_quat_wxyz, t_s)``, or ``(torso_quat_wxyz, t_s, (gyro_x_rad_s, gyro_y_rad_s))``
      with the torso's rates (torso frame) for the gyro damping terms, or None.
    * ``slope``: ``(estimate, t_s)`` or None; ``estimate`` has ``slope_pitch_deg``,
      ``slope_roll_deg``, ``ready`` (a :class:`robovie.slope.SlopeEstimate`).
    * ``pose``: ``(pose_index, since_s)`` of the walk now playing, or None = standing
      (commanded = the robot model's erect pose).
    """

    def __init__(self, model=None, walk=None, config: dict | None = None):
        if model is None:
            from robovie.robot_model import load_robot_model
            model = load_robot_model()
        from robovie import kinematics
        self._kin = kinematics
        self.model, self.walk = model, walk
        cfg = config if config is not None else load_corrector_config()
        self._bounds = {k: (float(v[0]), float(v[1])) for k, v in cfg["bounds"].items()}
        p = {}
        for sec in ("gains", "limits", "safety"):
            p.update(cfg[sec])
        self._validate(p)
        self.params = p
        joints = list(model.joints.values()) if hasattr(model.joints, "values") else list(model.joints)
        self.names = tuple(j.name for j in joints)
        self._limits = {j.name: (float(j.min_deg), float(j.max_deg)) for j in joints}
        self.erect_deg = {n: float(model.erect_pose_deg.get(n, 0.0)) for n in self.names}
        self.hip_spacing_m = float(model.leg.hip_spacing_m)
        self._leg = {s: tuple(model.leg_joint_names(s)) for s in SIDES}
        # Motor sign of a rotation about torso +y (pitch) / +x (roll), from the motor axes.
        self._s_ap = {s: kinematics.motor_axis_in_torso(s, "ankle_pitch")[1] for s in SIDES}
        self._s_ar = {s: kinematics.motor_axis_in_torso(s, "ankle_roll")[0] for s in SIDES}
        axes = {j.name: getattr(j, "axis_in_torso", None) for j in joints}
        self._s_sp, self._s_sr = {}, {}
        for s in SIDES:
            a_p, a_r = axes.get(f"{s}_shoulder_pitch"), axes.get(f"{s}_shoulder_roll")
            if a_p is None or a_r is None:
                raise ValueError("robot model joints need axis_in_torso for the shoulders")
            self._s_sp[s] = float(a_p[1])
            self._s_sr[s] = float(a_r[0])
        # motor sign of each leg joint kind the balance terms drive (pitch about +y, roll about +x)
        self._s_leg = {s: {j: kinematics.motor_axis_in_torso(s, j)[0 if j.endswith("roll") else 1]
                           for j in ("hip_pitch", "ankle_pitch", "hip_roll", "ankle_roll")} for s in SIDES}
        self._leg_name = {s: dict(zip(kinematics.LEG_JOINTS, self._leg[s])) for s in SIDES}
        self.enabled = True
        self.falls = 0
        self.reset()

    # -- run-time control -----------------------------------------------------------------
    def reset(self) -> None:
        """Forget all state: offsets at zero, corrections fade in again."""
        self._smooth = Smoother(self.params["c"], 4)
        self._envelope = 0.0
        self._held = {n: 0.0 for n in self.names}
        self._out = {n: 0.0 for n in self.names}
        self._last_now = None
        self._rate_budget = 0.0    # ticks of elapsed time the rate limit has not spent (tick())
        self._fallen = False
        self._last_cmd = dict(self.erect_deg)
        self._pitch_integral_deg = 0.0   # the stance hip's torso-pitch integral (walking, fresh inputs only)
        self._lag_s = 0.0                # phase modulation: the legs play the walk this far behind the board's
        self._ds_held_s = 0.0            # how long the current double support has been held
        self._walk_t = None              # the board's walk time this tick (None standing)

    def set_enabled(self, enabled: bool) -> None:
        """Switch corrections on/off; off ramps the offsets to zero over ramp_s."""
        self.enabled = bool(enabled)

    def set_params(self, **kw) -> None:
        """Change gains/limits at run time (atomically); ValueError naming the bad key."""
        new = dict(self.params)
        for k, v in kw.items():
            if k not in new:
                raise ValueError(f"unknown corrector parameter {k!r}")
            new[k] = v
        self._validate(new)
        self.params = new
        self._smooth.c = float(new["c"])

    def _validate(self, p: dict) -> None:
        for k in NUMERIC_PARAMS:
            if k not in p:
                raise ValueError(f"{k}: missing")
            try:
                v = _num(p[k])
            except TypeError:
                raise ValueError(f"{k}: must be a number, got {p[k]!r}") from None
            if not math.isfinite(v):
                raise ValueError(f"{k}: must be finite, got {v!r}")
            if k in self._bounds:
                lo, hi = self._bounds[k]
                if not lo <= v <= hi:
                    raise ValueError(f"{k}: {v!r} outside [{lo}, {hi}]")
            elif v <= 0:
                raise ValueError(f"{k}: must be > 0, got {v!r}")
            p[k] = v
        if p.get("arm_input") not in ("torso", "slope"):
            raise ValueError(f"arm_input: must be 'torso' or 'slope', got {p.get('arm_input')!r}")
        if p.get("before_slope_ready") not in BEFORE_SLOPE_READY:
            raise ValueError(f"before_slope_ready: must be one of {', '.join(BEFORE_SLOPE_READY)}, "
                             f"got {p.get('before_slope_ready')!r}")
        if p["c_walking"] * p["c_walking_roll_ratio"] > 1.0:
            raise ValueError(f"c_walking_roll_ratio: {p['c_walking_roll_ratio']} × c_walking ({p['c_walking']}) must be "
                             f"≤ 1 (eq. 7.6's c)")
        if p["c_walking"] + p["c_walking_fast"] > 1.0:
            raise ValueError(f"c_walking_fast: {p['c_walking_fast']} + c_walking ({p['c_walking']}) must be ≤ 1 "
                             f"(the slope drivers would overshoot the estimate)")
        if p["c_r"] < p["c_b"]:
            raise ValueError(f"c_r: {p['c_r']} must be ≥ c_b ({p['c_b']}) (§7.1.4: one arm does the roll)")
        if p["fall_clear_deg"] >= p["fall_tilt_deg"]:
            raise ValueError(f"fall_clear_deg: {p['fall_clear_deg']} must be < fall_tilt_deg "
                             f"({p['fall_tilt_deg']}) for hysteresis")
        need = p["max_offset_deg"] * p["tick_s"] / p["ramp_s"]
        if p["rate_limit_deg_per_tick"] < need - 1e-12:
            raise ValueError(f"rate_limit_deg_per_tick: {p['rate_limit_deg_per_tick']} is below "
                             f"max_offset_deg·tick_s/ramp_s = {need:.3f}; the ramp to zero could "
                             f"not finish within ramp_s")

    # -- inputs ---------------------------------------------------------------------------
    def _rates(self, orient):
        """The torso's rates (ω_x, ω_y) rad/s carried with the orientation, or None: absent (a
        2-tuple: the thesis' input), not two finite numbers, or beyond max_rate_rad_s (a broken
        integration, not a motion to damp). None switches the damping terms off."""
        try:
            if len(orient) < 3 or orient[2] is None:
                return None
            wx, wy = (float(v) for v in orient[2])
        except (TypeError, ValueError):
            return None
        lim = self.params["max_rate_rad_s"]
        if not (math.isfinite(wx) and math.isfinite(wy)) or abs(wx) > lim or abs(wy) > lim:
            return None
        return wx, wy

    def _orientation(self, now_s, orient):
        """(quat, t, reason)."""
        if orient is None:
            return None, math.nan, "no orientation"
        try:
            q, t = orient[0], orient[1]
            if len(orient) not in (2, 3):
                raise ValueError
            q = np.asarray(q, dtype=float)
            t = float(t)
        except (TypeError, ValueError, IndexError):
            return None, math.nan, "orientation invalid"
        if q.shape != (4,) or not np.all(np.isfinite(q)):
            return None, t, "orientation invalid"
        m = float(np.max(np.abs(q)))
        if not m > 0:
            return None, t, "orientation invalid"
        q = q / m  # pre-scale so huge components cannot overflow the norm
        q = q / math.sqrt(float(q @ q))
        if not math.isfinite(t) or not math.isfinite(now_s):
            return q, t, "orientation time invalid"
        age = now_s - t
        if age > self.params["max_age_s"]:
            return q, t, f"orientation stale ({age:.3f} s > {self.params['max_age_s']:.3f} s)"
        return q, t, ""

    def _slope(self, now_s, slope):
        """(pitch_deg, roll_deg, reason)."""
        if slope is None:
            return 0.0, 0.0, "no slope"
        try:
            est, t = slope
            pitch, roll, ready, t = (float(est.slope_pitch_deg), float(est.slope_roll_deg),
                                     bool(est.ready), float(t))
        except (TypeError, ValueError, AttributeError):
            return 0.0, 0.0, "slope invalid"
        if not ready:
            return 0.0, 0.0, "slope not ready"
        if not (math.isfinite(pitch) and math.isfinite(roll)):
            return 0.0, 0.0, "slope invalid"
        if not (math.isfinite(t) and math.isfinite(now_s)):
            return 0.0, 0.0, "slope time invalid"
        age = now_s - t
        if age > self.params["max_age_s"]:
            return 0.0, 0.0, f"slope stale ({age:.3f} s > {self.params['max_age_s']:.3f} s)"
        return pitch, roll, ""

    def _commanded(self, pose):
        """(commanded joints deg for all joints, reason) — the walk at this instant (§8.5)."""
        self._walk_t = None
        if pose is None:
            return self.erect_deg, ""
        if self.walk is None:
            return self._last_cmd, "pose given but no walk loaded"
        try:
            idx, since = pose
            since = float(since)
            if not math.isfinite(since):
                raise ValueError
            t = self.walk.time_of(int(idx), since)
            raw = self.walk.joints_deg_at(t)
            cmd = {n: float(raw.get(n, self.erect_deg[n])) for n in self.names}
        except Exception:  # noqa: BLE001 - any bad pose must not stop the safety layer
            return self._last_cmd, "pose invalid"
        if not all(math.isfinite(v) for v in cmd.values()):
            return self._last_cmd, "pose invalid"
        self._walk_t = t
        return cmd, ""

    def _walk_pose(self, t_s):
        raw = self.walk.joints_deg_at(t_s)
        return {n: float(raw.get(n, self.erect_deg[n])) for n in self.names}

    def _warp(self, cmd, pitch_deg, slope_pitch_deg, dt):
        """Phase modulation (issue 19): advance the lag (laws.gait_lag_step) and return the pose
        the legs should play, the walk ``lag`` s behind the board's; ``cmd`` itself when there is
        no lag (every gain 0 = the thesis: nothing computed)."""
        p = self.params
        k, ds = p["gait_slow_s_per_deg_s"], p["gait_double_support_s"]
        if k == 0.0 and ds == 0.0 and self._lag_s == 0.0:
            return cmd
        dt = min(dt, 2.0 * p["tick_s"])                     # a long pause does not jump the phase
        hold = False
        if ds > 0.0 and abs(slope_pitch_deg) >= p["gait_steep_deg"]:
            # steep ground: each double support (both soles of the pose played now down) lasts ds
            # longer; the swing after it plays faster to repay it (the board's cycle time is fixed)
            warped = cmd if self._lag_s == 0.0 else self._walk_pose(self._walk_t - self._lag_s)
            dz = {s: self._kin.leg_fk(self.model.leg, s, self._kin.leg_joints_rad(self.model, s, warped)).dz_m
                  for s in SIDES}
            if len(stance_sides(dz, p["stance_tolerance_m"])) == len(SIDES):
                hold = self._ds_held_s < ds
                self._ds_held_s += dt if hold else 0.0
            else:
                self._ds_held_s = 0.0
        else:
            self._ds_held_s = 0.0
        self._lag_s = gait_lag_step(self._lag_s, -pitch_deg, k, p["gait_slow_deadband_deg"], hold,
                                    p["gait_catch_up"], dt, p["gait_lag_max_s"])
        if self._lag_s == 0.0:
            return cmd
        return self._walk_pose(self._walk_t - self._lag_s)

    # -- corrections ----------------------------------------------------------------------
    def _corrections(self, cmd, sp, sr, theta, phi, walking=False):
        """Target offsets (deg) for all joints, the raised side and Δh."""
        p, kin, off = self.params, self._kin, {n: 0.0 for n in self.names}
        for s in SIDES:  # time-invariant: ankles follow the slope (§7.1.4, §8.4)
            _hr, _hp, _kn, ap, ar = self._leg[s]
            off[ap] += self._s_ap[s] * sp
            off[ar] += self._s_ar[s] * sr
        side = "left" if sr > 0 else "right" if sr < 0 else None
        dh = raise_height_m(self.hip_spacing_m, sr, sp) if side else 0.0
        # Walking only: the level walk puts the swing foot down where flat ground would be; on
        # the pitched plane the ground dx ahead of the hip is −dx·tan(pitch) higher (uphill =
        # pitch < 0: the leading foot is raised, the trailing one lowered). Without it the swing
        # foot struck the incline early (downhill: late) and the walk lost its lateral balance
        # (bench/results/slopes_diagnosis.md). Standing, both feet are under the hips (§7.1.4 unchanged).
        follow = p["foot_follow_pitch"] * math.tan(math.radians(sp)) if walking else 0.0
        notes = []
        for s in SIDES:  # time-variant: FK of the commanded leg → dz → IK (§8.5)
            raise_m = dh if s == side else 0.0
            if raise_m <= 0.0 and follow == 0.0:
                continue
            q_cmd = kin.leg_joints_rad(self.model, s, cmd)
            foot = kin.leg_fk(self.model.leg, s, q_cmd)
            dz = raise_m - foot.dx_m * follow
            if dz == 0.0:
                continue
            target = replace(foot, dz_m=foot.dz_m + dz)
            try:
                q = kin.leg_ik(self.model.leg, s, target)
            except kin.UnreachableError:
                q = kin.leg_ik(self.model.leg, s, target, clamp=True)
                notes.append(f"{s} leg {'raise' if s == side else 'pitch follow'} clamped to reach")
            for short, name in zip(kin.LEG_JOINTS, self._leg[s]):
                off[name] += _wrap_deg(math.degrees(q[short] - q_cmd[short]))
        note = "; ".join(notes)
        wide = p["wide_stance_deg_per_deg"]
        if wide > 0.0 and side is not None:
            # issue 19, a wider base on a sideways incline: the downhill leg abducts (hip roll), its
            # ankle roll turns back so the sole stays on the plane; the support reaches further out
            # on the side the centre of mass falls to (geometric: about torso +x, + = foot to +y)
            low = "right" if side == "left" else "left"
            w = min(wide * abs(sr), p["wide_stance_max_deg"]) * (1.0 if low == "left" else -1.0)
            off[self._leg_name[low]["hip_roll"]] += self._s_leg[low]["hip_roll"] * w
            off[self._leg_name[low]["ankle_roll"]] -= self._s_leg[low]["ankle_roll"] * w
        th_arm = arm_pitch_deg(theta, p["c_b"])  # eq. 7.2, about torso +y
        for s in SIDES:
            off[f"{s}_shoulder_pitch"] += self._s_sp[s] * th_arm
        # eq. 7.3/7.4: raising sideways = rotation about torso +x by −φ_arm
        off["right_shoulder_roll"] += self._s_sr["right"] * -arm_roll_right_deg(phi, p["c_r"])
        off["left_shoulder_roll"] += self._s_sr["left"] * -arm_roll_left_deg(phi, p["c_r"])
        return off, side, dh, note

    def _balance(self, orient, roll_deg, pitch_deg=0.0, cmd=None, dt=0.0):
        """The balance terms beyond the thesis (issue 19): ({joint: motor offset deg}, note).
        Gyro damping from the torso's rates (pitch rate → ankle/hip pitch, roll rate → ankle/hip
        roll) and lateral balance from the torso's roll (→ ankle/hip roll), the same geometric
        angle on both legs; the torso-pitch integral on the stance legs' hip pitch (stance from
        the commanded feet, ``cmd``). Each joint's sum capped to ±balance_max_deg. Every gain 0 =
        the thesis: nothing is added. A missing or invalid rate switches the damping terms off."""
        p = self.params
        geo = dict.fromkeys(("ankle_pitch", "hip_pitch", "ankle_roll", "hip_roll"), 0.0)
        rates = self._rates(orient)
        src = {"roll": roll_deg, "pitch": pitch_deg, "rate_x": rates and rates[0], "rate_y": rates and rates[1]}
        note = ""
        for key, (joint, inp) in _BALANCE_GAINS.items():
            g = p[key]
            if g == 0.0:
                continue
            x = src[inp]
            if x is None:
                note = "no valid rate: gyro damping off"
                continue
            if inp == "roll":
                geo[joint] += lateral_balance_deg(x, g, p["lateral_deadband_deg"])
            elif inp == "pitch":     # the same law in pitch: frames pitch + = leaning forward
                geo[joint] += lateral_balance_deg(x, g, p["sagittal_deadband_deg"])
            else:
                geo[joint] += rate_damping_deg(x, g)
        per_side = {s: dict(geo) for s in SIDES}
        ki = p["torso_pitch_integral_deg_per_deg_s"]
        if ki > 0.0 and cmd is not None:
            self._pitch_integral_deg = torso_pitch_integral_step(
                self._pitch_integral_deg, pitch_deg, ki, p["torso_pitch_deadband_deg"],
                min(dt, 2.0 * p["tick_s"]), p["balance_max_deg"])   # a long pause does not kick the sum
            dz = {s: self._kin.leg_fk(self.model.leg, s, self._kin.leg_joints_rad(self.model, s, cmd)).dz_m
                  for s in SIDES}
            for s in stance_sides(dz, p["stance_tolerance_m"]):
                per_side[s]["hip_pitch"] += self._pitch_integral_deg
        off = {}
        cap = p["balance_max_deg"]
        for s in SIDES:
            for joint, v in per_side[s].items():
                if v != 0.0:
                    off[self._leg_name[s][joint]] = self._s_leg[s][joint] * clamp_abs(v, cap)
        return off, note

    # -- main -----------------------------------------------------------------------------
    def tick(self, now_s, orient, slope, pose=None) -> CorrectorOutput:
        p = self.params
        try:
            now_s = float(now_s)
        except (TypeError, ValueError):
            now_s = math.nan
        dt = p["tick_s"]
        if self._last_now is not None and math.isfinite(now_s):
            d = now_s - self._last_now
            dt = d if d >= 0 else 0.0
        if math.isfinite(now_s):
            self._last_now = now_s

        q, orient_t, r_orient = self._orientation(now_s, orient)
        tilt = math.nan
        fall_event = False
        if q is not None:  # fall detector with hysteresis, runs whatever the other inputs
            tilt = math.degrees(frames.inclination_rad(q))
            if not self._fallen and tilt > p["fall_tilt_deg"]:
                self._fallen, fall_event = True, True
                self.falls += 1
            elif self._fallen and tilt < p["fall_clear_deg"]:
                self._fallen = False
        sp, sr, r_slope = self._slope(now_s, slope)
        placing = False
        if (r_slope == "slope not ready" and pose is None and q is not None and not r_orient
                and p["before_slope_ready"] == "orientation"):
            # Standing before the estimate (issue 19): the plane under flat feet is the ankle
            # correction in force (≈ envelope × the smoothed driver) plus the torso's residual
            # tilt (frames: torso pitch + forward ↔ slope pitch + falling away ahead; roll + left
            # side up in both). Smoothing this (c_before_slope) integrates the tilt away: the torso stands up.
            roll_t, pitch_t = frames.roll_pitch_from_quat(q)
            y_sp, y_sr = self._smooth.y[0], self._smooth.y[1]
            sp = self._envelope * y_sp + math.degrees(pitch_t)
            sr = self._envelope * y_sr + math.degrees(roll_t)
            r_slope, placing = "", True
        cmd, r_pose = self._commanded(pose)
        if not r_pose:
            self._last_cmd = cmd
        reasons = []
        if not self.enabled:
            reasons.append("disabled")
        if self._fallen:
            reasons.append(f"fall (tilt {tilt:.1f}° > clear {p['fall_clear_deg']:.1f}°)"
                           if math.isfinite(tilt) else "fall")
        reasons += [r for r in (r_orient, r_slope, r_pose) if r]
        if not math.isfinite(now_s):
            reasons.append("time invalid")

        side, dh, note = None, 0.0, ""
        bal, bal_note, balanced = {}, "", False   # balance terms: fresh inputs only, never held over a bad tick
        if not reasons:
            roll_t, pitch_t = frames.roll_pitch_from_quat(q)
            if p["arm_input"] == "torso":
                theta, phi = math.degrees(pitch_t), -math.degrees(roll_t)
            else:
                theta, phi = sp, -sr
            sp = max(-p["max_slope_pitch_deg"], min(p["max_slope_pitch_deg"], sp))
            sr = max(-p["max_slope_roll_deg"], min(p["max_slope_roll_deg"], sr))
            # eq. 7.6; slower while the gait plays (§8.6: fast settings oscillate and lift
            # the feet; and the walking gyro bias removal cannot follow a fast torso turn)
            gait = pose is not None and self.walk is not None and len(self.walk.poses) > 1
            self._smooth.c = p["c_walking"] if gait else p["c_before_slope"] if placing else p["c"]
            slope_rate = p["walking_slope_rate_deg_s"]
            if gait and slope_rate > 0.0:
                # issue 19, a faster answer to a tilting plane: walking, the slope drivers follow
                # the (already filtered, walking_cycle) estimate at up to this rate instead of
                # eq. 7.6's τ ≈ 2 s; the arms' drivers keep eq. 7.6
                y_sp, y_sr = self._smooth.y[0], self._smooth.y[1]
                d = slope_rate * min(dt, 2.0 * p["tick_s"])      # a long pause does not jump
                sp = y_sp + max(-d, min(d, sp - y_sp))
                sr = y_sr + max(-d, min(d, sr - y_sr))
                _, _, theta, phi = self._smooth.step((y_sp, y_sr, theta, phi))
                self._smooth.y[0], self._smooth.y[1] = sp, sr
            else:
                y_sp, y_sr = self._smooth.y[0], self._smooth.y[1]
                x_sp, x_sr = sp, sr
                sp, sr, theta, phi = self._smooth.step((sp, sr, theta, phi))
                roll_ratio = p["c_walking_roll_ratio"]
                if gait and roll_ratio != 1.0:
                    # issue 19: a tilting plane wants the pitch driver fast, while the walking
                    # estimate's roll carries the lateral sway a steep sideways plane cannot
                    # afford in the ankles: the roll driver at its own share of c_walking
                    cr = p["c_walking"] * roll_ratio
                    sr = (1.0 - cr) * y_sr + cr * x_sr
                    self._smooth.y[1] = sr
                fast = p["c_walking_fast"]
                if gait and fast > 0.0:
                    # issue 19, a faster answer to a tilting plane: eq. 7.6 keeps filtering the
                    # small differences (the sway, the estimate's noise) at c_walking, and the part
                    # of the slope driver's difference beyond ±c_walking_band_deg is followed at
                    # c_walking + c_walking_fast (≤ 1: no overshoot)
                    band = p["c_walking_band_deg"]
                    sp += fast * dead_band(x_sp - y_sp, band)
                    sr += fast * dead_band(x_sr - y_sr, band)
                    self._smooth.y[0], self._smooth.y[1] = sp, sr
            try:
                # phase modulation: the legs play the walk lag s late (frames pitch + = forward,
                # so −pitch is the backward tip); standing, the lag is repaid at once
                played = self._warp(cmd, math.degrees(pitch_t), sp, dt) if gait else cmd
                if not gait:
                    self._lag_s, self._ds_held_s = 0.0, 0.0
                raw, side, dh, note = self._corrections(played, sp, sr, theta, phi, walking=gait)
                if played is not cmd:
                    for n in self.names:
                        raw[n] += played[n] - cmd[n]
                if not all(math.isfinite(v) for v in raw.values()):
                    raise ValueError("non-finite offsets")
            except Exception as e:  # noqa: BLE001 - kinematics failure: stop correcting
                reasons.append(f"correction failed ({e.__class__.__name__})")
                side, dh = None, 0.0
            else:
                self._held = raw
                if gait:   # walking only: standing, fusion's rate is the integrated angular acceleration with
                    # no bias removal, and it ran away (−5 rad/s against a true ±1) once the terms moved the
                    # robot in the stand-to-walk blend (randomised seed 6, flat: fell standing); OP3 and
                    # B-Human also balance their walk, not the stand
                    bal, bal_note = self._balance(orient, math.degrees(roll_t), math.degrees(pitch_t), played, dt)
                    balanced = True
        if not balanced:
            self._pitch_integral_deg = 0.0   # standing, or a bad tick: the integral starts again from zero
        active = not reasons
        if active:
            self._envelope = min(1.0, self._envelope + dt / p["ramp_in_s"])
        else:
            self._envelope = max(0.0, self._envelope - dt / p["ramp_s"])

        # the rate limit spends elapsed time: the catch-up ticks a paused process runs back to back
        # (robovie.bus.service, up to runtime.max_catchup_ticks) are µs apart, and each moving a
        # whole tick's step let the offsets jump 20° after a 200 ms pause. Each tick moves at most
        # one step, times the ticks of time not yet spent (kept up to two: a late tick's remainder
        # is the next early tick's, so a jittered loop keeps the full rate; a long pause does not
        # jump, as everywhere here). A tick on time (within 0.1 %: a simulated clock's float grid)
        # counts as exactly one.
        u = dt / p["tick_s"]
        self._rate_budget = min(2.0, self._rate_budget + (1.0 if abs(u - 1.0) <= 1e-3 else u))
        k = min(1.0, self._rate_budget)
        self._rate_budget -= k
        cap, rate, env = p["max_offset_deg"], p["rate_limit_deg_per_tick"] * k, self._envelope
        out, limited = {}, []
        for n in self.names:
            target = max(-cap, min(cap, env * (self._held[n] + bal.get(n, 0.0))))
            prev = self._out[n]
            y = prev + max(-rate, min(rate, target - prev))
            lo, hi = self._limits[n]
            c = cmd[n]
            y = max(lo - c, min(hi - c, y))
            if abs(y - target) > 1e-9:
                limited.append(n)
            out[n] = y
        self._out = out
        if reasons:
            reason = "; ".join(reasons)
        else:
            parts = []
            if placing:
                parts.append("slope from the orientation (estimate not ready)")
            if env < 1.0:
                parts.append("ramping in")
            if note:
                parts.append(note)
            if bal_note:
                parts.append(bal_note)
            if limited:
                parts.append("limited: " + ", ".join(limited))
            reason = "; ".join(parts)
        return CorrectorOutput(
            offsets_deg=dict(out), active=active, reason=reason, fall=self._fallen,
            fall_event=fall_event, envelope=env, mode="standing" if pose is None else "walking",
            tilt_deg=tilt, raised_side=side, raise_m=dh, limited=tuple(limited),
            orient_t=orient_t)


class NumpyWalk:
    """A walk whose ``joints_deg_at`` is the numpy evaluation of before step 6; the rest is the walk's."""

    def __init__(self, walk):
        self._walk = walk

    def __getattr__(self, name):
        return getattr(self._walk, name)

    def joints_deg_at(self, t_s):
        return dict(zip(self._walk.joint_names, self._walk.spline(t_s).tolist()))
