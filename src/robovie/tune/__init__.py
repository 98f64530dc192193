"""``robovie tune`` (issue 19): automatic gain search in the physics simulation.

The pure part, no Optuna and no simulation here: the tuning config (``defaults.toml``
beside this file), the seed sets the tuner and the slope table share, the search space,
the curriculum that scores one scenario on one seed, the scores' aggregation, and the
result file (a TOML of gains with its provenance). :mod:`robovie.tune.study` runs the
search (Optuna, a journal file, the runs on both cores); :mod:`robovie.cli.tune` is the
command.
"""
from __future__ import annotations

import hashlib
import json
import math
import statistics
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable, Iterable

from robovie.config import ConfigError, deep_merge, load_toml

SCENARIO_FAMILIES = ("incline_uphill", "incline_downhill", "incline_sideways", "hand_tilt", "flat_then_incline")


def defaults_path() -> Path:
    return Path(str(resources.files("robovie.tune").joinpath("defaults.toml")))


def load_tune_config(path: str | Path | None = None) -> dict:
    """The shipped tuning config, with ``path`` laid over it (a ``[[param]]`` list in it
    replaces the shipped space: a space is chosen whole). Checked: see :func:`check_config`."""
    cfg = load_toml(defaults_path())
    if path is not None:
        extra = load_toml(path)
        unknown = [k for k in extra if k not in cfg]
        if unknown:
            raise ConfigError(unknown[0], f"unknown section in {path} (one of {sorted(cfg)})")
        for sec, tbl in extra.items():
            if isinstance(tbl, dict):
                bad = [k for k in tbl if k not in cfg[sec] and sec != "seeds"]
                if bad:
                    raise ConfigError(f"{sec}.{bad[0]}", f"unknown key in {path}")
        params = extra.pop("param", None)
        cfg = deep_merge(cfg, extra)
        if params is not None:
            cfg["param"] = params
    check_config(cfg)
    return cfg


def check_config(cfg: dict) -> None:
    o, r = cfg["objective"], cfg["run"]
    fam = [f for f in o["families"] if f not in SCENARIO_FAMILIES]
    if fam or not o["families"]:
        raise ConfigError("objective.families", f"scenarios from {list(SCENARIO_FAMILIES)}, at least one")
    sl = [float(x) for x in o["slopes_deg"]]
    if not sl or any(not (b > a) for a, b in zip(sl, sl[1:])) or sl[0] <= 0.0:
        raise ConfigError("objective.slopes_deg", "a rising list of slopes > 0")
    if o["half_weight"] < 0 or o["every_weight"] < 0 or o["half_weight"] + o["every_weight"] <= 0:
        raise ConfigError("objective.half_weight", "weights >= 0, not both 0")
    if not r["duration_s"] > 0 or not o["flat_duration_s"] > 0:
        raise ConfigError("run.duration_s", "walk times must be > 0 s")
    if int(r["workers"]) < 1:
        raise ConfigError("run.workers", "must be >= 1")
    if cfg["sampler"]["kind"] != "tpe":
        raise ConfigError("sampler.kind", "tpe (the constrained sampler; see defaults.toml)")
    load_space(cfg)


# -- seeds ------------------------------------------------------------------------------

def seed_sets(cfg: dict | None = None) -> dict:
    return dict((cfg or load_tune_config())["seeds"])


def parse_seeds(text: str, sets: dict) -> list[int]:
    """``tuning`` | ``validation`` (``[seeds]``) | ``0,1,2`` | ``100-103``, mixed by commas;
    duplicates dropped, order kept. A ValueError names what it cannot read."""
    out: list[int] = []
    for item in (x.strip() for x in str(text).split(",")):
        if not item:
            continue
        if item in sets:
            vals = [int(v) for v in sets[item]]
        elif "-" in item.lstrip("-"):
            a, b = item.split("-", 1) if not item.startswith("-") else (None, None)
            if a is None or not a.strip().isdigit() or not b.strip().isdigit() or int(b) < int(a):
                raise ValueError(f"seed range {item!r}: need LO-HI with 0 <= LO <= HI")
            vals = list(range(int(a), int(b) + 1))
        else:
            try:
                vals = [int(item)]
            except ValueError:
                raise ValueError(f"seed {item!r}: not a number, a range LO-HI or a set "
                                 f"({', '.join(sorted(sets))})") from None
            if vals[0] < 0:
                raise ValueError(f"seed {item!r}: seeds are >= 0")
        out += [v for v in vals if v not in out]
    if not out:
        raise ValueError("no seeds")
    return out


