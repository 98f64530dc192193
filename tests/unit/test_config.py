"""Layered configuration: defaults → file → --set, refusing unknown keys and bad types."""
import pytest

from robovie.config import ConfigError, common_defaults, layered, parse_override

DEFAULTS = {"filter": {"beta": 0.1, "mode": "projected", "max_gap_s": 0.1, "window": 200,
                       "enabled": True, "axes": [1.0, 2.0]}}


def test_layers_apply_in_order(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[filter]\nbeta = 0.3\nmode = 'full'\n")
    cfg = layered(DEFAULTS, f, ["filter.beta=0.5", "filter.window=100"])
    assert cfg["filter"] == {"beta": 0.5, "mode": "full", "max_gap_s": 0.1, "window": 100,
                             "enabled": True, "axes": [1.0, 2.0]}
    assert DEFAULTS["filter"]["beta"] == 0.1  # defaults untouched


def test_int_is_accepted_for_float_and_coerced():
    assert layered(DEFAULTS, None, ["filter.beta=1"])["filter"]["beta"] == 1.0


@pytest.mark.parametrize("override,key", [
    ("filter.bta=0.2", "filter.bta"),
    ("filtre.beta=0.2", "filtre"),
    ("filter.beta='x'", "filter.beta"),
    ("filter.window=1.5", "filter.window"),
    ("filter.enabled=1", "filter.enabled"),
    ("filter.axes=['a']", "filter.axes[0]"),
    ("filter=3", "filter"),
])
def test_bad_overrides_name_the_key(override, key):
    with pytest.raises(ConfigError) as ei:
        layered(DEFAULTS, None, [override])
    assert ei.value.key == key


def test_unknown_key_in_file_is_refused(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[filter]\nbeta = 0.3\ngamma = 1\n")
    with pytest.raises(ConfigError, match="filter.gamma"):
        layered(DEFAULTS, f)


def test_broken_file_is_a_clear_error(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[filter\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        layered(DEFAULTS, f)
    with pytest.raises(ConfigError, match="not found"):
        layered(DEFAULTS, tmp_path / "missing.toml")


def test_override_values_are_toml_or_bare_strings():
    assert parse_override("a.b=3") == {"a": {"b": 3}}
    assert parse_override("a=hello") == {"a": "hello"}
    assert parse_override('a="x y"') == {"a": "x y"}
    with pytest.raises(ConfigError):
        parse_override("novalue")


def test_validate_hook_runs_on_the_result():
    def validate(cfg):
        if cfg["filter"]["beta"] <= 0:
            raise ConfigError("filter.beta", "must be > 0")
    with pytest.raises(ConfigError, match="filter.beta"):
        layered(DEFAULTS, None, ["filter.beta=-1"], validate)


def test_common_defaults_give_every_pipeline_process_a_distinct_slot():
    z = common_defaults()["zenoh"]
    assert z["mode"] == "peer"
    slots = z["slots"]
    assert len(set(slots.values())) == len(slots)
    for s in ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder"):
        assert s in slots
