"""`robovie calibrate accel|gyro`: the VS-IX001 calibration wizard (thesis §6.1.3);
`robovie calibrate servo`: the servo scale (robovie.cli.calibrate_servo, issue 21).

Guides a person through the thesis' procedures on live ``robovie/imu/raw`` samples (the
usb-bridge must run): what to do, a progress bar per phase, a stillness check that
rejects a phase in which the robot moved (and repeats it), the constants computed with
``robovie.calibration``, shown against the previous ones, written to the robot's
calibration file; the gyro wizard also saves a fig. 6.4-like plot per axis.

* ``accel``: six still captures, the specific force (+1 g, "up") along +/− each IMU axis:
  erect, upside down, on its face, on its back, on each side. Zeros from the captures with
  an axis horizontal, 1 g per axis, and the board's mounting rotation from the off-axis
  response (``[accel] mounting_rotvec_deg``).
* ``gyro``: per axis, still → rotate 90° about it → still (offset = slope of ∫g over the
  first still phase, c_p = 90 / x(t2)); with ``--shift-correction`` (default) the offset
  change the new gravity direction causes is measured in the last still phase and removed.

``--yes`` runs the phases on a timer (no Enter), for tests; ``--drive-sim`` moves the
simulated robot itself through each phase (``robovie/@cmd/sim/hold``).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from robovie import bus, calibration as C

# (instruction, torso roll_deg, pitch_deg): the orientation a person holds the robot in
ACCEL_PHASES = [
    ("stand the robot erect on level ground", 0.0, 0.0),
    ("hold the robot upside down (head down, feet up)", 180.0, 0.0),
    ("lay the robot on its face (front down)", 0.0, 90.0),
    ("lay the robot on its back (front up)", 0.0, -90.0),
    ("lay the robot on its right side (left side up)", 90.0, 0.0),
    ("lay the robot on its left side (right side up)", -90.0, 0.0),
]
# per gyro axis (IMU X = torso y: pitch; IMU Y = torso x: roll): the 90° turn
GYRO_TURNS = {"x": ("tip the robot forward by 90° (nose down, about its left-right axis)", 0.0, 90.0),
              "y": ("roll the robot 90° onto its right side (left side up)", 90.0, 0.0)}
IMU_KEYS = ("acc_x_counts", "acc_y_counts", "acc_z_counts", "gyro_x_counts", "gyro_y_counts")


def add_arguments(p) -> None:
    p.add_argument("sensor", choices=("accel", "gyro", "servo"))
    p.add_argument("--calibration", help="the robot's calibration file (previous constants; default: "
                                         "the simulated board's nominal one)")
    p.add_argument("--out", help="where to write (default: --calibration, or ./calibration.toml)")
    p.add_argument("--yes", action="store_true", help="non-interactive: phases on a timer")
    p.add_argument("--drive-sim", action="store_true", help="hold the simulated robot in each phase")
    p.add_argument("--capture-s", type=float, default=1.5, help="accel: still capture per phase")
    p.add_argument("--move-s", type=float, default=1.5, help="time given to move the robot between phases")
    p.add_argument("--still-s", type=float, default=2.0, help="gyro: still phase before the turn")
    p.add_argument("--rotate-s", type=float, default=2.0, help="gyro: the 90° turn")
    p.add_argument("--after-s", type=float, default=1.5, help="gyro: still phase after the turn")
    p.add_argument("--retries", type=int, default=2, help="repeats of a phase rejected as moved")
    # the gyro reads angular acceleration: samples lost while the PC pauses are lost turn, which
    # the integral bridges with a straight line. A min-jerk 90° turn over 0.6 s, one gap placed
    # anywhere in it: c_p off by up to 0.44 % at 30 ms, 1.0 % at 40 ms, 3.2 % at 60 ms, 11 % at 90 ms
    # (a loaded CI machine gave 10 %); so 30 ms, and the phase is repeated
    p.add_argument("--max-turn-gap-s", type=float, default=0.03,
                   help="gyro: refuse (and repeat) a turn whose samples are further apart than this")
    p.add_argument("--no-shift-correction", action="store_true", help="gyro: the thesis' method exactly")
    p.add_argument("--plot", help="gyro plot path prefix (default: next to --out)")
    p.add_argument("--still-max-std-counts", type=float, default=25.0)
    p.add_argument("--still-max-drift-counts", type=float, default=25.0)
    # servo (issue 21): the wizard drives the board itself, through the bridge's USB link
    p.add_argument("--sim-socket", metavar="PATH", help="servo: the simulated board (robovie sim --socket PATH)")
    p.add_argument("--joints", help="servo: comma-separated joints (default: config/doctor.toml, head_yaw first)")
    p.add_argument("--amplitude-deg", type=float, help="servo: the offset written, ± (default: config/doctor.toml)")
    p.add_argument("--settle-s", type=float, help="servo: wait after each write")
    from robovie.cli.usb import add_config_arguments
    add_config_arguments(p)
    from robovie.bus.session import add_zenoh_arguments
    add_zenoh_arguments(p)


class _Feed:
    """Live robovie/imu/raw samples: ``take(seconds)`` → (t, (N, 5) counts)."""

    def __init__(self, session):
        from robovie.bus.tools import subscribe_queue
        self._sub, self.q = subscribe_queue(session, bus.IMU_RAW)

    def flush(self):
        while not self.q.empty():
            self.q.get_nowait()

    def take(self, seconds: float, label: str, on_time=None):
        import queue
        rows, ts = [], []
        self.local = []
        t_end = time.monotonic() + seconds
        fired = set()
        while (now := time.monotonic()) < t_end:
            _bar(label, 1.0 - (t_end - now) / seconds)
            if on_time:
                for k, (at, fn) in enumerate(on_time):
                    if k not in fired and now >= t_end - seconds + at:
                        fired.add(k)
                        fn()
            try:
                key, payload, _z, _r = self.q.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                m = bus.decode(key, payload)
            except bus.DecodeError:
                continue
            ts.append(float(m["t"]))
            rows.append([float(m[k]) for k in IMU_KEYS])
            self.local.append(time.monotonic())
        _bar(label, 1.0, end=True)
        return np.asarray(ts), np.asarray(rows).reshape(-1, 5)

    def to_sample_clock(self, ts) -> float:
        """Offset from our monotonic clock to the samples' ``t`` (the bridge's link clock)."""
        return float(np.median(np.asarray(ts) - np.asarray(self.local[-len(ts):])))


_last_bar = [None]


def _bar(label: str, frac: float, end: bool = False, width: int = 30) -> None:
    n = int(round(max(0.0, min(1.0, frac)) * width))
    if not end and _last_bar[0] == (label, n):
        return
    _last_bar[0] = (label, n)
    sys.stdout.write(f"\r  {label:<28s} [{'#' * n}{' ' * (width - n)}] {100 * min(1.0, frac):5.1f}%")
    if end:
        sys.stdout.write("\n")
    sys.stdout.flush()


def valid_rows(rows, threshold: float = 6000.0, adc=(-2048, 2047)):
    """Samples with no failed read (|v| > 6000, 0 on an accel axis) and no ADC-rail value."""
    r = np.asarray(rows, float)
    ok = np.all(np.abs(r) <= threshold, axis=1) & np.all((r > adc[0]) & (r < adc[1]), axis=1)
    ok &= np.all(r[:, :3] != 0.0, axis=1)
    return ok


def _wait(args, text: str) -> None:
    print(f"\n> {text}")
    if args.yes:
        time.sleep(args.move_s)
    else:
        input("  press Enter when ready ")


def _sim_hold(session, roll_deg, pitch_deg, duration_s) -> None:
    from robovie.bus.tools import query_json
    query_json(session, bus.cmd_key("sim", "hold"),
               {"roll_deg": roll_deg, "pitch_deg": pitch_deg, "duration_s": duration_s})


def _load_previous(args) -> C.Calibration:
    from robovie.stages.fusion import load_calibration_or_default
    return load_calibration_or_default(args.calibration)


def _show(new: C.Calibration, old: C.Calibration, rel_tol: float = 0.10) -> None:
    print(f"\n  {'constant':<30s} {'previous':>10s} {'new':>10s}  change")
    for key, i, o, n, rel, flag in C.compare_calibrations(new, old, rel_tol):
        if getattr(new, key) == getattr(old, key):
            continue
        print(f"  {key + f'[{i}]':<30s} {o:10.4g} {n:10.4g}  {100 * rel:5.1f}%{'  <-- moved a lot' if flag else ''}")


def run_accel(args, session, feed, prev: C.Calibration):
    caps = {}
    M = np.asarray(__import__("robovie.fusion", fromlist=["load_fusion_config"])
                   .load_fusion_config()["imu_to_torso"]["matrix"])
    from robovie.frames import quat_from_roll_pitch, quat_to_matrix
    for text, roll, pitch in ACCEL_PHASES:
        up_imu = M.T @ quat_to_matrix(quat_from_roll_pitch(math.radians(roll), math.radians(pitch)))[2, :]
        i = int(np.argmax(np.abs(up_imu)))
        name = ("" if up_imu[i] > 0 else "-") + C.AXES[i]
        for attempt in range(args.retries + 1):
            if args.drive_sim:
                _sim_hold(session, roll, pitch, 0.8 * args.move_s)
            _wait(args, f"{text}, then keep it still (gravity along IMU {name})")
            feed.flush()
            _t, rows = feed.take(args.capture_s, f"capturing {name}")
            acc = rows[valid_rows(rows)][:, :3]
            st = C.check_still(acc, args.still_max_std_counts, args.still_max_drift_counts, ["acc x", "acc y", "acc z"])
            if st.ok and len(acc) >= 20:
                caps[name] = acc
                print(f"  ok: {len(acc)} samples, mean {np.round(acc.mean(0), 1).tolist()}")
                break
            print(f"  rejected: {st.reason if not st.ok else 'too few samples'}; repeat the phase")
        else:
            raise SystemExit(f"phase '{text}' rejected {args.retries + 1} times")
    plus = {a: caps[a] for a in C.AXES}
    horizontal = {a: [caps[n] for n in caps if n.lstrip("-") != a] for a in C.AXES}
    zero, one_g = C.accel_constants(plus, horizontal)
    mount = C.accel_mounting(caps, zero, one_g)
    return replace(prev, acc_zero_counts=zero, acc_one_g_counts=one_g, acc_mounting_rotvec_deg=mount), None


def run_gyro(args, session, feed, prev: C.Calibration, plot_prefix: str):
    offsets = list(prev.gyro_offset_counts)
    scales = list(prev.gyro_scale_deg_per_count_s2)
    for j, axis in enumerate(("x", "y")):
        text, roll, pitch = GYRO_TURNS[axis]
        for attempt in range(args.retries + 1):
            if args.drive_sim:
                _sim_hold(session, 0.0, 0.0, 0.8 * args.move_s)
            _wait(args, f"gyro {axis}: stand the robot erect; keep it still {args.still_s:g} s, then {text} "
                        f"within {args.rotate_s:g} s when told, then keep it still")
            feed.flush()
            events = [(args.still_s, lambda: print(f"\n  NOW {text}"))]
            if args.drive_sim:
                events.append((args.still_s, lambda: _sim_hold(session, roll, pitch, args.rotate_s)))
            t_start = time.monotonic()
            total = args.still_s + args.rotate_s + args.after_s
            t, rows = feed.take(total, f"gyro {axis}", on_time=events)
            t_start += feed.to_sample_clock(t) if t.size else 0.0   # phase marks on the samples' clock
            ok = valid_rows(rows)
            t, rows = t[ok], rows[ok]
            t0, t1 = t_start + 0.05, t_start + args.still_s
            t2 = t1 + args.rotate_s + 0.3 * args.after_s
            t3 = t_start + total - 0.05
            # the marks follow the turn seen in the data, so a turn started late (a busy PC, a
            # person's reaction) or early is not cut out of c_p's integrals (a CI run had c_p
            # 12 % off; a synthetic turn 0.5-0.8 s late gives -5 % to +30 % with fixed marks)
            seen = C.turn_extent(t, rows[:, 3 + j], t0, t1) if t.size else None
            if seen is not None:
                t1, t2 = min(t1, seen[0] - 0.02), max(t2, seen[1] + 0.05)
            still1 = (t >= t0) & (t <= t1)
            still2 = (t >= t2) & (t <= t3)
            s1 = C.check_still(rows[still1][:, 3:], 6.0 * 2, args.still_max_drift_counts, ["gyro x", "gyro y"])
            s2 = C.check_still(rows[still2][:, :3], args.still_max_std_counts, args.still_max_drift_counts)
            if seen is None:
                why = "no turn seen"
            elif t1 < t0 + 0.5 * args.still_s:
                why = f"turned {t_start + args.still_s - t1:.2f} s before NOW"
            elif t2 > t3 - 0.3 * args.after_s:
                why = "still turning at the end of the phase"
            elif (gap := C.largest_gap_s(t, t1 - 0.05, t2 + 0.05)) > args.max_turn_gap_s:
                why = (f"samples {gap * 1000:.0f} ms apart during the turn (over {args.max_turn_gap_s * 1000:.0f} ms: "
                       f"the PC paused, and the angular acceleration in between is lost)")
            elif not (s1.ok and s2.ok and t[0] <= t0 + 0.1 and t[-1] >= t3 - 0.1):
                why = s1.reason if not s1.ok else s2.reason if not s2.ok else "samples missing"
            else:
                break
            print(f"  rejected: {why}; repeat")
        else:
            raise SystemExit(f"gyro {axis} rejected {args.retries + 1} times")
        res = C.gyro_axis_constants(t, rows[:, 3 + j], t0, t1, t2, t3, 90.0,
                                    shift_correction=not args.no_shift_correction)
        c_p = res.scale_deg_per_count_s2
        if c_p < 0:
            print(f"  note: c_p came out negative ({c_p:.4g}): rotated the other way? its magnitude is kept")
        offsets[j], scales[j] = res.offset_counts, abs(c_p)
        path = f"{plot_prefix}gyro_{axis}.png"
        C.plot_gyro_calibration(t, rows[:, 3 + j], [t0, t1, t2, t3], path, res, axis)
        print(f"  gyro {axis}: offset {res.offset_counts:.3f} counts, c_p {abs(c_p):.4g} deg/s² per count; plot {path}")
    if args.drive_sim:
        _sim_hold(session, 0.0, 0.0, 0.8 * args.move_s)
    return replace(prev, gyro_offset_counts=tuple(offsets), gyro_scale_deg_per_count_s2=tuple(scales)), None


def run(args) -> int:
    if args.sensor == "servo":
        from robovie.cli.calibrate_servo import run_servo
        return run_servo(args)
    from robovie.bus.session import tool_session
    prev = _load_previous(args)
    out = Path(args.out or args.calibration or "calibration.toml")
    plot_prefix = args.plot or str(out.with_suffix("")) + "_"
    print(f"VS-IX001 {args.sensor} calibration (thesis §6.1.3); previous constants from "
          f"{args.calibration or 'the simulated board nominal file'}; writing {out}")
    with tool_session(args) as session:
        feed = _Feed(session)
        t_wait = time.monotonic() + 5.0
        while feed.q.empty():
            if time.monotonic() > t_wait:
                print("no robovie/imu/raw samples: is the usb-bridge running?", file=sys.stderr)
                return 2
            time.sleep(0.05)
        fn = run_accel if args.sensor == "accel" else run_gyro
        new, _ = (fn(args, session, feed, prev) if args.sensor == "accel"
                  else fn(args, session, feed, prev, plot_prefix))
    new = replace(new, meta={**prev.meta, f"{args.sensor}_calibrated": time.strftime("%Y-%m-%dT%H:%M:%S"),
                             "source": "robovie calibrate"})
    _show(new, prev)
    if not args.yes and input(f"\nwrite {out}? [Y/n] ").strip().lower() not in ("", "y", "yes"):
        print("not written")
        return 1
    C.save_calibration(new, out)
    print(f"written {out}")
    return 0
