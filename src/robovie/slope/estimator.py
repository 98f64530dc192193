"""SlopeEstimator: §7.1.4 measurement + §8.3 Kalman filter, with modes and input checks."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robovie import jit
from robovie.slope import kernel, load_slope_config
from robovie.slope.kalman import RestInitializer, SlopeKalman, check_noise
from robovie.slope.kernel import BAD_REASONS
from robovie.slope.measure import leg_joints_deg, measure_params

MODES = ("standing", "walking")
_REJECTED = ("",) + BAD_REASONS
_NO_LEG = np.zeros(10)


@dataclass(frozen=True, slots=True)
class SlopeEstimate:
    slope_pitch_deg: float      # + = ground falls away ahead (robovie.frames)
    slope_roll_deg: float       # + = left side higher
    var_pitch_deg2: float
    var_roll_deg2: float
    mode: str                   # standing | walking
    ready: bool                 # initialised and a usable sample within ready_timeout_s
    t_s: float                  # time of the newest orientation used (nan if none yet)
    measured_pitch_deg: float   # this update's raw measurement (nan if rejected)
    measured_roll_deg: float
    rejected: str               # why this update's sample was not used ("" if used)
    reason: str                 # why not ready ("" if ready)
    init_count: int             # samples collected towards the rest initialisation
    bad_counts: dict = field(default_factory=dict)


class CycleMean:
    """Mean of the (roll, pitch) measurements of the last ``period_s`` (by their times):
    over one gait cycle the walk's periodic sway averages out (walking_cycle, issue 19).

    A view over :func:`robovie.slope.kernel.cycle_add`, its state (``state[offset:]``, the
    layout CY_*) and its window ``ring`` (t, roll, pitch rows; grown when full)."""

    def __init__(self, period_s: float, *, state=None, offset: int = 0, capacity: int = 256):
        self._s = np.zeros(kernel.CY_SIZE) if state is None else state
        self._o = int(offset)
        self.ring = np.zeros((int(capacity), 3))
        self._s[self._o + kernel.CY_PERIOD] = float(period_s)
        self.reset()

    @property
    def period_s(self) -> float:
        return float(self._s[self._o + kernel.CY_PERIOD])

    def reset(self) -> None:
        o = self._o
        self._s[o + kernel.CY_HEAD:o + kernel.CY_SIZE] = 0.0

    def __len__(self) -> int:
        return int(self._s[self._o + kernel.CY_N])

    def make_room(self) -> None:
        """Double the window's rows when it is full (the kernel adds one row per sample)."""
        n = len(self)
        if n < self.ring.shape[0]:
            return
        size = self.ring.shape[0]
        head = int(self._s[self._o + kernel.CY_HEAD])
        new = np.zeros((2 * size, 3))
        new[:n] = self.ring[(head + np.arange(n)) % size]
        self.ring = new
        self._s[self._o + kernel.CY_HEAD] = 0.0

    def add(self, t_s: float, z) -> tuple[float, float]:
        self.make_room()
        return kernel.cycle_add(self._s, self._o, self.ring, float(t_s), float(z[0]), float(z[1]))


def _finite_map(d) -> bool:
    return all(math.isfinite(float(v)) for v in d.values())


