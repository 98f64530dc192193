"""Offline orient command core."""
import argparse
import importlib.util
import math
import os
from pathlib import Path

import numpy as np
import pytest

from robovie.calibration import Calibration, save_calibration
from robovie.fusion import load_fusion_config
from robovie.cli.main import main as cli_main
from robovie.cli.orient import add_orient_arguments, orient_csv, run_orient


def write_phys(path, n=400, roll=0.3, pitch=-0.2, gz=0.0):
    t = np.arange(n) * 0.005
    up = [-math.sin(pitch), math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch)]
    rows = np.column_stack([t, np.zeros(n), np.zeros(n), np.full(n, gz), *(9.81 * np.array(up)[:, None] * np.ones(n))])
    np.savetxt(path, rows, delimiter=",", header="t,gx,gy,gz,ax,ay,az", comments="")


def read(path):
    with open(path) as fh:
        header = fh.readline().strip().split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


@pytest.mark.parametrize("mode", ["thesis", "projected", "full", "tilt"])
def test_orient_csv_static_tilt(tmp_path, mode):
    src, dst = tmp_path / "in.csv", tmp_path / "out.csv"
    write_phys(src)
    calls = []
    n = orient_csv(src, dst, mode=mode, beta=0.2, no_z_gyro=False, progress=lambda d, tot: calls.append((d, tot)))
    header, out = read(dst)
    assert n == 400 and header == ["t", "qw", "qx", "qy", "qz", "roll_deg", "pitch_deg"]
    assert np.allclose(np.linalg.norm(out[:, 1:5], axis=1), 1.0, atol=1e-6)
    assert out[-1, 5] == pytest.approx(math.degrees(0.3), abs=0.2)
    assert out[-1, 6] == pytest.approx(math.degrees(-0.2), abs=0.2)
    assert calls[-1] == (400, 400) and len(calls) > 10


def test_no_z_gyro_ignores_gz(tmp_path):
    src = tmp_path / "in.csv"
    write_phys(src, gz=2.0)
    # gyro only: β 0 and the fast initial ramp (filter.init_s, from β = beta_init) off
    cfg = load_fusion_config(overrides={"filter": {"init_s": 0.0}})
    orient_csv(src, tmp_path / "a.csv", mode="full", beta=0.0, no_z_gyro=True, config=cfg)
    orient_csv(src, tmp_path / "b.csv", mode="full", beta=0.0, no_z_gyro=False, config=cfg)
    _, a = read(tmp_path / "a.csv")
    _, b = read(tmp_path / "b.csv")
    assert np.allclose(a[:, 4], a[0, 4]) and not np.allclose(b[:, 4], b[0, 4])


def test_raw_counts_with_calibration_via_cli_helpers(tmp_path):
    cal = Calibration([0, 0, 0], [1000, 1000, 1000], [0, 0], [5, 5])
    save_calibration(cal, tmp_path / "cal.toml")
    n = 200
    # IMU axes: Z to the feet; level robot -> IMU z reads -1 g; a 32767 dropout mid-way
    acc = np.tile([0.0, 0.0, -1000.0], (n, 1))
    acc[50, 0] = 32767
    rows = np.column_stack([np.arange(n) * 0.005, acc, np.zeros((n, 2))])
    np.savetxt(tmp_path / "raw.csv", rows, delimiter=",", comments="",
               header="t,acc_x_counts,acc_y_counts,acc_z_counts,gyro_x_counts,gyro_y_counts")
    p = add_orient_arguments(argparse.ArgumentParser())
    args = p.parse_args([str(tmp_path / "raw.csv"), str(tmp_path / "out.csv"), "--raw",
                         "--calibration", str(tmp_path / "cal.toml"), "--quiet"])
    assert run_orient(args) == 0
    _, out = read(tmp_path / "out.csv")
    assert np.all(np.isfinite(out)) and np.max(np.abs(out[:, 5:7])) < 1e-6


