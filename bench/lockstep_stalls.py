"""The physics lockstep (in process, simulated clock) with the stages' processes paused as a
loaded machine pauses them (:class:`robovie.stages.pipeline.StallPlan`): deterministic, so a
fix can be judged per seed without the live pipeline's load noise.

For each seed and each case (which stage, pause, period): the run with the shipped configs
and, ``--compare-off``, the same run with the stall fixes that are config keys switched off
(fusion ``bias.max_integration_dt_s = 0``, ``bias.walking_hold_gap_s = 0``, corrector
``stage.rate_gap_s = 0``; the corrector core's elapsed-time rate limit has no key). One JSON
line per run.

    PYTHONPATH=src .venv/bin/python bench/lockstep_stalls.py --seeds 0,1,2,3 --compare-off \
        [--walk-s 20] [--scenario flat]

Results: bench/results/live_stalls.md.
"""
from __future__ import annotations

import argparse
import json

OFF = ("fusion:bias.max_integration_dt_s=0.0", "fusion:bias.walking_hold_gap_s=0.0", "corrector:stage.rate_gap_s=0.0")
CASES = (("none", 0.0, 0.0), ("usb-bridge", 0.012, 0.05), ("usb-bridge", 0.06, 0.5), ("usb-bridge", 0.09, 0.5), ("usb-bridge", 0.13, 1.0),
         ("all", 0.13, 1.0), ("fusion", 0.3, 1.5), ("corrector", 0.2, 1.0))


def main(argv=None) -> int:
    from robovie.physics.lockstep import run_lockstep
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--walk-s", type=float, default=20.0)
    ap.add_argument("--scenario", default="flat")
    ap.add_argument("--compare-off", action="store_true", help="also run with the stall fixes' keys off")
    a = ap.parse_args(argv)
    for seed in [int(x) for x in a.seeds.split(",")]:
        for stage, pause, every in CASES:
            for ov in ((), OFF) if a.compare_off and stage != "none" else ((),):
                stalls = None if stage == "none" else dict(stages=() if stage == "all" else (stage,),
                                                           pause_s=pause, every_s=every, seed=seed)
                s = run_lockstep(a.scenario, seed, duration_s=a.walk_s, stalls=stalls, overrides=ov)
                print(json.dumps(dict(seed=seed, stage=stage, pause_ms=round(pause * 1000), every_s=every,
                                      fixes=not ov, fell=s.fell,
                                      fall_t_s=None if s.fall_t_s is None else round(s.fall_t_s, 2),
                                      cause=s.fall_cause(), roll_max_deg=round(s.torso_roll_max_deg, 1),
                                      max_offset_deg=round(s.max_offset_deg, 2))), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
