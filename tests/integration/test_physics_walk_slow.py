"""The default walk for 60 s on flat ground over every benchmark seed (issue 8).

Slow (about 5 s per seed): skipped unless ROBOVIE_SLOW=1; a skip is not a pass."""
import os

import pytest

from robovie.physics.lockstep import run_lockstep

SEEDS = range(6)
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(os.environ.get("ROBOVIE_SLOW") != "1", reason="slow: set ROBOVIE_SLOW=1")]


@pytest.mark.parametrize("seed", SEEDS)
def test_default_walk_60_s_on_flat_ground_without_falling(seed):
    s = run_lockstep("flat", seed, corrections=False, duration_s=60.0)
    assert not s.fell, f"fell at {s.fall_t_s:.1f} s"
    assert s.progress_m > 1.5            # forward, not in place (about 2.5 m nominal)
