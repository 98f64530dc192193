"""BridgeStage: the usb-bridge's cycle with bus-shaped messages (no Zenoh).

Wraps :class:`robovie.bridge.BridgeCore` with what the robot's safety needs beyond one
USB cycle: an offsets message older than ``offset_max_age_s`` is never written, and if no
fresh offsets arrive for ``offset_timeout_s`` (the corrector died, the bus broke) the
offsets on the robot are ramped to zero over ``offset_ramp_s`` rather than left in
force — the robot never keeps a stale offset.

First contact with a real robot (issue 21), between the offsets accepted and the core:

* **shadow mode**: ``bridge.shadow = true`` starts the bridge disarmed: it takes the
  corrector's offsets as usual (the whole pipeline runs, the offsets are on the bus) but
  writes zero to the board. :meth:`arm` / :meth:`disarm` (the commands
  ``robovie/@cmd/usb-bridge/arm`` and ``/disarm``, :meth:`commands`) ramp a gain from 0
  to 1 or back over ``bridge.arm_ramp_s``; every offset submitted is multiplied by it.
* **first-run limit**: ``bridge.max_offset_deg`` > 0 clamps every offset to ±that
  before the joint limits (which the writer still applies), so a first run moves the
  motors at most so far.
"""
from __future__ import annotations

import math
import time

from robovie import bus
from robovie.bridge import BridgeCore, OffsetWriter, UsbLink
from robovie.robot_model import load_robot_model


def make_backend(usb_cfg: dict):
    if usb_cfg["backend"] == "sim":
        from robovie.sim.usb_backend import get_backend
        return get_backend(usb_cfg["sim_socket"], usb_cfg)
    return None  # pyusb's default (libusb) backend: the real robot


ARMING_ALL = (1.0, 1.0, None, 0.0)   # gain 1, no ramp, no first-run limit: the offsets as they are


