"""The search of ``robovie tune``: an Optuna study in a journal file, one trial = the
shipped pipeline with the trial's keys changed, run in the physics on every tuning seed.

* **Runs**: :func:`robovie.physics.lockstep.run_lockstep`, the function ``robovie sim-run``
  and the slope table call (the services' stages on their effective configs in the one
  event loop), on ``run.workers`` processes (a trial's runs are independent: flat ground
  per seed, then one curriculum per scenario and seed).
* **Objective** (:mod:`robovie.tune`): flat ground first on every seed (the hard
  constraints: no fall, mean lean ≤ the limit); a trial that breaks them runs no slope and
  ranks below every feasible one (constrained TPE, ``Trial.set_constraint``); else the scenarios' mean
  curriculum score, maximised.
* **Resumable**: the study is a journal file (``optuna.storages.journal``: appended, safe
  to kill). A study is resumed only with the same space, objective, seeds and fixed
  overrides (their fingerprint is stored with it); a trial cut off by Ctrl-C or a kill runs
  again, with the same values, on the next start. One ``robovie tune`` per study file at a
  time (a lock file beside it).
* **Result**: after every trial the best feasible one is written as a TOML of gains with
  its provenance (:func:`robovie.tune.result_toml`).
"""
from __future__ import annotations

import datetime as _dt
import fcntl
import math
import multiprocessing
import os
import statistics
import subprocess
import time
from pathlib import Path

from robovie.tune import (Param, family_score, fingerprint, flat_violations, load_space, override_text,
                          refusal, result_toml, shipped_values)

STUDY_NAME = "robovie-tune"


class TuneError(RuntimeError):
    """A study that cannot be run as asked (a clear message, nothing changed)."""


# -- the runs (in the worker processes) ---------------------------------------------------

def _flat_job(job) -> dict:
    seed, run, overrides = job
    from robovie.physics.lockstep import run_lockstep
    s = run_lockstep("flat", seed, corrections=True, duration_s=run["flat_duration_s"], overrides=overrides,
                     robot=run["robot"])
    lean = math.hypot(s.torso_pitch_mean_deg, s.torso_roll_mean_deg)
    return {"seed": seed, "success": s.success(run["min_progress_m"]), "fell": s.fell,
            "progress_m": s.progress_m, "lean_deg": lean if math.isfinite(lean) else math.inf,
            "cpu_s": s.cpu_s}


def _curriculum_job(job) -> dict:
    family, seed, slopes, run, overrides = job
    from robovie.physics.lockstep import run_lockstep
    from robovie.tune import curriculum
    steps, cpu = [], 0.0

    def passes(slope):
        nonlocal cpu
        s = run_lockstep(family, seed, slope_deg=slope, corrections=True, duration_s=run["duration_s"],
                         overrides=overrides, robot=run["robot"])
        ok = s.success(run["min_progress_m"])
        cpu += s.cpu_s
        steps.append([slope, ok, s.fall_cause() or ""])
        return ok

    walked = curriculum(passes, slopes)
    return {"family": family, "seed": seed, "walked_deg": walked, "steps": steps, "cpu_s": cpu}


class Runner:
    """The worker processes a study's trials share (started once: numba's kernels and MuJoCo
    load once per worker, not per run).

    A stop (Ctrl-C, SIGTERM) while the workers run is taken at the wait loop's next tick
    (:func:`request_stop`), not raised wherever the signal lands: a KeyboardInterrupt inside the
    pool's own locks could leave ``terminate()`` waiting for ever. The workers ignore SIGINT
    (a Ctrl-C reaches the whole process group); the parent ends them."""

    TICK_S = 0.25

    def __init__(self, workers: int):
        self.workers = int(workers)
        self.stop: str | None = None
        self.waiting = False
        # spawn: the workers do not inherit the parent's Optuna storage or its locks
        self.pool = (multiprocessing.get_context("spawn").Pool(self.workers, initializer=_worker_init)
                     if self.workers > 1 else None)

    def map(self, fn, jobs):
        jobs = list(jobs)
        if self.pool is None:
            return [fn(j) for j in jobs]
        # longest first would need costs we do not know; chunks of one keep both cores busy
        it = self.pool.imap_unordered(fn, jobs, chunksize=1)
        out: list = []
        self.waiting = True
        try:
            while len(out) < len(jobs):
                if self.stop is not None:
                    raise KeyboardInterrupt(self.stop)
                try:
                    out.append(it.next(timeout=self.TICK_S))
                except multiprocessing.TimeoutError:
                    pass
        finally:
            self.waiting = False
        return out

    def close(self):
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None


