"""BridgeStage: the usb-bridge's cycle with bus-shaped messages (no Zenoh).

Wraps :class:`robovie.bridge.BridgeCore` with what the robot's safety needs beyond one
USB cycle: an offsets message older than ``offset_max_age_s`` is never written, and if no
fresh offsets arrive for ``offset_timeout_s`` (the corrector died, the bus broke) the
offsets on the robot are ramped to zero over ``offset_ramp_s`` rather than left in
force — the robot never keeps a stale offset.
"""
from __future__ import annotations

import math
import time

from robovie.bridge import BridgeCore, OffsetWriter, UsbLink
from robovie.robot_model import load_robot_model


def make_backend(usb_cfg: dict):
    if usb_cfg["backend"] == "sim":
        from robovie.sim.usb_backend import get_backend
        return get_backend(usb_cfg["sim_socket"], usb_cfg)
    return None  # pyusb's default (libusb) backend: the real robot


class BridgeStage:
    def __init__(self, cfg: dict, model=None, backend=None, clock=time.time):
        b = cfg["bridge"]
        self.cfg = b
        self.model = model or load_robot_model()
        self.clock = clock
        link = UsbLink(cfg["usb"], backend=backend if backend is not None else make_backend(cfg["usb"]),
                       clock=clock)
        self.core = BridgeCore(link, OffsetWriter(self.model, b["offset_rate_hz"]), self.model.status_var,
                               b["reconnect_interval_s"], clock=clock)
        self.last_offsets_t: float | None = None      # source time of the newest accepted offsets
        self.last_offsets_deg: dict = {}
        self._decay_from: dict | None = None          # offsets at the start of a watchdog ramp
        self._decay_start: float | None = None
        self.counters = {"offsets_accepted": 0, "offsets_stale": 0, "offsets_unknown_joint": 0,
                         "offsets_while_disconnected": 0,
                         "watchdog_ramps": 0, "disconnected_cycles": 0, "read_errors": 0}
        self.connected = False
        self.last_error = ""

    # -- offsets in -----------------------------------------------------------------------
    def on_offsets(self, msg: dict, now: float | None = None) -> bool:
        now = self.clock() if now is None else now
        if not self.core.link.connected:
            # never written later, and not the base of the watchdog's ramp either
            self.counters["offsets_while_disconnected"] += 1
            return False
        if now - msg["t"] > self.cfg["offset_max_age_s"] or msg["t"] - now > self.cfg["offset_max_age_s"]:
            self.counters["offsets_stale"] += 1
            return False
        offsets = msg["offsets_deg"]
        unknown = [n for n in offsets if n not in self.model.joints]
        if unknown:
            self.counters["offsets_unknown_joint"] += 1
            raise ValueError(f"offsets for unknown joint(s) {unknown[:3]}")
        self.core.submit(offsets, now)
        self.last_offsets_t, self.last_offsets_deg = msg["t"], dict(offsets)
        self._decay_from = self._decay_start = None
        self.counters["offsets_accepted"] += 1
        return True

    def _watchdog(self, now: float) -> None:
        """No fresh offsets for offset_timeout_s: ramp what is on the robot to zero."""
        if self.last_offsets_t is None or not self.last_offsets_deg:
            return
        if now - self.last_offsets_t <= self.cfg["offset_timeout_s"]:
            return
        if self._decay_start is None:
            self._decay_from, self._decay_start = dict(self.last_offsets_deg), now
            self.counters["watchdog_ramps"] += 1
        k = max(0.0, 1.0 - (now - self._decay_start) / self.cfg["offset_ramp_s"])
        self.core.submit({n: v * k for n, v in self._decay_from.items()}, now)
        if k == 0.0:
            self.last_offsets_deg = {}

    # -- one cycle ------------------------------------------------------------------------
    def cycle(self) -> dict | None:
        """One USB cycle; the robovie/imu/raw message to publish, or None."""
        if self.core.link.connected:
            self._watchdog(self.clock())
        c = self.core.step()
        self.connected = c.connected
        if not c.connected:
            self.counters["disconnected_cycles"] += 1
            self.last_error = c.error or "disconnected"
            # The robot may keep what it was last sent while the cable is out; the ramp
            # restarts on reconnect, so a stale value is taken back to zero then.
            self._decay_start = None
            return None
        if c.imu is None or c.status is None:
            self.counters["read_errors"] += 1
            self.last_error = c.error or "no reply"
            return None
        ax, ay, az, gx, gy = c.imu.counts
        return dict(t=c.imu.t_s, acc_x_counts=ax, acc_y_counts=ay, acc_z_counts=az,
                    gyro_x_counts=gx, gyro_y_counts=gy, pose_status=c.status, source=self.cfg["source"])

    def shutdown(self) -> bool:
        return self.core.shutdown()

    def status(self) -> dict:
        w = self.core.writer
        age = None if self.last_offsets_t is None else self.clock() - self.last_offsets_t
        return {"connected": self.connected, "last_error": self.last_error, **self.counters,
                "core": dict(self.core.counters), "link": dict(self.core.link.counters),
                "clamped_by_joint": dict(w.clamped_counts),
                "offsets_age_s": None if age is None or not math.isfinite(age) else round(age, 4)}