class BridgeStage:
    name = "usb-bridge"
    inputs = (bus.OFFSETS,)
    outputs = (bus.IMU_RAW, bus.BRIDGE_ARMING)
    shutdown_note = "offsets zeroed"

    def __init__(self, cfg: dict, model=None, backend=None, clock=None):
        b = cfg["bridge"]
        self.cfg = b
        self.tick_hz = float(b["rate_hz"])          # the IMU loop, §7.1.3
        clock = clock or time.time
        self.model = model or load_robot_model()
        if b["calibration"]:   # the servo scale `robovie calibrate servo` measured (issue 21)
            from robovie.calibration import load_calibration, with_servo_scale
            self.model = with_servo_scale(self.model, load_calibration(b["calibration"]))
        self.clock = clock
        link = UsbLink(cfg["usb"], backend=backend if backend is not None else make_backend(cfg["usb"]),
                       clock=clock)
        self.core = BridgeCore(link, OffsetWriter(self.model, b["offset_rate_hz"]), self.model.status_var,
                               b["reconnect_interval_s"], clock=clock)
        self.last_offsets_t: float | None = None      # source time of the newest accepted offsets
        self.last_offsets_deg: dict = {}
        self._decay_from: dict | None = None          # offsets at the start of a watchdog ramp
        self._decay_start: float | None = None
        self._held_t: float | None = None             # the last cycle that held the offsets (fresh enough)
        # the latest watchdog ramp, in this clock: the offsets' own t it ramps from, the last
        # cycle that still held them, the cycle that started the ramp, the last cycle with the
        # ramp above zero, and the cycle that wrote zero (None until then)
        self.watchdog: dict | None = None
        self.counters = {"offsets_accepted": 0, "offsets_stale": 0, "offsets_unknown_joint": 0,
                         "offsets_while_disconnected": 0,
                         "watchdog_ramps": 0, "disconnected_cycles": 0, "read_errors": 0}
        self.connected = False
        self.last_error = ""
        self.check_config(cfg)
        # shadow mode: the gain on every offset submitted (0 disarmed, 1 armed), ramped
        self._gain_from = self._gain_to = 0.0 if b["shadow"] else 1.0
        self._gain_t0: float | None = None
        self.counters.update(arms=0, disarms=0, offsets_limited=0)
        # robovie/bridge/arming last published: (gain_from, gain_to, ramp start, limit), and when;
        # "all of the offsets as they are" is never published (no message means that)
        self._arming_sent: tuple = ARMING_ALL
        self._arming_sent_t = -math.inf

    @staticmethod
    def check_config(cfg: dict) -> None:
        """The shadow-mode keys (the service's validate calls this too)."""
        from robovie.config import ConfigError
        b = cfg["bridge"]
        if not b["arm_ramp_s"] > 0:
            raise ConfigError("bridge.arm_ramp_s", "must be > 0")
        if not 0 <= b["max_offset_deg"] <= 180:
            raise ConfigError("bridge.max_offset_deg", "must be in [0, 180] (0: only the joint limits)")
        if not b["arming_every_s"] > 0:
            raise ConfigError("bridge.arming_every_s", "must be > 0")

    # -- shadow mode: arm / disarm, the gain, the first-run limit ----------------------------
    def _arming(self) -> dict:
        """The gain's ramp as robovie/bridge/arming states it (no ramp: start = end = 0)."""
        t0 = self._gain_t0
        ramp = (0.0, 0.0) if t0 is None else (t0, t0 + float(self.cfg["arm_ramp_s"]))
        return dict(gain_from=self._gain_from, gain_to=self._gain_to, ramp_start_t=ramp[0],
                    ramp_end_t=ramp[1], max_offset_deg=float(self.cfg["max_offset_deg"]))

    def gain(self, now: float | None = None) -> float:
        """The share of the offsets written now: ramps linearly over arm_ramp_s (the one
        formula, bus.arming_gain, that the slope estimator reads it with)."""
        if self._gain_t0 is None:
            return self._gain_to
        return bus.arming_gain(self._arming(), self.clock() if now is None else now)

    def _ramp_to(self, target: float, now: float | None) -> None:
        now = self.clock() if now is None else now
        self._gain_from, self._gain_to, self._gain_t0 = self.gain(now), target, now

    @property
    def armed(self) -> bool:
        return self._gain_to == 1.0

    def arm(self, now: float | None = None) -> dict:
        """Write the corrector's offsets, ramping in from what is written now."""
        if not self.armed:
            self.counters["arms"] += 1
            self._ramp_to(1.0, now)
        return self.shadow_status(now)

    def disarm(self, now: float | None = None) -> dict:
        """Back to shadow mode: ramp what is written to zero; the offsets keep coming."""
        if self.armed:
            self.counters["disarms"] += 1
            self._ramp_to(0.0, now)
        return self.shadow_status(now)

    def mode(self, now: float | None = None) -> str:
        g = self.gain(now)
        if g == self._gain_to:
            return "armed" if self.armed else "shadow"
        return "arming" if self.armed else "disarming"

    def _submit(self, offsets_deg: dict, now: float) -> None:
        """The one path from accepted offsets to the core: the first-run limit (every offset
        within ±max_offset_deg; 0: no limit here), then times the gain (bus.arming_apply)."""
        m = float(self.cfg["max_offset_deg"])
        if m > 0 and any(abs(float(v)) > m for v in offsets_deg.values()):
            self.counters["offsets_limited"] += 1
        self.core.submit(bus.arming_apply(offsets_deg, self.gain(now), m), now)

    def _ramp_step(self, now: float) -> None:
        """While the gain ramps, resubmit the latest offsets with it each cycle (they may not
        change); the last one at the target, then the ramp is over."""
        if self._gain_t0 is None:
            return
        done = now - self._gain_t0 >= self.cfg["arm_ramp_s"]
        if done:
            self._gain_from, self._gain_t0 = self._gain_to, None
        if self._decay_start is None and self.last_offsets_deg:
            self._submit(self.last_offsets_deg, now)

    def arming_outputs(self, now: float) -> list:
        """robovie/bridge/arming when what is written of the offsets changed, and every
        ``arming_every_s`` while it is not all of them as they are (shadow, a ramp, the
        first-run limit): the slope estimator's FK must read what the legs really have, or in
        shadow mode its estimate winds up by the offsets the corrector publishes and the board
        never receives (a 5° plane read as 35°)."""
        state = (self._gain_from, self._gain_to, self._gain_t0, float(self.cfg["max_offset_deg"]))
        if state == self._arming_sent and (state == ARMING_ALL
                                           or now - self._arming_sent_t < self.cfg["arming_every_s"]):
            return []
        self._arming_sent, self._arming_sent_t = state, now
        return [(bus.BRIDGE_ARMING, dict(t=now, **self._arming()))]

    def commands(self) -> dict:
        """Run-time commands (robovie/@cmd/usb-bridge/<name>): handler(request dict) -> reply dict."""
        return {"arm": lambda _req: self.arm(), "disarm": lambda _req: self.disarm()}

    def shadow_status(self, now: float | None = None) -> dict:
        g = self.gain(now)
        return {"offsets_mode": self.mode(now), "armed": self.armed, "gain": round(g, 3),
                "max_offset_deg": float(self.cfg["max_offset_deg"]),
                "writes_zero": g == 0.0}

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
            raise bus.Dropped("unknown_joint", f"offsets for unknown joint(s) {unknown[:3]}")
        self._submit(offsets, now)
        self.last_offsets_t, self.last_offsets_deg = msg["t"], dict(offsets)
        self._decay_from = self._decay_start = self._held_t = None
        self.counters["offsets_accepted"] += 1
        return True

    # -- the stage protocol (robovie.stages.pipeline) ------------------------------------
    def on(self, key: str, msg: dict, now: float) -> list:
        if key == bus.OFFSETS and not self.on_offsets(msg, now) and self.core.link.connected:
            raise bus.Dropped("stale_offsets", f"offsets computed {now - msg['t']:.3f} s before now")
        return []

    def tick(self, now: float) -> list:
        msg = self.cycle()
        outs = self.arming_outputs(self.clock())
        if msg is not None:
            outs.append((bus.IMU_RAW, msg))
        return outs

    def state(self):
        if self.connected:
            return ("running", "")
        return ("disconnected", f"{self.last_error}; retrying every {self.cfg['reconnect_interval_s']} s")

    def _watchdog(self, now: float) -> None:
        """No fresh offsets for offset_timeout_s: ramp what is on the robot to zero."""
        if self.last_offsets_t is None or not self.last_offsets_deg:
            return
        if now - self.last_offsets_t <= self.cfg["offset_timeout_s"]:
            self._held_t = now
            return
        if self._decay_start is None:
            self._decay_from, self._decay_start = dict(self.last_offsets_deg), now
            self.counters["watchdog_ramps"] += 1
            self.watchdog = {"offsets_t": self.last_offsets_t, "held_t": self._held_t, "start_t": now,
                             "ramping_t": None, "zero_t": None}
        k = max(0.0, 1.0 - (now - self._decay_start) / self.cfg["offset_ramp_s"])
        self._submit({n: v * k for n, v in self._decay_from.items()}, now)
        if k == 0.0:
            self.last_offsets_deg = {}
            self.watchdog["zero_t"] = now
        else:
            self.watchdog["ramping_t"] = now

    # -- one cycle ------------------------------------------------------------------------
    def cycle(self) -> dict | None:
        """One USB cycle; the robovie/imu/raw message to publish, or None."""
        if self.core.link.connected:
            now = self.clock()
            self._ramp_step(now)
            self._watchdog(now)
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
                **self.shadow_status(),
                "core": dict(self.core.counters), "link": dict(self.core.link.counters),
                "clamped_by_joint": dict(w.clamped_counts),
                "watchdog": None if self.watchdog is None else dict(self.watchdog),
                "reconnect_attempts": [dict(a) for a in self.core.attempts],
                "offsets_age_s": None if age is None or not math.isfinite(age) else round(age, 4)}