_ACTIVE: list[Runner] = []       # the runner of the study being optimised (one per process)


def request_stop(name: str) -> bool:
    """A signal handler's call: True if the running workers' wait loop takes the stop (the
    handler then returns), False if the caller should raise KeyboardInterrupt itself."""
    for r in _ACTIVE:
        r.stop = name
        if r.waiting:
            return True
    return False


def _worker_init() -> None:
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def evaluate(values: dict, cfg: dict, seeds: list[int], fixed: list[str], runner: Runner) -> dict:
    """One trial: the hard constraints on flat ground, then (if they hold) the curricula."""
    o = cfg["objective"]
    overrides = list(fixed) + [override_text(k, v) for k, v in values.items()]
    run = dict(cfg["run"], flat_duration_s=o["flat_duration_s"])
    t0 = time.perf_counter()
    why = refusal(overrides)
    if why:       # a combination the services refuse (c_r < c_b): nothing to run, never the answer
        return {"flat": [], "constraints": {"refused": 1.0, "flat_falls": 0.0, "flat_lean_excess_deg": 0.0},
                "refused": why, "lean_max_deg": math.nan, "flat_fell": 0, "feasible": False, "score_deg": 0.0,
                "families": {}, "cpu_s": 0.0, "wall_s": time.perf_counter() - t0}
    flat = sorted(runner.map(_flat_job, [(seed, run, overrides) for seed in seeds]), key=lambda r: r["seed"])
    v = flat_violations(flat, o["flat_max_lean_deg"])
    # Optuna's convention: a trial is feasible when every constraint value is ≤ 0
    out = {"flat": flat, "constraints": {"refused": 0.0, "flat_falls": float(v["fell"]),
                                         "flat_lean_excess_deg": float(v["lean_excess_deg"])},
           "refused": "", "lean_max_deg": v["lean_max_deg"], "flat_fell": v["fell"]}
    feasible = v["fell"] == 0 and v["lean_excess_deg"] <= 0.0
    out["feasible"] = feasible
    families = {}
    if feasible:
        jobs = [(f, seed, [float(x) for x in o["slopes_deg"]], run, overrides)
                for f in o["families"] for seed in seeds]
        res = runner.map(_curriculum_job, jobs)
        for f in o["families"]:
            mine = sorted((r for r in res if r["family"] == f), key=lambda r: r["seed"])
            families[f] = dict(family_score([r["walked_deg"] for r in mine], o["half_weight"], o["every_weight"]),
                               walked_deg={str(r["seed"]): r["walked_deg"] for r in mine})
        out["score_deg"] = statistics.fmean(d["score_deg"] for d in families.values())
        out["cpu_s"] = sum(r["cpu_s"] for r in flat) + sum(r["cpu_s"] for r in res)
    else:
        out["score_deg"] = 0.0           # not compared: the constraint ranks it below every feasible trial
        out["cpu_s"] = sum(r["cpu_s"] for r in flat)
    out["families"] = families
    out["wall_s"] = time.perf_counter() - t0
    return out


# -- the study ------------------------------------------------------------------------

