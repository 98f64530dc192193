"""``robovie tune`` for real: the command in its own process, Optuna's journal study, the
physics runs (run_lockstep, the function sim-run and the slope table call) on a spawned
pool of two workers; it runs, resumes, runs a cut-off trial again and writes its result.

Tiny budgets (one seed, one scenario, one slope, 1 s walks): the test judges the tool, not
the gains."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from robovie.tune import load_result, load_space, load_tune_config, shipped_values

TINY = '[run]\nmin_progress_m = 0.0\n'   # 1 s walks: success = no fall (the progress rule needs 20 s)


def _argv(tmp_path, trials, workers=2):
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    return [sys.executable, "-m", "robovie.cli", "tune", "--study", str(tmp_path / "s.journal"), "--config", str(cfg),
            "--trials", str(trials), "--seeds", "0", "--families", "incline_sideways", "--slopes", "4",
            "--duration", "1", "--workers", str(workers)]


def _run(tmp_path, trials, workers=2):
    return subprocess.run(_argv(tmp_path, trials, workers), capture_output=True, text=True, timeout=600)


def _complete(tmp_path):
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage
    st = optuna.load_study(study_name="robovie-tune",
                           storage=JournalStorage(JournalFileBackend(str(tmp_path / "s.journal"))))
    return [t for t in st.get_trials() if t.state == optuna.trial.TrialState.COMPLETE]


def test_tune_runs_resumes_and_writes_its_result(tmp_path):
    r = _run(tmp_path, 2)
    assert r.returncode == 0, r.stdout + r.stderr
    trials = _complete(tmp_path)
    assert [t.number for t in trials] == [0, 1]
    space = load_space(load_tune_config())
    shipped = shipped_values(space)
    assert trials[0].params == pytest.approx(shipped)             # trial 0: the shipped defaults
    assert trials[0].user_attrs["origin"] == "shipped defaults"
    for t in trials:
        assert set(t.params) == {p.key for p in space}
        assert all((t.params[p.key] in p.choices) if p.choices else (p.low <= t.params[p.key] <= p.high)
                   for p in space)
        assert t.user_attrs["families"] == {} or set(t.user_attrs["families"]) == {"incline_sideways"}

    res = load_result(tmp_path / "s.toml")
    prov = res["provenance"]
    assert prov["seeds"] == [0] and prov["trials_complete"] == 2 and prov["robot"] == "randomised"
    best = next(t for t in trials if t.number == prov["trial"])
    assert best.user_attrs["feasible"] and prov["score_deg"] == best.value
    assert res["values"] == pytest.approx(best.params)
    assert set(prov["scores"]) == {"incline_sideways"}

    # sim-run applies the result (the kinematic body: cheap), and refuses a file that is not one
    sim = [sys.executable, "-m", "robovie.cli", "sim-run", "--sim", "kinematic", "--duration", "1", "--json",
           "--tuned"]
    r = subprocess.run(sim + [str(tmp_path / "s.toml")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and '"rt_factor"' in r.stdout, r.stdout + r.stderr
    (tmp_path / "bad.toml").write_text("[values]\n\"corrector:gains.c_gone\" = 1.0\n[provenance]\n")
    r = subprocess.run(sim + [str(tmp_path / "bad.toml")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "c_gone" in r.stderr, r.stdout + r.stderr

    r = _run(tmp_path, 3)                                         # resumed: one more trial, not three
    assert r.returncode == 0, r.stdout + r.stderr
    assert "(2 complete trial(s))" in r.stdout
    assert r.stdout.count(": running") == 1 and "trial 2: running" in r.stdout
    assert [t.number for t in _complete(tmp_path)] == [0, 1, 2]
    assert load_result(tmp_path / "s.toml")["provenance"]["trials_complete"] == 3

    # the same study with another search is refused, and left as it was
    other = _argv(tmp_path, 4)
    other[other.index("--slopes") + 1] = "4,6"
    r = subprocess.run(other, capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "another search" in r.stderr
    assert len(_complete(tmp_path)) == 3


def _start_and_cut(tmp_path, sig):
    """Start a one-trial study and send ``sig`` to its process group once trial 0 runs."""
    p = subprocess.Popen(_argv(tmp_path, 1), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         start_new_session=True)
    try:
        seen = []
        for line in p.stdout:
            seen.append(line)
            if "trial 0: running" in line:
                os.killpg(p.pid, sig)
                break
        rest = p.communicate(timeout=120)[0]
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return p.returncode, "".join(seen) + rest


@pytest.mark.parametrize("sig, rc", [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGKILL, -signal.SIGKILL)])
def test_a_cut_off_trial_runs_again_with_its_values(tmp_path, sig, rc):
    code, out = _start_and_cut(tmp_path, sig)
    assert code == rc, out
    if sig != signal.SIGKILL:                    # Ctrl-C or a stop: the tool queues the cut trial itself
        assert "trial 0 runs again" in out and "run the same command to resume" in out
    assert _complete(tmp_path) == []
    r = _run(tmp_path, 1)
    assert r.returncode == 0, r.stdout + r.stderr
    if sig == signal.SIGKILL:                     # left RUNNING in the journal: found and failed on start
        assert "trial 0 was cut off: queued again" in r.stdout
    (t,) = _complete(tmp_path)
    assert t.user_attrs["origin"] == "trial 0 again (cut off)"
    assert t.params == pytest.approx(shipped_values(load_space(load_tune_config())))


def test_a_result_file_that_is_the_config_file_is_refused(tmp_path):
    """s.journal + s.toml: the default result path is the config itself; refused, config kept."""
    cfg = tmp_path / "s.toml"
    cfg.write_text(TINY)
    argv = _argv(tmp_path, 1)
    argv[argv.index("--config") + 1] = str(cfg)
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "is the --config file" in r.stderr
    assert cfg.read_text() == TINY                       # the search is not overwritten
    assert not (tmp_path / "s.journal").exists()          # nothing ran
    r = subprocess.run(argv + ["--out", str(tmp_path / "s.journal")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "is the --study file" in r.stderr


def test_an_enqueued_point_runs_first_with_its_values(tmp_path):
    """--enqueue: a point of the space (the other keys at their shipped values) runs before the
    sampler's trials; queued once however often it is given; outside the space: refused before
    the study file exists."""
    space = load_space(load_tune_config())
    p = next(p for p in space if not p.choices)
    value = p.low + 0.25 * (p.high - p.low)
    bad = subprocess.run(_argv(tmp_path, 2) + ["--enqueue", f"{p.key}={p.high * 2 + 1}"], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 2 and "outside the search space" in bad.stderr, bad.stdout + bad.stderr
    assert not (tmp_path / "s.journal").exists()
    r = subprocess.run(_argv(tmp_path, 2) + ["--enqueue", f"{p.key}={value}"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    trials = _complete(tmp_path)
    shipped = shipped_values(space)
    assert [t.user_attrs["origin"] for t in trials] == ["shipped defaults", f"enqueued: {p.key}={value}"]
    assert trials[1].params[p.key] == pytest.approx(value)
    assert all(trials[1].params[q.key] == pytest.approx(q.clip(shipped[q.key])) for q in space if q.key != p.key)
    r = subprocess.run(_argv(tmp_path, 3) + ["--enqueue", f"{p.key}={value}"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0 and "already in the study" in r.stdout, r.stdout + r.stderr
    assert "origin" not in _complete(tmp_path)[2].user_attrs          # the third: the sampler's
