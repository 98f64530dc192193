"""bench/slopes/run.py: ``--set`` overrides reach the stage configs, typos stop the sweep."""
import importlib.util
from pathlib import Path

import pytest

from robovie.config import ConfigError
from robovie.corrector import load_corrector_config

RUN = Path(__file__).resolve().parents[2] / "bench" / "slopes" / "run.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_slopes_run", RUN)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_set_overrides_reach_the_runs_stages_and_keep_the_rest():
    """The bench's --set texts are the one override dialect: the lockstep's stages get them."""
    from robovie.stages.config import pipeline_configs
    cfg = pipeline_configs(["corrector:gains.c_walking=0.02", "slope-estimator:walking.q_deg2=1e-4"])
    shipped = load_corrector_config()
    assert cfg["corrector"]["gains"]["c_walking"] == 0.02 != shipped["gains"]["c_walking"]
    assert cfg["corrector"]["gains"]["c_b"] == shipped["gains"]["c_b"]
    assert cfg["slope-estimator"]["walking"]["q_deg2"] == pytest.approx(1e-4)
    assert pipeline_configs([])["corrector"]["gains"] == shipped["gains"]


@pytest.mark.parametrize("bad, names", [("corrector:gains.c_walkin=0.02", "c_walkin"),
                                        ("bridge:bridge.rate_hz=100", "bridge"),
                                        ("slope:walking.q_deg2=1", "slope"),
                                        ("corrector.gains.c_walking=0.02", "SERVICE"),
                                        ("corrector:gains.c_walking=fast", "c_walking")])
def test_set_refuses_unknown_services_keys_and_types(bench, bad, names):
    with pytest.raises(ConfigError, match=names):
        bench.check_overrides([bad])


def test_a_bad_set_exits_before_any_run(bench, capsys):
    with pytest.raises(SystemExit) as e:
        bench.main(["--set", "corrector:gains.nope=1", "--out", "/nonexistent/never-written"])
    assert e.value.code == 2
    assert "nope" in capsys.readouterr().err


def test_limits_tell_a_fall_while_standing_from_one_at_the_walk_start(bench):
    def run(slope, t, pitch, roll):
        return {"family": "incline_uphill", "mode": "on", "slope_deg": slope, "success": t is None,
                "fall_t_s": t, "fall_pitch_deg": pitch, "fall_roll_deg": roll, "heading_max_deg": 3.0,
                "slope_err_pitch_deg": 1.0, "slope_err_roll_deg": 0.5, "progress_m": 0.0 if t else 0.8}
    runs = [run(10.5, -4.4, -54.0, 2.0), run(10.5, 2.5, -3.0, 52.0), run(11.0, -4.3, 1.0, 50.0),
            run(11.0, 12.0, 1.0, -50.0), run(10.5, None, 0.0, 0.0), run(14.0, 1.0, -50.0, 0.0)]
    text = bench._limits("incline_uphill", "on", runs, level_half=20, step=0.5)   # above 10°, ≤ 12°
    assert "before the walk, standing erect 2/4" in text
    assert "at the walk start (0-3 s) 1/4" in text
    # roll + = left side up (robovie.frames): the robot went over to its right
    assert "fell to the right 2/4" in text and "fell to the left 1/4" in text and "fell backward 1/4" in text


def test_seed_sets_by_name_or_list(bench):
    from robovie.tune import seed_sets
    sets = seed_sets()                          # the sets robovie tune and the bench share
    assert bench.parse_seeds is __import__("robovie.tune").tune.parse_seeds    # one parser
    assert bench.parse_seeds("tuning", sets) == list(range(16))
    assert bench.parse_seeds("validation", sets) == list(range(100, 116))
    assert not set(sets["tuning"]) & set(sets["validation"])          # tuning never sees a validation seed
    assert bench.parse_seeds("0,1,2", sets) == [0, 1, 2]
    assert bench.parse_seeds("100-103,1,100", sets) == [100, 101, 102, 103, 1]
    for bad in ("tunning", "3-1", "-2", "", "1.5"):
        with pytest.raises(ValueError):
            bench.parse_seeds(bad, sets)


def test_a_bad_seed_set_exits_before_any_run(bench, capsys):
    with pytest.raises(SystemExit) as e:
        bench.main(["--seeds", "validaton", "--out", "/nonexistent/never-written"])
    assert e.value.code == 2 and "validaton" in capsys.readouterr().err


def _drive(search, rate_of):
    seen = []
    while (level := search.propose()) is not None:
        seen.append(level)
        search.rate[level] = rate_of(level)
    return seen


def test_the_search_finds_every_seed_75_and_half_thresholds(bench):
    # success share falls with the level: 1.0 up to 10, 0.75 to 14, 0.5 to 17, then 0.25
    def rate(k):
        return 1.0 if k <= 10 else 0.75 if k <= 14 else 0.5 if k <= 17 else 0.25
    s = bench.Search("incline_uphill", "on", max_level=32)
    _drive(s, rate)
    assert s.done == {"half": 17, "q75": 14, "all": 10}


def test_a_slope_grid_evaluates_only_its_slopes(bench):
    s = bench.Search("incline_uphill", "on", max_level=32, grid=[12, 4])
    seen = _drive(s, lambda k: {0: 1.0, 4: 0.75, 12: 0.5}[k])
    assert sorted(seen) == [0, 4, 12]
    assert s.done == {"half": 12, "q75": 4, "all": 0}
    s = bench.Search("incline_uphill", "on", max_level=32, grid=[4, 8])    # a pass above a failure is not counted
    _drive(s, lambda k: {0: 1.0, 4: 0.25, 8: 1.0}[k])
    assert s.done == {"half": 0, "q75": 0, "all": 0}


def test_a_rerun_keeps_the_hand_written_head_of_its_md(bench, tmp_path):
    """slopes.md's targets table is written by hand between the kept markers: a re-run of the
    bench writing the same <out>.md puts that block back above the regenerated table (and a
    file without the markers, or none, gives nothing to keep)."""
    md = tmp_path / "slopes.md"
    assert bench.kept_head(md) == []
    md.write_text("# old\n\nintro\n" + bench.KEPT_BEGIN + "\n| target | met |\n" + bench.KEPT_END + "\nold table\n")
    head = bench.kept_head(md)
    assert head[0] == bench.KEPT_BEGIN and head[-2] == bench.KEPT_END and "| target | met |" in head
    assert "old table" not in "\n".join(head) and "intro" not in "\n".join(head)
    md.write_text("# old\n" + bench.KEPT_END + "\n" + bench.KEPT_BEGIN + "\n")      # out of order: nothing
    assert bench.kept_head(md) == []
    shipped = bench.kept_head(Path(bench.__file__).resolve().parents[2] / "bench/results/slopes.md")
    assert any("Against issue 19's targets" in line for line in shipped)
