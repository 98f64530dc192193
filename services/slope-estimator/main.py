"""slope-estimator: the ground's pitch and roll under the robot (SPEC §6, §7, §8.3).

Plane = torso orientation ⊗ the sole orientation predicted by forward kinematics of the
commanded joints (walk at this instant + offsets in force); a Kalman filter smooths it
(robovie.stages.slope.SlopeStage). Command: robovie slope reset
(robovie/@cmd/slope-estimator/reset) re-runs the rest initialisation.
"""
from robovie.bus.service import Service, exit_now
from robovie.stages.config import service_defaults, validator
from robovie.stages.slope import SlopeStage


def main(argv=None) -> int:
    svc = Service("slope-estimator", service_defaults("slope-estimator"), __doc__, validator("slope-estimator"))
    return svc.serve(SlopeStage(svc.configure(argv)))


if __name__ == "__main__":
    exit_now(main())
