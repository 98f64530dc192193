"""usb-bridge: the Robovie-X over USB (SPEC §2) ⇄ the bus.

Reads the IMU and the status variable at bridge.rate_hz and publishes robovie/imu/raw;
writes robovie/offsets between reads (half-duplex). Unplugged: publishes nothing, says so
in its status, retries every second. On exit every offset goes back to zero.
"""
from robovie import bus
from robovie.config import ConfigError, require
from robovie.bus.service import Service, exit_now
from robovie.stages.bridge import BridgeStage
from robovie.stages.common import stage_defaults


def validate(cfg):
    b = cfg["bridge"]
    require(cfg, "bridge.rate_hz", 0 < b["rate_hz"] <= 240, "the board answers at most 240 Hz")
    require(cfg, "bridge.offset_rate_hz", 0 < b["offset_rate_hz"] <= b["rate_hz"], "must be in (0, rate_hz]")
    require(cfg, "usb.backend", cfg["usb"]["backend"] in ("libusb", "sim"), "libusb or sim")
    if not b["offset_ramp_s"] > 0:
        raise ConfigError("bridge.offset_ramp_s", "must be > 0")
    BridgeStage.check_config(cfg)


def main(argv=None) -> int:
    svc = Service("usb-bridge", stage_defaults("usb-bridge"), __doc__, validate)
    cfg = svc.configure(argv)
    stage = BridgeStage(cfg)
    pub = svc.publisher(bus.IMU_RAW)

    def read_cycle(now):
        msg = stage.cycle()
        if msg is not None:
            pub.put(msg)
            svc.set_state("running")
        elif not stage.connected:
            svc.set_state("disconnected", f"{stage.last_error}; retrying every {cfg['bridge']['reconnect_interval_s']} s")

    def on_offsets(msg, meta):
        if not stage.connected:
            stage.on_offsets(msg)  # counted, never written later
        elif not stage.on_offsets(msg):
            svc.count_drop(bus.OFFSETS, "stale_offsets", f"offsets computed {meta.recv_time - msg['t']:.3f} s ago")

    svc.subscribe(bus.OFFSETS, on_offsets)
    svc.every(1.0 / cfg["bridge"]["rate_hz"], read_cycle)
    svc.status_extra = stage.status
    for name, handler in stage.commands().items():   # arm / disarm (shadow mode)
        svc.command(name, handler)
    svc.on_stop(lambda: svc.log.info("offsets zeroed on exit: %s", stage.shutdown()))
    return svc.run()


if __name__ == "__main__":
    exit_now(main())
