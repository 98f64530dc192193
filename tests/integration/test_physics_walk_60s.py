"""The default walk for 60 s on flat ground over every benchmark seed, corrections off and on
(issue 8: "the walk passes 60 s on flat ground for every seed").

Twelve deterministic lockstep runs (about 9 s each), run once for the module on both cores;
part of every test run (``-m "not slow"`` leaves them out locally)."""
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import pytest

from robovie.physics.lockstep import run_lockstep

SEEDS = range(6)
CASES = [(seed, corrections) for corrections in (False, True) for seed in SEEDS]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def walks():
    # spawn, not fork: this pytest process may hold Zenoh's threads from other tests
    with ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {case: pool.submit(run_lockstep, "flat", case[0], corrections=case[1], duration_s=60.0)
                   for case in CASES}
        return {case: f.result() for case, f in futures.items()}


@pytest.mark.parametrize("seed, corrections", CASES,
                         ids=[f"seed{s}-{'corrected' if c else 'uncorrected'}" for s, c in CASES])
def test_default_walk_60_s_on_flat_ground_without_falling(walks, seed, corrections):
    s = walks[(seed, corrections)]
    print(f"seed {seed}, corrections {'on' if corrections else 'off'}: "
          f"{s.progress_m:.2f} m, yaw up to {s.heading_max_deg:.0f}°")
    assert not s.fell, f"fell at {s.fall_t_s:.1f} s"
    # forward, not in place (about 2.8 m nominal in 60 s). The walk has no yaw control (no z
    # gyro): it curves, and progress is along the start heading. Corrected, seed 2 turns 102°
    # with the ankle-roll gyro damping (88° without) and makes 1.31 m (1.71 m), so the bound is
    # 1.0 m: a robot walking in place makes ~0
    assert s.progress_m > 1.0
