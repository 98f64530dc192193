"""fusion: raw VS-IX001 counts → torso orientation (SPEC §4, §5, §8.2).

Subscribes robovie/imu/raw (and robovie/vgyro), publishes robovie/orient for every
sample. The algorithm is robovie.fusion.FusionCore behind robovie.stages.fusion.FusionStage;
this file only wires it to the bus.
"""
from robovie.bus.service import Service, exit_now
from robovie.stages.config import service_defaults, validator
from robovie.stages.fusion import FusionStage


def main(argv=None) -> int:
    svc = Service("fusion", service_defaults("fusion"), __doc__, validator("fusion"))
    return svc.serve(FusionStage(svc.configure(argv)))


if __name__ == "__main__":
    exit_now(main())
