"""FusionCore's compiled per-sample kernel (robovie.fusion.core_kernel, issue 18).

process_batch (the offline entry, one compiled loop) gives what process (the live API, one
kernel call per dict) gives, sample for sample and bit for bit, on awkward input; the
pieces that must round as the Python / numpy of before did, do.
"""
import math
import os
from pathlib import Path

import numba
import numpy as np
import pytest

from robovie import jit
from robovie.fusion import core_kernel, load_fusion_config
from robovie.fusion.conditioning import mat3_vec, ring_fsum
from robovie.fusion.pipeline import ACC_KEYS, GYRO_KEYS, QUALITIES, FusionCore
from robovie.stages.fusion import load_calibration_or_default

BROAD_DIR = Path(os.environ.get("BROAD_DIR", Path(__file__).resolve().parents[2].parent / "shared" / "data" / "broad"))
KEYS = ("t",) + ACC_KEYS + GYRO_KEYS


def _sim_counts(seconds=6.0):
    """The kinematic simulated board walking on 6°: its raw IMU samples (counts)."""
    from robovie import bus
    from robovie.stages.loop import ClosedLoop
    loop = ClosedLoop(scenario="fixed:pitch_deg=6", walk="default", overrides=[], seed=0)
    rows = []
    loop.pipeline.taps.append(
        lambda t, key, msg, payload: rows.append([msg[k] for k in KEYS]) if key == bus.IMU_RAW else None)
    loop.run(seconds)
    return np.array(rows, dtype=float)


