"""The cores give today the numbers recorded in tests/golden (issue 18, point 4): fusion on
BROAD (tilt, full) and on the simulated walk, slope and corrector in the in-process
pipeline, one physics lockstep run. Floats within 1e-9 relative, everything else exact.
See tests/golden/traces.py (what each workload is, how to regenerate)."""
from __future__ import annotations

import pytest

import traces


@pytest.mark.parametrize("name", list(traces.workloads()))
def test_matches_golden_trace(name):
    if name.startswith("broad_") and not traces.BROAD_DIR.exists():
        pytest.fail(f"{traces.BROAD_DIR} (the BROAD development subset) is needed for {name}")
    got = traces.workloads()[name]()
    want = traces.load(name)
    diffs = traces.differences(got, want, name)
    assert not diffs, "\n".join(diffs)


def test_comparison_catches_a_change():
    """The comparison itself can fail: a 1e-8 relative change and a changed string are seen."""
    want = {"messages": [[1.0, "robovie/orient", {"quat_wxyz": [1.0, 0.0, 0.0, 0.0], "quality": "ok"}]]}
    moved = {"messages": [[1.0, "robovie/orient", {"quat_wxyz": [1.0 + 1e-8, 0.0, 0.0, 0.0], "quality": "ok"}]]}
    renamed = {"messages": [[1.0, "robovie/orient", {"quat_wxyz": [1.0, 0.0, 0.0, 0.0], "quality": "degraded"}]]}
    assert traces.differences(want, want) == []
    assert traces.differences(moved, want)
    assert traces.differences(renamed, want)
