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


def test_set_overrides_one_key_and_keeps_the_rest(bench):
    cfg = bench.stage_configs(["corrector.gains.c_walking=0.02", "slope.walking.q_deg2=1e-4"])
    assert sorted(cfg) == ["corrector", "slope"]
    shipped = load_corrector_config()
    assert cfg["corrector"]["gains"]["c_walking"] == 0.02 != shipped["gains"]["c_walking"]
    assert cfg["corrector"]["gains"]["c_b"] == shipped["gains"]["c_b"]
    assert cfg["slope"]["walking"]["q_deg2"] == pytest.approx(1e-4)
    assert bench.stage_configs([]) == {}


@pytest.mark.parametrize("bad, names", [("corrector.gains.c_walkin=0.02", "c_walkin"),
                                        ("bridge.rate_hz=100", "bridge"),
                                        ("corrector.gains.c_walking=fast", "c_walking")])
def test_set_refuses_unknown_stages_keys_and_types(bench, bad, names):
    with pytest.raises(ConfigError, match=names):
        bench.stage_configs([bad])


def test_a_bad_set_exits_before_any_run(bench, capsys):
    with pytest.raises(SystemExit) as e:
        bench.main(["--set", "corrector.gains.nope=1", "--out", "/nonexistent/never-written"])
    assert e.value.code == 2
    assert "nope" in capsys.readouterr().err
