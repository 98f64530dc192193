"""bench/slopes/plot_compare.py: success rates per scenario, mode and slope from run.py's runs,
and the plot written from two files and a mode picked out of one."""
import importlib.util
import json
from pathlib import Path

HERE = Path(__file__).resolve().parents[2] / "bench" / "slopes"


def _mod():
    spec = importlib.util.spec_from_file_location("bench_plot_compare", HERE / "plot_compare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(fam, mode, slope, ok):
    return {"family": fam, "mode": mode, "slope_deg": slope, "success": ok}


RUNS = [_run("incline_uphill", "on", 0.0, True), _run("incline_uphill", "on", 0.0, True),
        _run("incline_uphill", "on", 10.0, True), _run("incline_uphill", "on", 10.0, False),
        _run("hand_tilt", "on", 10.0, False), _run("hand_tilt", "off", 10.0, False),
        _run("incline_uphill", "off", 10.0, True)]


def test_rates_per_family_mode_and_slope():
    m = _mod()
    c = m.curves(RUNS, None)
    assert c[("incline_uphill", "on")] == {0.0: 1.0, 10.0: 0.5}
    assert c[("hand_tilt", "on")] == {10.0: 0.0} and c[("incline_uphill", "off")] == {10.0: 1.0}
    assert set(m.curves(RUNS, "off")) == {("hand_tilt", "off"), ("incline_uphill", "off")}


def test_the_plot_is_written(tmp_path):
    m = _mod()
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"runs": RUNS}))
    b.write_text(json.dumps({"runs": [_run("hand_tilt", "on", 10.0, True)]}))
    out = tmp_path / "p.png"
    assert m.main([f"before={a}:on", f"after={b}", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"\x89PNG"