# -- the search space -------------------------------------------------------------------

@dataclass(frozen=True)
class Param:
    key: str            # SERVICE:section.key, the --set dialect
    low: float = math.nan
    high: float = math.nan
    log: bool = False
    choices: tuple = ()  # a categorical key (a switch, a mode) instead of a range

    def override(self, value) -> str:
        return override_text(self.key, value)

    def clip(self, value):
        """``value`` inside the space (a range's nearest end; a choice must be one)."""
        if self.choices:
            return value if value in self.choices else self.choices[0]
        return min(self.high, max(self.low, float(value)))


def override_text(key: str, value) -> str:
    """The ``--set`` text of one value (TOML literal: a bool, a number, a quoted string)."""
    if isinstance(value, bool):
        return f"{key}={'true' if value else 'false'}"
    if isinstance(value, str):
        return f"{key}={json.dumps(value)}"
    return f"{key}={float(value)!r}"


def load_space(cfg: dict) -> list[Param]:
    """The ``[[param]]`` list (``low``/``high``/``log`` for a range, or ``choices``), each key
    checked against the services' shipped keys by the one config loader (a typo is refused
    before any run) with both ends of its range or every choice."""
    from robovie.stages.config import pipeline_configs
    out, seen = [], set()
    for i, p in enumerate(cfg.get("param") or []):
        where = f"param[{i}]"
        extra = set(p) - {"key", "low", "high", "log", "choices"}
        if extra:
            raise ConfigError(f"{where}.{sorted(extra)[0]}", "unknown (key, low, high, log or key, choices)")
        try:
            if "choices" in p:
                if {"low", "high", "log"} & set(p):
                    raise ConfigError(where, "either choices or low/high, not both")
                ch = tuple(p["choices"])
                if len(ch) < 2 or len(set(map(repr, ch))) != len(ch) or not all(
                        isinstance(c, (bool, str)) for c in ch):
                    raise ConfigError(where, "choices: two or more different switches or names")
                q = Param(str(p["key"]), choices=ch)
            else:
                q = Param(str(p["key"]), float(p["low"]), float(p["high"]), bool(p.get("log", False)))
        except (KeyError, TypeError, ValueError) as e:
            if isinstance(e, ConfigError):
                raise
            raise ConfigError(where, "needs key (SERVICE:section.key) and low, high (or choices)") from None
        if q.key in seen:
            raise ConfigError(where, f"{q.key} twice")
        if not q.choices:
            if not (math.isfinite(q.low) and math.isfinite(q.high) and q.low < q.high):
                raise ConfigError(where, f"{q.key}: need finite low < high")
            if q.log and q.low <= 0.0:
                raise ConfigError(where, f"{q.key}: a log range needs low > 0")
        seen.add(q.key)
        out.append(q)
    if not out:
        raise ConfigError("param", "an empty search space")
    n_ends = max([2] + [len(q.choices) for q in out])
    for k in range(n_ends):           # an unknown key or a wrong type → ConfigError naming it
        texts = [q.override(q.choices[min(k, len(q.choices) - 1)] if q.choices else (q.low if k == 0 else q.high))
                 for q in out]
        pipeline_configs(texts)
        why = refusal(texts)          # a value the cores refuse at start (a mode's name, a bound)
        if why:
            where = ("lows", "highs")[k] if k < 2 else f"choice {k + 1}"
            raise ConfigError("param", f"the services refuse the space at its {where} (each switch at its "
                                       f"choice {min(k, 1) + 1} or its last): {why}")
    return out


def refusal(overrides: Iterable[str]) -> str | None:
    """Why the services would refuse these ``--set`` texts at start, or None: the stages'
    factory builds the fusion, slope and corrector cores, whose own checks run (a mode's
    name, a bound, ``c_r ≥ c_b``)."""
    from robovie.stages.config import pipeline_configs
    from robovie.stages.pipeline import OFFLINE, make_stages
    try:
        make_stages(pipeline_configs(list(overrides), services=OFFLINE), services=OFFLINE)
    except (ConfigError, ValueError) as e:
        return str(e)
    return None


