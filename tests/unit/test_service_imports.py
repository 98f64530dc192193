"""What each process loads at its start (issue 18): what it runs on its real-time path, and
nothing it never calls.

Every service is started as often as the suite and a lab start pipelines, and a start's CPU
is mostly imports (bench/results/service_start.md): numba and a module's compiled kernels
cost ~0.6 s and more. So a process that runs no kernel must not import numba, and a
process that runs kernels must have them loaded before it reports ready — the entry points
its Python calls, loaded by its stage's constructor, and no other (robovie/jit.py). Each case runs in a fresh interpreter what the process runs
before its bus loop: its main module's imports and its stage built from its effective config.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / "src"

# a process that runs no kernel, records nothing, simulates no physics and plots nothing
HEAVY = ("numba", "scipy.linalg", "mujoco", "mcap", "matplotlib", "optuna")

_BUILD = """
import json, runpy, sys, importlib
name = sys.argv[1]
if name == "sim":
    from robovie.sim.factory import board_spec_from_config, build_board, sim_config
    build_board(board_spec_from_config(sim_config([])["sim"]))
else:
    runpy.run_path(sys.argv[2], run_name="service")      # the shell's imports, not its main()
    from robovie.stages.config import service_config
    if name == "recorder":
        from robovie.stages.recorder import calibration_text
        calibration_text("")                              # what the recorder stores at its start
    else:
        mod, cls = sys.argv[3].split(":")
        cfg = service_config(name, ['usb.backend="sim"'] if name == "usb-bridge" else [])
        getattr(importlib.import_module(mod), cls)(cfg)
jit = sys.modules.get("robovie.jit")
print(json.dumps([sorted(sys.modules), sorted(jit.LOADED) if jit else []]))
"""

STAGES = {"usb-bridge": "robovie.stages.bridge:BridgeStage", "fusion": "robovie.stages.fusion:FusionStage",
          "slope-estimator": "robovie.stages.slope:SlopeStage", "corrector": "robovie.stages.corrector:CorrectorStage",
          "recorder": "", "sim": ""}

# name: (must be loaded, must not be loaded)
EXPECT = {
    "usb-bridge": ((), HEAVY + ("robovie.fusion.pipeline",)),
    "corrector": (("robovie.corrector.corrector",), HEAVY),
    "recorder": (("mcap", "robovie.recorder.writer"),
                 tuple(m for m in HEAVY if m != "mcap") + ("robovie.fusion.pipeline", "robovie.recorder.offline",
                                                          "robovie.recorder.reader")),
    "fusion": (("numba", "robovie.fusion.core_kernel"),
               ("scipy.linalg", "mujoco", "mcap", "matplotlib", "optuna", "robovie.slope.kernel")),
    "slope-estimator": (("numba", "robovie.slope.kernel", "robovie.fsum_kernel"),
                        ("scipy.linalg", "mujoco", "mcap", "matplotlib", "optuna", "robovie.fusion.conditioning")),
    "sim": (("robovie.sim.imu_kernel",),
            ("scipy.linalg", "mujoco", "mcap", "matplotlib", "optuna", "robovie.fusion.conditioning",
             "robovie.slope.kernel")),
}


# the kernels each process loads at its start: what its Python calls (tests/unit/test_no_compile_after_start.py)
KERNELS = {
    "fusion": ["robovie.fusion.conditioning.mavg_reset", "robovie.fusion.conditioning.rest_reset",
               "robovie.fusion.conditioning.tilt_rate_reset", "robovie.fusion.core_kernel.process_k",
               "robovie.fusion.madgwick.filter_quat", "robovie.fusion.madgwick.filter_reset",
               "robovie.fusion.madgwick.filter_set_quat"],
    "slope-estimator": ["robovie.slope.kalman.kf_reset", "robovie.slope.kernel.finish_k", "robovie.slope.kernel.update_k"],
    "sim": ["robovie.sim.imu_kernel.convert_k", "robovie.sim.imu_kernel.finite6_k"],
}

_BUILT: dict[str, tuple[set[str], list[str]]] = {}


def _built(name: str) -> tuple[set[str], list[str]]:
    if name not in _BUILT:
        env = dict(os.environ, PYTHONPATH=str(SRC))
        argv = [sys.executable, "-c", _BUILD, name, str(REPO / "services" / name / "main.py"), STAGES[name]]
        out = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=300, cwd=REPO)
        assert out.returncode == 0, out.stderr[-2000:]
        mods, kernels = json.loads(out.stdout.strip().splitlines()[-1])
        _BUILT[name] = set(mods), kernels
    return _BUILT[name]


def _modules(name: str) -> set[str]:
    return _built(name)[0]


@pytest.mark.parametrize("name", list(EXPECT))
def test_a_process_loads_what_it_runs_and_not_what_it_never_calls(name):
    mods = _modules(name)
    need, never = EXPECT[name]
    assert [m for m in need if m not in mods] == []
    assert [m for m in never if m in mods] == []


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="NUMBA_DISABLE_JIT=1: the kernels run as Python")
@pytest.mark.parametrize("name", list(EXPECT))
def test_a_process_loads_the_kernels_its_python_calls_and_no_helper(name):
    assert _built(name)[1] == KERNELS.get(name, [])


def test_numba_is_imported_without_scipy_linalg_and_scipy_still_imports():
    code = ("import sys, robovie.jit, numba.np.arraymath as a\n"
            "assert 'scipy.linalg' not in sys.modules and a._HAVE_BLAS is False\n"
            "assert [m for m in ('scipy', 'yaml') if m in sys.modules] == []   # numba's version check, config file\n"
            "import scipy.linalg, yaml\n"
            "assert float(scipy.linalg.inv([[4.0]])[0][0]) == 0.25 and yaml.safe_load('a: 1') == {'a': 1}\n"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(SRC)),
                         capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "ok", out.stderr[-2000:]


def test_no_kernel_module_calls_the_numpy_functions_numbas_blas_probe_decides():
    """robovie.jit skips numba's BLAS probe, which only chooses how np.correlate and
    np.convolve compute their inner products: a kernel calling them would round otherwise."""
    kernels = [p for p in (SRC / "robovie").rglob("*.py") if "robovie.jit import" in p.read_text()]
    assert len(kernels) >= 8
    offending = [str(p.relative_to(SRC)) for p in kernels
                 if any(f"{m}.{f}" in p.read_text() for m in ("np", "numpy") for f in ("correlate", "convolve"))]
    assert offending == []


def test_the_bus_and_its_tools_import_no_numpy():
    """`robovie status`, `echo`, `hz` and the control commands speak the bus contract only:
    no numpy (~0.15 s of CPU per call), no numba."""
    code = ("import sys\n"
            "from robovie.cli.main import main\n"
            "for argv in (['status', '--timeout', '0'], ['slope', 'reset', '--help']):\n"
            "    try:\n"
            "        main(argv)\n"
            "    except SystemExit:\n"
            "        pass\n"
            "import robovie.bus.service, robovie.bus.tools, robovie.cli.bus_tools\n"
            "print(sorted(m for m in ('numpy', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(SRC)),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_the_live_view_loads_the_channel_layout_not_the_recorder():
    code = ("import sys, robovie.liveview.server\n"
            "print(sorted(m for m in ('numba', 'robovie.recorder.offline', 'robovie.recorder.reader',\n"
            "                         'robovie.recorder.writer', 'robovie.stages.pipeline') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(SRC)),
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"
