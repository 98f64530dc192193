"""`robovie calibrate servo`: the servos' scale, servo units per degree (issue 21).

``servo_units_per_deg = 10`` in robovie_x.toml is an assumption (the thesis gives none).
With the robot standing still (the walk not playing), the wizard writes a known offset to
one joint at a time (head yaw first, a small amplitude: ``[calibrate_servo]`` in
config/doctor.toml), +U and then −U servo units, and asks the person for the angle they
see each time, from any fixed reference (a protractor, a phone's level app). The scale is
2U / (angle at +U − angle at −U), so the reference cancels. Each offset goes back to what
it was before the next joint; the mean over the joints and each joint's own scale are
stored in the calibration file (``[servo]``), which the usb-bridge applies with
``bridge.calibration``.

The wizard drives the board itself through the bridge's :class:`robovie.bridge.UsbLink`,
so no usb-bridge may run meanwhile (the board takes one client). ``--yes --drive-sim``
runs it unattended against ``robovie sim``: the angle "seen" is the simulated joint's,
from ``robovie/sim/truth`` ``joints_deg``.
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import replace
from pathlib import Path

from robovie import calibration as C

DIRECTION = {"head_yaw": "+ = the head turned to the robot's left"}


def _settings(args) -> dict:
    from robovie.cli.usb import doctor_defaults
    s = dict(doctor_defaults()["calibrate_servo"])
    for k in ("amplitude_deg", "settle_s"):
        if getattr(args, k, None) is not None:
            s[k] = getattr(args, k)
    if args.joints:
        s["joints"] = [j.strip() for j in args.joints.split(",") if j.strip()]
    return s


class _Truth:
    """The simulated joints' angles from robovie/sim/truth (drive-sim only)."""

    def __init__(self, session):
        from robovie import bus
        from robovie.bus.tools import subscribe_queue
        self._bus = bus
        self._sub, self.q = subscribe_queue(session, bus.SIM_TRUTH)

    def angle(self, joint: str, settle_s: float, timeout_s: float = 10.0) -> float:
        """The joint's angle once the newest samples come after the settle time (mean of the last few)."""
        import queue
        t_from = time.time() + settle_s
        got = []
        deadline = time.monotonic() + settle_s + timeout_s
        while len(got) < 5 and time.monotonic() < deadline:
            try:
                key, payload, _z, _r = self.q.get(timeout=0.05)
            except queue.Empty:
                continue
            m = self._bus.decode(key, payload)
            if m["t"] >= t_from and joint in m["joints_deg"]:
                got.append(float(m["joints_deg"][joint]))
        if not got:
            raise SystemExit("no robovie/sim/truth samples: is `robovie sim` running on this bus?")
        return sum(got) / len(got)


def ask_angle(prompt: str, reader=input) -> float:
    """A number of degrees from the person; asks again on anything else."""
    while True:
        text = reader(prompt).strip().replace("°", "")
        try:
            v = float(text)
        except ValueError:
            print(f"  '{text}' is not a number of degrees; again")
            continue
        if math.isfinite(v):
            return v
        print("  a finite number, please")


def _retry(fn, attempts: int):
    """A read that may lose one reply (a board just claimed, a paused PC): try again."""
    from robovie import bridge as B
    for k in range(attempts):
        try:
            return fn()
        except B.LinkTimeout:
            if k == attempts - 1:
                raise


