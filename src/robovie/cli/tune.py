"""``robovie tune``: automatic gain search in the physics simulation (issue 19).

    robovie tune --study runs/tune.journal [--trials 60] [--seeds tuning] [--config FILE]
                 [--families ...] [--slopes 4,6,8] [--duration S] [--workers 2]
                 [--set SERVICE:section.key=value] [--out runs/tune.toml]
                 [--enqueue SERVICE:section.key=value,...]

Searches the keys of the search space (robovie/tune/defaults.toml ``[[param]]``, or
``--config``) with Optuna's TPE: each trial runs the shipped pipeline with the trial's
values in the physics (``robovie sim-run``'s function) on every seed, flat ground first
(hard constraints), then a rising curriculum per scenario. ``--trials`` is the number of
complete trials the study should hold: run again to resume (a trial cut off runs again).
After every trial the best feasible one is written to ``--out`` (default: the study file
with ``.toml``): a TOML of the values with their provenance, which ``robovie sim-run
--tuned`` and ``bench/slopes/run.py --tuned`` apply.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("--study", required=True, metavar="FILE",
                   help="the study's journal file (created, or resumed when it exists)")
    p.add_argument("--trials", type=int, default=60, metavar="N",
                   help="complete trials the study should hold (default 60; a resumed study runs the rest)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="a TOML laid over robovie/tune/defaults.toml (its [[param]] list replaces the space)")
    p.add_argument("--seeds", default=None, help="a seed set (tuning) or a list 0,1,2 / 0-3 (default the config's)")
    p.add_argument("--families", default=None, metavar="A,B", help="the scenarios (default the config's five)")
    p.add_argument("--slopes", default=None, metavar="DEG,DEG", help="the curriculum's rising slopes")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="walk time per run, flat ground's too (default the config's)")
    p.add_argument("--workers", type=int, default=None, help="processes (default the config's, both cores)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SERVICE:section.key=value",
                   help="a key held fixed for the whole study (repeatable)")
    p.add_argument("--out", default=None, metavar="FILE", help="the result TOML (default: --study with .toml)")
    p.add_argument("--enqueue", action="append", default=[], metavar="SERVICE:section.key=value[,...]",
                   help="run this point before the sampler's (repeatable; keys of the space, the others at "
                        "their shipped values; a point already in the study is not queued again)")
    return p


def parse_point(text: str, space) -> dict:
    """``KEY=VALUE,KEY=VALUE`` → {key: value}: a number for a range, a choice's text as it is."""
    kinds = {p.key: p for p in space}
    out = {}
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key or not value:
            raise ValueError(f"--enqueue {item!r}: expected SERVICE:section.key=value")
        p = kinds.get(key)
        if p is None:
            raise ValueError(f"--enqueue {key}: not a key of the search space")
        if p.choices:
            # a choice as its TOML literal (true / false) or its text, quoted or not
            text = value.strip('"')
            out[key] = next((c for c in p.choices if (str(c).lower() if isinstance(c, bool) else str(c)) == text),
                            text)
        else:
            try:
                out[key] = float(value)
            except ValueError:
                raise ValueError(f"--enqueue {key}={value}: expected a number") from None
        v = out[key]
        if (v not in p.choices) if p.choices else not (p.low <= v <= p.high):
            where = f"one of {list(p.choices)}" if p.choices else f"in [{p.low:g}, {p.high:g}]"
            raise ValueError(f"--enqueue {key}={value}: outside the search space (must be {where})")
    if not out:
        raise ValueError(f"--enqueue {text!r}: no key=value")
    return out


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def run(args) -> int:
    from robovie.config import ConfigError
    from robovie.stages.config import pipeline_configs
    from robovie.tune import check_config, load_space, load_tune_config, parse_seeds
    try:
        import optuna  # noqa: F401
    except ImportError:
        print("robovie tune needs Optuna: pip install 'robovie-stab[tune]' (in a checkout: "
              ".venv/bin/pip install -e '.[tune]')", file=sys.stderr)
        return 2
    from robovie.tune.study import Study, TuneError

    try:
        cfg = load_tune_config(args.config)
        if args.families:
            cfg["objective"]["families"] = [f.strip() for f in args.families.split(",") if f.strip()]
        if args.slopes:
            cfg["objective"]["slopes_deg"] = _floats(args.slopes)
        if args.duration is not None:
            cfg["run"]["duration_s"] = cfg["objective"]["flat_duration_s"] = float(args.duration)
        if args.workers is not None:
            cfg["run"]["workers"] = int(args.workers)
        check_config(cfg)
        seeds = parse_seeds(args.seeds if args.seeds is not None else cfg["run"]["seeds"], cfg["seeds"])
        pipeline_configs(args.overrides)                 # a typo is refused before any run
        points = [parse_point(text, load_space(cfg)) for text in args.enqueue]
    except (ConfigError, ValueError) as e:
        print(f"robovie tune: {e}", file=sys.stderr)
        return 2
    if args.trials < 1:
        print("robovie tune: --trials must be >= 1", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(args.study).with_suffix(".toml")
    # The default result path is the study's name with .toml, which is also the natural name
    # for its search config (s2.journal + s2.toml): the first result would overwrite the search
    # and the next resume would refuse it. Refused before anything runs.
    for what, other in (("--config", args.config), ("--study", args.study)):
        if other is not None and out.resolve() == Path(other).resolve():
            print(f"robovie tune: the result file {out} is the {what} file: the result would overwrite it; "
                  f"give another --out", file=sys.stderr)
            return 2
    # Ctrl-C and a stop (kill, systemd, docker stop) both cut the trial cleanly: it is queued to
    # run again. Set here explicitly: a shell's background job starts with SIGINT ignored.
    import signal

    from robovie.tune.study import request_stop

    def _stop(signum, frame):
        name = signal.Signals(signum).name
        if not request_stop(name):          # else the workers' wait loop raises it at its next tick
            raise KeyboardInterrupt(name)
    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    try:
        with Study(args.study, cfg, seeds, args.overrides, log=lambda m: print(m, flush=True)) as st:
            for text, point in zip(args.enqueue, points):
                if not st.enqueue(point, f"enqueued: {text}"):
                    print(f"robovie tune: --enqueue {text}: already in the study, not queued again", flush=True)
            done = len(st.complete_trials())
            print(f"robovie tune: study {st.path} ({done} complete trial(s)), {len(st.space)} keys, seeds {seeds}, "
                  f"{cfg['run']['robot']} robot, {cfg['run']['workers']} worker(s); target {args.trials} trials",
                  flush=True)
            try:
                st.optimize(args.trials, int(cfg["run"]["workers"]), out=out)
            except KeyboardInterrupt as e:
                name = str(e) or "SIGINT"
                print(f"robovie tune: stopped ({name}); run the same command to resume", file=sys.stderr)
                return 128 + int(getattr(signal, name, signal.SIGINT))
            if st.best() is None:
                print("robovie tune: no feasible trial (every one fell or leaned on flat ground): no result written",
                      file=sys.stderr)
                return 1
            b = st.best()
            print(f"robovie tune: best trial {b.number}, score {b.value:.2f}°: {out}")
    except TuneError as e:
        print(f"robovie tune: {e}", file=sys.stderr)
        return 2
    return 0
