"""Thesis-style figures from a recording (PNG, matplotlib Agg backend).

* ``orientation.png``: torso roll and pitch over time (thesis fig. 6.6, 8.6), with the
  simulator's truth when present;
* ``slope.png``: slope estimate against the truth plane tilt (fig. 8.3), when present;
* ``offsets.png``: joint offsets over time, one line per joint that is ever non-zero.

The time axis is the samples' own ``t`` (source clock), from the first recorded sample.
The walk's start (first change of ``robovie/imu/raw``'s ``pose_status``) is marked.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from robovie import bus  # noqa: E402

from .reader import ReadReport, iter_decoded  # noqa: E402

KEYS = (bus.IMU_RAW, bus.ORIENT, bus.SLOPE, bus.OFFSETS, bus.SIM_TRUTH)


def _load(path) -> tuple[dict[str, list[dict]], ReadReport]:
    data: dict[str, list[dict]] = {k: [] for k in KEYS}
    report = ReadReport()
    for key, _, msg in iter_decoded(path, KEYS, report):
        data[key].append(msg)
    return data, report


def walk_start_t(raw: list[dict]) -> float | None:
    """Source time of the first ``pose_status`` change, or None."""
    if not raw:
        return None
    first = raw[0]["pose_status"]
    for m in raw:
        if m["pose_status"] != first:
            return m["t"]
    return None


def _mark_walk(ax, t_walk, t0, first_axis: bool):
    if t_walk is not None:
        ax.axvline(t_walk - t0, color="0.3", ls=":", lw=1.2,
                   label="walk starts (pose_status changes)" if first_axis else None)


def plot_recording(path, out_dir, *, dpi: int = 110) -> list[Path]:
    """Write the figures the recording has data for; returns their paths (maybe [])."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data, report = _load(path)
    ts = [m["t"] for k in KEYS for m in data[k][:1]]
    if not ts:
        return []
    t0 = min(ts)
    t_walk = walk_start_t(data[bus.IMU_RAW])
    truth = data[bus.SIM_TRUTH]
    note = "  [recording cut short]" if report.cut_short else ""
    name = Path(report.files[0]).name if report.files else str(path)
    out = []

    def rel(ms):
        return [m["t"] - t0 for m in ms]

    if data[bus.ORIENT]:
        o = data[bus.ORIENT]
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for i, (ax, f, tf, label) in enumerate((
                (axes[0], "roll_deg", "torso_roll_deg", "Roll (+ = left side up)"),
                (axes[1], "pitch_deg", "torso_pitch_deg", "Pitch (+ = falling forward)"))):
            ax.plot(rel(o), [m[f] for m in o], lw=1.2, label="estimate (robovie/orient)")
            if truth:
                ax.plot(rel(truth), [m[tf] for m in truth], lw=1.0, ls="--", color="k",
                        label="truth (simulator)")
            _mark_walk(ax, t_walk, t0, i == 0)
            ax.set_ylabel(f"{label.split(' ')[0].lower()} [deg]")
            ax.set_title(f"Torso {label}")
            ax.grid(alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        axes[1].set_xlabel("time [s]")
        fig.suptitle(f"Torso orientation — {name}{note}")
        out.append(_save(fig, out_dir / "orientation.png", dpi))

    if data[bus.SLOPE]:
        s = data[bus.SLOPE]
        ready = [m for m in s if m["ready"]]
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
        for i, (ax, f, tf, label) in enumerate((
                (axes[0], "slope_pitch_deg", "plane_pitch_deg",
                 "pitch (+ = ground falls away ahead)"),
                (axes[1], "slope_roll_deg", "plane_roll_deg", "roll (+ = left side higher)"))):
            ax.plot(rel(ready), [m[f] for m in ready], ".", ms=2.5,
                    label="estimate (robovie/slope, ready)")
            if truth:
                ax.plot(rel(truth), [m[tf] for m in truth], lw=1.2, color="k",
                        label="truth plane tilt (simulator)")
            _mark_walk(ax, t_walk, t0, i == 0)
            ax.set_ylabel(f"slope {label.split(' ')[0]} [deg]")
            ax.set_title(f"Ground slope {label}")
            ax.grid(alpha=0.3)
            ax.legend(loc="best", fontsize=8)
        axes[1].set_xlabel("time [s]")
        fig.suptitle(f"Slope estimate vs truth — {name}{note}")
        out.append(_save(fig, out_dir / "slope.png", dpi))

    if data[bus.OFFSETS]:
        off = data[bus.OFFSETS]
        joints = sorted({j for m in off for j, v in m["offsets_deg"].items() if v != 0.0})
        fig, ax = plt.subplots(figsize=(11, 4.8))
        x = rel(off)
        styles = ("-", "--", "-.", ":")  # coincident joints stay distinguishable
        for n, j in enumerate(joints):
            ax.plot(x, [m["offsets_deg"].get(j, 0.0) for m in off], lw=1.3,
                    ls=styles[n % len(styles)], label=j)
        if not joints:
            ax.text(0.5, 0.5, "all offsets are zero", ha="center", va="center",
                    transform=ax.transAxes)
        _mark_walk(ax, t_walk, t0, True)
        ax.set_xlabel("time [s]")
        ax.set_ylabel("offset [deg] (motor sign)")
        ax.set_title(f"Joint offsets added to the walk — {name}{note}")
        ax.grid(alpha=0.3)
        # up to 17 joints: the legend goes beside the axes, never over the curves
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, ncol=1,
                  borderaxespad=0.0)
        out.append(_save(fig, out_dir / "offsets.png", dpi))
    return out


def _save(fig, path: Path, dpi: int) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