class Study:
    """An open study (``with Study(...) as s: s.optimize(n)``)."""

    def __init__(self, path: str | Path, cfg: dict, seeds: list[int], fixed: list[str] = (), log=print):
        import optuna
        from optuna.storages.journal import JournalFileBackend, JournalStorage
        self.optuna = optuna
        self.path = Path(path).resolve()
        self.cfg, self.seeds, self.fixed, self.log = cfg, list(seeds), list(fixed), log
        self.space: list[Param] = load_space(cfg)
        self.fingerprint = fingerprint(cfg, self.seeds, self.fixed)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # not "<file>.lock": that is the journal backend's own lock file
        self._lock = open(self.path.with_name(self.path.name + ".tune-lock"), "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise TuneError(f"{self.path}: another robovie tune is running this study (lock "
                            f"{self._lock.name}); wait for it or use another --study file") from None
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.storage = JournalStorage(JournalFileBackend(str(self.path)))
        s = cfg["sampler"]
        # constrained TPE: the constraints are set on each trial (Trial.set_constraint, Optuna 5)
        sampler = optuna.samplers.TPESampler(seed=int(s["seed"]), n_startup_trials=int(s["n_startup_trials"]))
        self.study = optuna.create_study(study_name=STUDY_NAME, storage=self.storage, sampler=sampler,
                                         direction="maximize", load_if_exists=True)
        held = len(self.study.get_trials(deepcopy=False))     # before this process queues any
        attrs = self.study.user_attrs
        if "fingerprint" not in attrs:
            self._new()
        elif attrs["fingerprint"] != self.fingerprint:
            self.close()
            raise TuneError(f"{self.path} was made with another search (space, objective, seeds or fixed "
                            f"overrides: fingerprint {attrs['fingerprint']}, now {self.fingerprint}): its trials "
                            f"are not comparable; use a new --study file")
        self._requeue_cut_off()
        # The sampler's random start-up (and TPE's own draws) come from this seed. Seeded the same
        # in every process, a resumed study drew the first run's points again (study s5 repeated
        # trials 1-2 as 7-8); seeded by the trials it already holds, a study is still reproducible
        # from its journal and a resume draws new points (a new study: the seed as given).
        self.study.sampler = optuna.samplers.TPESampler(seed=int(s["seed"]) + held,
                                                        n_startup_trials=int(s["n_startup_trials"]))
        self._current = None

    def _new(self) -> None:
        st = self.study
        st.set_user_attr("fingerprint", self.fingerprint)
        st.set_user_attr("seeds", self.seeds)
        st.set_user_attr("fixed_overrides", self.fixed)
        st.set_user_attr("config", {k: self.cfg[k] for k in ("run", "objective", "sampler", "param")})
        st.set_user_attr("created_utc", _now())
        if self.cfg["sampler"]["enqueue_shipped"]:
            shipped = shipped_values(self.space)
            # clipped into the range: a shipped value outside it would be refused by the sampler
            st.enqueue_trial({p.key: p.clip(shipped[p.key]) for p in self.space},
                             user_attrs={"origin": "shipped defaults"})

    def enqueue(self, values: dict, origin: str) -> bool:
        """Queue a trial at ``values`` (keys of the space; the others at their shipped values,
        clipped into the range), before the sampler's own. A value outside its range or a key
        outside the space is refused (TuneError): an explicit point is run as given, or not at
        all. A point already in the study (queued or run) is not queued again: False."""
        space = {p.key: p for p in self.space}
        for k, v in values.items():
            p = space.get(k)
            if p is None:
                raise TuneError(f"--enqueue {k}: not a key of the search space")
            if (v not in p.choices) if p.choices else not (p.low <= v <= p.high):
                where = f"one of {list(p.choices)}" if p.choices else f"in [{p.low:g}, {p.high:g}]"
                raise TuneError(f"--enqueue {k}={v!r}: outside the search space (must be {where})")
        shipped = shipped_values(self.space)
        params = {p.key: values.get(p.key, p.clip(shipped[p.key])) for p in self.space}
        before = len(self.study.get_trials(deepcopy=False))
        self.study.enqueue_trial(params, user_attrs={"origin": origin}, skip_if_exists=True)
        return len(self.study.get_trials(deepcopy=False)) > before

    def _requeue_cut_off(self) -> None:
        """Trials left RUNNING by a killed process (we hold the lock: nobody else runs them)
        are failed and queued again with their values."""
        from optuna.trial import TrialState
        for t in self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            self.storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL)
            self.study.enqueue_trial(dict(t.params), user_attrs={"origin": f"trial {t.number} again (cut off)"})
            self.log(f"trial {t.number} was cut off: queued again with its values")

    def complete_trials(self):
        from optuna.trial import TrialState
        return self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))

    def best(self):
        feasible = [t for t in self.complete_trials() if t.user_attrs.get("feasible")]
        return max(feasible, key=lambda t: (t.value, -t.number)) if feasible else None

    def _objective(self, trial, runner: Runner) -> float:
        self._current = trial
        values = {p.key: (trial.suggest_categorical(p.key, list(p.choices)) if p.choices
                          else trial.suggest_float(p.key, p.low, p.high, log=p.log)) for p in self.space}
        self.log(f"trial {trial.number}: running ({trial.user_attrs.get('origin', 'sampler')})")
        r = evaluate(values, self.cfg, self.seeds, self.fixed, runner)
        for name, value in r["constraints"].items():            # ≤ 0 is feasible
            trial.set_constraint(name, value)
        for k in ("feasible", "refused", "lean_max_deg", "flat_fell", "families", "cpu_s", "wall_s"):
            trial.set_user_attr(k, r[k])
        self._current = None
        return float(r["score_deg"])

    def optimize(self, n_total: int, workers: int, out: Path | None = None) -> int:
        """Run trials until the study holds ``n_total`` complete ones; the result file is
        rewritten after each. Returns the number of trials run now."""
        runner = Runner(workers)
        _ACTIVE.append(runner)
        ran = 0
        try:
            while len(self.complete_trials()) < n_total:
                self.study.optimize(lambda t: self._objective(t, runner), n_trials=1, catch=())
                ran += 1
                t = self.complete_trials()[-1]
                self.log(self._line(t))
                if out is not None:
                    self.write_result(out)
        except KeyboardInterrupt:
            cut = self._current
            if cut is not None:
                self.study.enqueue_trial(dict(cut.params), user_attrs={"origin": f"trial {cut.number} again (cut off)"})
                self.log(f"interrupted: trial {cut.number} runs again, with the same values, on the next start")
            raise
        finally:
            _ACTIVE.remove(runner)
            runner.close()
        return ran

    def _line(self, t) -> str:
        a = t.user_attrs
        best = self.best()
        head = f"trial {t.number}: "
        if a.get("refused"):
            head += f"refused by the services ({a['refused']})"
        elif not a.get("feasible"):
            head += (f"infeasible on flat ground ({a.get('flat_fell')} seed(s) fell or stalled, mean lean up to "
                     f"{a.get('lean_max_deg', math.nan):.2f}°)")
        else:
            fam = ", ".join(f"{f} {d['half_deg']:g}/{d['every_deg']:g}°" for f, d in a["families"].items())
            head += f"score {t.value:.2f}° (half/every: {fam})"
        head += f"; {a.get('wall_s', 0.0) / 60:.1f} min"
        return head + (f"; best {best.value:.2f}° (trial {best.number})" if best is not None else "; none feasible yet")

    def write_result(self, out: Path) -> bool:
        best = self.best()
        if best is None:
            return False
        a = best.user_attrs
        prov = {"study_file": str(self.path), "study_name": STUDY_NAME, "trial": best.number,
                "origin": a.get("origin", "sampler"), "score_deg": float(best.value),
                "trials_complete": len(self.complete_trials()), "seeds": self.seeds,
                "robot": self.cfg["run"]["robot"], "duration_s": float(self.cfg["run"]["duration_s"]),
                "slopes_deg": [float(x) for x in self.cfg["objective"]["slopes_deg"]],
                "flat_lean_max_deg": float(a["lean_max_deg"]), "fixed_overrides": self.fixed,
                "fingerprint": self.fingerprint, "robovie_commit": _commit(), "written_utc": _now(),
                "scores": {f: {"half_deg": d["half_deg"], "every_deg": d["every_deg"], "score_deg": d["score_deg"]}
                           for f, d in a["families"].items()}}
        values = {p.key: best.params[p.key] if p.choices else float(best.params[p.key]) for p in self.space}
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(out.name + ".tmp")
        tmp.write_text(result_toml(values, prov))
        os.replace(tmp, out)          # a reader never sees half a file
        return True

    def close(self) -> None:
        if self._lock is not None:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()
            self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _commit() -> str:
    """The checkout's commit (with ``+dirty``), or "" outside a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        c = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"], capture_output=True,
                           text=True, timeout=5)
        if c.returncode != 0:
            return ""
        d = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5)
        return c.stdout.strip() + ("+dirty" if d.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return ""
