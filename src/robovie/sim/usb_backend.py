"""pyusb backends for the simulated board, so the bridge's own pyusb calls run
unchanged: ``usb.core.find(idVendor=..., idProduct=..., backend=get_backend(path))``
returns a real ``usb.core.Device`` whose transfers go to

* ``SocketBackend``: the board served by ``robovie.sim.server`` on a Unix
  SOCK_SEQPACKET socket (one 64-byte packet per message);
* ``InProcessBackend``: a board object in this process (unit tests, lockstep runs).

Unplugged (socket gone, server closed the link, ``set_plugged(False)``): ``find``
returns None and transfers raise ``usb.core.USBError`` with errno ENODEV (EPIPE when
the link broke mid-write), as libusb does for a pulled cable. A read with no reply
pending, or a write the board does not take in within the write timeout, raises
``usb.core.USBTimeoutError`` (errno ETIMEDOUT).

The device has one configuration, one interface with an OUT and an IN endpoint, of the
transfer type in the USB config (``data/boards/usb_default.toml``).
"""
from __future__ import annotations

import errno
import os
import select
import socket
from collections import deque
from types import SimpleNamespace

import usb.backend
import usb.core

from robovie import protocol as proto

HELLO_OK = b"OK"        # server → client right after accept: the link is yours
HELLO_BUSY = b"BUSY"    # another client holds the board (one client at a time)
HELLO_DENIED = b"DENIED"  # the board's "device node" is not ours (sim fault "permission": no udev rule)
HELLO_TIMEOUT_S = 1.0

_TRANSFER_ATTR = {"bulk": 0x02, "interrupt": 0x03}  # bmAttributes transfer type (USB 2.0 §9.6.6)


def _unplugged(msg: str, code: int = errno.ENODEV) -> usb.core.USBError:
    return usb.core.USBError(msg, error_code=-4, errno=code)   # -4 = LIBUSB_ERROR_NO_DEVICE


class _Descriptors:
    """Device/config/interface/endpoint descriptors built from the ``[usb]`` config."""

    def __init__(self, usb_cfg: dict):
        try:
            transfer = usb_cfg["transfer"]
            attr = _TRANSFER_ATTR[transfer]
            size = int(usb_cfg["packet_size"])
            self.device = SimpleNamespace(
                bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0xFF, bDeviceSubClass=0,
                bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=int(usb_cfg["vendor_id"]),
                idProduct=int(usb_cfg["product_id"]), bcdDevice=0x0100, iManufacturer=0, iProduct=0,
                iSerialNumber=0, bNumConfigurations=1, address=1, bus=1, port_number=1,
                port_numbers=(1,), speed=3)  # speed 3 = high speed (USB 2.0)
            self.interface_number = int(usb_cfg["interface"])
            self.endpoints = [
                SimpleNamespace(bLength=7, bDescriptorType=5, bEndpointAddress=int(usb_cfg["endpoint_out"]),
                                bmAttributes=attr, wMaxPacketSize=size, bInterval=1, bRefresh=0,
                                bSynchAddress=0, extra_descriptors=[]),
                SimpleNamespace(bLength=7, bDescriptorType=5, bEndpointAddress=int(usb_cfg["endpoint_in"]),
                                bmAttributes=attr, wMaxPacketSize=size, bInterval=1, bRefresh=0,
                                bSynchAddress=0, extra_descriptors=[]),
            ]
        except KeyError as e:
            raise ValueError(f"USB config lacks {e.args[0]!r} (or transfer not one of {sorted(_TRANSFER_ATTR)})") \
                from None
        if self.endpoints[0].bEndpointAddress & 0x80 or not self.endpoints[1].bEndpointAddress & 0x80:
            raise ValueError("endpoint_out must be an OUT address (bit 7 clear), endpoint_in an IN one (bit 7 set)")
        self.config = SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=9 + 9 + 14, bNumInterfaces=1,
                                      bConfigurationValue=1, iConfiguration=0, bmAttributes=0x80, bMaxPower=50,
                                      extra_descriptors=[])
        self.interface = SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=self.interface_number,
                                         bAlternateSetting=0, bNumEndpoints=2, bInterfaceClass=0xFF,
                                         bInterfaceSubClass=0, bInterfaceProtocol=0, iInterface=0,
                                         extra_descriptors=[])
        self.packet_size = size


