"""`robovie usb list` and `robovie udev-rule`: find the Robovie-X board on a lab PC (issue 21).

* ``usb list``: every USB device pyusb sees, with VID:PID, manufacturer and product
  strings (when readable: a permission error is shown, not raised), each interface's
  class and its endpoints with their packet sizes. A device with a vendor-specific
  interface (class 0xFF) whose IN and OUT endpoints take 64-byte packets (thesis §4) is
  marked as a candidate for the board; the configured ids are marked too. ``--json``
  prints one JSON list. ``--sim-socket PATH`` lists through the simulated board's pyusb
  backend instead of libusb (tests, and a dry run of the procedure). A machine without
  libusb or without USB prints an empty list.
* ``udev-rule``: the udev rule that lets the ``plugdev`` group open the configured ids.

The ids come from the usb-bridge's configuration: its defaults, ``--config FILE`` (a
board TOML with a ``[usb]`` table) and ``--set usb.vendor_id=0x....`` (the launcher's
``usb-bridge:`` prefix is accepted too), the same layering the bridge itself uses.
"""
from __future__ import annotations

import errno
import json
import sys
from dataclasses import asdict, dataclass, field

from robovie.config import ConfigError

SERVICE = "usb-bridge"


def doctor_defaults() -> dict:
    from importlib import resources
    import tomllib
    return tomllib.loads(resources.files("robovie").joinpath("config/doctor.toml").read_text())


def bridge_config(config_file: str | None = None, sets=()) -> dict:
    """The usb-bridge's effective configuration: the one loader (robovie.stages.config) with
    ``config_file`` and ``[usb-bridge:]section.key=value`` overrides, validated like the service's."""
    from robovie.stages.config import service_config
    return service_config(SERVICE, list(sets or ()), config_file)


def add_config_arguments(p) -> None:
    p.add_argument("--config", help="a TOML layered over the usb-bridge's defaults (e.g. a board file with [usb])")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a usb-bridge key, e.g. usb.vendor_id=0x1234 (usb-bridge: prefix allowed)")


def config_or_exit(args) -> dict:
    try:
        return bridge_config(args.config, args.set)
    except ConfigError as e:
        raise SystemExit(f"robovie {args.command}: {e}") from None


def sim_backend(socket_path: str, usb_cfg: dict | None = None):
    """The simulated board's pyusb backend. Its descriptors are the board's own (the shipped
    ``data/boards/usb_default.toml``), not the configured ids: a wrong id in the config
    must not find the board, as on the robot."""
    from robovie.sim.config import load_usb_config
    from robovie.sim.usb_backend import get_backend
    del usb_cfg
    return get_backend(socket_path, load_usb_config()["usb"])


# ---- usb list -----------------------------------------------------------------------------

@dataclass
class Endpoint:
    address: str            # "0x81"
    direction: str          # "in" | "out"
    transfer: str           # control | isochronous | bulk | interrupt
    max_packet_size: int


@dataclass
class Interface:
    number: int
    alt: int
    interface_class: str    # "0xff"
    endpoints: list = field(default_factory=list)


@dataclass
class DeviceInfo:
    vid_pid: str            # "1962:1000"
    vendor_id: int
    product_id: int
    bus: int | None
    address: int | None
    manufacturer: str | None
    product: str | None
    strings_error: str | None
    interfaces: list = field(default_factory=list)
    candidate: bool = False
    configured: bool = False
    error: str | None = None


_TRANSFER = ("control", "isochronous", "bulk", "interrupt")


def _string(dev, index: int):
    """(text, error): a descriptor string, or why it could not be read."""
    import usb.core
    import usb.util
    if not index:
        return None, None
    try:
        return usb.util.get_string(dev, index), None
    except usb.core.USBError as e:
        if getattr(e, "errno", None) in (errno.EACCES, errno.EPERM):
            return None, "permission denied (see `robovie udev-rule`)"
        return None, f"unreadable: {e}"
    except (ValueError, NotImplementedError) as e:   # no langid, a backend without strings
        return None, f"unreadable: {e}"


def is_candidate(interfaces: list, cand: dict) -> bool:
    """A vendor-specific interface with an IN and an OUT endpoint of the board's packet size."""
    for it in interfaces:
        if int(it.interface_class, 16) != int(cand["interface_class"]):
            continue
        dirs = {e.direction for e in it.endpoints if e.max_packet_size == int(cand["packet_size"])}
        if dirs == {"in", "out"}:
            return True
    return False


