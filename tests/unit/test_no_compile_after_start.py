"""Nothing is loaded or compiled on a service's real-time path after its start (issue 18,
robovie/jit.py).

A kernel is loaded (from numba's cache, or compiled) when it is first needed, so each
process loads only the entry points Python calls, and each class whose methods call
kernels loads them in its constructor. These tests build the stages as the services do,
in a fresh interpreter (a kernel some earlier test loaded would hide a late load here),
note what is loaded, then drive the steady state — standing and walking on a slope, a
slope reset, the physics body and the simulated IMU — and fail on any kernel loaded, or
anything compiled (numba's ``numba:compile`` event), after the start.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numba
import pytest

SRC = Path(__file__).resolve().parents[2] / "src"

pytestmark = pytest.mark.skipif(numba.config.DISABLE_JIT, reason="NUMBA_DISABLE_JIT=1: the kernels run as Python")

_DRIVE = r"""
import json, sys
import numba.core.event as ev
import robovie.jit as jit

compiled = []

class Compiles(ev.Listener):
    def on_start(self, event):
        compiled.append(event.data["dispatcher"].py_func.__qualname__)

    def on_end(self, event):
        pass

what = sys.argv[1]
if what == "physics":
    import numpy as np
    from robovie.physics.body import PhysicsBody
    from robovie.physics.mjcf import Floor, load_physics_config
    from robovie.robot_model import load_robot_model
    from robovie.sim.config import load_board_config
    from robovie.sim.imu_model import Vsix001Model
    from robovie.walk import load_walk
    model = load_robot_model()
    walk = load_walk("default", model=model)
    body = PhysicsBody(model, load_physics_config(), Floor.moving(),
                       tilt_fn=lambda t: (-0.05 * t, 0.02), hold_s=0.3)
    imu = Vsix001Model(load_board_config()["imu"], np.random.default_rng(0))
    built = list(jit.LOADED)
    ev.register("numba:compile", Compiles())
    samples = 0
    for k in range(1, 301):                      # 1.5 s: held, then free on a moving floor
        body.step(k * 0.005, walk.joints_deg_at(k * 0.005))
        samples += imu.convert(*body.imu_inputs()) is not None
    body.imu_height_m()
    ran = {"imu_samples": samples}
else:
    from robovie.stages.loop import ClosedLoop
    scenario, walk = {"standing": ("fixed:pitch_deg=8", "standing"),
                      "walking": ("fixed:pitch_deg=-6", "default")}[what]
    loop = ClosedLoop(scenario=scenario, walk=walk)
    built = list(jit.LOADED)
    ev.register("numba:compile", Compiles())
    rows = loop.run(5.0)                         # initialisation, the estimate ready, corrections
    loop.slope.commands()["reset"]({})           # `robovie slope reset`: initialised again
    loop.fusion.core.reset()
    after = loop.run(3.0)
    ran = {"ready": any(r.slope_ready for r in rows), "offsets": any(r.offsets_active for r in rows),
           "reset": not after[0].slope_ready, "rows": len(rows) + len(after)}
print(json.dumps({"built": built, "after": list(jit.LOADED), "compiled": compiled, "ran": ran}))
"""


def _drive(what: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(SRC))
    out = subprocess.run([sys.executable, "-c", _DRIVE, what], env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


# what each stage loads at its construction: the entry points its Python calls, no helper
ENTRY = {
    "fusion": {"robovie.fusion.core_kernel.process_k", "robovie.fusion.madgwick.filter_quat",
               "robovie.fusion.madgwick.filter_reset", "robovie.fusion.madgwick.filter_set_quat",
               "robovie.fusion.conditioning.mavg_reset", "robovie.fusion.conditioning.tilt_rate_reset",
               "robovie.fusion.conditioning.rest_reset"},
    "slope": {"robovie.slope.kernel.update_k", "robovie.slope.kernel.finish_k", "robovie.slope.kalman.kf_reset"},
    "imu": {"robovie.sim.imu_kernel.finite6_k", "robovie.sim.imu_kernel.convert_k"},
    "physics": {f"robovie.physics.body.{k}" for k in ("servo_ctrl_k", "height_k", "fall_k", "hand_k", "imu_sense_k")},
}


@pytest.mark.parametrize("what", ["standing", "walking"])
def test_the_closed_loop_stages_load_their_entry_points_at_start_and_nothing_after(what):
    r = _drive(what)
    assert r["ran"] == {"ready": True, "offsets": True, "reset": True, "rows": 1600}   # the path was driven
    assert r["compiled"] == []
    assert r["after"] == r["built"]                 # nothing loaded while running
    assert set(r["built"]) == ENTRY["fusion"] | ENTRY["slope"] | ENTRY["imu"]


def test_the_physics_body_and_the_imu_load_their_kernels_at_start_and_nothing_after():
    r = _drive("physics")
    assert r["ran"]["imu_samples"] >= 250
    assert r["compiled"] == []
    assert r["after"] == r["built"]
    assert set(r["built"]) == ENTRY["physics"] | ENTRY["imu"]


def test_a_first_call_with_other_types_is_a_type_error_and_compiles_nothing():
    """A kernel not yet loaded, called from Python with types it does not declare: it loads
    its declared signature and refuses the call, as a kernel compiled at import did."""
    code = ("import robovie.jit as jit\n"
            "from robovie.sim import imu_kernel as K\n"
            "assert K.finite6_k.signatures == []\n"
            "try:\n"
            "    K.finite6_k('a', 'b')\n"
            "except TypeError:\n"
            "    pass\n"
            "else:\n"
            "    raise SystemExit('no TypeError')\n"
            "import numpy as np\n"
            "assert K.finite6_k(np.zeros(3), np.ones(3)) and not K.finite6_k(np.zeros(3), np.full(3, np.nan))\n"
            "assert len(K.finite6_k.signatures) == 1 and not K.finite6_k._can_compile\n"
            "assert jit.LOADED == ['robovie.sim.imu_kernel.finite6_k'], jit.LOADED\n"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(SRC)),
                         capture_output=True, text=True, timeout=300)
    assert out.stdout.strip().splitlines()[-1:] == ["ok"], out.stderr[-2000:]


def test_loading_an_entry_point_loads_none_of_the_kernels_it_calls():
    """The helpers' code is in their callers' cached machine code: loading process_k (which
    runs the conditioning, the filter, the EKF) loads no helper of its own."""
    code = ("import json, robovie.jit as jit\n"
            "from robovie.fusion import core_kernel as K, madgwick, tilt_ekf\n"
            "jit.load(K.process_k)\n"
            "print(json.dumps([jit.LOADED, [len(k.signatures) for k in (madgwick.filter_update, madgwick._step_k,"
            " tilt_ekf._advance_kernel, K._filter_step)]]))")
    out = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=str(SRC)),
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    loaded, helpers = json.loads(out.stdout.strip().splitlines()[-1])
    assert loaded == ["robovie.fusion.core_kernel.process_k"]
    assert helpers == [0, 0, 0, 0]
