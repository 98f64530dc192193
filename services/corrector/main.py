"""corrector: joint offsets that keep the torso upright, standing and walking (SPEC §6, §7).

Publishes robovie/offsets at the motor rate. Safety: offsets clamped to the joint limits
and a per-tick rate; stale or not-ready inputs ramp them to zero; a fall stops them and is
published on robovie/events/corrector. Commands under robovie/@cmd/corrector/: on, off,
set (run-time gains within validated bounds).
"""
from robovie import bus
from robovie.config import require
from robovie.bus.service import Service, exit_now
from robovie.stages.common import stage_defaults
from robovie.stages.corrector import CorrectorStage


def validate(cfg):
    require(cfg, "stage.rate_hz", 1 <= cfg["stage"]["rate_hz"] <= 200, "must be in [1, 200]")


def main(argv=None) -> int:
    svc = Service("corrector", stage_defaults("corrector"), __doc__, validate)
    cfg = svc.configure(argv)
    stage = CorrectorStage(cfg)
    pub = svc.publisher(bus.OFFSETS)
    events = svc.publisher(bus.event_key("corrector"))

    def tick(now):
        msg, event = stage.tick(now)
        pub.put(msg)
        if event is not None:
            events.put(event)
            svc.log.warning("fall detected: %s", event["detail"])
        svc.set_state("active" if msg["active"] else "inactive", msg["reason"])

    svc.subscribe(bus.ORIENT, lambda msg, meta: stage.on_orient(msg))
    svc.subscribe(bus.SLOPE, lambda msg, meta: stage.on_slope(msg))
    svc.subscribe(bus.IMU_RAW, lambda msg, meta: stage.on_raw(msg))
    svc.command("on", lambda req: stage.set_enabled(True))
    svc.command("off", lambda req: stage.set_enabled(False))
    svc.command("set", stage.set_params)
    svc.every(1.0 / cfg["stage"]["rate_hz"], tick)
    svc.status_extra = stage.status
    return svc.run()


if __name__ == "__main__":
    exit_now(main())