class _SimBackendBase(usb.backend.IBackend):
    """Descriptor and handle plumbing shared by both backends; subclasses move packets."""

    def __init__(self, usb_cfg: dict):
        super().__init__()
        self.desc = _Descriptors(usb_cfg)
        self._config_value = None

    # subclass hooks
    def _present(self) -> bool: raise NotImplementedError
    def _open(self): raise NotImplementedError
    def _close(self, handle) -> None: raise NotImplementedError
    def _send(self, handle, packet: bytes, timeout_ms: int) -> None: raise NotImplementedError
    def _recv(self, handle, timeout_ms: int) -> bytes: raise NotImplementedError

    def enumerate_devices(self):
        if self._present():
            yield "robovie-sim-board"

    def get_parent(self, dev):
        return None

    def get_device_descriptor(self, dev):
        return self.desc.device

    def get_configuration_descriptor(self, dev, config):
        if config != 0:
            raise IndexError("the simulated board has one configuration")
        return self.desc.config

    def get_interface_descriptor(self, dev, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0):
            raise IndexError("the simulated board has one interface, one alternate setting")
        return self.desc.interface

    def get_endpoint_descriptor(self, dev, ep, intf, alt, config):
        if (intf, alt, config) != (0, 0, 0) or not 0 <= ep < 2:
            raise IndexError("no such endpoint")
        return self.desc.endpoints[ep]

    def open_device(self, dev):
        return self._open()

    def close_device(self, dev_handle):
        self._close(dev_handle)

    def set_configuration(self, dev_handle, config_value):
        if config_value not in (1, 0):
            raise usb.core.USBError("invalid configuration", errno=errno.EINVAL)
        self._config_value = config_value

    def get_configuration(self, dev_handle):
        return self._config_value if self._config_value is not None else 1

    def set_interface_altsetting(self, dev_handle, intf, altsetting):
        if altsetting != 0:
            raise usb.core.USBError("invalid alternate setting", errno=errno.EINVAL)

    def claim_interface(self, dev_handle, intf):
        if intf != self.desc.interface_number:
            raise usb.core.USBError(f"no interface {intf}", errno=errno.ENOENT)

    def release_interface(self, dev_handle, intf):
        pass

    def is_kernel_driver_active(self, dev_handle, intf):
        return False

    def detach_kernel_driver(self, dev_handle, intf):
        pass

    def attach_kernel_driver(self, dev_handle, intf):
        pass

    def clear_halt(self, dev_handle, ep):
        pass

    def reset_device(self, dev_handle):
        pass

    def _write(self, dev_handle, ep, data, timeout):
        if ep != self.desc.endpoints[0].bEndpointAddress:
            raise usb.core.USBError(f"endpoint 0x{ep:02X} is not the OUT endpoint", errno=errno.EINVAL)
        packet = bytes(data)
        self._send(dev_handle, packet, timeout)
        return len(packet)

    def _read(self, dev_handle, ep, buff, timeout):
        if ep != self.desc.endpoints[1].bEndpointAddress:
            raise usb.core.USBError(f"endpoint 0x{ep:02X} is not the IN endpoint", errno=errno.EINVAL)
        packet = self._recv(dev_handle, timeout)
        n = min(len(buff), len(packet))
        buff[:n] = type(buff)(buff.typecode, packet[:n]) if hasattr(buff, "typecode") else packet[:n]
        return n

    def bulk_write(self, dev_handle, ep, intf, data, timeout):
        return self._write(dev_handle, ep, data, timeout)

    def intr_write(self, dev_handle, ep, intf, data, timeout):
        return self._write(dev_handle, ep, data, timeout)

    def bulk_read(self, dev_handle, ep, intf, buff, timeout):
        return self._read(dev_handle, ep, buff, timeout)

    def intr_read(self, dev_handle, ep, intf, buff, timeout):
        return self._read(dev_handle, ep, buff, timeout)

    def ctrl_transfer(self, dev_handle, bmRequestType, bRequest, wValue, wIndex, data, timeout):
        # Standard requests pyusb may issue (GET_STATUS, SET_INTERFACE...): accept, no data.
        return 0


