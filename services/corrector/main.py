"""corrector: joint offsets that keep the torso upright, standing and walking (SPEC §6, §7).

Publishes robovie/offsets at the motor rate (robovie.stages.corrector.CorrectorStage).
Safety: offsets clamped to the joint limits and a per-tick rate; stale or not-ready inputs
ramp them to zero; a fall stops them and is published on robovie/events/corrector.
Commands under robovie/@cmd/corrector/: on, off, set (run-time gains within validated bounds).
"""
from robovie.bus.service import Service, exit_now
from robovie.stages.config import service_defaults, validator
from robovie.stages.corrector import CorrectorStage


def main(argv=None) -> int:
    svc = Service("corrector", service_defaults("corrector"), __doc__, validator("corrector"))
    return svc.serve(CorrectorStage(svc.configure(argv)))


if __name__ == "__main__":
    exit_now(main())
