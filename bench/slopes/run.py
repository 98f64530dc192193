"""Slope benchmark (issue 8): the thesis' three walking tests (§8.6) in the physics.

For each scenario family (incline uphill / downhill / sideways, plane tilted by hand
during the walk, flat ground onto an incline) and each mode (corrections off, on, and
optionally "oracle" = corrections fed the true orientation and slope, a diagnosis of
estimation vs control limits), the largest slope passed by every seed and by at least
half of them, found by bisection over 0.5° levels (monotone success assumed; every level
evaluated is kept and plotted), and by 75 % of them (issue 19).  Success = no fall and
>= min_progress_m in duration_s.

    .venv/bin/python bench/slopes/run.py [--modes off,on] [--families ...] [--seeds tuning]
        [--robot randomised] [--slopes 0,6] [--out bench/results/slopes]
        [--config bench/slopes/config.toml] [--set corrector:gains.c_walking=0.02 ...]

``--seeds``: a named set of robovie/tune/defaults.toml ``[seeds]`` (``tuning`` = 0-15, the seeds a tuner may
look at; ``validation`` = 100-115, which tuning never touches), or a list (``0,1,2``,
``100-103``, ``tuning,7``). ``--robot``: which robot a seed is (nominal | spread |
randomised, :mod:`robovie.physics.randomisation`; default config.toml's). ``--slopes``: a
fixed grid of slopes instead of the bisection (a smoke run, a curve); a threshold is then the
largest grid slope at and below which every evaluated slope reached the share.

Each run is :func:`robovie.physics.lockstep.run_lockstep`: the services' stages with their
shipped configs in the one event loop (what ``robovie up --sim physics`` runs, without the
processes), the board's stand and blend from ``config/sim.toml``, the bus hop from
``config/pipeline.toml``. ``--set SERVICE:section.key=value`` (repeatable, the services'
names) runs the sweep with that key changed, checked against the shipped keys; the report
lists the overrides it ran with.

Writes <out>.md, <out>.json, <out>.png.  Runs on ``workers`` processes (both cores).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
import tomllib
from collections import defaultdict
from multiprocessing import Pool
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
FAMILIES = ("incline_uphill", "incline_downhill", "incline_sideways", "hand_tilt", "flat_then_incline")
MODES = {"off": (False, ()), "on": (True, ()), "oracle": (True, ("slope", "orientation"))}
THESIS_KEY = {"incline_uphill": "incline", "incline_downhill": "incline", "incline_sideways": "incline",
              "hand_tilt": "hand_tilt", "flat_then_incline": "flat_then_incline"}


def check_overrides(overrides: list[str]) -> list[str]:
    """``--set SERVICE:section.key=value`` texts, checked against the services' shipped
    keys by the one config loader (an unknown service or key raises
    ``robovie.config.ConfigError``: nothing runs on a typo)."""
    from robovie.stages.config import pipeline_configs
    pipeline_configs(overrides)
    return list(overrides)


from robovie.tune import parse_seeds, seed_sets  # noqa: E402  the seed sets robovie tune shares (issue 19)


SHARES = (("half", 0.5), ("q75", 0.75), ("all", 1.0))      # the table's columns: half, 75 %, every seed


def _job(args):
    family, mode, slope, seed, run_cfg, overrides = args
    from robovie.physics.lockstep import run_lockstep
    corr, oracle = MODES[mode]
    t0 = time.perf_counter()
    s = run_lockstep("flat" if slope == 0 else family, seed, slope_deg=None if slope == 0 else slope,
                     corrections=corr, oracle=oracle, duration_s=run_cfg["duration_s"], overrides=overrides,
                     robot=run_cfg["robot"],
                     sim_overrides=[f"sim.hold_s={run_cfg['hold_s']}"] if run_cfg.get("hold_s") is not None else [])
    d = s.as_dict()
    d.pop("extra")
    d.update({k: v for k, v in s.extra.items() if k != "trace"})
    d.update(family=family, mode=mode, slope_deg=slope, success=s.success(run_cfg["min_progress_m"]),
             wall_s=time.perf_counter() - t0)
    return d


KEPT_BEGIN, KEPT_END = "<!-- kept by bench/slopes/run.py: begin -->", "<!-- kept by bench/slopes/run.py: end -->"


def kept_head(md: Path) -> list[str]:
    """The hand-written block of an earlier ``<out>.md`` between KEPT_BEGIN and KEPT_END (the
    targets table of bench/results/slopes.md and what it says about them), markers included,
    so a re-run regenerates the measured table below it without losing it; [] if there is none."""
    try:
        text = md.read_text()
    except OSError:
        return []
    a, b = text.find(KEPT_BEGIN), text.find(KEPT_END)
    if a < 0 or b < a:
        return []
    return text[a:b + len(KEPT_END)].split("\n") + [""]


class Search:
    """Bisection over integer levels for the 'half', then the '75 %', then the 'all'
    threshold; with ``grid`` (levels), those levels only."""

    def __init__(self, family, mode, max_level, grid=None):
        self.family, self.mode, self.max_level = family, mode, max_level
        self.grid = None if grid is None else sorted(set(grid) | {0})
        self.rate: dict[int, float] = {}
        self.done = {name: None for name, _ in SHARES}
        self.finished = {name: False for name, _ in SHARES}

    def _next(self, need):
        if 0 not in self.rate:
            return 0, None                         # flat ground first (shared by all families)
        if self.grid is not None:
            todo = [k for k in self.grid if k not in self.rate]
            if todo:
                return todo[0], None
            passed = None
            for k in self.grid:                   # the largest level with every level up to it passed
                if self.rate[k] < need - 1e-9:
                    break
                passed = k
            return None, passed
        ok = [k for k, r in self.rate.items() if r >= need - 1e-9]
        lo = max(ok) if ok else None
        if lo is None:
            return None, None                      # not even flat ground: threshold none
        bad = [k for k, r in self.rate.items() if r < need - 1e-9 and k > lo]
        hi = min(bad) if bad else None
        if hi is None:
            if lo >= self.max_level:
                return None, lo
            return min(self.max_level, max(2 * lo, 4)), None
        if hi - lo <= 1:
            return None, lo
        return (lo + hi) // 2, None

    def propose(self):
        for target, need in SHARES:
            if self.finished[target]:
                continue
            level, result = self._next(need)
            if level is None:
                self.finished[target] = True
                self.done[target] = result
                continue
            return level
        return None


def fmt(x, step):
    return "—" if x is None else f"{x * step:.1f}°"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(HERE / "config.toml"))
    ap.add_argument("--modes", default="off,on")
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--seeds", default=None,
                    help="tuning (0-15) | validation (100-115) | a list 0,1,2 | a range 100-103 (default config's)")
    ap.add_argument("--robot", choices=("nominal", "spread", "randomised"), default=None,
                    help="which robot a seed is (default config's: randomised)")
    ap.add_argument("--slopes", default=None, metavar="DEG,DEG",
                    help="evaluate these slopes (multiples of step_deg) instead of bisecting: a smoke run, a curve")
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="walk time per run (default config's)")
    ap.add_argument("--hold", type=float, default=None, metavar="S",
                    help="the experimenter's hand behind the placed robot until S (default config/sim.toml's hold_s)")
    ap.add_argument("--out", default=str(REPO / "bench/results/slopes"))
    ap.add_argument("--max-deg", type=float, default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="SERVICE:section.key=value",
                    help="change a service's config for this sweep, e.g. corrector:gains.c_walking=0.02")
    ap.add_argument("--tuned", default=None, metavar="FILE",
                    help="a `robovie tune` result: its values, before any --set (the table names the file)")
    args = ap.parse_args(argv)
    from robovie.config import ConfigError
    if args.tuned:
        from robovie.tune import load_result
        try:
            args.overrides = load_result(args.tuned)["overrides"] + list(args.overrides)
        except (ConfigError, OSError) as e:
            ap.error(f"--tuned {args.tuned}: {e}")
    try:
        overrides = check_overrides(args.overrides)
    except ConfigError as e:
        ap.error(f"--set: {e}")
    cfg = tomllib.loads(Path(args.config).read_text())
    run_cfg = dict(cfg["run"])
    if args.robot:
        run_cfg["robot"] = args.robot
    if args.duration is not None:
        if not args.duration > 0:
            ap.error("--duration must be > 0")
        run_cfg["duration_s"] = float(args.duration)
    if args.hold is not None:
        from robovie.sim.factory import sim_config
        try:
            sim_config([f"sim.hold_s={args.hold}"])        # config/sim.toml's own check of hold_s
        except ConfigError as e:
            ap.error(f"--hold: {e}")
        run_cfg["hold_s"] = float(args.hold)
    try:
        seeds = parse_seeds(args.seeds if args.seeds is not None else run_cfg["seeds"], seed_sets())
    except ValueError as e:
        ap.error(f"--seeds: {e}")
    step = float(run_cfg["step_deg"])
    max_level = int(round((args.max_deg or run_cfg["max_deg"]) / step))
    grid = None
    if args.slopes:
        try:
            vals = [float(x) for x in args.slopes.split(",") if x.strip()]
        except ValueError:
            ap.error(f"--slopes: {args.slopes!r} is not a list of degrees")
        grid = [int(round(v / step)) for v in vals]
        if any(abs(g * step - v) > 1e-9 or g < 0 for g, v in zip(grid, vals)):
            ap.error(f"--slopes: each slope must be a multiple of {step}° and >= 0")
    modes = [m for m in args.modes.split(",") if m]
    families = [f for f in args.families.split(",") if f]
    for m in modes:
        if m not in MODES:
            ap.error(f"unknown mode {m!r}")
    searches = [Search(f, m, max_level, grid) for m in modes for f in families]
    runs: list[dict] = []
    cache: dict[tuple, list] = {}                   # (family or 'flat', mode, level) -> results
    t_start = time.perf_counter()
    done_jobs = 0
    with Pool(int(run_cfg["workers"])) as pool:
        rnd = 0
        while True:
            want = {}
            for s in searches:
                level = s.propose()
                if level is None:
                    continue
                key = ("flat" if level == 0 else s.family, s.mode, level)
                want.setdefault(key, []).append(s)
            pending = {k: v for k, v in want.items() if k not in cache}
            if not want:
                break
            rnd += 1
            jobs = [(k[0] if k[0] != "flat" else "incline_uphill", k[1], k[2] * step, seed, run_cfg, overrides)
                    for k in pending for seed in seeds]
            print(f"round {rnd}: {len(pending)} levels, {len(jobs)} runs", file=sys.stderr, flush=True)
            results = defaultdict(list)
            for d in pool.imap_unordered(_job, jobs):
                done_jobs += 1
                lvl = int(round(d["slope_deg"] / step))
                key = ("flat" if lvl == 0 else d["family"], d["mode"], lvl)
                results[key].append(d)
                runs.append(d)
                el = time.perf_counter() - t_start
                print(f"  [{done_jobs:4d} runs, {el:6.0f} s] {key[0]:>18} {d['mode']:>6} {d['slope_deg']:5.1f}° "
                      f"seed {d['seed']}: {'ok  ' if d['success'] else 'FAIL'} fell={d['fall_t_s'] is not None} "
                      f"progress={d['progress_m']:.2f} m ({d['wall_s']:.1f} s)", file=sys.stderr, flush=True)
            cache.update(results)
            for key, ss in want.items():
                rate = sum(r["success"] for r in cache[key]) / len(cache[key])
                for s in ss:
                    s.rate[key[2]] = rate
    wall = time.perf_counter() - t_start
    write_outputs(args, cfg, run_cfg, searches, runs, cache, step, seeds, wall)
    return 0


def _limits(family, mode, runs, level_half, step, grid=None):
    """What failed just above the threshold (the next 2° of levels, or on a grid the next
    grid slope): fall direction, spin, slow progress."""
    if level_half is None:
        above = [r for r in runs if r["family"] == family and r["mode"] == mode]
    else:
        nxt = [g for g in (grid or ()) if g > level_half]
        top = min(nxt) if nxt else level_half + 4
        above = [r for r in runs if r["family"] == family and r["mode"] == mode
                 and level_half * step < r["slope_deg"] <= top * step + 1e-9]
    fails = [r for r in above if not r["success"]]
    if not fails:
        return ""
    c = defaultdict(int)
    for r in fails:
        if r["fall_t_s"] is None:
            c["no fall, too slow"] += 1
            continue
        p, rl = r.get("fall_pitch_deg", 0.0), r.get("fall_roll_deg", 0.0)
        if abs(p) >= abs(rl):
            c["fell forward" if p > 0 else "fell backward"] += 1
        else:
            # roll + = left side up (robovie.frames): the torso's top goes to the right
            c["fell to the right" if rl > 0 else "fell to the left"] += 1
        if r["fall_t_s"] < 0.0:    # walk time < 0: standing erect on the plane, before the walk
            c["before the walk, standing erect"] += 1
        elif r["fall_t_s"] < 3.0:
            c["at the walk start (0-3 s)"] += 1
    spin = sum(1 for r in fails if r["heading_max_deg"] > 30.0)
    if spin:
        c["yaw spin > 30°"] = spin
    est = [r["slope_err_pitch_deg"] for r in fails if r["slope_err_pitch_deg"] == r["slope_err_pitch_deg"]]
    est_r = [r["slope_err_roll_deg"] for r in fails if r["slope_err_roll_deg"] == r["slope_err_roll_deg"]]
    parts = [f"{k} {v}/{len(fails)}" for k, v in sorted(c.items(), key=lambda kv: -kv[1])]
    if est and mode != "off":
        parts.append(f"mean |slope error| pitch {sum(est) / len(est):.1f}°, roll {sum(est_r) / len(est_r):.1f}°")
    prog = [r["progress_m"] for r in fails]
    parts.append(f"progress {min(prog):.2f}..{max(prog):.2f} m")
    return "; ".join(parts)


ROBOT_TEXT = {"nominal": "the nominal robot for every seed (IMU noise/quirks per seed)",
              "spread": "issue 8's spread: servo offsets σ 0.5°, servo strength ±5 %, friction ±5 %, IMU noise/quirks",
              "randomised": None}     # from robovie/physics/randomisation.toml, below


def robot_text(kind: str) -> str:
    if ROBOT_TEXT.get(kind):
        return ROBOT_TEXT[kind]
    from robovie.physics.randomisation import load_randomisation_config
    r = load_randomisation_config()
    g, m, sv, b = r["ground"], r["mass"], r["servo"], r["bus"]
    return (f"domain-randomised (robovie/physics/randomisation.toml): ground friction {g['friction'][0]}–"
            f"{g['friction'][1]}, link masses {m['link_rel'][0] * 100:+.0f}…{m['link_rel'][1] * 100:+.0f} %, torso "
            f"{m['torso_kg'][0] * 1e3:+.0f}…{m['torso_kg'][1] * 1e3:+.0f} g, servo gain and damping "
            f"{sv['kp_rel'][0] * 100:+.0f}…{sv['kp_rel'][1] * 100:+.0f} % / {sv['damping_rel'][0] * 100:+.0f}…"
            f"{sv['damping_rel'][1] * 100:+.0f} %, servo offsets σ {sv['offset_sigma_deg']}°, bus hop jitter "
            f"exponential of mean {b['jitter_mean_s'][0] * 1e3:g}–{b['jitter_mean_s'][1] * 1e3:g} ms per seed, "
            f"IMU noise/quirks")


def _deg(level, step):
    return None if level is None else level * step


def write_outputs(args, cfg, run_cfg, searches, runs, cache, step, seeds, wall):
    from robovie.sim.factory import sim_config
    from robovie.stages.pipeline import pipeline_defaults
    sim, pipe = sim_config()["sim"], pipeline_defaults()
    hold = min(run_cfg.get("hold_s", sim["hold_s"]), sim["stand_s"])
    stages = ("shipped defaults" if not args.overrides
              else f"the tune result `{args.tuned}`: " + ", ".join(f"`{o}`" for o in args.overrides) if args.tuned
              else "shipped defaults except " + ", ".join(f"`{o}`" for o in args.overrides))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    thesis = cfg["thesis"]
    table = {}
    for s in searches:
        curve = {}
        for (fam, mode, lvl), rs in cache.items():
            if mode == s.mode and (fam == s.family or fam == "flat"):
                curve[lvl * step] = sum(r["success"] for r in rs) / len(rs)
        table.setdefault(s.family, {})[s.mode] = {
            "all_deg": _deg(s.done["all"], step), "q75_deg": _deg(s.done["q75"], step),
            "half_deg": _deg(s.done["half"], step),
            "ceiling": s.done["half"] is not None and s.done["half"] >= (max(s.grid) if s.grid else s.max_level),
            "curve": dict(sorted(curve.items())),
            "limits": _limits(s.family, s.mode, runs, s.done["half"], step, s.grid)}
    data = {"config": cfg, "run": run_cfg, "overrides": list(args.overrides), "tuned": args.tuned, "seeds": seeds,
            "wall_s": wall,
            "command": " ".join(sys.argv), "table": table, "runs": runs}
    Path(f"{out}.json").write_text(json.dumps(data, indent=1, default=float))

    modes = [m for m in ("off", "on", "oracle") if any(m in v for v in table.values())]
    lines = ["# Slope benchmark (physics)", "", *kept_head(Path(f"{out}.md")),
             f"Command: `{' '.join(['.venv/bin/python', 'bench/slopes/run.py'] + (sys.argv[1:]))}` "
             f"— {len(runs)} runs, {wall / 60:.1f} min on {cfg['run']['workers']} processes.", "",
             f"MuJoCo model `robovie.physics` (defaults.toml), the services' stages in the one event loop "
             f"(`robovie.physics.lockstep`: usb-bridge → fusion → slope-estimator → corrector, {stages}), seeds "
             f"{seeds} ({robot_text(run_cfg['robot'])}). Success: no fall and ≥ {run_cfg['min_progress_m']} m in "
             f"{run_cfg['duration_s']:.0f} s of walking (after {sim['stand_s']} s erect, "
             + (f"the hand behind it for the first {hold:g} s, " if hold > 0 else "placed with no hand, ")
             + f"{sim['blend_s']} s blend: config/sim.toml; bus hop {pipe['bus_delay_s'] * 1e3:g} ms: config/pipeline.toml). Largest slope "
             f"passed by **every** seed / **75 %** / **half** of them, "
             + (f"on the grid {', '.join(f'{g * step:g}°' for g in sorted(set(searches[0].grid) | {0}))}"
                if searches and searches[0].grid else f"bisection at {step}° (monotone success assumed)") + ".",
             "", "| scenario | " + " | ".join(f"{m} every | {m} 75 % | {m} half" for m in modes)
             + " | thesis predefined | thesis corrected | on/off (half) |",
             "|---|" + "---|---|---|" * len(modes) + "---|---|---|"]
    for fam in table:
        row = [fam]
        for m in modes:
            e = table[fam].get(m)
            if e is None:
                row += ["", "", ""]
                continue
            half = "—" if e["half_deg"] is None else f"{e['half_deg']:.1f}°" + ("+" if e["ceiling"] else "")
            row += ["—" if e[k] is None else f"{e[k]:.1f}°" for k in ("all_deg", "q75_deg")] + [half]
        th = thesis[THESIS_KEY[fam]]
        row += ["—" if th[0] < 0 else f"{th[0]}°", "—" if th[1] < 0 else f"{th[1]}°"]
        on, off = table[fam].get("on", {}).get("half_deg"), table[fam].get("off", {}).get("half_deg")
        row.append("—" if not on or not off else f"{on / off:.2f}×")
        lines.append("| " + " | ".join(row) + " |")
    tg = cfg.get("targets", {})
    target = (f"Targets (issue 19, validation seeds, corrected): half of the seeds ≥ {tg['half_deg']:g}° "
              f"(flat → incline ≥ {tg['half_flat_then_incline_deg']:g}°), every seed ≥ {tg['every_deg']:g}°, "
              f"≥ {tg['ratio_to_uncorrected']:g} × uncorrected" if tg else
              "Targets: corrected (half) ≥ 2.5 × uncorrected")
    lines += ["", target + f"; the thesis' corrected figures (§8.6): {thesis['incline'][1]:g}° incline, "
              f"{thesis['hand_tilt'][1]:g}° plane tilted by hand.", "",
              "## What fails just above the thresholds (measured on the failing runs)", ""]
    flat_done = set()
    for fam in table:
        for m in modes:
            e = table[fam].get(m)
            if e and e["limits"]:
                if e["half_deg"] is None:          # flat ground already fails: shared by every family
                    if m not in flat_done:
                        flat_done.add(m)
                        lines.append(f"- **flat ground (0°), {m}** (every family stops here): {e['limits']}")
                    continue
                lines.append(f"- **{fam}, {m}**: {e['limits']}")
    lines += ["", "## Success rate per slope evaluated", "",
              "| scenario | mode | " + " ".join("") + "slope: rate |", "|---|---|---|"]
    for fam in table:
        for m in modes:
            e = table[fam].get(m)
            if e:
                lines.append(f"| {fam} | {m} | " + ", ".join(f"{k:.1f}°: {v:.2f}" for k, v in e["curve"].items()) + " |")
    lines += ["", f"Plot: `{out.name}.png`. Raw runs: `{out.name}.json`."]
    diagnosis = out.parent / f"{out.name}_diagnosis.md"   # hand-written, kept across re-runs
    if diagnosis.exists():
        lines.append(f"What limits each scenario, from separate measured runs: `{diagnosis.name}`.")
    Path(f"{out}.md").write_text("\n".join(lines) + "\n")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fams = list(table)
    fig, axes = plt.subplots(1, len(fams), figsize=(3.3 * len(fams), 3.2), sharey=True, squeeze=False)
    style = {"off": ("tab:red", "o"), "on": ("tab:blue", "s"), "oracle": ("tab:green", "^")}
    for ax, fam in zip(axes[0], fams):
        for m in modes:
            e = table[fam].get(m)
            if not e:
                continue
            xs, ys = list(e["curve"]), list(e["curve"].values())
            ax.plot(xs, ys, marker=style[m][1], color=style[m][0], label=m, lw=1)
        thesis_panel(ax, fam, thesis)
    axes[0][0].set_ylabel("success rate")
    axes[0][0].legend(fontsize=8)
    fig.suptitle("success vs slope (grey: thesis predefined ':' / corrected '--')", fontsize=9)
    fig.tight_layout()
    fig.savefig(f"{out}.png", dpi=110)
    print(f"wrote {out}.md, {out}.json, {out}.png ({wall / 60:.1f} min)", file=sys.stderr)


def thesis_panel(ax, fam: str, thesis: dict) -> None:
    """One scenario's panel of a success-vs-slope plot: the thesis' predefined (':') and
    corrected ('--') figures marked, its title, axis label and grid (also plot_compare.py)."""
    pre, corr = thesis[THESIS_KEY[fam]]
    for v, ls in ((pre, ":"), (corr, "--")):
        if v > 0:
            ax.axvline(v, color="grey", ls=ls, lw=0.8)
    ax.set_title(fam, fontsize=9)
    ax.set_xlabel("slope (deg)")
    ax.grid(alpha=0.3)


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    raise SystemExit(main())
