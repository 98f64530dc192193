"""robovie tune's pure part (robovie.tune): config, space, curriculum, scores, result file."""
import math

import pytest

from robovie.config import ConfigError
from robovie.tune import (Param, curriculum, family_score, fingerprint, flat_violations, load_result,
                          load_space, load_tune_config, result_toml, shipped_values)


def test_shipped_config_loads_and_its_space_fits_the_services():
    cfg = load_tune_config()
    space = load_space(cfg)
    assert len(space) >= 8 and all(p.choices or p.low < p.high for p in space)
    shipped = shipped_values(space)
    # the shipped defaults sit inside the search ranges: trial 0 (the shipped values) is a point of it
    for p in space:
        assert (shipped[p.key] in p.choices) if p.choices else (p.low <= shipped[p.key] <= p.high), p.key
        assert p.clip(shipped[p.key]) == shipped[p.key]
    assert not set(cfg["seeds"]["tuning"]) & set(cfg["seeds"]["validation"])


def test_curriculum_stops_at_the_first_failure():
    tried = []

    def passes(s):
        tried.append(s)
        return s < 9.0

    assert curriculum(passes, [4, 6, 8, 10, 12]) == 8.0
    assert tried == [4.0, 6.0, 8.0, 10.0]           # 12 never run: the run after a failure is saved
    assert curriculum(lambda s: False, [4, 6]) == 0.0
    assert curriculum(lambda s: True, [4, 6]) == 6.0


def test_family_score_weighs_half_and_every_seed():
    d = family_score([4, 8, 10, 12], half_weight=1.0, every_weight=1.0)
    assert d["half_deg"] == 8 and d["every_deg"] == 4 and d["score_deg"] == 6.0
    assert family_score([4, 8, 10, 12], 1.0, 0.0)["score_deg"] == 8
    assert family_score([4, 8, 10, 12], 0.0, 1.0)["score_deg"] == 4


def test_flat_constraints():
    ok = [{"success": True, "lean_deg": 0.4}, {"success": True, "lean_deg": 0.9}]
    v = flat_violations(ok, 1.0)
    assert v["fell"] == 0 and v["lean_excess_deg"] == pytest.approx(-0.1)
    v = flat_violations(ok + [{"success": False, "lean_deg": math.inf}], 1.0)
    assert v["fell"] == 1 and v["lean_excess_deg"] > 0
    assert flat_violations([{"success": True, "lean_deg": 1.5}], 1.0)["lean_excess_deg"] == pytest.approx(0.5)


def _write(tmp_path, text):
    p = tmp_path / "tune.toml"
    p.write_text(text)
    return p


def test_a_config_file_replaces_the_space_and_keeps_the_rest(tmp_path):
    p = _write(tmp_path, '[run]\nduration_s = 5.0\n[[param]]\nkey = "corrector:gains.c_b"\nlow = 0.1\nhigh = 0.9\n')
    cfg = load_tune_config(p)
    assert cfg["run"]["duration_s"] == 5.0 and cfg["run"]["robot"] == load_tune_config()["run"]["robot"]
    assert load_space(cfg) == [Param("corrector:gains.c_b", 0.1, 0.9, False)]


@pytest.mark.parametrize("text, names", [
    ('[[param]]\nkey = "corrector:gains.c_bb"\nlow = 0.1\nhigh = 0.9\n', "c_bb"),
    ('[[param]]\nkey = "corrector:gains.c_b"\nlow = 0.9\nhigh = 0.1\n', "low < high"),
    ('[[param]]\nkey = "corrector:gains.c_walking"\nlow = 0.0\nhigh = 0.1\nlog = true\n', "log"),
    ('[[param]]\nkey = "corrector:gains.c_b"\nlow = 0.0\nhigh = 5.0\n', "outside"),    # the corrector's [bounds]
    ('[[param]]\nkey = "corrector:gains.c_b"\nlow = 0.0\n', "needs key"),
    ('[[param]]\nkey = "corrector:gains.c_b"\nlow = 0.0\nhigh = 1.0\nstep = 0.1\n', "step"),
    ('[objective]\nslopes_deg = [6.0, 4.0]\n', "slopes_deg"),
    ('[[param]]\nkey = "corrector:gains.arm_input"\nchoices = ["torso", "slop"]\n', "slop"),
    ('[[param]]\nkey = "corrector:gains.arm_input"\nchoices = ["torso"]\n', "two or more"),
    ('[[param]]\nkey = "corrector:gains.arm_input"\nchoices = ["torso", "slope"]\nlow = 0.0\n', "not both"),
    ('[objective]\nfamilies = ["uphill"]\n', "families"),
    ('[run]\nworkerz = 2\n', "workerz"),
    ('[sampler]\nkind = "cmaes"\n', "sampler.kind"),
])
def test_bad_configs_are_refused_naming_the_key(tmp_path, text, names):
    with pytest.raises(ConfigError, match=names):
        load_tune_config(_write(tmp_path, text))


