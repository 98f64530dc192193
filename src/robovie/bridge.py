"""Bridge core (issue 3): the PC side of the USB link, no bus. Pure except ``UsbLink``.

* ``UsbLink``: finds/opens the board with pyusb (ids, interface, endpoints, timeouts
  from the ``[usb]`` config), reads the IMU and variables, writes variables. Any USB
  error other than a timeout (a read with no reply, a write the board does not take in)
  becomes ``Disconnected``.
* ``OffsetWriter``: what to write, pure. Coalesces to the latest value per variable,
  degrees → servo units via the robot model, clamps to the joint limits, writes only
  changed values, at most ``offset_rate_hz``; ``forget()`` after a disconnect so an
  offset received while unplugged is never written later.
* ``BridgeCore.step()``: one cycle — read IMU, read ``status``, then the due offset
  writes (USB is half-duplex, thesis §3.1: writes go between reads).

``status`` (§8.5): the thesis says the pose index is requested "in the same packet" as
the gyros, but the only IMU packet it documents (§4.2.3) returns variables 129–133 and
status is a user variable (66–127) that packet cannot carry. Our reading: a separate
read-variable transaction right after each IMU read, so status is sampled at the IMU
rate as §8.5 requires (two transactions per cycle instead of one).
"""
from __future__ import annotations

import array
import errno
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import usb.core
import usb.util

from robovie import protocol as proto


class Disconnected(Exception):
    """The board is not reachable (unplugged, not found, USB error)."""


class NoBackend(Disconnected):
    """pyusb finds no libusb (not installed)."""


class DeviceNotFound(Disconnected):
    """No USB device with the configured ids."""


class PermissionDenied(Disconnected):
    """The device is there but this user may not open it (no udev rule, EACCES)."""


class DeviceBusy(Disconnected):
    """Another program holds the device or its interface (EBUSY)."""


class ClaimFailed(Disconnected):
    """The interface could not be claimed (a kernel driver would not let go, no such interface)."""


def _usb_errno(e: Exception):
    return getattr(e, "errno", None)


class LinkTimeout(Exception):
    """No (matching) reply within the read timeout; the link may still be fine."""


@dataclass(frozen=True)
class ImuRead:
    counts: tuple[int, int, int, int, int]   # acc_x, acc_y, acc_z, gyro_x, gyro_y (IMU axes)
    t_s: float                               # time the reply arrived (link clock)