def _perturbed(rows, seed=5):
    """Dropouts (32767), zero axes, ADC-rail reads, gaps (substeps and re-initialisations),
    repeated and backward times, non-finite times."""
    rng = np.random.default_rng(seed)
    p = rows.copy()
    n = len(p)
    for i in rng.choice(n, n // 40, replace=False):
        p[i, rng.integers(1, 6)] = 32767.0
    for i in rng.choice(n, n // 50, replace=False):
        p[i, rng.integers(1, 4)] = 0.0
    for i in rng.choice(n, 10, replace=False):
        p[i, rng.integers(1, 6)] = rng.choice([-2048.0, 2047.0])
    shift = np.zeros(n)
    for i in rng.choice(np.arange(10, n), 10, replace=False):
        shift[i:] += rng.choice([0.02, 0.045, 0.3, 0.09])
    t = p[:, 0] + shift
    for i in rng.choice(np.arange(10, n), 5, replace=False):
        t[i] = t[i - 1]
    for i in rng.choice(np.arange(10, n), 3, replace=False):
        t[i] = t[i - 1] - 0.01
    for i in rng.choice(np.arange(10, n), 4, replace=False):
        t[i] = math.nan
    p[:, 0] = t
    p[:25, 3] = 0.0          # zero-Z dropouts at the start
    return p


def _broad_counts():
    """BROAD trial 01 (15 s) as VS-IX001 counts: 1 g = 1000 counts on the board's axes, the
    gyro's angular acceleration (deg/s², 5 deg/s² per count)."""
    path = BROAD_DIR / "01_undisturbed_slow_rotation_A.npz"
    if not path.exists():
        pytest.fail(f"{path} (the BROAD development subset) is needed")
    d = np.load(path)
    fs = float(d["sampling_rate"])
    m = int(15 * fs)
    acc = d["acc"][:m] / 9.81 * 1000.0
    gyr = np.degrees(d["gyr"][:m])
    t = np.arange(m) / fs
    aa = np.gradient(gyr[:, :2], t, axis=0) / 5.0
    return np.column_stack([t, acc[:, 1], acc[:, 0], -acc[:, 2], aa[:, 1], aa[:, 0]])


def _per_sample(core, rows):
    outs = [core.process(dict(zip(KEYS, r.tolist()))) for r in rows]
    return {"quat_wxyz": np.array([o["quat_wxyz"] for o in outs]),
            "roll_deg": np.array([o["roll_deg"] for o in outs]),
            "pitch_deg": np.array([o["pitch_deg"] for o in outs]),
            "gyro_rad_s": np.array([[o["gyro_x_rad_s"], o["gyro_y_rad_s"]] for o in outs]),
            "quality": [str(o["quality"]) for o in outs],
            "drops": np.array([[o["drops"][k] for k in ACC_KEYS + GYRO_KEYS] for o in outs], dtype=float)}


@pytest.fixture(scope="module")
def sim_rows():
    return _sim_counts()


@pytest.mark.parametrize("source", ["sim", "sim_perturbed", "broad"])
@pytest.mark.parametrize("overrides", [{}, {"filter": {"mode": "full"}}, {"bias": {"mode": "walking"}},
                                       {"filter": {"mode": "projected", "gravity_rate_gain": 0.5}}],
                         ids=["tilt", "full", "tilt_walking", "projected"])
def test_batch_is_the_per_sample_path_bit_for_bit(source, overrides, sim_rows):
    rows = {"sim": lambda: sim_rows, "sim_perturbed": lambda: _perturbed(sim_rows), "broad": _broad_counts}[source]()
    cal = load_calibration_or_default(None)
    live = _per_sample(FusionCore(cal, config=load_fusion_config(overrides=overrides)), rows)
    core = FusionCore(cal, config=load_fusion_config(overrides=overrides))
    # in uneven chunks: the state carries over between calls
    parts = [core.process_batch(c[:, 0], c[:, 1:4], c[:, 4:6]) for c in np.array_split(rows, [7, 400, 401])]
    batch = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    for k in ("quat_wxyz", "roll_deg", "pitch_deg", "gyro_rad_s", "drops"):
        assert np.array_equal(batch[k], live[k]), k
    assert [str(QUALITIES[c]) for c in batch["quality"]] == live["quality"]
    qualities = set(live["quality"])
    if source == "sim_perturbed":     # the awkward input reached every branch it was meant to
        assert {"dropped_sample", "reinitialised", "rejected", "ok"} <= qualities
        assert live["drops"][-1].sum() > 0
    else:
        assert "ok" in qualities


def test_process_batch_refuses_mismatched_arrays():
    core = FusionCore(load_calibration_or_default(None))
    with pytest.raises(ValueError, match="acc_counts"):
        core.process_batch(np.zeros(3), np.zeros((3, 2)), np.zeros((3, 2)))


def test_the_torso_mapping_rounds_as_numpy_matmul():
    """mat3_vec writes the product in the order numpy's BLAS (OpenBLAS dgemv) rounds it here:
    with plain floats the golden traces' closed loop in mode full drifts past 1e-9. If this
    fails on another machine, its BLAS sums in another order (and tests/golden will say so)."""
    rng = np.random.default_rng(0)
    for _ in range(2000):
        M = rng.normal(size=(3, 3))
        v = rng.normal(size=3) * 1000.0
        assert mat3_vec(M.reshape(9), *v.tolist()) == tuple((M @ v).tolist())


def test_ring_fsum_is_math_fsum():
    rng = np.random.default_rng(1)
    buf = rng.normal(size=(37, 2)) * 10.0 ** rng.integers(-8, 8, size=(37, 2))
    for newest, count in ((36, 37), (5, 20), (0, 1), (10, 0)):
        rows = [(newest - j) % 37 for j in range(count)]
        assert ring_fsum(buf, newest, count, 1, 37, False) == math.fsum(buf[rows, 1])
        assert ring_fsum(buf, newest, count, 0, 37, True) == math.fsum(x * x for x in buf[rows, 0])


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="NUMBA_DISABLE_JIT=1: the kernels run as Python")
def test_the_core_kernels_have_one_signature_and_running_compiles_nothing(sim_rows):
    kernels = (core_kernel.process_k, core_kernel.process_batch_k)
    core = FusionCore(load_calibration_or_default(None))       # loads process_k (robovie/jit.py)
    jit.load(core_kernel.process_batch_k)                      # offline: loaded at its first call
    assert [len(k.signatures) for k in kernels] == [1, 1]
    rows = _perturbed(sim_rows[:600])
    for r in rows:
        core.process(dict(zip(KEYS, r.tolist())))
    core.process_batch(rows[:, 0], rows[:, 1:4], rows[:, 4:6])
    assert [len(k.signatures) for k in kernels] == [1, 1]


def test_the_compiled_heading_removal_is_frames_remove_heading_bit_for_bit():
    """madgwick's compiled copy (robovie.frames stays numba-free) and frames.remove_heading."""
    from robovie.frames import remove_heading
    from robovie.fusion.madgwick import _remove_heading_k
    rng = np.random.default_rng(2)
    qs = rng.normal(size=(5000, 4))
    qs[:5, 0] = qs[:5, 3] = 0.0                     # the 180° swings
    for q in qs:
        assert _remove_heading_k(*q.tolist()) == tuple(remove_heading(q).tolist())


def test_a_parameter_set_after_construction_is_refused_not_ignored():
    """The kernels read their parameters from arrays filled at construction: a later
    assignment would silently change nothing, so it is an error (β and q stay settable)."""
    from robovie.fusion.factory import make_filter
    from robovie.fusion.settings import filter_settings
    core = FusionCore(load_calibration_or_default(None))
    with pytest.raises(AttributeError, match="max_step_s"):
        core.max_step_s = 0.0
    f = make_filter(filter_settings(mode="tilt"))
    with pytest.raises(AttributeError, match="acc_noise"):
        f.acc_noise = 0.5
    f.beta = 0.2
    f.q = (1.0, 0.0, 0.0, 0.0)
    assert f.beta == 0.2
