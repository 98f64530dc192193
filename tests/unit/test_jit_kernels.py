"""The compiled kernels (robovie/jit.py, issue 18): one declared signature, loaded once, never
compiled for another.

Each kernel declares one explicit signature and is loaded (from the cache, or compiled) when
first needed — its class's constructor at a service's start, a caller's compilation, a call;
running every filter mode over awkward input (gaps, no accelerometer, a zero sample, NaN gyro,
a huge rate) must not add a second compilation — nothing is compiled on the real-time path —
and the results stay finite unit quaternions. (tests/unit/test_no_compile_after_start.py: what
each service loads at its start, and nothing after.)
"""
import math
from pathlib import Path

import numba
import numpy as np
import pytest

from robovie import jit
from robovie.fusion import madgwick, tilt, tilt_ekf
from robovie.fusion.factory import make_filter
from robovie.fusion.settings import FILTER_MODES, filter_settings

KERNELS = {"tilt._advance_kernel": tilt._advance_kernel, "tilt._project": tilt._project,
           "tilt._rodrigues": tilt._rodrigues, "tilt._tangent_basis": tilt._tangent_basis,
           "madgwick._step_full_k": madgwick._step_full_k, "madgwick._step_thesis_k": madgwick._step_thesis_k,
           "madgwick._normalise4_k": madgwick._normalise4_k, "madgwick._gyro_rate_k": madgwick._gyro_rate_k,
           "madgwick.filter_update": madgwick.filter_update, "madgwick.filter_batch": madgwick.filter_batch,
           "madgwick._step_k": madgwick._step_k, "madgwick._remove_heading_k": madgwick._remove_heading_k,
           "tilt_ekf._project_into": tilt_ekf._project_into}


def _signatures():
    return {name: list(k.signatures) for name, k in KERNELS.items()}


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="NUMBA_DISABLE_JIT=1: the kernels run as Python")
def test_every_kernel_loads_its_one_signature_and_can_compile_no_other():
    jit.load(*KERNELS.values())
    assert {n: len(s) for n, s in _signatures().items()} == {n: 1 for n in KERNELS}
    assert [n for n, k in KERNELS.items() if k._can_compile] == []
    with pytest.raises(TypeError):
        tilt._rodrigues("not", "a", "float", "dt")
    assert len(tilt._rodrigues.signatures) == 1


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="NUMBA_DISABLE_JIT=1: the kernels run as Python")
@pytest.mark.parametrize("mode", FILTER_MODES)
def test_running_a_filter_compiles_nothing_more(mode):
    jit.load(*KERNELS.values())
    before = _signatures()
    f = make_filter(filter_settings(mode=mode))
    rng = np.random.default_rng(3)
    t = 0.0
    for i in range(400):
        t += 0.005 if i % 97 else 0.4                          # a gap now and then: re-initialisation
        gyro = rng.normal(0.0, 0.3, 3)
        acc = np.array([0.3, -0.2, 9.7]) + rng.normal(0.0, 0.5, 3)
        if i % 50 == 7:
            acc = np.zeros(3)                                   # no correction
        if i % 61 == 5:
            gyro = np.array([math.nan, 0.0, 0.0])              # rejected
        if i % 83 == 11:
            gyro = np.array([40.0, -35.0, 0.0])                # a violent rate
        q = f.update(t, gyro, acc)
        assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-9
    assert _signatures() == before


_FMA_CASES = [(0.1, 10.0, -1.0), (1e308, 10.0, 0.0), (-1e308, 10.0, 1.0), (1.0 / 3.0, 3.0, -1.0),
              (2.0 ** -1074, 0.5, 0.0), (math.inf, 0.0, 1.0), (1.5, -2.25, math.nan)]


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="compares against the compiled fma")
def test_fma_rounds_once_compiled_and_interpreted_alike():
    """robovie.jit.fma is LLVM's fma in a kernel and exact rationals under NUMBA_DISABLE_JIT=1
    (the kernels' one source runs interpreted): the same bits, not a * b + c rounded twice."""
    import json
    import os
    import subprocess
    import sys

    @numba.njit
    def compiled(a, b, c):
        return jit.fma(a, b, c)

    want = [repr(compiled(*c)) for c in _FMA_CASES]
    assert want[0] != repr(0.1 * 10.0 - 1.0)            # the case tells one rounding from two
    code = ("import json, math, sys\nfrom robovie.jit import fma\n"
            f"print(json.dumps([repr(fma(*c)) for c in {_FMA_CASES!r}]))").replace("inf", "math.inf").replace(
                "nan", "math.nan")
    src = str(Path(__file__).resolve().parents[2] / "src")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=src))
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout) == want
