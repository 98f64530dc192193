"""``robovie sim-run``: the in-process closed loop as one command (issue 18).

The simulated board (physics: MuJoCo, or the kinematic body) and the services' four stages
(bridge → fusion → slope → corrector) on their effective configs, in the one stage event
loop on a simulated clock, as fast as the machine allows: what ``robovie up`` runs, without
the processes. It is :func:`robovie.physics.lockstep.run_lockstep`, the function the slope
benchmark (bench/slopes/run.py) and the tests call. Prints one summary (one JSON line with
``--json``): fell, fall_cause, progress_m, sim_s, wall_s, rt_factor, the torso's
mean/max pitch and roll while walking, and ``robot``: which robot it was (``--robot``:
its kind, seed and every randomised value, so a dataset says which robot made it).
"""
from __future__ import annotations

import argparse
import json
import math
import sys

SCENARIOS = ("incline_uphill", "incline_downhill", "incline_sideways", "hand_tilt", "flat_then_incline", "flat")


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--sim", choices=("physics", "kinematic"), default="physics",
                   help="the body: physics (MuJoCo) or kinematic (feet on the plane: no fall, no progress)")
    p.add_argument("--scenario", choices=SCENARIOS, default="flat", help="the ground (default flat)")
    p.add_argument("--slope", type=float, default=None, metavar="DEG",
                   help="the scenario's slope in degrees (default: the scenario's own; inclines 0)")
    p.add_argument("--seed", type=int, default=0, help="IMU noise and the physics robot's spread (default 0)")
    p.add_argument("--robot", choices=("nominal", "spread", "randomised"), default=None,
                   help="which robot the seed is (physics): nominal (the thesis' robot), spread (issue 8's small "
                        "spread) or randomised (issue 19: robovie/physics/randomisation.toml, with a jittered bus "
                        "hop); default config/sim.toml's (spread)")
    p.add_argument("--corrections", choices=("on", "off"), default="on", help="the corrector (default on)")
    p.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="walking time after the stand and blend of config/sim.toml (default 10 s)")
    p.add_argument("--hold", type=float, default=None, metavar="S",
                   help="physics: the experimenter's hand behind the placed robot until board time S, then let go "
                        "(a backstop: it never stands the robot up); default config/sim.toml's hold_s")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SERVICE:section.key=value",
                   help="change a stage's config key, e.g. corrector:gains.c_walking=0.02 (repeatable)")
    p.add_argument("--tuned", default=None, metavar="FILE",
                   help="apply a `robovie tune` result (its values, before any --set)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    return p


def _fmt(x, unit="", nd=2):
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}{unit}"


def run(args) -> int:
    from robovie.config import ConfigError
    from robovie.physics.lockstep import run_lockstep
    from robovie.sim.factory import sim_config
    from robovie.stages.config import PIPELINE, pipeline_configs

    if not (args.duration > 0 and math.isfinite(args.duration)):
        print(f"robovie sim-run: --duration must be > 0 s, not {args.duration}", file=sys.stderr)
        return 2
    overrides = list(args.overrides)
    if args.tuned:
        from robovie.tune import load_result
        try:
            overrides = load_result(args.tuned)["overrides"] + overrides
        except (ConfigError, OSError) as e:
            print(f"robovie sim-run: --tuned {args.tuned}: {e}", file=sys.stderr)
            return 2
    try:
        pipeline_configs(overrides, services=PIPELINE)      # a typo is refused before any work
    except ConfigError as e:
        print(f"robovie sim-run: --set: {e}", file=sys.stderr)
        return 2
    sim_overrides = [] if args.hold is None else [f"sim.hold_s={args.hold}"]
    try:
        sim_config(sim_overrides)                       # config/sim.toml's own check of hold_s
    except ConfigError as e:
        print(f"robovie sim-run: --hold: {e}", file=sys.stderr)
        return 2
    s = run_lockstep(args.scenario, args.seed, slope_deg=args.slope, corrections=args.corrections == "on",
                     duration_s=args.duration, overrides=overrides, body=args.sim, robot=args.robot,
                     sim_overrides=sim_overrides)
    d = s.sim_run_summary()
    if args.json:
        print(json.dumps(d, allow_nan=False, default=str) if _finite(d) else json.dumps(_nan_to_none(d)))
        return 0
    print(f"{args.sim} {args.scenario} slope={_fmt(args.slope, '°', 1)} seed={args.seed} "
          f"corrections={args.corrections}: " + (d["fall_cause"] + f" at walk t={d['fall_t_s']:.2f} s"
                                                 if d["fell"] else "did not fall")
          + f"; progress {_fmt(d['progress_m'], ' m')}; torso pitch mean {_fmt(d['torso_pitch_mean_deg'], '°')}"
          f" max {_fmt(d['torso_pitch_max_deg'], '°')}, roll mean {_fmt(d['torso_roll_mean_deg'], '°')}"
          f" max {_fmt(d['torso_roll_max_deg'], '°')}; {d['sim_s']:.1f} s simulated in {d['wall_s']:.2f} s"
          f" ({d['rt_factor']:.1f}× real time; {d['build_s']:.2f} s of it the start, the loop"
          f" {d['loop_rt_factor']:.1f}×); robot {_robot_line(d['robot'])}")
    return 0


def _robot_line(r: dict) -> str:
    """The robot in a few words (the JSON has every drawn value)."""
    parts = [r.get("robot", "?")] + ([f"seed {r['seed']}"] if r.get("seed") is not None else [])
    if "ground_friction" in r:
        parts.append(f"μ {r['ground_friction']:.2f}")
    if "total_mass_kg" in r:
        parts.append(f"{r['total_mass_kg'] * 1e3:.0f} g")
    if "bus_jitter_mean_s" in r:
        parts.append(f"bus jitter mean {r['bus_jitter_mean_s'] * 1e3:.2f} ms")
    return ", ".join(parts)


def _finite(d) -> bool:
    return all(not (isinstance(v, float) and not math.isfinite(v)) for v in d.values())


def _nan_to_none(d: dict) -> dict:
    """JSON has no NaN: a value not measured (no walking tick, no slope estimate) is null."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}
