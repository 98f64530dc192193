"""`robovie doctor [--robot | --sim-socket PATH]`: every link to the board, checked in order.

Each check prints pass / fail / skipped, and the fix when it fails; a check whose
prerequisite failed is skipped. Exit 0 only when no check failed (a check left out on
purpose, ``--write-test`` not asked for or libusb with the simulated board, is skipped,
not failed); 1 otherwise; 2 for bad arguments or configuration.

1. libusb found (the simulated board needs none: its pyusb backend is a socket);
2. the device present by the configured ids; if absent, the candidates (a vendor-specific
   interface with 64-byte endpoints, §4) are named with the ``--set`` that selects them,
   and the remaining checks run on a single candidate;
3. permission to open it (the fix is the udev rule, ``robovie udev-rule``);
4. the interface claimed (a kernel driver detached if one held it; a busy device is
   another program, most often a running usb-bridge);
5. a read-variable round trip (``status``; no reply = a stalled board, replies that answer
   nothing we asked = foreign packets: another device or firmware);
6. the IMU read rate over ``--imu-s`` (the bridge's cycle: an IMU read and a ``status``
   read), against ``bridge.rate_hz``, with the fractions of dropouts (an exact 0 on an
   accelerometer axis) and of rail values (±32767, or the 12-bit ADC's rail) against the
   limits in ``config/doctor.toml`` (§6.1.3, fig. 6.3);
7. the ``status`` variable changing while the walk plays (§8.5);
8. ``--write-test``: a user variable neither the offsets nor ``status`` use is written,
   read back and restored.

Everything goes through :class:`robovie.bridge.UsbLink`, the bridge's own link.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from robovie.cli.usb import (add_config_arguments, config_or_exit, doctor_defaults, install_hint, list_devices,
                             sim_backend, udev_rule)

PASS, FAIL, SKIP = "pass", "fail", "skipped"


@dataclass
class Check:
    name: str
    state: str
    detail: str = ""
    fix: str = ""


class Report:
    def __init__(self, out=sys.stdout):
        self.checks: list[Check] = []
        self.out = out

    def add(self, name: str, state: str, detail: str = "", fix: str = "") -> Check:
        c = Check(name, state, detail, fix)
        self.checks.append(c)
        print(f"[{state:^7s}] {name}{': ' + detail if detail else ''}", file=self.out, flush=True)
        if fix and state == FAIL:
            for line in fix.splitlines():
                print(f"          fix: {line}", file=self.out, flush=True)
        return c

    def skip_rest(self, names, why: str) -> None:
        for n in names:
            self.add(n, SKIP, why)

    @property
    def failed(self) -> bool:
        return any(c.state == FAIL for c in self.checks)


CHECKS = ("libusb found", "device present", "permission to open", "interface claimed",
          "read-variable round trip", "IMU read rate", "status changes while the walk plays",
          "write/read round trip")


def add_arguments(p) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--robot", action="store_true", help="the real robot through libusb (the default)")
    g.add_argument("--sim-socket", metavar="PATH", help="the simulated board (robovie sim --socket PATH)")
    p.add_argument("--imu-s", type=float, help="IMU read-rate window in seconds (default: config/doctor.toml)")
    p.add_argument("--status-s", type=float, help="longest wait for the status variable to change")
    p.add_argument("--write-test", action="store_true",
                   help="also write, read back and restore a user variable the walk does not use")
    add_config_arguments(p)


def free_user_var(model) -> int:
    """The highest user variable neither an offset nor ``status`` uses (the walk program's
    own: robovie_x.toml)."""
    from robovie import protocol as proto
    used = {j.offset_var for j in model.joints.values()} | {model.status_var}
    lo, hi = model.user_var_range

    def encodable(v: int) -> bool:      # §4.2.3: the packet carries index·2 in one byte (≤ 127)
        try:
            proto.read_var_packet(v)
            return True
        except proto.ProtocolError:
            return False
    free = [v for v in range(lo, hi + 1) if v not in used and encodable(v)]
    if not free:
        raise ValueError("every user variable is used by the robot model")
    return free[-1]


def _link_fix_for_timeout(link, before_stale: int, what: str) -> tuple[str, str]:
    """(detail, fix) for a read that got no matching reply."""
    foreign = link.counters["stale_replies"] - before_stale
    if foreign > 0:
        return (f"{what}: the device answered with {foreign} packet(s) that are no reply to ours (foreign packets)",
                "this is not a Robovie-X board speaking the thesis' protocol (§4.2), or another program talks "
                "to it: check the ids with `robovie usb list`, close RobovieMaker, power-cycle the board")
    return (f"{what}: no reply within {link.read_timeout_ms} ms (the board stalls)",
            "the board takes packets but does not answer: power-cycle it, check that its firmware runs "
            "(RobovieMaker connects?), try usb.transfer = \"bulk\"/\"interrupt\" or a longer usb.read_timeout_ms")


def run(args) -> int:
    cfg = config_or_exit(args)
    d = doctor_defaults()
    dc, cand, udev = d["doctor"], d["candidate"], d["udev"]
    imu_s = dc["imu_s"] if args.imu_s is None else args.imu_s
    status_s = dc["status_wait_s"] if args.status_s is None else args.status_s
    if not (imu_s > 0 and status_s > 0):
        raise SystemExit("robovie doctor: --imu-s and --status-s must be > 0")
    from robovie.robot_model import load_robot_model
    model = load_robot_model()
    u = dict(cfg["usb"])
    sim = args.sim_socket is not None
    rep = Report()
    print(f"robovie doctor: {'simulated board at ' + args.sim_socket if sim else 'the robot over libusb'}; "
          f"configured ids {int(u['vendor_id']):04x}:{int(u['product_id']):04x}", flush=True)
    rest = list(CHECKS[1:])

    # 1. libusb
    if sim:
        backend = sim_backend(args.sim_socket, u)
        rep.add(CHECKS[0], SKIP, "the simulated board's pyusb backend is a Unix socket, no libusb needed")
    else:
        import usb.backend.libusb1
        backend = usb.backend.libusb1.get_backend()
        if backend is None:
            rep.add(CHECKS[0], FAIL, "pyusb finds no libusb-1.0 library",
                    "install it: Debian/Ubuntu `sudo apt install libusb-1.0-0`, Fedora `sudo dnf install libusb1`, "
                    "macOS `brew install libusb`")
            rep.skip_rest(rest, "needs libusb")
            return 1
        rep.add(CHECKS[0], PASS, "libusb-1.0")

    # 2. device present
    import usb.core
    from robovie import bridge as B
    ids = (int(u["vendor_id"]), int(u["product_id"]))
    try:
        dev = usb.core.find(idVendor=ids[0], idProduct=ids[1], backend=backend)
    except usb.core.USBError as e:
        dev = None
        print(f"          (enumeration error: {e})")
    if dev is not None:
        rep.add(CHECKS[1], PASS, f"{ids[0]:04x}:{ids[1]:04x}")
    else:
        devices, note = list_devices(backend, cand, ids)
        cands = [x for x in devices if x.candidate]
        where = (f"nothing at {args.sim_socket} (is `robovie sim --socket {args.sim_socket}` running, "
                 "and no --set sim.usb_fault?)" if sim else "plug the robot in and switch it on")
        if not cands:
            rep.add(CHECKS[1], FAIL, f"no USB device {ids[0]:04x}:{ids[1]:04x} and no candidate among "
                                     f"{len(devices)} device(s){'; ' + note if note else ''}",
                    f"{where}; `robovie usb list` shows what is plugged in")
            rep.skip_rest(rest[1:], "no device")
            return 1
        names = ", ".join(c.vid_pid for c in cands)
        sets = " ".join(f"--set usb-bridge:usb.{k}=0x{v:04x}" for k, v in
                        (("vendor_id", cands[0].vendor_id), ("product_id", cands[0].product_id)))
        if len(cands) > 1:
            rep.add(CHECKS[1], FAIL, f"{ids[0]:04x}:{ids[1]:04x} not found; candidates: {names}",
                    f"pick the board's ids (`robovie usb list`) and give them, e.g. {sets}")
            rep.skip_rest(rest[1:], "which candidate is the board?")
            return 1
        rep.add(CHECKS[1], FAIL, f"{ids[0]:04x}:{ids[1]:04x} not found, but {names} looks like the board "
                                 f"(vendor-specific interface, 64-byte endpoints); the checks go on with it",
                f"put its ids in the config: `robovie up --robot {sets}`, or [usb] vendor_id/product_id "
                f"in a board TOML (README, first contact)")
        u["vendor_id"], u["product_id"] = cands[0].vendor_id, cands[0].product_id

    # 3.-4. open and claim, by the bridge's own link
    link = B.UsbLink(u, backend=backend)
    try:
        link.connect()
    except B.PermissionDenied as e:
        rep.add(CHECKS[2], FAIL, str(e),
                f"install the udev rule: {install_hint(udev)}\nthe rule: {udev_rule(link.vendor_id, link.product_id, udev)}")
        rep.skip_rest(rest[2:], "not opened")
        return 1
    except B.DeviceBusy as e:
        rep.add(CHECKS[2], PASS, "opened")
        rep.add(CHECKS[3], FAIL, str(e), "another program holds the board: stop `robovie up` / the usb-bridge "
                                         "(and RobovieMaker) while the doctor runs")
        rep.skip_rest(rest[3:], "not claimed")
        return 1
    except B.ClaimFailed as e:
        rep.add(CHECKS[2], PASS, "opened")
        rep.add(CHECKS[3], FAIL, str(e), f"check usb.interface (now {link.interface}) against `robovie usb list`; "
                                         "a kernel driver that will not let go: unload it or blacklist it")
        rep.skip_rest(rest[3:], "not claimed")
        return 1
    except B.DeviceNotFound as e:
        rep.add(CHECKS[2], FAIL, f"{e} (it went away)", "replug the robot and run the doctor again")
        rep.skip_rest(rest[2:], "no device")
        return 1
    except B.Disconnected as e:
        rep.add(CHECKS[2], FAIL, str(e), "replug the robot; `dmesg | tail` says what the kernel saw")
        rep.skip_rest(rest[2:], "not opened")
        return 1
    try:
        rep.add(CHECKS[2], PASS, "opened")
        rep.add(CHECKS[3], PASS, f"interface {link.interface}" + (" (a kernel driver was detached)"
                                                                  if link.kernel_driver_detached else ""))
        return _link_checks(args, rep, link, model, cfg, dc, imu_s, status_s)
    finally:
        link.close()


def _link_checks(args, rep: Report, link, model, cfg, dc, imu_s, status_s) -> int:
    from robovie import bridge as B
    rest = list(CHECKS[5:])
    # 5. read-variable round trip
    stale0 = link.counters["stale_replies"]
    status0 = None
    attempts = int(dc["round_trip_attempts"])
    for attempt in range(attempts):     # one lost first reply (a board just claimed, a paused PC) is no fault
        try:
            status0 = link.read_var(model.status_var)
            break
        except B.LinkTimeout:
            continue
        except B.Disconnected as e:
            rep.add(CHECKS[4], FAIL, f"link lost: {e}", "replug the robot; check the cable and the board's power")
            rep.skip_rest(rest, "link lost")
            return 1
    if status0 is None:
        detail, fix = _link_fix_for_timeout(link, stale0, f"{attempts} reads of variable {model.status_var} (status)")
        rep.add(CHECKS[4], FAIL, detail, fix)
        rep.skip_rest(rest, "no round trip")
        return 1
    rep.add(CHECKS[4], PASS, f"status (variable {model.status_var}) = {status0}"
                             + (f" ({attempt} lost repl{'y' if attempt == 1 else 'ies'} first)" if attempt else ""))

    # 6. IMU read rate: the bridge's cycle (IMU read + status read) on its grid, for imu_s
    rate_hz = float(cfg["bridge"]["rate_hz"])
    period = 1.0 / rate_hz
    n_ok = n_timeouts = 0
    values: list = []
    statuses = {status0}
    stale0 = link.counters["stale_replies"]
    t0 = time.monotonic()
    k = 0
    try:
        while (now := time.monotonic()) < t0 + imu_s:
            due = t0 + k * period
            if due > now:
                time.sleep(due - now)
            k += 1      # a grid slot missed (the PC paused) is caught up, not lost: the link's capacity counts
            try:
                r = link.read_imu()
                values.append(r.counts)
                n_ok += 1
                statuses.add(link.read_var(model.status_var))
            except B.LinkTimeout:
                n_timeouts += 1
    except B.Disconnected as e:
        rep.add(CHECKS[5], FAIL, f"link lost after {n_ok} reads: {e}", "check the cable and the board's power")
        rep.skip_rest(rest[1:], "link lost")
        return 1
    elapsed = time.monotonic() - t0
    got = n_ok / elapsed
    fails = []
    if n_ok == 0:
        detail, fix = _link_fix_for_timeout(link, stale0, "IMU reads")
        rep.add(CHECKS[5], FAIL, detail, fix)
        rep.skip_rest(rest[1:], "no IMU samples")
        return 1
    acc_values = [v for row in values for v in row[:3]]
    all_values = [v for row in values for v in row]
    dropout = sum(v == 0 for v in acc_values) / len(acc_values)
    rail = sum(abs(v) >= dc["full_scale_counts"] or v <= dc["adc_min_counts"] or v >= dc["adc_max_counts"]
               for v in all_values) / len(all_values)
    if got < dc["min_rate_fraction"] * rate_hz:
        fails.append(f"rate {got:.1f} Hz < {dc['min_rate_fraction']:.0%} of bridge.rate_hz {rate_hz:g}")
    if dropout > dc["max_dropout_fraction"]:
        fails.append(f"dropouts {dropout:.2%} > {dc['max_dropout_fraction']:.0%}")
    if rail > dc["max_rail_fraction"]:
        fails.append(f"rail values {rail:.2%} > {dc['max_rail_fraction']:.0%}")
    detail = (f"{got:.1f} Hz over {elapsed:.1f} s ({n_ok} reads, {n_timeouts} timeouts); dropouts (accel 0) "
              f"{dropout:.2%} (limit {dc['max_dropout_fraction']:.0%}), rail (±{dc['full_scale_counts']}, ADC "
              f"{dc['adc_min_counts']}/{dc['adc_max_counts']}) {rail:.2%} (limit {dc['max_rail_fraction']:.0%})")
    if fails:
        rep.add(CHECKS[5], FAIL, "; ".join(fails) + f" — {detail}",
                "a slow rate: another program on the bus, a USB hub, a busy PC (close RobovieMaker, plug in "
                "directly); many dropouts or rail values: the IMU board's cable and supply (§6.1.3)")
    else:
        rep.add(CHECKS[5], PASS, detail)

    # 7. status changes while the walk plays
    t_end = time.monotonic() + status_s
    try:
        while len(statuses) < 2 and time.monotonic() < t_end:
            try:
                statuses.add(link.read_var(model.status_var))
            except B.LinkTimeout:
                pass
            time.sleep(period)
    except B.Disconnected as e:
        rep.add(CHECKS[6], FAIL, f"link lost: {e}", "check the cable and the board's power")
        rep.skip_rest(rest[2:], "link lost")
        return 1
    if len(statuses) >= 2:
        rep.add(CHECKS[6], PASS, f"status took {len(statuses)} values: {sorted(statuses)[:8]}")
    else:
        rep.add(CHECKS[6], FAIL, f"status stayed {status0} for {imu_s + status_s:.0f} s",
                f"start the walk on the robot; its program must set variable {model.status_var} (status) "
                f"before each pose (§8.5; [vars] status in robovie_x.toml); or wait longer: --status-s")

    # 8. write/read round trip
    if not args.write_test:
        rep.add(CHECKS[7], SKIP, "not asked for (--write-test)")
    else:
        _write_test(rep, link, model, dc)
    return 1 if rep.failed else 0


def _write_test(rep: Report, link, model, dc) -> None:
    from robovie import bridge as B
    var = int(dc["write_test_var"]) or free_user_var(model)
    used = {j.offset_var: n for n, j in model.joints.items()} | {model.status_var: "status"}
    if var in used:
        rep.add(CHECKS[7], FAIL, f"variable {var} is used by {used[var]}", "set write_test_var to a free one")
        return
    value = int(dc["write_test_value"])
    stale0 = link.counters["stale_replies"]
    from robovie import protocol as proto
    try:
        proto.write_var_packet(var, value)
    except proto.ProtocolError as e:
        rep.add(CHECKS[7], FAIL, f"variable {var}, value {value}: {e}", "set doctor write_test_var/value in range")
        return
    try:
        old = link.read_var(var)
        link.write_var(var, value)
        back = link.read_var(var)
        link.write_var(var, old)
        restored = link.read_var(var)
    except B.LinkTimeout:
        detail, fix = _link_fix_for_timeout(link, stale0, f"write test on variable {var}")
        rep.add(CHECKS[7], FAIL, detail, fix)
        return
    except B.Disconnected as e:
        rep.add(CHECKS[7], FAIL, f"link lost: {e}", "check the cable and the board's power")
        return
    if back != value:
        rep.add(CHECKS[7], FAIL, f"wrote {value} to variable {var}, read back {back}",
                "the board ignores writes to user variables (§4.2.1): its firmware or the packet format differs")
    elif restored != old:
        rep.add(CHECKS[7], FAIL, f"variable {var}: could not restore {old} (reads {restored})", "")
    else:
        rep.add(CHECKS[7], PASS, f"variable {var}: wrote {value}, read {back}, restored {old}")