class UsbLink:
    """One Robovie-X board over pyusb."""

    def __init__(self, usb_cfg: dict, backend=None, clock: Callable[[], float] = time.monotonic):
        try:
            self.vendor_id = int(usb_cfg["vendor_id"])
            self.product_id = int(usb_cfg["product_id"])
            self.interface = int(usb_cfg["interface"])
            self.ep_out = int(usb_cfg["endpoint_out"])
            self.ep_in = int(usb_cfg["endpoint_in"])
            self.write_timeout_ms = int(usb_cfg["write_timeout_ms"])
            self.read_timeout_ms = int(usb_cfg["read_timeout_ms"])
            self.max_stale_replies = int(usb_cfg["max_stale_replies"])
        except KeyError as e:
            raise ValueError(f"USB config lacks {e.args[0]!r}") from None
        self.backend = backend
        self.clock = clock
        self.dev = None
        self.kernel_driver_detached = False
        self.counters = {"connects": 0, "disconnects": 0, "stale_replies": 0, "timeouts": 0,
                         "write_timeouts": 0}

    @property
    def connected(self) -> bool:
        return self.dev is not None

    def connect(self) -> None:
        """Find, open, detach a kernel driver if one holds the interface, configure, claim.
        Each failure is its own :class:`Disconnected` subclass (``robovie doctor`` says
        which step failed and what fixes it); ``kernel_driver_detached`` tells whether a
        driver had to be detached."""
        ids = f"{self.vendor_id:04x}:{self.product_id:04x}"

        def fail(step: str, e: usb.core.USBError) -> Disconnected:
            if _usb_errno(e) in (errno.EACCES, errno.EPERM):
                return PermissionDenied(f"no permission to open {ids} ({step}): {e}")
            if _usb_errno(e) == errno.EBUSY:
                return DeviceBusy(f"{ids} is in use by another program ({step}): {e}")
            if step == "claim interface":
                return ClaimFailed(f"cannot claim interface {self.interface} of {ids}: {e}")
            return Disconnected(f"cannot open {ids} ({step}): {e}")

        try:
            dev = usb.core.find(idVendor=self.vendor_id, idProduct=self.product_id, backend=self.backend)
        except usb.core.NoBackendError as e:
            raise NoBackend("pyusb finds no libusb-1.0 (install libusb-1.0-0)") from e
        except usb.core.USBError as e:
            raise fail("enumerate", e) from e
        if dev is None:
            raise DeviceNotFound(f"no USB device {ids}")
        self.kernel_driver_detached = False
        try:
            active = dev.is_kernel_driver_active(self.interface)   # opens the device
        except NotImplementedError:
            active = False
        except usb.core.USBError as e:
            if _usb_errno(e) in (errno.EACCES, errno.EPERM, errno.EBUSY, errno.ENODEV):
                raise fail("open", e) from e
            active = False
        if active:
            try:
                dev.detach_kernel_driver(self.interface)
                self.kernel_driver_detached = True
            except (NotImplementedError, usb.core.USBError) as e:
                raise ClaimFailed(f"a kernel driver holds interface {self.interface} of {ids} "
                                  f"and could not be detached: {e}") from e
        try:
            dev.set_configuration()
        except usb.core.USBError as e:
            raise fail("set configuration", e) from e
        try:
            usb.util.claim_interface(dev, self.interface)
        except usb.core.USBError as e:
            raise fail("claim interface", e) from e
        self.dev = dev
        self.counters["connects"] += 1

    def close(self) -> None:
        dev, self.dev = self.dev, None
        if dev is not None:
            try:
                usb.util.dispose_resources(dev)
            except usb.core.USBError:
                pass

    def _lost(self, e: Exception) -> Disconnected:
        self.close()
        self.counters["disconnects"] += 1
        return Disconnected(f"USB link lost: {e}")

    def _write(self, packet: bytes) -> None:
        if self.dev is None:
            raise Disconnected("not connected")
        try:
            # as an array('B'), the type pyusb hands its backend: the same bytes, without
            # pyusb's conversion of bytes through a TypeError it catches (usb._interop.as_array)
            self.dev.write(self.ep_out, array.array("B", packet), self.write_timeout_ms)
        except usb.core.USBTimeoutError as e:   # the board took nothing in: the cycle is lost, not the link
            self.counters["write_timeouts"] += 1
            raise LinkTimeout(f"write not taken within {self.write_timeout_ms} ms") from e
        except usb.core.USBError as e:   # a write that cannot go out: treat as unplugged
            raise self._lost(e) from e

    def _read_reply(self, parse):
        """§4.2.2: read incoming packets until the answer (at most max_stale_replies others)."""
        for _ in range(self.max_stale_replies + 1):
            if self.dev is None:
                raise Disconnected("not connected")
            try:
                raw = self.dev.read(self.ep_in, proto.PACKET_SIZE, self.read_timeout_ms)
            except usb.core.USBTimeoutError as e:
                self.counters["timeouts"] += 1
                raise LinkTimeout(f"no reply within {self.read_timeout_ms} ms") from e
            except usb.core.USBError as e:
                raise self._lost(e) from e
            try:
                return parse(raw)
            except proto.ProtocolError:
                self.counters["stale_replies"] += 1
        raise LinkTimeout(f"no matching reply among {self.max_stale_replies + 1} packets")

    def read_imu(self) -> ImuRead:
        self._write(proto.read_imu_packet())
        counts = self._read_reply(proto.parse_imu_reply)
        return ImuRead(tuple(counts), self.clock())

    def read_var(self, index: int) -> int:
        packet = proto.read_var_packet(index)    # bad index raises before touching USB

        def parse(raw):
            got, value = proto.parse_var_reply(raw)
            if got != index:
                raise proto.ForeignPacket(f"reply for variable {got}, waiting for {index}")
            return value
        self._write(packet)
        return self._read_reply(parse)

    def write_var(self, index: int, value: int) -> None:
        self._write(proto.write_var_packet(index, value))


