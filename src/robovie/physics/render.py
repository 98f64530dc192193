"""Seeing a physics run: PNG frames off-screen, or the interactive MuJoCo viewer.

Off-screen rendering needs an OpenGL backend without a display: ``MUJOCO_GL=egl``
(works on this machine) or ``osmesa`` (its library is missing here). Set it before
mujoco is imported; :func:`render_run` sets ``egl`` if nothing is set.

    python -m robovie.physics.render OUT_DIR [--scenario incline_uphill --slope 5
        --seed 0 --corrections on --duration 10 --fps 10]
    python -m robovie.physics.render --viewer [--scenario ...]   # needs a display
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path


def _camera(mujoco, body, distance=0.9, azimuth=135.0, elevation=-15.0):
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = body._torso
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    return cam


def render_run(out_dir, scenario="flat", seed=0, *, slope_deg=None, corrections=True, duration_s=10.0,
               fps=10.0, width=640, height=480, **lockstep_kw):
    """Run :func:`robovie.physics.lockstep.run_lockstep` and save a PNG every 1/fps s
    (``frame_00000.png``...). Returns (summary, list of paths)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import matplotlib.image
    import mujoco

    from robovie.physics.lockstep import run_lockstep

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state = {"renderer": None, "cam": None, "next": 0.0, "paths": []}

    def on_tick(t_s, body):
        if t_s + 1e-9 < state["next"]:
            return
        state["next"] += 1.0 / fps
        if state["renderer"] is None:
            state["renderer"] = mujoco.Renderer(body.m, height, width)
            state["cam"] = _camera(mujoco, body)
        r = state["renderer"]
        r.update_scene(body.d, camera=state["cam"])
        path = out / f"frame_{len(state['paths']):05d}.png"
        matplotlib.image.imsave(path, r.render())
        state["paths"].append(path)

    summary = run_lockstep(scenario, seed, slope_deg=slope_deg, corrections=corrections,
                           duration_s=duration_s, on_tick=on_tick, stop_on_fall=False, **lockstep_kw)
    if state["renderer"] is not None:
        state["renderer"].close()
    return summary, state["paths"]


def view(scenario="flat", seed=0, *, slope_deg=None, duration_s=60.0):
    """The walk on the physics board in ``mujoco.viewer`` at real time (needs a display).
    Corrections are not in the loop here: run the services against the board for that."""
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        raise RuntimeError("no display (DISPLAY unset): use render_run() for PNG frames")
    import mujoco.viewer

    from robovie.sim.clock import ManualClock
    from robovie.sim.factory import build_board, default_spec

    clock = ManualClock()
    board = build_board(default_spec(body="physics", scenario=scenario, seed=seed, slope_deg=slope_deg), clock)
    body = board.physics
    with mujoco.viewer.launch_passive(body.m, body.d) as v:
        t0 = time.monotonic()
        while v.is_running() and clock.now_s() < duration_s:
            clock.set(time.monotonic() - t0)
            board.update()
            v.sync()
            time.sleep(0.005)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out_dir", nargs="?")
    ap.add_argument("--viewer", action="store_true")
    ap.add_argument("--scenario", default="flat")
    ap.add_argument("--slope", type=float, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--corrections", choices=("on", "off"), default="on")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--fps", type=float, default=10.0)
    a = ap.parse_args(argv)
    if a.viewer:
        view(a.scenario, a.seed, slope_deg=a.slope, duration_s=a.duration)
        return 0
    if not a.out_dir:
        ap.error("OUT_DIR is required without --viewer")
    s, paths = render_run(a.out_dir, a.scenario, a.seed, slope_deg=a.slope, corrections=a.corrections == "on",
                          duration_s=a.duration, fps=a.fps)
    print(f"{len(paths)} frames in {a.out_dir}; fell={s.fell} progress={s.progress_m:.2f} m", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
