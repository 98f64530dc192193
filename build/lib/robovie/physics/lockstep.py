"""Lockstep: the stage cores against the physics, in one process, on a simulated clock.

Same cores and the same timing as the processes (SPEC §1, thesis §7.1.3), no bus:

* bridge cycle every ``1/imu_rate_hz`` (200 Hz): IMU read packet → the board, status
  read packet → the board, then the due offset writes (``robovie.bridge.OffsetWriter``:
  degrees → servo units, changed values only) as write-variable packets into the board
  (the protocol-level offset path: offsets → board variables → added to the motors at
  the board's 50 Hz tick);
* each raw sample reaches ``FusionCore`` ``bus_delay_s`` later; its orientation reaches
  ``SlopeEstimator`` and the ``Corrector`` one more hop later; the slope estimate reaches
  the corrector one hop after that; the corrector ticks at ``motor_rate_hz`` (50 Hz) and
  its offsets reach the bridge (and the slope estimator, which needs the offsets in
  force) one hop later;
* pose: the bridge notes when ``status`` changed (sampled at the IMU rate, §8.5), so each
  sample carries ``(pose index, time since the pose began)``; status 0 = standing
  (``robovie.physics.motion``).

Deterministic per seed: events are ordered by (time, sequence number); all randomness
comes from the seed (IMU noise, robot spread).  ``run_lockstep`` returns a
:class:`RunSummary`.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from robovie import protocol as proto
from robovie.frames import inclination_rad, roll_pitch_from_quat
from robovie.physics.motion import STANDING_STATUS
from robovie.sim.clock import ManualClock


@dataclass
class RunSummary:
    scenario: dict
    seed: int
    corrections: bool
    duration_s: float              # walk time simulated (after the stand and blend)
    fell: bool
    fall_t_s: float | None         # walk time of the fall (None if it did not fall; < 0: fell standing, before the walk)
    progress_m: float              # forward progress along the ground since the start
    tilt_mean_deg: float           # torso inclination from vertical while walking
    tilt_rms_deg: float
    tilt_max_deg: float
    slope_err_pitch_deg: float     # mean |estimate − truth| while walking and ready
    slope_err_roll_deg: float
    slope_final_deg: tuple         # (pitch, roll) estimate at the end
    slope_truth_deg: tuple         # (pitch, roll) of the plane under the robot at the end
    heading_final_deg: float       # yaw spin over the run (started at 0)
    heading_max_deg: float
    double_lift_share: float       # share of walking ticks with no foot on the ground
    max_offset_deg: float          # largest |offset| the corrector sent
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)

    def success(self, min_progress_m: float) -> bool:
        return (not self.fell) and self.progress_m >= min_progress_m


def _pose_of(walk, status: int, since_s: float):
    if status == STANDING_STATUS:
        return None
    return walk.pose_index_of_status(status), since_s


def run_lockstep(scenario="flat", seed: int = 0, *, slope_deg: float | None = None, corrections: bool = True,
                 duration_s: float = 20.0, bus_delay_s: float = 0.001, imu_rate_hz: float = 200.0,
                 motor_rate_hz: float = 50.0, physics_cfg: dict | None = None, perturb: bool = True,
                 stand_s: float | None = None, blend_s: float | None = None, walk="default",
                 fusion_config: dict | None = None, slope_config: dict | None = None,
                 corrector_config: dict | None = None, calibration="sim_default",
                 quirks=None, oracle: tuple = (), trace: bool = False,
                 stop_on_fall: bool = True, on_tick=None, walking_bias: bool = True) -> RunSummary:
    """One deterministic run; see the module docstring.  ``trace=True`` keeps a 50 Hz
    trace (truth, estimate, offsets) in ``summary.extra["trace"]``.

    ``oracle`` (diagnosis only, to tell estimation limits from control limits):
    ``"orientation"`` feeds the true torso orientation (at the sample time) instead of
    FusionCore's; ``"slope"`` feeds the true plane tilt as a ready estimate instead of
    SlopeEstimator's.  ``walking_bias``: switch FusionCore to its walking bias removal
    (§8.2.2) once the walk starts, as the fusion service does.  ``on_tick(t_s, body)`` is called at every motor tick (rendering)."""
    import time as _time

    from robovie.bridge import OffsetWriter
    from robovie.calibration import calibration_from_dict
    from robovie.corrector import Corrector
    from robovie.fusion.pipeline import FusionCore
    from robovie.physics.factory import build_physics_board
    from robovie.robot_model import load_robot_model
    from robovie.sim.config import load_calibration
    from robovie.slope import SlopeEstimator
    from robovie.walk import load_walk

    wall0 = _time.perf_counter()
    model = load_robot_model()
    w = load_walk(walk, model)
    clock = ManualClock()
    from robovie.physics.mjcf import load_physics_config
    from robovie.physics.motion import StandThenWalk
    pcfg = physics_cfg or load_physics_config()
    motion = StandThenWalk(w, model.erect_pose_deg,
                           float(pcfg["start"]["stand_s"] if stand_s is None else stand_s),
                           float(pcfg["start"]["blend_s"] if blend_s is None else blend_s))
    board = build_physics_board(scenario, seed, walk=motion, clock=clock, physics_cfg=pcfg,
                                slope_deg=slope_deg, perturb=perturb, model=model,
                                quirks=quirks)
    body = board.physics
    # the whole calibration, the board's mounting correction included (without it the
    # VS-IX001 misalignment quirk, ~1°, went uncorrected into every physics run)
    cal = calibration_from_dict(load_calibration(calibration), str(calibration))
    fusion = FusionCore(cal, imu_to_torso=model.imu_axes_in_torso, config=fusion_config)
    slope = SlopeEstimator(model, w, slope_config)
    corrector = Corrector(model, w, corrector_config) if corrections else None
    writer = OffsetWriter(model, max_rate_hz=motor_rate_hz)

    t_end = motion.walk_start_s + float(duration_s)
    d = float(bus_delay_s)
    imu_dt, motor_dt = 1.0 / imu_rate_hz, 1.0 / motor_rate_hz
    events: list = []
    seq = [0]

    def push(t, kind, payload=None):
        heapq.heappush(events, (round(t, 9), seq[0], kind, payload))
        seq[0] += 1

    push(imu_dt, "bridge")
    push(motor_dt, "tick")
    last_status, status_since = None, 0.0
    offsets_at_slope: dict = {}        # offsets in force as the slope estimator knows them
    orient_at_corr = None              # (quat, t)
    slope_at_corr = None               # (estimate, t)
    pose_at_corr = None                # (status, since, t_sample)
    walking_seen = False
    tilts, err_p, err_r, headings = [], [], [], []
    lifted = walk_ticks = 0
    max_off = 0.0
    trace_rows = []
    fell_t = None
    fall_pose = None

    while events:
        t, _, kind, payload = heapq.heappop(events)
        if t > t_end + 1e-9:
            break
        clock.set(max(clock.now_s(), t))
        if kind == "bridge":
            board.update()
            (imu_reply,) = board.handle(proto.read_imu_packet())
            counts = proto.parse_imu_reply(imu_reply)
            (st_reply,) = board.handle(proto.read_var_packet(model.status_var))
            status = proto.parse_var_reply(st_reply)[1]
            if status != last_status:
                last_status, status_since = status, t
            writes = writer.due_writes(t)
            for var, units in writes:
                board.handle(proto.write_var_packet(var, units))
            writer.mark_written(writes, t)
            sample = {"t": t, **dict(zip(("acc_x_counts", "acc_y_counts", "acc_z_counts",
                                          "gyro_x_counts", "gyro_y_counts"), counts)),
                      "status": status, "since": t - status_since}
            if "orientation" in oracle:
                sample["_truth_quat"] = list(body.truth()["torso_quat"])
            if "slope" in oracle:
                pp, pr = body.plane_tilt()
                sample["_truth_slope"] = (math.degrees(pp), math.degrees(pr))
            push(t + d, "fusion", sample)
            push(t + imu_dt, "bridge")
        elif kind == "fusion":
            if payload["status"] != STANDING_STATUS and not walking_seen:
                walking_seen = True
                if walking_bias:
                    fusion.set_bias_mode("walking")
            out = fusion.process({k: v for k, v in payload.items() if not k.startswith("_")})
            if str(out["quality"]) in ("initialising", "rejected"):
                continue
            q = payload.get("_truth_quat", out["quat_wxyz"])
            push(t + d, "orient", (q, payload["t"], payload["status"], payload["since"], payload.get("_truth_slope")))
        elif kind == "orient":
            q, ts, status, since, truth_slope = payload
            orient_at_corr = (q, ts)
            pose_at_corr = (status, since, ts)
            est = slope.update(ts, q, now_s=t, pose=_pose_of(w, status, since),
                               offsets_deg=dict(offsets_at_slope))
            if truth_slope is not None:
                est = replace(est, slope_pitch_deg=truth_slope[0], slope_roll_deg=truth_slope[1],
                              ready=True, t_s=ts)
            push(t + d, "slope", est)
        elif kind == "slope":
            slope_at_corr = (payload, payload.t_s)
        elif kind == "offsets":
            writer.submit(payload, t)
            offsets_at_slope = payload
        elif kind == "tick":
            push(t + motor_dt, "tick")
            if corrector is not None:
                pose = None
                if pose_at_corr is not None:
                    status, since, ts = pose_at_corr
                    pose = _pose_of(w, status, since + (t - ts))
                out = corrector.tick(t, orient_at_corr, slope_at_corr, pose)
                offs = {k: float(v) for k, v in out.offsets_deg.items()}
                max_off = max(max_off, max(abs(v) for v in offs.values()))
                push(t + d, "offsets", offs)
            board.update()
            if on_tick is not None:
                on_tick(t, body)
            tr = body.truth()
            wt = motion.walk_time(t)
            if wt is not None:
                q = np.asarray(tr["torso_quat"])
                tilts.append(math.degrees(inclination_rad(q)))
                headings.append(math.degrees(tr["heading_rad"]))
                walk_ticks += 1
                if not any(tr["feet_in_contact"].values()):
                    lifted += 1
                est = slope_at_corr[0] if slope_at_corr else None
                if est is not None and est.ready:
                    err_p.append(abs(est.slope_pitch_deg - math.degrees(tr["plane_pitch_rad"])))
                    err_r.append(abs(est.slope_roll_deg - math.degrees(tr["plane_roll_rad"])))
            if trace:
                est = slope_at_corr[0] if slope_at_corr else None
                fr, fp = (roll_pitch_from_quat(orient_at_corr[0]) if orient_at_corr else (math.nan, math.nan))
                trace_rows.append({
                    "fusion_roll_deg": math.degrees(fr), "fusion_pitch_deg": math.degrees(fp),
                    "t": t, "walk_t": wt, "torso_pitch_deg": math.degrees(tr["torso_pitch_rad"]),
                    "torso_roll_deg": math.degrees(tr["torso_roll_rad"]),
                    "plane_pitch_deg": math.degrees(tr["plane_pitch_rad"]),
                    "plane_roll_deg": math.degrees(tr["plane_roll_rad"]),
                    "est_pitch_deg": est.slope_pitch_deg if est else math.nan,
                    "est_roll_deg": est.slope_roll_deg if est else math.nan,
                    "progress_m": tr["progress_m"], "heading_deg": math.degrees(tr["heading_rad"]),
                    "feet": dict(tr["feet_in_contact"]), "pos": tr["torso_pos_m"],
                    "offsets": dict(offsets_at_slope)})
            if body.fallen and fell_t is None:
                fell_t = body.fall_t_s
                fall_pose = (math.degrees(tr["torso_pitch_rad"]), math.degrees(tr["torso_roll_rad"]))
                if stop_on_fall:
                    break

    tr = body.truth()
    est = slope_at_corr[0] if slope_at_corr else None
    arr = np.asarray(tilts) if tilts else np.zeros(1)
    fall_walk_t = None if fell_t is None else fell_t - motion.walk_start_s
    summary = RunSummary(
        scenario=dict(board.scenario), seed=int(seed), corrections=bool(corrections),
        duration_s=float(duration_s), fell=fell_t is not None, fall_t_s=fall_walk_t,
        progress_m=float(tr["progress_m"]), tilt_mean_deg=float(arr.mean()),
        tilt_rms_deg=float(np.sqrt(np.mean(arr ** 2))), tilt_max_deg=float(arr.max()),
        slope_err_pitch_deg=float(np.mean(err_p)) if err_p else math.nan,
        slope_err_roll_deg=float(np.mean(err_r)) if err_r else math.nan,
        slope_final_deg=((float(est.slope_pitch_deg), float(est.slope_roll_deg)) if est and est.ready
                         else (math.nan, math.nan)),
        slope_truth_deg=(math.degrees(tr["plane_pitch_rad"]), math.degrees(tr["plane_roll_rad"])),
        heading_final_deg=float(headings[-1]) if headings else 0.0,
        heading_max_deg=float(np.max(np.abs(headings))) if headings else 0.0,
        double_lift_share=lifted / walk_ticks if walk_ticks else 0.0,
        max_offset_deg=max_off)
    summary.wall_s = _time.perf_counter() - wall0
    if fall_pose is not None:       # torso attitude when the fall was declared: which way it went
        summary.extra["fall_pitch_deg"], summary.extra["fall_roll_deg"] = fall_pose
    if trace:
        summary.extra["trace"] = trace_rows
    return summary
