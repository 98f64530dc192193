"""``robovie sim-run`` (issue 18): one summary from run_lockstep, the function the slope
benchmark calls; its --set goes through the one config loader."""
import json

import pytest

from robovie.cli.main import main
from robovie.physics.lockstep import run_lockstep

KEYS = {"fell", "fall_cause", "progress_m", "sim_s", "wall_s", "rt_factor", "build_s", "loop_rt_factor", "torso_pitch_mean_deg",
        "torso_pitch_max_deg", "torso_roll_mean_deg", "torso_roll_max_deg"}


def _json_run(capsys, *argv):
    assert main(["sim-run", *argv, "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    return json.loads(lines[0])


def test_physics_json_summary_is_the_lockstep_run(capsys):
    d = _json_run(capsys, "--sim", "physics", "--scenario", "incline_uphill", "--slope", "4", "--seed", "1",
                  "--duration", "1.0")
    assert KEYS <= set(d)
    s = run_lockstep("incline_uphill", 1, slope_deg=4.0, corrections=True, duration_s=1.0).sim_run_summary()
    assert d["scenario"] == {"kind": "fixed", "pitch_deg": -4.0, "roll_deg": 0.0}
    for k in ("fell", "progress_m", "sim_s", "torso_pitch_mean_deg", "torso_roll_max_deg"):
        assert d[k] == s[k], k                      # deterministic per seed: the same run
    assert d["sim_s"] == pytest.approx(4.0 + 0.5 + 1.0)   # stand + blend (config/sim.toml) + walk
    assert d["rt_factor"] == pytest.approx(d["sim_s"] / d["wall_s"])
    assert 0.0 < d["build_s"] < d["wall_s"]           # the start, then the loop
    assert d["loop_rt_factor"] == pytest.approx(d["sim_s"] / (d["wall_s"] - d["build_s"]))
    assert d["loop_rt_factor"] > d["rt_factor"]
    assert d["fell"] is False and d["fall_cause"] is None and d["progress_m"] > 0.0


def test_kinematic_run_has_no_progress_and_reads_the_plane(capsys):
    d = _json_run(capsys, "--sim", "kinematic", "--scenario", "incline_sideways", "--slope", "8",
                  "--corrections", "off", "--duration", "0.5")
    assert d["progress_m"] is None and d["fell"] is False
    assert d["torso_roll_mean_deg"] == pytest.approx(8.0, abs=1.0)   # uncorrected: the torso on the plane


def test_a_fall_is_named(capsys):
    s = run_lockstep("incline_uphill", 0, slope_deg=6.0, duration_s=1.0)
    s.fell, s.fall_t_s, s.extra["fall_pitch_deg"], s.extra["fall_roll_deg"] = True, -0.5, -40.0, 3.0
    assert s.fall_cause() == "fell backward (standing, before the walk)"
    s.fall_t_s, s.extra["fall_roll_deg"] = 2.0, 50.0
    assert s.fall_cause() == "fell to the right (walking)"


@pytest.mark.parametrize("bad", ["corrector:gains.c_walkin=0.02", "slope:walking.q_deg2=1"])
def test_a_bad_set_exits_2_before_running(capsys, bad):
    assert main(["sim-run", "--set", bad, "--json"]) == 2
    err = capsys.readouterr()
    assert err.out == "" and "--set" in err.err and len(err.err.strip().splitlines()) == 1


def test_hold_is_the_sim_config_hold_and_a_bad_one_exits_2(capsys):
    # --hold S = config/sim.toml's hold_s (shipped 3 s): 12° uphill, seed 2 of the randomised robot falls standing without the
    # hand (fall_t_s < 0: before the walk), not while the hand holds it
    bare = _json_run(capsys, "--scenario", "incline_uphill", "--slope", "12", "--seed", "2", "--robot", "randomised",
                     "--duration", "0.5", "--hold", "0")
    held = _json_run(capsys, "--scenario", "incline_uphill", "--slope", "12", "--seed", "2", "--robot", "randomised",
                     "--duration", "0.5", "--hold", "3")
    assert bare["fell"] and bare["fall_t_s"] < 0.0
    assert held["fall_t_s"] is None or held["fall_t_s"] > 0.0
    s = run_lockstep("incline_uphill", 2, slope_deg=12.0, duration_s=0.5, robot="randomised",
                     sim_overrides=["sim.hold_s=3.0"]).sim_run_summary()
    assert s["torso_pitch_mean_deg"] == held["torso_pitch_mean_deg"]
    assert main(["sim-run", "--hold", "-1", "--json"]) == 2
    err = capsys.readouterr()
    assert err.out == "" and "--hold" in err.err