class OffsetWriter:
    """Pure scheduler of offset writes (degrees in, (variable, servo units) out)."""

    def __init__(self, model, max_rate_hz: float):
        if not max_rate_hz > 0:
            raise ValueError(f"max_rate_hz must be > 0, got {max_rate_hz}")
        self.model = model
        self.min_interval_s = 1.0 / max_rate_hz
        self._pending: dict[int, int] = {}        # var → servo units, latest submitted
        self._written: dict[int, int] = {}        # var → units the board has (as far as we know)
        self._last_write_s: float | None = None
        self.clamped_counts: dict[str, int] = {}
        self.submitted = 0
        self._last_in: dict[str, tuple] = {}      # name → (deg, units, clamped, var) of its last float offset

    def to_units(self, name: str, offset_deg: float) -> int:
        """Clamped servo units of an offset (deg) on joint ``name``; counts clamps."""
        return self._units(self.model.joints.get(name), name, offset_deg)

    def _units(self, joint, name: str, offset_deg: float) -> int:
        if joint is None:
            raise ValueError(f"unknown joint {name!r}")
        if not isinstance(offset_deg, (int, float)) or not math.isfinite(offset_deg):
            raise ValueError(f"offset of {name} must be a finite number, got {offset_deg!r}")
        # The writer does not know the commanded angle, so it bounds the offset itself by
        # the joint's range; keeping command+offset inside it is the corrector's job.
        clamped = joint.clamp_deg(float(offset_deg))
        units = round(clamped * joint.servo_units_per_deg)
        units_c = max(proto.VALUE_MIN, min(proto.VALUE_MAX, units))
        if clamped != offset_deg or units_c != units:
            self.clamped_counts[name] = self.clamped_counts.get(name, 0) + 1
        return units_c

    def submit(self, offsets_deg: dict, t_s: float) -> None:
        """Latest offsets (deg) per joint name; older unwritten values are replaced."""
        joints, pending, units_of, last = self.model.joints, self._pending, self._units, self._last_in
        for name, deg in offsets_deg.items():
            m = last.get(name)
            if m is not None and type(deg) is float and m[0] == deg:
                # the same float as this joint's previous offset: the same units (to_units is a
                # function of the value), and its clamp counted again as to_units counts it
                units = m[1]
                if m[2]:
                    self.clamped_counts[name] = self.clamped_counts.get(name, 0) + 1
                pending[m[3]] = units
                continue
            j = joints.get(name)
            n_clamped = self.clamped_counts.get(name, 0)
            units = units_of(j, name, deg)       # raises on an unknown joint or bad value
            pending[j.offset_var] = units
            if type(deg) is float:
                last[name] = (deg, units, self.clamped_counts.get(name, 0) != n_clamped, j.offset_var)
        self.submitted += 1

    def due_writes(self, now_s: float) -> list[tuple[int, int]]:
        """Changed values to write now, or [] inside the rate limit."""
        if self._last_write_s is not None and now_s - self._last_write_s < self.min_interval_s:
            return []
        return sorted((v, u) for v, u in self._pending.items() if self._written.get(v) != u)

    def mark_written(self, writes: list[tuple[int, int]], now_s: float) -> None:
        for var, units in writes:
            self._written[var] = units
            if self._pending.get(var) == units:
                del self._pending[var]
        if writes:
            self._last_write_s = now_s

    def forget(self) -> None:
        """After a disconnect: drop what was not written, and what the board holds is
        unknown again (so the next values are written even if equal to old ones)."""
        self._pending.clear()
        self._written.clear()

    def zero_all(self) -> list[tuple[int, int]]:
        """Writes that put every offset variable of the model back to 0 (exit)."""
        return sorted((j.offset_var, 0) for j in self.model.joints.values())


