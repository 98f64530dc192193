"""fusion: raw VS-IX001 counts → torso orientation (SPEC §4, §5, §8.2).

Subscribes robovie/imu/raw (and robovie/vgyro), publishes robovie/orient for every
sample. The algorithm is robovie.fusion.FusionCore; this file only wires it to the bus.
"""
from robovie import bus
from robovie.stages.fusion import FusionStage
from robovie.bus.service import Service, exit_now
from robovie.stages.common import stage_defaults


def main(argv=None) -> int:
    svc = Service("fusion", stage_defaults("fusion"), __doc__)
    cfg = svc.configure(argv)
    stage = FusionStage(cfg)
    pub = svc.publisher(bus.ORIENT)

    def on_raw(msg, meta):
        out = stage.on_raw(msg)
        if out is None:
            svc.count_drop(bus.IMU_RAW, "rejected_by_filter")
        else:
            pub.put(out)

    svc.subscribe(bus.IMU_RAW, on_raw)
    if cfg["fusion"]["use_vgyro"]:
        svc.subscribe(bus.VGYRO, lambda msg, meta: stage.on_vgyro(msg, meta.recv_time))
    svc.status_extra = stage.status
    return svc.run()


if __name__ == "__main__":
    exit_now(main())