def test_missing_columns_and_raw_without_calibration(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text("t,gx\n0,0\n")
    with pytest.raises(ValueError, match="missing columns"):
        orient_csv(src, tmp_path / "o.csv")
    write_phys(src)
    with pytest.raises(ValueError):
        orient_csv(src, tmp_path / "o.csv", raw=True)


# ---- robovie orient = the BROAD bench's configuration; a strict --config ---------------------

REPO = Path(__file__).resolve().parents[2]
# CI has a copy of shared/ beside the clone (../shared); BROAD_DIR overrides, as for the bench
BROAD = Path(os.environ.get("BROAD_DIR", REPO.parent / "shared" / "data" / "broad"))


def _bench():
    spec = importlib.util.spec_from_file_location("fusion_broad", REPO / "bench" / "fusion_broad.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _broad_trial(name):
    p = BROAD / f"{name}.npz"
    if not p.exists():
        if os.environ.get("CI"):
            pytest.fail(f"BROAD trial {p} missing in CI")
        pytest.skip(f"BROAD data not found at {p}")
    return p


@pytest.mark.parametrize("trial", ["21_undisturbed_fast_combined"])
def test_orient_full_on_broad_is_the_benchs_shipped_full(tmp_path, trial):
    """`robovie orient --mode full` (the real entry point, CSV in and out) gives the quaternions of
    bench/fusion_broad.py's headline `full` row on the same samples: rest detection, the gain
    ramp and the accelerometer low-pass on, as defaults.toml ships them."""
    bench = _bench()
    d = np.load(_broad_trial(trial))
    fs = float(d["sampling_rate"])
    # 21 s of the trial: 3 s of the rest before the first scored movement (rest detection
    # needs filter.rest_min_s), then the movement
    i0 = int(np.argmax(d["movement"] == 1)) - int(3 * fs)
    sl = slice(i0, i0 + 6000)
    t = np.arange(sl.start, sl.stop) / fs              # the bench's clock (trial time)
    gyr, acc = d["gyr"][sl].astype(float), d["acc"][sl].astype(float)
    n = len(t)
    src, dst = tmp_path / "broad.csv", tmp_path / "out.csv"
    np.savetxt(src, np.column_stack([t, gyr, acc]), delimiter=",", header="t,gx,gy,gz,ax,ay,az",
               comments="", fmt="%.17g")
    assert cli_main(["orient", str(src), str(dst), "--mode", "full", "--quiet"]) == 0
    _, out = read(dst)
    q_bench = bench.run_filter(t, gyr, acc, mode="full")
    assert out.shape == (n, 7)
    assert np.allclose(out[:, 1:5], q_bench, rtol=0.0, atol=2e-8)   # the CSV's 9 digits
    # ... and so the same figure to the printed digit
    truth, mov = d["quat"][sl].astype(float), d["movement"][sl]
    assert np.sum(mov == 1) > 1000
    rmse = bench.inclination_rmse_deg(q_bench, truth, mov)
    assert math.isfinite(rmse) and f"{bench.inclination_rmse_deg(out[:, 1:5], truth, mov):.2f}" == f"{rmse:.2f}"
    # the shipped features matter here: a bare filter (what orient ran before) is another figure
    bare = bench.run_filter(t, gyr, acc, mode="full", init_s=0.0, rest_gyro_rad_s=0.0, acc_lp_tau_s=0.0)
    assert np.max(np.abs(bare - q_bench)) > 1e-3


def test_orient_config_refuses_a_misspelt_key(tmp_path, capsys):
    src = tmp_path / "in.csv"
    write_phys(src)
    bad = tmp_path / "bad.toml"
    bad.write_text("[filter]\nbeta_stnding = 0.2\n")
    assert cli_main(["orient", str(src), str(tmp_path / "o.csv"), "--config", str(bad), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "filter.beta_stnding" in err and "unknown key" in err
    assert not (tmp_path / "o.csv").exists()
    wrong_type = tmp_path / "type.toml"
    wrong_type.write_text('[filter]\nbeta = "high"\n')
    assert cli_main(["orient", str(src), str(tmp_path / "o.csv"), "--config", str(wrong_type), "--quiet"]) == 2
    assert "filter.beta" in capsys.readouterr().err
    # a good file is applied: β from it reaches the filter (β 0 + no ramp: the level start stays)
    good = tmp_path / "good.toml"
    good.write_text("[filter]\nbeta = 0.0\ninit_s = 0.0\n")
    assert cli_main(["orient", str(src), str(tmp_path / "g.csv"), "--config", str(good), "--quiet",
                     "--mode", "projected"]) == 0
    _, out = read(tmp_path / "g.csv")
    assert np.allclose(out[:, 5], out[0, 5]) and abs(out[-1, 5] - math.degrees(0.3)) < 1e-6


@pytest.mark.parametrize("mode", ["thesis", "projected", "full", "tilt"])
def test_orient_runs_the_factory_filter_with_the_shipped_settings_in_every_mode(tmp_path, mode):
    """Every mode, not only tilt, gets every [filter] key (rest detection, the ramp, the low-pass)."""
    from robovie.fusion.factory import make_filter
    from robovie.fusion.settings import filter_settings
    src = tmp_path / "in.csv"
    write_phys(src, n=600, gz=0.3)
    rng = np.random.default_rng(4)
    _, rows = read(src)
    rows[:, 1:4] += rng.normal(0.0, 0.02, (len(rows), 3))      # a little gyro noise and bias
    rows[:, 1:3] += 0.01
    np.savetxt(src, rows, delimiter=",", header="t,gx,gy,gz,ax,ay,az", comments="", fmt="%.17g")
    assert cli_main(["orient", str(src), str(tmp_path / "o.csv"), "--mode", mode, "--quiet"]) == 0
    _, out = read(tmp_path / "o.csv")
    f = make_filter(filter_settings(mode=mode))
    q = np.array([f.update(r[0], r[1:4], r[4:7]) for r in rows])
    assert np.allclose(out[:, 1:5], q, rtol=0.0, atol=2e-8)
    bare = make_filter(filter_settings(mode=mode, init_s=0.0, rest_gyro_rad_s=0.0, acc_lp_tau_s=0.0))
    qb = np.array([bare.update(r[0], r[1:4], r[4:7]) for r in rows])
    assert np.max(np.abs(qb - q)) > 1e-6          # the shipped features do act on this input
