"""Off-screen rendering of a physics run, in a fresh process (MuJoCo picks its GL backend
from MUJOCO_GL at import). Skipped where no EGL context can be made."""
import os
import subprocess
import sys


def test_render_cli_writes_png_frames(tmp_path):
    import pytest
    code = ("import sys; from robovie.physics.render import render_run; "
            "s, p = render_run(sys.argv[1], 'flat', 0, corrections=False, duration_s=0.2, fps=5, "
            "width=160, height=120, stand_s=0.2, blend_s=0.1); print(len(p))")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                       env={**os.environ, "MUJOCO_GL": "egl"}, timeout=120)
    if r.returncode != 0 and ("OpenGL" in r.stderr or "EGL" in r.stderr):
        pytest.skip(f"off-screen rendering unavailable: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    frames = sorted(tmp_path.glob("frame_*.png"))
    assert len(frames) >= 2 and all(f.stat().st_size > 1000 for f in frames)
