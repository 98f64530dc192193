"""Issue 16 part B, the smaller points: readable times in `robovie echo`, the keys a fusion
mode ignores (`robovie up --print-config`), the packaging metadata that installs without
setuptools' license deprecation warning, the tool sessions that take no port slot."""
from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from robovie.cli.bus_tools import fmt_time, is_time_field
from robovie.fusion.settings import FILTER_MODES, FilterSettings, ignored_keys

REPO = Path(__file__).resolve().parents[2]


def test_echo_prints_bus_times_as_iso_utc_with_ms_and_age():
    t = 1797514081.0344162          # what `echo` printed as t=1.798e+09
    assert fmt_time(t, t + 0.004) == "2026-12-17T13:28:01.034Z (4 ms old)"
    assert fmt_time(t, t + 12.5).endswith("(12.5 s old)")
    assert fmt_time(t, t - 2.0).endswith("(2.0 s AHEAD)")        # a clock ahead is visible
    assert fmt_time(0.0, t) == "0" and fmt_time(float("nan"), t) == "nan"
    assert is_time_field("t") and is_time_field("orient_t") and not is_time_field("roll_deg")


@pytest.mark.parametrize("mode", FILTER_MODES)
def test_every_ignored_key_is_a_filter_key_and_the_mode_s_own_keys_are_not_ignored(mode):
    names = {f.name for f in dataclasses.fields(FilterSettings)}
    ign = ignored_keys(mode)
    assert set(ign) <= names and "mode" not in ign
    if mode == "tilt":
        assert "beta" in ign and "tilt_beta_walking" not in ign
    else:
        assert "tilt_beta_walking" in ign and "beta" not in ign


def test_pyproject_license_is_an_spdx_string_with_its_file():
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())
    project = meta["project"]
    assert isinstance(project["license"], str)        # PEP 639: a table is deprecated in setuptools ≥ 77
    assert all((REPO / f).is_file() for f in project["license-files"])
    assert any("setuptools>=77" in r for r in meta["build-system"]["requires"])


def test_a_tool_session_listens_nowhere_and_connects_to_every_slot(monkeypatch):
    import json
    from robovie.bus.session import zenoh_config
    from robovie.config import common_defaults
    monkeypatch.setenv("ROBOVIE_ZENOH_PORT_BASE", "23000")
    z = common_defaults()["zenoh"]
    c = zenoh_config(z, None)
    assert json.loads(c.get_json("listen/endpoints")) == []
    assert len(json.loads(c.get_json("connect/endpoints"))) == len(z["slots"])


def test_a_tool_service_has_no_slot_and_its_own_bus_name():
    import os
    from robovie.bus.service import Service
    svc = Service("recorder", None, tool="record")
    assert svc.slot is None and svc.bus_name == f"record-{os.getpid()}" and svc.name == "recorder"


def test_a_replaced_program_s_health_is_its_process_and_what_its_consumers_receive():
    from robovie import bus
    from robovie.cli.up import Child, replaced_health

    class Proc:
        pid = 4242

        def __init__(self, rc):
            self.rc = rc

        def poll(self):
            return self.rc

    c = Child("fusion", ["python", "my_fusion.py"], {}, " [replaced: python my_fusion.py]", proc=Proc(None))
    status = {"slope-estimator": {"inputs": {bus.ORIENT: {"rate_hz": 199.6}}},
              "corrector": {"inputs": {bus.ORIENT: {"rate_hz": 198.0}}}}
    h = replaced_health(c, status, alive=False)
    assert "DOWN" not in h and "pid 4242" in h and "orient@200Hz" in h
    c.proc = Proc(1)
    assert replaced_health(c, status, alive=False).startswith("DOWN")
