"""usb-bridge: the Robovie-X over USB (SPEC §2) ⇄ the bus.

Reads the IMU and the status variable at bridge.rate_hz and publishes robovie/imu/raw;
writes robovie/offsets between reads (half-duplex). Unplugged: publishes nothing, says so
in its status, retries every second. On exit every offset goes back to zero
(robovie.stages.bridge.BridgeStage).
"""
from robovie.bus.service import Service, exit_now
from robovie.stages.bridge import BridgeStage
from robovie.stages.config import service_defaults, validator


def main(argv=None) -> int:
    svc = Service("usb-bridge", service_defaults("usb-bridge"), __doc__, validator("usb-bridge"))
    return svc.serve(BridgeStage(svc.configure(argv)))


if __name__ == "__main__":
    exit_now(main())