def describe(dev, cand: dict, configured: tuple[int, int] | None = None) -> DeviceInfo:
    import usb.core
    info = DeviceInfo(f"{dev.idVendor:04x}:{dev.idProduct:04x}", int(dev.idVendor), int(dev.idProduct),
                      getattr(dev, "bus", None), getattr(dev, "address", None), None, None, None)
    errors = []
    for attr, idx in (("manufacturer", dev.iManufacturer), ("product", dev.iProduct)):
        text, err = _string(dev, idx)
        setattr(info, attr, text)
        if err and err not in errors:
            errors.append(err)
    info.strings_error = "; ".join(errors) or None
    try:
        for cfg in dev:
            for intf in cfg:
                it = Interface(int(intf.bInterfaceNumber), int(intf.bAlternateSetting),
                               f"0x{intf.bInterfaceClass:02x}")
                for ep in intf:
                    a = int(ep.bEndpointAddress)
                    it.endpoints.append(Endpoint(f"0x{a:02x}", "in" if a & 0x80 else "out",
                                                 _TRANSFER[ep.bmAttributes & 0x03], int(ep.wMaxPacketSize)))
                info.interfaces.append(it)
    except (usb.core.USBError, NotImplementedError, IndexError) as e:
        info.error = f"descriptors unreadable: {e}"
    info.candidate = is_candidate(info.interfaces, cand)
    info.configured = configured == (info.vendor_id, info.product_id)
    return info


def list_devices(backend=None, cand: dict | None = None, configured: tuple[int, int] | None = None):
    """(devices, note): every device the backend sees (None: pyusb's default, libusb).
    No libusb, or no USB at all, gives ``([], why)``, never an exception."""
    import usb.core
    cand = cand or doctor_defaults()["candidate"]
    try:
        devs = list(usb.core.find(find_all=True, backend=backend))
    except usb.core.NoBackendError:
        return [], "libusb not found (Debian/Ubuntu: sudo apt install libusb-1.0-0): no devices can be listed"
    except (usb.core.USBError, OSError) as e:
        return [], f"cannot enumerate USB devices: {e}"
    return [describe(d, cand, configured) for d in devs], None


def _print_devices(devices: list[DeviceInfo], out=sys.stdout) -> None:
    if not devices:
        print("no USB devices", file=out)
        return
    for d in devices:
        marks = [m for m, on in (("CANDIDATE for the Robovie-X board", d.candidate),
                                 ("configured ids", d.configured)) if on]
        names = " ".join(x for x in (d.manufacturer, d.product) if x) or "-"
        where = f"bus {d.bus} addr {d.address}" if d.bus is not None else ""
        print(f"{d.vid_pid}  {names}  {where}{'  <-- ' + ', '.join(marks) if marks else ''}", file=out)
        if d.strings_error:
            print(f"    strings: {d.strings_error}", file=out)
        if d.error:
            print(f"    {d.error}", file=out)
        for it in d.interfaces:
            eps = ", ".join(f"{e.address} {e.direction} {e.transfer} {e.max_packet_size} B" for e in it.endpoints)
            print(f"    interface {it.number}.{it.alt} class {it.interface_class}: {eps or 'no endpoints'}", file=out)


def add_usb_arguments(p) -> None:
    p.add_argument("action", choices=("list",))
    p.add_argument("--json", action="store_true", help="one JSON list of the devices")
    p.add_argument("--sim-socket", metavar="PATH",
                   help="list through the simulated board's pyusb backend (robovie sim --socket PATH)")
    add_config_arguments(p)


def run_usb(args) -> int:
    cfg = config_or_exit(args)
    u = cfg["usb"]
    backend = sim_backend(args.sim_socket, u) if args.sim_socket else None
    devices, note = list_devices(backend, doctor_defaults()["candidate"],
                                 (int(u["vendor_id"]), int(u["product_id"])))
    if note:
        print(note, file=sys.stderr)
    if args.json:
        print(json.dumps([asdict(d) for d in devices], indent=2))
    else:
        _print_devices(devices)
        n = sum(d.candidate for d in devices)
        if devices:
            print(f"\n{n} candidate(s) for the board (vendor-specific interface, 64-byte endpoints, §4); "
                  f"configured ids {int(u['vendor_id']):04x}:{int(u['product_id']):04x}")
    return 0


# ---- udev-rule ----------------------------------------------------------------------------

def udev_rule(vendor_id: int, product_id: int, udev: dict | None = None) -> str:
    udev = udev or doctor_defaults()["udev"]
    return (f'SUBSYSTEM=="usb", ATTRS{{idVendor}}=="{vendor_id:04x}", ATTRS{{idProduct}}=="{product_id:04x}", '
            f'MODE="{udev["mode"]}", GROUP="{udev["group"]}"')


def install_hint(udev: dict | None = None) -> str:
    udev = udev or doctor_defaults()["udev"]
    return (f"robovie udev-rule | sudo tee {udev['rule_file']} && sudo udevadm control --reload-rules "
            f"&& sudo udevadm trigger; sudo usermod -aG {udev['group']} $USER (then log out and in), "
            f"and replug the robot")


def add_udev_arguments(p) -> None:
    p.add_argument("--bare", action="store_true", help="the rule line only, without the comments")
    add_config_arguments(p)


def run_udev(args) -> int:
    cfg = config_or_exit(args)
    u = cfg["usb"]
    udev = doctor_defaults()["udev"]
    vid, pid = int(u["vendor_id"]), int(u["product_id"])
    if not args.bare:
        print(f"# Robovie-X board {vid:04x}:{pid:04x}: members of {udev['group']} may open it (robovie udev-rule)")
        print(f"# install: {install_hint(udev)}")
    print(udev_rule(vid, pid, udev))
    return 0