def run_servo(args) -> int:
    from robovie import bridge as B
    from robovie.stages.fusion import load_calibration_or_default
    from robovie.cli.usb import bridge_config, sim_backend
    from robovie.config import ConfigError
    from robovie.robot_model import load_robot_model

    try:
        cfg = bridge_config(args.config, args.set)
    except ConfigError as e:
        print(f"robovie calibrate servo: {e}", file=sys.stderr)
        return 2
    s = _settings(args)
    model = load_robot_model()
    unknown = [j for j in s["joints"] if j not in model.joints]
    if unknown:
        print(f"robovie calibrate servo: unknown joint(s) {unknown}; known: {', '.join(model.joints)}", file=sys.stderr)
        return 2
    if not 0 < s["amplitude_deg"] <= s["max_amplitude_deg"]:
        print(f"robovie calibrate servo: the amplitude must be in (0, {s['max_amplitude_deg']:g}] deg "
              f"(a small one: the robot is standing)", file=sys.stderr)
        return 2
    if args.drive_sim and not args.sim_socket:
        print("robovie calibrate servo: --drive-sim needs --sim-socket", file=sys.stderr)
        return 2
    prev = load_calibration_or_default(args.calibration)
    out = Path(args.out or args.calibration or "calibration.toml")
    backend = sim_backend(args.sim_socket) if args.sim_socket else None
    link = B.UsbLink(cfg["usb"], backend=backend)
    try:
        link.connect()
    except B.DeviceBusy as e:
        print(f"{e}: stop `robovie up` / the usb-bridge first, the wizard writes the offsets itself", file=sys.stderr)
        return 2
    except B.PermissionDenied as e:
        print(f"{e}: install the udev rule (`robovie udev-rule`, README)", file=sys.stderr)
        return 2
    except B.Disconnected as e:
        print(f"{e} (`robovie doctor` checks the link step by step)", file=sys.stderr)
        return 2
    print(f"servo scale calibration: {', '.join(s['joints'])}; ±{s['amplitude_deg']:g}° at the model's "
          f"scale; writing {out}")
    session = truth = None
    scales: dict = {}
    try:
        if args.drive_sim:
            from robovie.bus.session import tool_session
            session = tool_session(args)
            truth = _Truth(session)
        print("\n> stand the robot on level ground, the walk NOT playing; the joints below will move a little")
        if not args.yes:
            input("  press Enter when ready ")
        for joint in s["joints"]:
            j = model.joints[joint]
            units = round(s["amplitude_deg"] * j.servo_units_per_deg)
            old = _retry(lambda: link.read_var(j.offset_var), s["read_attempts"])
            seen = {}
            for sign in (+1, -1):
                link.write_var(j.offset_var, old + sign * units)
                prompt = (f"  {joint}: offset {sign * units:+d} units written; the angle you see "
                          f"(deg, {DIRECTION.get(joint, '+ = the joint positive direction')}): ")
                if truth is not None:
                    seen[sign] = truth.angle(joint, s["settle_s"])
                    print(f"{prompt}{seen[sign]:.2f} (simulated joint)")
                else:
                    time.sleep(s["settle_s"])
                    _retry(lambda: link.read_var(j.offset_var), s["read_attempts"])  # the write is through
                    seen[sign] = ask_angle(prompt)
            link.write_var(j.offset_var, old)
            _retry(lambda: link.read_var(j.offset_var), s["read_attempts"])
            try:
                scale = C.servo_scale(units, seen[+1], seen[-1])
            except ValueError:
                print(f"  {joint}: the same angle both ways: did the joint move? left out")
                continue
            if scale < 0:
                print(f"  {joint}: it moved the other way (scale {scale:.3g}): the sign is the model's axis; "
                      f"its magnitude is kept")
                scale = -scale
            if not s["min_units_per_deg"] <= scale <= s["max_units_per_deg"]:
                print(f"  {joint}: {scale:.3g} units/deg is outside [{s['min_units_per_deg']:g}, "
                      f"{s['max_units_per_deg']:g}]: a misread angle? left out")
                continue
            scales[joint] = scale
            print(f"  {joint}: {seen[+1] - seen[-1]:.2f}° for {2 * units} units: {scale:.4g} units/deg "
                  f"(model: {j.servo_units_per_deg:g})")
    except (B.Disconnected, B.LinkTimeout) as e:
        print(f"robovie calibrate servo: the board link failed: {e}", file=sys.stderr)
        return 2
    finally:
        link.close()
        if session is not None:
            session.close()
    if not scales:
        print("no joint measured: nothing written")
        return 1
    mean = sum(scales.values()) / len(scales)
    new = replace(prev, servo_units_per_deg=mean, servo_by_joint=scales,
                  meta={**prev.meta, "servo_calibrated": time.strftime("%Y-%m-%dT%H:%M:%S"),
                        "source": "robovie calibrate"})
    before = prev.servo_units_per_deg or "none (the robot model's)"
    print(f"\n  servo_units_per_deg: previous {before}, new {mean:.4g}")
    if not args.yes and input(f"\nwrite {out}? [Y/n] ").strip().lower() not in ("", "y", "yes"):
        print("not written")
        return 1
    C.save_calibration(new, out)
    print(f"written {out}; the bridge uses it with --set usb-bridge:bridge.calibration=\"{out}\"")
    return 0