@dataclass
class Cycle:
    imu: ImuRead | None = None
    status: int | None = None
    status_t_s: float | None = None
    writes: list = field(default_factory=list)
    connected: bool = True
    error: str | None = None


class BridgeCore:
    """One bridge cycle per ``step()``; the service calls it at the IMU rate."""

    def __init__(self, link: UsbLink, writer: OffsetWriter, status_var: int,
                 reconnect_interval_s: float, clock: Callable[[], float] = time.monotonic):
        self.link, self.writer, self.status_var = link, writer, status_var
        self.reconnect_interval_s = reconnect_interval_s
        self.clock = clock
        self._last_attempt_s: float | None = None
        self._prev_step_s: float | None = None
        self.counters = {"cycles": 0, "timeouts": 0, "disconnects": 0, "writes": 0,
                         "connect_attempts": 0, "connect_failures": 0}
        # the latest connect attempts, oldest first, in this clock: when (t), whether the link
        # came up (ok), how long after the previous attempt (waited_s) and after the previous
        # cycle (cycle_gap_s; a retry late by more than a cycle is a stalled process)
        self.attempts: deque = deque(maxlen=8)

    def submit(self, offsets_deg: dict, t_s: float | None = None) -> None:
        """Offsets from the corrector. While disconnected they are dropped (never written later)."""
        if self.link.connected:
            self.writer.submit(offsets_deg, self.clock() if t_s is None else t_s)

    def _ensure_connected(self, now: float, prev_step: float | None) -> bool:
        if self.link.connected:
            return True
        if self._last_attempt_s is not None and now - self._last_attempt_s < self.reconnect_interval_s:
            return False
        attempt = {"t": now, "ok": False,
                   "waited_s": None if self._last_attempt_s is None else now - self._last_attempt_s,
                   "cycle_gap_s": None if prev_step is None else now - prev_step}
        self.attempts.append(attempt)
        self.counters["connect_attempts"] += 1
        self._last_attempt_s = now
        try:
            self.link.connect()
        except Disconnected:
            self.counters["connect_failures"] += 1
            return False
        attempt["ok"] = True
        self.writer.forget()
        return True

    def step(self) -> Cycle:
        self.counters["cycles"] += 1
        now = self.clock()
        prev, self._prev_step_s = self._prev_step_s, now
        if not self._ensure_connected(now, prev):
            return Cycle(connected=False, error="disconnected")
        cycle = Cycle()
        try:
            cycle.imu = self.link.read_imu()
            cycle.status = self.link.read_var(self.status_var)
            cycle.status_t_s = self.clock()
            writes = self.writer.due_writes(self.clock())
            for var, units in writes:           # half-duplex: writes between reads
                self.link.write_var(var, units)
            self.writer.mark_written(writes, self.clock())
            cycle.writes = writes
            self.counters["writes"] += len(writes)
        except LinkTimeout as e:
            self.counters["timeouts"] += 1
            cycle.error = str(e)
        except Disconnected as e:
            self.counters["disconnects"] += 1
            self.writer.forget()
            cycle.connected, cycle.error = False, str(e)
        return cycle

    def shutdown(self) -> bool:
        """Zero every offset on exit; True once the board is seen holding the zeros. Writes
        get no reply (§4.2.1) and the board handles packets in order, so the last variable
        written, read back as 0, says every write before it landed. A read of the status
        variable would not: the late reply to a status read that timed out in the last cycle
        is still in the pipe and matches it. The offset variables are read by no cycle, so
        no late reply of theirs can be waiting."""
        if not self.link.connected:
            return False
        try:
            writes = self.writer.zero_all()
            for var, units in writes:
                self.link.write_var(var, units)
            if not writes:
                return True
            last_var, zero = writes[-1]
            return self.link.read_var(last_var) == zero
        except (Disconnected, LinkTimeout):
            return False
        finally:
            self.link.close()