class InProcessBackend(_SimBackendBase):
    """Wraps a board object (``handle(packet) -> [replies]``) in this process. Replies
    queue up on the IN endpoint; a read with none pending times out at once."""

    def __init__(self, board, usb_cfg: dict, plugged: bool = True):
        super().__init__(usb_cfg)
        self.board = board
        self.plugged = plugged
        self._generation = 0           # bumps at each unplug: old handles stay dead
        self._queue: deque[bytes] = deque()

    def set_plugged(self, plugged: bool) -> None:
        if self.plugged and not plugged:
            self._generation += 1
            self._queue.clear()
        self.plugged = plugged

    def _present(self):
        return self.plugged

    def _open(self):
        if not self.plugged:
            raise _unplugged("simulated board unplugged")
        return self._generation

    def _close(self, handle):
        pass

    def _check(self, handle):
        if not self.plugged or handle != self._generation:
            raise _unplugged("simulated board unplugged")

    def _send(self, handle, packet, timeout_ms):
        self._check(handle)
        self._queue.extend(self.board.handle(packet))

    def _recv(self, handle, timeout_ms):
        self._check(handle)
        if not self._queue:
            raise usb.core.USBTimeoutError("no reply pending", error_code=-7, errno=errno.ETIMEDOUT)
        return self._queue.popleft()


class SocketBackend(_SimBackendBase):
    """Talks to ``robovie.sim.server`` over a Unix SOCK_SEQPACKET socket."""

    def __init__(self, socket_path: str, usb_cfg: dict):
        super().__init__(usb_cfg)
        self.socket_path = str(socket_path)

    def _present(self):
        return os.path.exists(self.socket_path)

    def _open(self):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            # the timeout before the connect: a blocking connect to a listener that accepts
            # nothing (a sim busy or stuck; three earlier attempts still in its backlog, which a
            # closed client does not leave) waits forever, and SIGTERM cannot end the bridge then
            s.settimeout(HELLO_TIMEOUT_S)
            s.connect(self.socket_path)
            hello = s.recv(16)
        except PermissionError as e:   # the socket file's mode, like a device node without a udev rule
            s.close()
            raise usb.core.USBError(f"access denied to {self.socket_path}: {e}", error_code=-3,
                                    errno=errno.EACCES) from e   # -3 = LIBUSB_ERROR_ACCESS
        except OSError as e:
            s.close()
            raise _unplugged(f"simulated board not reachable at {self.socket_path}: {e}") from e
        if hello != HELLO_OK:
            s.close()
            if hello == HELLO_DENIED:
                raise usb.core.USBError("access denied (simulated: no udev rule for the board)", error_code=-3,
                                        errno=errno.EACCES)
            if hello == HELLO_BUSY:
                raise usb.core.USBError("simulated board busy (another client holds it)", error_code=-6,
                                        errno=errno.EBUSY)
            raise _unplugged("simulated board closed the link")
        s.setblocking(True)
        return s

    def _close(self, handle):
        handle.close()

    def _send(self, handle, packet, timeout_ms):
        # libusb's write timeout: a board that takes nothing in (a sim that has stopped
        # reading, its socket buffer full) times the write out instead of blocking the bridge
        try:
            handle.settimeout(timeout_ms / 1000.0 if timeout_ms else None)
            handle.send(packet)
        except TimeoutError as e:
            raise usb.core.USBTimeoutError("write timed out", error_code=-7, errno=errno.ETIMEDOUT) from e
        except OSError as e:
            raise _unplugged(f"simulated board gone: {e}", errno.EPIPE) from e

    def _recv(self, handle, timeout_ms):
        try:
            ready, _, _ = select.select([handle], [], [], timeout_ms / 1000.0 if timeout_ms else None)
            if not ready:
                raise usb.core.USBTimeoutError("read timed out", error_code=-7, errno=errno.ETIMEDOUT)
            data = handle.recv(proto.PACKET_SIZE * 2)
        except usb.core.USBError:
            raise
        except OSError as e:
            raise _unplugged(f"simulated board gone: {e}") from e
        if not data:
            raise _unplugged("simulated board unplugged (link closed)")
        return data


def get_backend(socket_path: str | None = None, usb_cfg: dict | None = None) -> SocketBackend:
    """Socket backend; defaults from ``data/boards/usb_default.toml``."""
    if usb_cfg is None or socket_path is None:
        from robovie.sim.config import load_usb_config
        cfg = load_usb_config()
        usb_cfg = usb_cfg or cfg["usb"]
        socket_path = socket_path or cfg["sim"]["socket_path"]
    return SocketBackend(socket_path, usb_cfg)


def get_inprocess_backend(board, usb_cfg: dict | None = None, plugged: bool = True) -> InProcessBackend:
    if usb_cfg is None:
        from robovie.sim.config import load_usb_config
        usb_cfg = load_usb_config()["usb"]
    return InProcessBackend(board, usb_cfg, plugged)