def test_result_file_round_trips_and_is_checked(tmp_path):
    values = {"corrector:gains.c_walking": 0.0123, "slope-estimator:walking.q_deg2": 3.5e-05}
    prov = {"trial": 7, "score_deg": 9.25, "seeds": [0, 1], "study_file": "/x/s.journal",
            "scores": {"hand_tilt": {"half_deg": 10.0, "every_deg": 8.0}}}
    p = tmp_path / "r.toml"
    p.write_text(result_toml(values, prov))
    r = load_result(p)
    assert r["values"] == values and r["provenance"] == prov
    assert r["overrides"] == ["corrector:gains.c_walking=0.0123", "slope-estimator:walking.q_deg2=3.5e-05"]
    # a result that no longer fits the services (a renamed key) is refused, naming it
    p.write_text(result_toml({"corrector:gains.c_gone": 1.0}, prov))
    with pytest.raises(ConfigError, match="c_gone"):
        load_result(p)
    p.write_text('x = 1\n')
    with pytest.raises(ConfigError, match="not a robovie tune result"):
        load_result(p)


def test_fingerprint_follows_what_the_scores_depend_on():
    cfg = load_tune_config()
    f = fingerprint(cfg, [0, 1], [])
    assert f == fingerprint(dict(cfg, run=dict(cfg["run"], workers=1)), [0, 1], [])   # workers: same scores
    assert f != fingerprint(cfg, [0, 2], [])
    assert f != fingerprint(cfg, [0, 1], ["corrector:gains.c=0.1"])
    assert f != fingerprint(dict(cfg, objective=dict(cfg["objective"], slopes_deg=[4.0])), [0, 1], [])


class _FakeRunner:
    """Records the jobs (a unit test of the trial's order of work; the real runs are the
    integration test's)."""

    def __init__(self, flat_ok):
        self.flat_ok, self.jobs = flat_ok, []

    def map(self, fn, jobs):
        jobs = list(jobs)
        self.jobs += [(fn.__name__, j[:2]) for j in jobs]
        if fn.__name__ == "_flat_job":
            return [{"seed": j[0], "success": self.flat_ok, "lean_deg": 0.2, "cpu_s": 0.0} for j in jobs]
        return [{"family": j[0], "seed": j[1], "walked_deg": 6.0 + j[1], "cpu_s": 0.0} for j in jobs]


def test_a_trial_that_falls_on_flat_ground_runs_no_slope():
    from robovie.tune.study import evaluate
    cfg = load_tune_config()
    cfg["objective"]["families"] = ["incline_uphill", "hand_tilt"]
    r = _FakeRunner(flat_ok=False)
    out = evaluate({"corrector:gains.c_b": 0.5}, cfg, [0, 1], [], r)
    assert not out["feasible"] and out["constraints"]["flat_falls"] == 2 and out["families"] == {}
    assert {name for name, _ in r.jobs} == {"_flat_job"}
    r = _FakeRunner(flat_ok=True)
    out = evaluate({"corrector:gains.c_b": 0.5}, cfg, [0, 1], [], r)
    assert out["feasible"] and out["constraints"]["flat_falls"] == 0 and out["constraints"]["flat_lean_excess_deg"] < 0
    assert out["constraints"]["refused"] == 0
    assert sorted(j for name, j in r.jobs if name == "_curriculum_job") == [
        ("hand_tilt", 0), ("hand_tilt", 1), ("incline_uphill", 0), ("incline_uphill", 1)]
    assert out["families"]["hand_tilt"]["half_deg"] == 6.0 and out["families"]["hand_tilt"]["every_deg"] == 6.0
    assert out["score_deg"] == 6.0


