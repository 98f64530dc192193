"""bench/slopes/compare.py: the side-by-side table of bench runs (bench/results/terms.md)."""
import gzip
import importlib.util
import json
from pathlib import Path

COMPARE = Path(__file__).resolve().parents[2] / "bench" / "slopes" / "compare.py"


def _mod():
    spec = importlib.util.spec_from_file_location("bench_slopes_compare", COMPARE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(seed, slope, fell, success, fall_t=None, pitch=0.0, roll=0.0):
    return {"family": "incline_sideways", "slope_deg": slope, "mode": "on", "seed": seed, "fell": fell,
            "success": success, "fall_t_s": fall_t, "fall_pitch_deg": pitch, "fall_roll_deg": roll,
            "torso_roll_max_deg": 4.0 + seed, "torso_pitch_max_deg": 2.0, "tilt_rms_deg": 1.0, "progress_m": 0.5}


def test_counts_falls_and_medians_per_scenario(tmp_path, capsys):
    data = {"runs": [_run(0, 0.0, False, True), _run(1, 0.0, True, False, 1.72, roll=-40.0),
                     _run(0, 10.0, True, False, -0.5, pitch=-45.0), _run(1, 10.0, False, True)]}
    p = tmp_path / "a.json.gz"
    p.write_bytes(gzip.compress(json.dumps(data).encode()))
    assert _mod().main([f"x={p}", "--md", str(tmp_path / "t.md")]) == 0
    text = (tmp_path / "t.md").read_text()
    assert "| flat | 0° | x | 1/2 | 1(1.7L) | 4.0° |" in text            # to the left, walking; median of the walked
    assert "| incline_sideways | 10° | x | 1/2 | 0(sB) | 5.0° |" in text   # backward, standing