class SlopeEstimator:
    """Ground slope under the robot.

    ``update(t_s, torso_quat, joints_deg=None, now_s=None, *, pose=None, offsets_deg=None)``

    * ``torso_quat``: torso → earth [w,x,y,z] measured at ``t_s``.
    * Joints for the FK, either ``joints_deg`` = the joints as commanded (walk + offsets
      already summed), or the walk value at ``pose = (pose_index, since_s)`` (the standing
      pose when ``pose`` is None) plus ``offsets_deg`` = the offset map in force. Pass ``{}``
      when it is known no offsets are applied; ``None`` means "unknown" and the sample is
      rejected (``missing_offsets``).
    * ``now_s``: the current time, for the age check (defaults to ``t_s``).

    ``measure`` may replace the FK measurement: ``measure(torso_quat, joints_deg) ->
    (slope_pitch_rad, slope_roll_rad)`` (tests, simulators).

    The update is one compiled call (robovie.slope.kernel.update_k, issue 18) over the state
    arrays this object owns; ``kf``, ``init`` and ``cycle`` are views into them.
    :meth:`update_batch` runs the same kernel over arrays.
    """

    def __init__(self, model=None, walk=None, config: dict | None = None, *, measure=None,
                 standing_pose_deg: dict | None = None):
        # what update() calls from Python, loaded at the start (robovie/jit.py); the stand-in
        # measurement's path its two halves; update_batch's kernels at its first call (offline)
        jit.load(kernel.update_k, kernel.finish_k, *((kernel.pre_k, kernel.post_k) if measure is not None else ()))
        self.cfg = config if config is not None else load_slope_config()
        self.model = model
        self.walk = walk
        feet = self.cfg["measurement"]["feet"]
        self._feet = feet
        if measure is None:
            if model is None:
                raise ValueError("SlopeEstimator needs a robot model or a measure function")
            self._mp = measure_params(model, feet)
        else:
            self._mp = np.zeros(1)
        self._measure = measure
        if standing_pose_deg is None and model is not None:
            standing_pose_deg = dict(model.erect_pose_deg)
        self.standing_pose_deg = standing_pose_deg
        mode = self.cfg["mode"]["mode"]
        if mode not in ("auto",) + MODES:
            raise ValueError(f"mode.mode must be auto, standing or walking, got {mode!r}")
        self._mode_cfg = mode
        self._max_age_s = float(self.cfg["input"]["max_age_s"])
        self._ready_timeout_s = float(self.cfg["input"]["ready_timeout_s"])
        self._hold_s = float(self.cfg["mode"]["walking_hold_s"])
        wc = self.cfg["walking_cycle"]
        if float(wc["period_s"]) < 0.0:
            raise ValueError("walking_cycle.period_s must be >= 0 (0: the walk's period)")
        period = float(wc["period_s"]) or (float(walk.period_s) if walk is not None else 0.0)
        self.S = kernel.empty_state()
        ini = self.cfg["init"]
        self.init = RestInitializer(ini["samples"], ini["stillness_max_range_deg"],
                                    ini.get("variance_ddof", 1), state=self.S, index=kernel.E_INIT_N)
        self._walking_limit = float(ini["walking_max_range_deg"])
        # no walk and no period (a stand-in measurement, a test): no gait cycle to average over,
        # so the thesis' per-sample walking filter
        self.cycle = (CycleMean(period, state=self.S, offset=kernel.E_CY)
                      if wc["enabled"] and period > 0.0 else None)
        self._ring = self.cycle.ring if self.cycle is not None else np.zeros((1, 3))
        self.S[kernel.E_MODE] = 1.0 if mode == "walking" else 0.0
        # both modes' noise checked here (the mode switch inside the kernel cannot raise)
        noise = {m: check_noise(**self._noise(m)) for m in (MODES if mode == "auto" else (mode,))}
        self.kf = SlopeKalman(*noise[self.mode], state=self.S, offset=kernel.E_KF)
        q_st, r_st = noise.get("standing", (1.0, 1.0))
        q_wk, r_wk = noise.get("walking", (1.0, 1.0))
        self._joint_tables(walk, standing_pose_deg)
        self.EP = np.array([float(kernel.MODE_CFG.index(mode)), self._max_age_s, self._ready_timeout_s,
                            self._hold_s, q_st, r_st, q_wk, r_wk, 1.0 if self.cycle is not None else 0.0,
                            float(self.init.samples), float(self._npose), self._period,
                            1.0 if walk is not None else 0.0, 1.0 if standing_pose_deg is not None else 0.0,
                            float(len(self._walk_names)),
                            1.0 if self.cfg["mode"].get("walking_from_first_pose", False) else 0.0])
        self._CH = np.zeros((5, 12))
        self._J = np.zeros(len(self.joint_names))
        self._LEG = np.zeros(10)
        self._OFF = np.zeros(len(self.joint_names))
        self._zero_off = np.zeros(len(self.joint_names))
        self._OUT = np.zeros(kernel.OUT_SIZE)
        self._bad_seen = None
        self.last = None

    def _joint_tables(self, walk, standing) -> None:
        """The joints' order for the kernel (``joint_names``: the walk's, then any other of the
        standing pose's), the walk's spline and the standing pose in it, the legs' columns."""
        self._walk_names = tuple(walk.joint_names) if walk is not None else ()
        names = list(self._walk_names)
        for k in (standing or {}):
            if k not in names:
                names.append(k)
        self.joint_names = tuple(names)
        col = {n: i for i, n in enumerate(names)}
        self._walk_col = {n: col[n] for n in self._walk_names}
        self._stand_col = {n: col[n] for n in (standing or ())}
        if walk is not None:
            spl = walk.spline
            self._starts = np.array(spl._starts, dtype=float)
            self._coef = np.ascontiguousarray(spl._coef, dtype=float)
            self._npose, self._period = len(spl._starts), float(spl.period_s)
        else:
            self._starts, self._coef = np.zeros(1), np.zeros((1, 4, 1))
            self._npose, self._period = 0, 1.0
        self._stand = np.zeros(len(names))
        self._smask = np.zeros(len(names))
        self._stand_names = tuple(standing or ())
        self._stand_ok = True
        try:
            for k, v in (standing or {}).items():
                self._stand[col[k]] = float(v)
                self._smask[col[k]] = 1.0
        except (TypeError, ValueError):
            self._stand_ok = False      # a standing pose that is not numbers: bad_pose, as before
        legc = np.full((2, 10), -1, dtype=np.int64)
        if self.model is not None:
            for k, side in enumerate(("left", "right")):
                if self._feet not in ("both", side):
                    continue
                for j, name in enumerate(self.model.leg_joint_names(side)):
                    if name in self._walk_names:
                        legc[0, 5 * k + j] = col[name]
                    if standing is not None and name in standing:
                        legc[1, 5 * k + j] = col[name]
            for k, side in enumerate(("left", "right")):
                if self._feet not in ("both", side):
                    legc[:, 5 * k:5 * k + 5] = 0      # the unused leg: not read
        self._legc = legc

    @property
    def mode(self) -> str:
        return MODES[int(self.S[kernel.E_MODE])]

    @property
    def bad_counts(self) -> dict:
        counts = self.S[kernel.E_BAD:kernel.E_BAD + 8].tolist()
        if counts != self._bad_seen:        # rebuilt only when a count moved
            self._bad_seen = counts
            self._bad_dict = dict(zip(BAD_REASONS, (int(v) for v in counts)))
        return dict(self._bad_dict)

    def _noise(self, mode):
        c = self.cfg["walking_cycle" if mode == "walking" and self.cycle is not None else mode]
        return {"q_deg2": float(c["q_deg2"]), "r_deg2": float(c["r_deg2"])}

    def reset(self) -> None:
        """Re-run the rest initialisation (§7.1.2): the estimate is not ready until it ends."""
        self.init.reset()
        if self.cycle is not None:
            self.cycle.reset()
        self.kf = SlopeKalman(**self._noise(self.mode), state=self.S, offset=kernel.E_KF)
        self.S[kernel.E_HAS_GOOD] = 0.0
        self.S[kernel.E_GOOD_T] = 0.0

    # -- input preparation (what the kernel cannot take: dicts, odd types) ---------------------
    def _quat(self, torso_quat):
        """(q_ok, w, x, y, z): four floats, or q_ok false (nan_orientation)."""
        if torso_quat is None:
            return False, 0.0, 0.0, 0.0, 0.0
        if type(torso_quat) is list and len(torso_quat) == 4:     # the bus message's four floats
            w, x, y, z = torso_quat
            if type(w) is float and type(x) is float and type(y) is float and type(z) is float:
                return True, w, x, y, z       # what the array's tolist gives back for them
        q = np.asarray(torso_quat, dtype=float)
        if q.shape != (4,):
            return False, 0.0, 0.0, 0.0, 0.0
        w, x, y, z = q.tolist()
        return True, w, x, y, z

    def _offsets(self, pose, offsets_deg):
        """(source, pre_rej, pidx, psince): the offsets in force into OFF over the command's joints."""
        if offsets_deg is None:
            return 1, kernel.R_MISSING_OFFSETS, 0.0, 0.0
        use_walk = pose is not None and self.walk is not None
        if not use_walk and (self.standing_pose_deg is None or not self._stand_ok):
            return 1, kernel.R_BAD_POSE, 0.0, 0.0
        psince = 0.0
        try:
            if use_walk:
                psince = float(pose[1])
            off = self._OFF
            off.fill(0.0)
            if offsets_deg:
                # only the command's joints are read (as the sum over the command's items did)
                col = self._walk_col if use_walk else self._stand_col
                for k, v in offsets_deg.items():
                    i = col.get(k)
                    if i is not None:
                        off[i] = float(v)
        except (KeyError, IndexError, ValueError, TypeError):
            return 1, kernel.R_BAD_POSE, 0.0, 0.0
        return 1, 0, 0.0, psince

    def _explicit(self, joints_deg):
        """(source 0, pre_rej): the given joints' finite check, the legs into LEG."""
        if not _finite_map(joints_deg):
            return 0, kernel.R_NAN_JOINTS
        if self._measure is not None:
            return 0, 0
        try:
            self._LEG[:] = leg_joints_deg(self.model, joints_deg, self._feet)
        except (KeyError, TypeError, ValueError):
            return 0, kernel.R_KINEMATICS
        return 0, 0

    # -- main ------------------------------------------------------------------------------
    def update(self, t_s, torso_quat, joints_deg=None, now_s=None, *, pose=None,
               offsets_deg=None) -> SlopeEstimate:
        t_s = float(t_s)
        now_s = t_s if now_s is None else float(now_s)
        q_ok, q0, q1, q2, q3 = self._quat(torso_quat)
        has_pose = pose is not None
        pidx = float(pose[0]) if has_pose else 0.0
        if joints_deg is not None:
            src, pre_rej = self._explicit(joints_deg)
            psince = 0.0
        else:
            src, pre_rej, _, psince = self._offsets(pose, offsets_deg)
        if self.cycle is not None:
            self.cycle.make_room()
            self._ring = self.cycle.ring
        S, OUT = self.S, self._OUT
        if self._measure is None:
            code = kernel.update_k(S, self.EP, self._mp, self._starts, self._coef, self._stand, self._smask,
                                   self._legc, self.init.buffer, self._ring, self._CH, self._J, self._LEG,
                                   self._OFF, OUT, t_s, now_s, q_ok, q0, q1, q2, q3, has_pose, pidx, psince,
                                   pre_rej, src)
        else:
            code = self._update_measured(t_s, now_s, q_ok, q0, q1, q2, q3, has_pose, pidx, psince,
                                         pre_rej, src, joints_deg)
        if code == kernel.NEED_INIT:
            self._decide_init(now_s)
        return self._estimate()

    def _update_measured(self, t_s, now_s, q_ok, q0, q1, q2, q3, has_pose, pidx, psince, pre_rej, src,
                         joints_deg):
        """The stand-in measurement's path: the kernel's checks, the Python measure, the kernel's rest."""
        S, OUT = self.S, self._OUT
        rej = kernel.pre_k(S, self.EP, self._starts, self._coef, self._stand, self._smask, self._legc,
                           self._J, self._LEG, self._OFF, OUT, t_s, now_s, q_ok, q0, q1, q2, q3, has_pose,
                           pidx, psince, pre_rej, src)
        z0 = z1 = math.nan
        if rej == 0:
            if src == 0:
                joints = joints_deg
            else:
                J = self._J.tolist()
                if has_pose and self.walk is not None:
                    joints = dict(zip(self._walk_names, J))
                else:
                    col = self.joint_names.index
                    joints = {k: J[col(k)] for k in self._stand_names}
            try:
                m = max(map(abs, (q0, q1, q2, q3)))
                q = [v / m for v in (q0, q1, q2, q3)]  # pre-scale: huge values cannot overflow
                n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
                pitch_rad, roll_rad = self._measure(np.array([v / n for v in q]), joints)
                z0, z1 = math.degrees(roll_rad), math.degrees(pitch_rad)  # state order: X, Y
                if not (math.isfinite(z0) and math.isfinite(z1)):
                    rej = kernel.R_KINEMATICS
            except Exception:  # noqa: BLE001 - unreachable/degenerate FK: not a measurement
                rej = kernel.R_KINEMATICS
        return kernel.post_k(S, self.EP, self.init.buffer, self._ring, OUT, t_s, now_s, rej, z0, z1)

    def _decide_init(self, now_s) -> None:
        # A restart mid-walk must still converge: walking, the sway is the
        # measurement noise (§8.3), so the batch may move by the walking limit.
        limit = self._walking_limit if self.mode == "walking" else None
        done = self.init.decide(max_range_deg=limit)
        if done is not None:
            self.kf.initialise(*done)
        kernel.finish_k(self.S, self.EP, self._OUT, now_s, int(self._OUT[kernel.O_REJ]))

    def _estimate(self) -> SlopeEstimate:
        o_rej, o_ready, o_has_z, z0, z1, _ = self._OUT.tolist()
        x0, x1, p0, p1, _q, _r, kf_init, mode = self.S[kernel.E_KF:kernel.E_MODE + 1].tolist()
        rejected = _REJECTED[int(o_rej)]
        ready = o_ready != 0.0
        count = int(self.S[kernel.E_INIT_N])
        if kf_init == 0.0:
            reason = f"initialising ({count}/{self.init.samples})"
            x0 = x1 = math.nan
            p0 = p1 = math.inf
        elif not ready:
            reason = "no usable sample recently" + (f" ({rejected})" if rejected else "")
        else:
            reason = ""
        if o_has_z == 0.0:
            z0 = z1 = math.nan
        self.last = SlopeEstimate(
            slope_pitch_deg=x1, slope_roll_deg=x0, var_pitch_deg2=p1, var_roll_deg2=p0,
            mode=MODES[int(mode)], ready=ready,
            t_s=float(self.S[kernel.E_GOOD_T]) if self.S[kernel.E_HAS_GOOD] != 0.0 else math.nan,
            measured_pitch_deg=z1, measured_roll_deg=z0,
            rejected=rejected, reason=reason, init_count=count,
            bad_counts=self.bad_counts)
        return self.last

    # -- batch (offline) -----------------------------------------------------------------------
    def update_batch(self, t_s, torso_quat, now_s=None, *, pose_index=None, pose_since_s=None,
                     offsets_deg=None) -> dict:
        """:meth:`update` over arrays, in one compiled loop (issue 18: offline work).

        ``t_s`` (N), ``torso_quat`` (N × 4), ``now_s`` (N, default ``t_s``); ``pose_index`` (N,
        ints, < 0 = no pose: the standing pose) with ``pose_since_s`` (N); ``offsets_deg`` the
        offsets in force per sample, N × len(:attr:`joint_names`) in that order (default: none
        applied, ``{}``). The joints always come from the command (pose / standing + offsets) and
        the FK measurement (not a stand-in ``measure``). Returns arrays per sample: ``slope_roll_deg``,
        ``slope_pitch_deg``, ``var_roll_deg2``, ``var_pitch_deg2``, ``mode`` (0 standing, 1 walking),
        ``ready``, ``t_s``, ``measured_roll_deg``, ``measured_pitch_deg``, ``rejected`` (0 = used,
        else 1 + the index in BAD_REASONS), ``init_count``; the same numbers :meth:`update` gives
        sample by sample, and the state continues from (and into) the live path's."""
        if self._measure is not None:
            raise ValueError("update_batch runs the FK measurement, not a stand-in measure")
        T = np.ascontiguousarray(t_s, dtype=float).reshape(-1)
        n = T.shape[0]
        NOW = T.copy() if now_s is None else np.ascontiguousarray(now_s, dtype=float).reshape(n)
        Q = np.ascontiguousarray(torso_quat, dtype=float).reshape(n, 4)
        if pose_index is None:
            HAS = np.zeros(n, dtype=bool)
            PIDX = np.zeros(n)
            PS = np.zeros(n)
        else:
            pi = np.asarray(pose_index).reshape(n)
            HAS = np.ascontiguousarray(pi >= 0)
            PIDX = np.ascontiguousarray(pi, dtype=float)
            PS = (np.zeros(n) if pose_since_s is None
                  else np.ascontiguousarray(pose_since_s, dtype=float).reshape(n))
        if self.walk is None or self.standing_pose_deg is None or not self._stand_ok:
            raise ValueError("update_batch needs the walk and the standing pose")
        nj = len(self.joint_names)
        OFFS = (np.zeros((n, nj)) if offsets_deg is None
                else np.ascontiguousarray(offsets_deg, dtype=float).reshape(n, nj))
        B = np.zeros((n, kernel.B_SIZE))
        i = 0
        while True:
            i, code = kernel.update_batch_k(self.S, self.EP, self._mp, self._starts, self._coef, self._stand,
                                            self._smask, self._legc, self.init.buffer, self._ring, self._CH,
                                            self._J, self._LEG, self._OFF, self._OUT, T, NOW, Q, HAS, PIDX, PS,
                                            OFFS, B, i)
            if code == kernel.DONE:
                break
            if code == kernel.NEED_GROW:
                self.cycle.make_room()
                self._ring = self.cycle.ring
                continue
            self._decide_init(NOW[i])
            kernel.batch_row(self.S, self._OUT, B, i)
            i += 1
        if n:
            self._estimate()
        names = ("slope_roll_deg", "slope_pitch_deg", "var_roll_deg2", "var_pitch_deg2", "mode", "ready",
                 "t_s", "measured_roll_deg", "measured_pitch_deg", "rejected", "init_count")
        out = {k: B[:, j].copy() for j, k in enumerate(names)}
        for k in ("mode", "rejected", "init_count"):
            out[k] = out[k].astype(np.int64)
        out["ready"] = out["ready"] != 0.0
        return out
