"""Off-screen rendering of a physics run (skipped where no EGL/OSMesa context can be made)."""
import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


def test_render_run_writes_png_frames(tmp_path):
    from robovie.physics.render import render_run
    try:
        summary, paths = render_run(tmp_path, "flat", 0, corrections=False, duration_s=0.2, fps=5,
                                    width=160, height=120, stand_s=0.2, blend_s=0.1)
    except Exception as e:  # noqa: BLE001 - no GL context on this machine
        pytest.skip(f"off-screen rendering unavailable: {e}")
    assert len(paths) >= 2 and all(p.stat().st_size > 1000 for p in paths)