def shipped_values(space: Iterable[Param]) -> dict:
    """The shipped value of each parameter (the services' effective defaults)."""
    from robovie.stages.config import pipeline_configs
    cfgs = pipeline_configs([])
    out = {}
    for p in space:
        service, dotted = p.key.split(":", 1)
        v = cfgs[service]
        for part in dotted.split("."):
            v = v[part]
        out[p.key] = v if p.choices else float(v)
    return out


def fingerprint(cfg: dict, seeds: list[int], fixed_overrides: Iterable[str]) -> str:
    """What a study's scores depend on (space, objective, run, seeds, fixed overrides): a
    study file is resumed only with the same, or its trials would not be comparable."""
    what = {"param": cfg["param"], "objective": cfg["objective"],
            "run": {k: v for k, v in cfg["run"].items() if k not in ("workers", "seeds")},
            "seeds": list(seeds), "fixed": list(fixed_overrides)}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:16]


# -- scoring ----------------------------------------------------------------------------

def curriculum(passes: Callable[[float], bool], slopes_deg: Iterable[float]) -> float:
    """The last slope of a rising curriculum walked before the first failure (0.0 if the
    first fails). ``passes(slope_deg)`` runs one slope."""
    walked = 0.0
    for s in slopes_deg:
        if not passes(float(s)):
            break
        walked = float(s)
    return walked


def family_score(walked_deg: Iterable[float], half_weight: float, every_weight: float) -> dict:
    """One scenario over the seeds: the median (half the seeds walked at least it), the
    minimum (every seed) and their weighted score."""
    w = [float(x) for x in walked_deg]
    half = statistics.median_low(w)      # a slope at least half the seeds walked
    every = min(w)
    score = (half_weight * half + every_weight * every) / (half_weight + every_weight)
    return {"half_deg": half, "every_deg": every, "score_deg": score}


def flat_violations(flat_runs: Iterable[dict], max_lean_deg: float) -> dict:
    """The hard constraints on flat ground: ``fell`` (seeds that fell or did not walk) and
    ``lean_excess_deg`` (the largest mean lean over the limit; ≤ 0 is within it)."""
    runs = list(flat_runs)
    fell = sum(1 for r in runs if not r["success"])
    lean = max((r["lean_deg"] for r in runs), default=0.0)
    return {"fell": fell, "lean_max_deg": lean, "lean_excess_deg": lean - float(max_lean_deg)}


# -- the result file --------------------------------------------------------------------

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError("TOML result: a non-finite number")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)          # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"TOML result: cannot write {type(v).__name__}")


def result_toml(values: dict, provenance: dict) -> str:
    """The result file: ``[values]`` (``"SERVICE:section.key" = value``), ``overrides`` (the
    same as --set texts) and ``[provenance]``. Read back with :func:`load_result`."""
    lines = ["# robovie tune result (issue 19): the best feasible trial of a study.",
             "# Use it with `robovie sim-run --tuned FILE`, `bench/slopes/run.py --tuned FILE`, or as",
             "# --set texts (`overrides` below); the shipped defaults are copied from such a file.",
             f"overrides = {_toml_value([override_text(k, v) for k, v in values.items()])}", "", "[values]"]
    lines += [f"{json.dumps(k)} = {_toml_value(v if isinstance(v, (bool, str)) else float(v))}"
              for k, v in values.items()]
    lines += ["", "[provenance]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in provenance.items()]
    return "\n".join(lines) + "\n"


def load_result(path: str | Path) -> dict:
    """A result file: ``{"values": {...}, "overrides": [...], "provenance": {...}}``, its
    values checked against the services' keys (a stale file names the key it no longer fits)."""
    from robovie.stages.config import pipeline_configs
    d = load_toml(path)
    if not isinstance(d.get("values"), dict) or not isinstance(d.get("provenance"), dict):
        raise ConfigError("values", f"{path} is not a robovie tune result ([values], [provenance])")
    overrides = [override_text(k, v) for k, v in d["values"].items()]
    pipeline_configs(overrides)
    return {"values": d["values"], "overrides": overrides, "provenance": d["provenance"]}
