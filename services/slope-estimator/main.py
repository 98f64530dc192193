"""slope-estimator: the ground's pitch and roll under the robot (SPEC §6, §7, §8.3).

Plane = torso orientation ⊗ the sole orientation predicted by forward kinematics of the
commanded joints (walk at this instant + offsets in force); a Kalman filter smooths it.
Command: robovie slope reset (robovie/@cmd/slope-estimator/reset) re-runs the rest
initialisation.
"""
from robovie import bus
from robovie.bus.service import Service, exit_now
from robovie.stages.common import stage_defaults
from robovie.stages.slope import SlopeStage


def main(argv=None) -> int:
    svc = Service("slope-estimator", stage_defaults("slope-estimator"), __doc__)
    cfg = svc.configure(argv)
    stage = SlopeStage(cfg)
    pub = svc.publisher(bus.SLOPE)
    events = svc.publisher(bus.event_key("slope-estimator"))

    def on_orient(msg, meta):
        out = stage.on_orient(msg, meta.recv_time)
        if out is None:
            return
        pub.put(out)
        if stage.ready_changed(out):
            events.put(dict(t=out["t"], kind="ready" if out["ready"] else "not_ready",
                            detail=stage.status()["reason"] or "estimate initialised"))
        # the state's detail without the init count (status has it): one log line per change,
        # not one per sample while the 200 samples are collected
        reason = stage.status()["reason"]
        svc.set_state("running" if out["ready"] else "not_ready",
                      "initialising" if reason.startswith("initialising") else reason)

    svc.subscribe(bus.ORIENT, on_orient)
    svc.subscribe(bus.IMU_RAW, lambda msg, meta: stage.on_raw(msg))
    svc.subscribe(bus.OFFSETS, lambda msg, meta: stage.on_offsets(msg))
    svc.command("reset", lambda req: stage.reset())
    svc.status_extra = stage.status
    return svc.run()


if __name__ == "__main__":
    exit_now(main())