def test_choices_reach_the_services_as_toml_literals(tmp_path):
    from robovie.stages.config import pipeline_configs
    from robovie.tune import override_text
    p = _write(tmp_path, '[[param]]\nkey = "slope-estimator:walking_cycle.enabled"\nchoices = [false, true]\n'
                         '[[param]]\nkey = "corrector:gains.before_slope_ready"\nchoices = ["wait", "orientation"]\n')
    space = load_space(load_tune_config(p))
    assert [q.choices for q in space] == [(False, True), ("wait", "orientation")]
    cfg = pipeline_configs([override_text(space[0].key, True), override_text(space[1].key, "orientation")])
    assert cfg["slope-estimator"]["walking_cycle"]["enabled"] is True
    assert cfg["corrector"]["gains"]["before_slope_ready"] == "orientation"
    assert space[1].clip("nonsense") == "wait" and space[1].clip("orientation") == "orientation"
    r = tmp_path / "r.toml"
    r.write_text(result_toml({space[0].key: True, space[1].key: "orientation", "corrector:gains.c": 0.07}, {"trial": 1}))
    back = load_result(r)
    assert back["values"] == {space[0].key: True, space[1].key: "orientation", "corrector:gains.c": 0.07}
    assert back["overrides"][:2] == ["slope-estimator:walking_cycle.enabled=true",
                                     'corrector:gains.before_slope_ready="orientation"']


def test_a_trial_the_services_refuse_runs_nothing():
    """c_r < c_b is refused by the corrector (§7.1.4: one arm does the roll): an infeasible
    trial, not a crash of the study."""
    from robovie.tune.study import evaluate
    r = _FakeRunner(flat_ok=True)
    out = evaluate({"corrector:gains.c_b": 1.2, "corrector:gains.c_r": 0.5}, load_tune_config(), [0], [], r)
    assert not out["feasible"] and out["constraints"]["refused"] == 1 and "c_r" in out["refused"]
    assert r.jobs == []


def test_enqueue_points_parse_against_the_space():
    """--enqueue's text: numbers for ranges, a choice as its literal or text; anything else, a
    key outside the space or a value outside its range is refused naming it."""
    from robovie.cli.tune import parse_point
    space = [Param("fusion:filter.tilt_beta_walking", 0.03, 0.8, True),
             Param("fusion:conditioning.walk_accel_comp", choices=(False, True)),
             Param("corrector:gains.before_slope_ready", choices=("wait", "orientation"))]
    assert parse_point("fusion:filter.tilt_beta_walking=0.3, fusion:conditioning.walk_accel_comp=true,"
                       "corrector:gains.before_slope_ready=\"orientation\"", space) == {
        "fusion:filter.tilt_beta_walking": 0.3, "fusion:conditioning.walk_accel_comp": True,
        "corrector:gains.before_slope_ready": "orientation"}
    for text, word in (("fusion:filter.tilt_beta_walking=0.9", "outside"), ("fusion:filter.tilt_beta_walking=x", "number"),
                       ("fusion:conditioning.walk_accel_comp=1", "outside"), ("corrector:gains.c=0.1", "not a key"),
                       ("fusion:filter.tilt_beta_walking", "expected"), ("", "no key")):
        with pytest.raises(ValueError, match=word):
            parse_point(text, space)


def test_a_resumed_study_draws_new_points(tmp_path):
    """The sampler is seeded by the trials the study holds: a second process on the same journal
    does not draw the first one's start-up points again (it did with one fixed seed: study s5's
    trials 7-8 were trials 1-2), and a fresh study with the same seed draws the same points."""
    from robovie.tune.study import Study
    cfg = load_tune_config(_write(tmp_path, '[sampler]\nenqueue_shipped = false\nn_startup_trials = 20\n'
                                            '[[param]]\nkey = "corrector:gains.c"\nlow = 0.01\nhigh = 0.2\n'
                                            '[[param]]\nkey = "corrector:gains.c_walking"\nlow = 0.003\nhigh = 0.2\n'))

    def run(journal, n):
        with Study(journal, cfg, [0], log=lambda _msg: None) as st:
            st.study.optimize(lambda t: st._objective(t, _FakeRunner(flat_ok=True)), n_trials=n)
            return [tuple(sorted(t.params.items())) for t in st.study.get_trials(deepcopy=False)]

    first = run(tmp_path / "a.journal", 2)
    both = run(tmp_path / "a.journal", 2)               # resumed: two more
    assert both[:2] == first and len(set(both)) == 4
    assert run(tmp_path / "b.journal", 2) == first      # reproducible from the seed
