"""VS-IX001 calibration: file format and the thesis' calibration maths (§6.1.3). Pure.

File (TOML)::

    [accel]
    zero_counts = [x, y, z]          # counts at 0 g per axis
    one_g_counts = [x, y, z]         # counts for +1 g after zero removal, per axis
    mounting_rotvec_deg = [x, y, z]  # optional (default 0): the board's rotation from its
                                     # nominal mounting, IMU axes: v_measured = R(rv) @ v_nominal
    [gyro]
    offset_counts = [x, y]           # angular-acceleration offset (counts)
    scale_deg_per_count_s2 = [x, y]  # c_p: ω_deg_s = c_p·∫(g − offset)dt
    [servo]                          # optional (`robovie calibrate servo`, issue 21)
    servo_units_per_deg = 10.0       # servo units per degree, measured (the joints' mean)
    [servo.by_joint]                 # the measured joints' own scales
    head_yaw = 10.0
    [meta]                           # optional: date, source, ...

No prompts or I/O besides load/save and the plot: the interactive wizard wraps these.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robovie.frames import matrix_to_rotvec as matrix_rotvec, rotvec_to_matrix as rotvec_matrix  # noqa: F401 (re-exported)

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Calibration:
    acc_zero_counts: tuple
    acc_one_g_counts: tuple
    gyro_offset_counts: tuple
    gyro_scale_deg_per_count_s2: tuple
    meta: dict = field(default_factory=dict)
    acc_mounting_rotvec_deg: tuple = (0.0, 0.0, 0.0)
    servo_units_per_deg: float | None = None       # None: not calibrated (the robot model's)
    servo_by_joint: dict = field(default_factory=dict)

    def __post_init__(self):
        for name, v in ([("servo_units_per_deg", self.servo_units_per_deg)] if self.servo_units_per_deg is not None
                        else []) + [(f"servo.by_joint.{k}", x) for k, x in self.servo_by_joint.items()]:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        for name, n in (("acc_zero_counts", 3), ("acc_one_g_counts", 3), ("acc_mounting_rotvec_deg", 3),
                        ("gyro_offset_counts", 2), ("gyro_scale_deg_per_count_s2", 2)):
            v = tuple(float(x) for x in getattr(self, name))
            if len(v) != n or not all(math.isfinite(x) for x in v):
                raise ValueError(f"{name} needs {n} finite values, got {v}")
            object.__setattr__(self, name, v)
        if any(x == 0.0 for x in self.acc_one_g_counts):
            raise ValueError("acc one_g_counts must be non-zero")
        if float(np.linalg.norm(self.acc_mounting_rotvec_deg)) > 20.0:
            raise ValueError("accel mounting_rotvec_deg above 20 deg: not a mounting correction")

    def mounting_correction(self) -> np.ndarray:
        """3x3 ``C`` with ``v_nominal_imu = C @ v_measured_imu`` (= R(rotvec)ᵀ; identity by default)."""
        return rotvec_matrix(np.radians(self.acc_mounting_rotvec_deg)).T


def calibration_from_dict(d: dict, source: str = "calibration") -> Calibration:
    """A :class:`Calibration` from the TOML tables (``[accel]``, ``[gyro]``, ``[meta]``),
    the mounting correction included."""
    try:
        return Calibration(d["accel"]["zero_counts"], d["accel"]["one_g_counts"],
                           d["gyro"]["offset_counts"], d["gyro"]["scale_deg_per_count_s2"],
                           dict(d.get("meta", {})),
                           tuple(d["accel"].get("mounting_rotvec_deg", (0.0, 0.0, 0.0))),
                           d.get("servo", {}).get("servo_units_per_deg"),
                           dict(d.get("servo", {}).get("by_joint", {})))
    except KeyError as e:
        raise ValueError(f"{source}: missing calibration key {e}") from None


def default_calibration_path() -> str:
    """The simulated board's nominal calibration (shipped in the package): what fusion
    loads, and the recorder stores, when ``fusion.calibration`` names none."""
    from importlib import resources
    return str(resources.files("robovie").joinpath("data/calibration/sim_default.toml"))


def load_calibration(path) -> Calibration:
    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    return calibration_from_dict(d, str(path))


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    s = str(v).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{s}"'


def save_calibration(cal: Calibration, path) -> None:
    lines = ["[accel]",
             f"zero_counts = {_toml_value(cal.acc_zero_counts)}",
             f"one_g_counts = {_toml_value(cal.acc_one_g_counts)}",
             f"mounting_rotvec_deg = {_toml_value(cal.acc_mounting_rotvec_deg)}",
             "", "[gyro]",
             f"offset_counts = {_toml_value(cal.gyro_offset_counts)}",
             f"scale_deg_per_count_s2 = {_toml_value(cal.gyro_scale_deg_per_count_s2)}", ""]
    if cal.servo_units_per_deg is not None:
        lines += ["[servo]", f"servo_units_per_deg = {_toml_value(float(cal.servo_units_per_deg))}", ""]
        if cal.servo_by_joint:
            lines.append("[servo.by_joint]")
            lines += [f"{k} = {_toml_value(float(v))}" for k, v in cal.servo_by_joint.items()]
            lines.append("")
    if cal.meta:
        lines.append("[meta]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in cal.meta.items()]
        lines.append("")
    Path(path).write_text("\n".join(lines))


def with_servo_scale(model, cal: Calibration):
    """The robot model with the calibrated servo scale: a measured joint its own, every
    other joint the measured mean; unchanged when the calibration has none."""
    from dataclasses import replace as _replace
    from types import MappingProxyType
    if cal.servo_units_per_deg is None:
        return model
    unknown = [n for n in cal.servo_by_joint if n not in model.joints]
    if unknown:
        raise ValueError(f"servo.by_joint names unknown joint(s) {unknown}")
    joints = {n: _replace(j, servo_units_per_deg=float(cal.servo_by_joint.get(n, cal.servo_units_per_deg)))
              for n, j in model.joints.items()}
    return _replace(model, joints=MappingProxyType(joints))


def servo_scale(units: int, angle_plus_deg: float, angle_minus_deg: float) -> float:
    """Servo units per degree from an offset of +units and of −units and the joint angles
    seen with each (from any common reference: the difference cancels it)."""
    span = float(angle_plus_deg) - float(angle_minus_deg)
    if not math.isfinite(span) or span == 0.0:
        raise ValueError("the two angles must differ")
    return 2.0 * units / span


# ---- accelerometer (§6.1.3) -------------------------------------------------------------

def accel_constants(gravity_captures: dict, horizontal_captures: dict | None = None):
    """(zero_counts, one_g_counts) from captures.

    ``gravity_captures[axis]``: (N, 3) raw counts with gravity along that axis.
    ``horizontal_captures[axis]``: optional list of (N, 3) captures with that axis
    horizontal; by default the two gravity captures along the other axes are used (the
    axis is horizontal in both). ``one_g`` is the magnitude after zero removal; the axis
    sign is the IMU→torso mapping's business.
    """
    means = {a: np.mean(np.asarray(gravity_captures[a], float), axis=0) for a in AXES}
    zero = np.zeros(3)
    for i, a in enumerate(AXES):
        if horizontal_captures and a in horizontal_captures:
            caps = [np.asarray(c, float) for c in horizontal_captures[a]]
            zero[i] = np.mean([np.mean(c[:, i]) for c in caps])
        else:
            zero[i] = np.mean([means[b][i] for b in AXES if b != a])
    one_g = np.array([abs(means[a][i] - zero[i]) for i, a in enumerate(AXES)])
    return tuple(zero.tolist()), tuple(one_g.tolist())


def accel_mounting(gravity_captures: dict, zero_counts, one_g_counts, signs=None) -> tuple:
    """Mounting rotation vector (deg, IMU axes) from the gravity captures: what the thesis'
    gravity-along-each-axis captures also show, the off-axis response (§6.1.3).

    ``gravity_captures`` maps a capture name to (N, 3) raw counts; the name is ``"x"``,
    ``"-x"``, ``"y"``, ... : the IMU axis the specific force (+1 g, "up") was along when the
    robot body was held that way (``signs`` may override: name → (axis index, ±1)). Each
    capture, zero-removed and scaled, is the measured direction ``u = R · s·e_axis``;
    ``R`` is the rotation that best maps the nominal directions onto the measured ones
    (orthogonal Procrustes / Kabsch, SVD), so any 2 non-parallel captures determine it.
    """
    zero = np.asarray(zero_counts, float)
    one_g = np.abs(np.asarray(one_g_counts, float))
    H = np.zeros((3, 3))
    n_dirs = set()
    for name, cap in gravity_captures.items():
        if signs and name in signs:
            i, sgn = signs[name]
        else:
            sgn = -1.0 if name.startswith("-") else 1.0
            i = AXES.index(name.lstrip("+-"))
        u = (np.mean(np.asarray(cap, float), axis=0) - zero) / one_g
        u = u / np.linalg.norm(u)
        e = np.zeros(3)
        e[i] = sgn
        H += np.outer(u, e)
        n_dirs.add(i)
    if len(n_dirs) < 2:
        raise ValueError("the mounting needs captures along at least two different axes")
    U, _s, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    return tuple(np.degrees(matrix_rotvec(R)).tolist())


# ---- gyro (§6.1.3, fig. 6.4) ------------------------------------------------------------

def cumulative_integral(t_s, y):
    """Trapezoidal running integral, 0 at the first sample."""
    t = np.asarray(t_s, float)
    y = np.asarray(y, float)
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


@dataclass(frozen=True)
class GyroAxisCalibration:
    offset_counts: float
    scale_deg_per_count_s2: float
    velocity_raw: np.ndarray        # ∫ g dt (count·s), drifting
    velocity: np.ndarray            # ∫ (g − offset) dt
    angle_counts_s2: np.ndarray     # ∫∫ (g − offset), x(t)


def gyro_axis_constants(t_s, counts, t0, t1, t2, t3=None, angle_deg: float = 90.0,
                        shift_correction: bool = False) -> GyroAxisCalibration:
    """Still [t0,t1], rotate ``angle_deg`` over [t1,t2], still [t2,t3] (§6.1.3).

    offset = (v(t1) − v(t0)) / (t1 − t0), v = ∫ g dt; remove it, integrate twice;
    c_p = angle / x(t2) with x integrated from t0 (the thesis' method).

    ``shift_correction`` (needs ``t3`` > ``t2``): the offset differs after the turn (the
    gravity direction changed, §6.1.3 fig. 6.4), which makes x(t2) err by the double
    integral of that shift. The still phase [t2, t3] measures the new offset (slope of v
    there); the offset is taken to move linearly from the old to the new one over
    [t1, t2], and that ramp is removed before the second integration. The returned
    ``offset_counts`` is still the one at rest before the turn.
    """
    t = np.asarray(t_s, float)
    g = np.asarray(counts, float)
    if not (t0 < t1 < t2) or (t3 is not None and t3 < t2):
        raise ValueError("need t0 < t1 < t2 <= t3")
    v_raw = cumulative_integral(t, g)
    v_at = lambda v, tt: float(np.interp(tt, t, v))
    offset = (v_at(v_raw, t1) - v_at(v_raw, t0)) / (t1 - t0)
    v = cumulative_integral(t, g - offset)
    v = v - v_at(v, t0)
    if shift_correction:
        if t3 is None or not t3 > t2:
            raise ValueError("shift_correction needs a still phase t3 > t2")
        shift = (v_at(v, t3) - v_at(v, t2)) / (t3 - t2)   # new offset − old offset
        ramp = np.clip((t - t1) / (t2 - t1), 0.0, 1.0)
        v = cumulative_integral(t, g - offset - shift * ramp)
        v = v - v_at(v, t0)
    x = cumulative_integral(t, v)
    x = x - v_at(x, t0)
    x_t2 = v_at(x, t2)
    if x_t2 == 0.0 or not math.isfinite(x_t2):
        raise ValueError("no rotation seen between t1 and t2")
    return GyroAxisCalibration(offset, angle_deg / x_t2, v_raw, v, x)


def largest_gap_s(t_s, start_s: float, end_s: float) -> float:
    """The longest interval between samples within [start_s, end_s], its edges included (the
    span itself when no sample falls inside): the gyro wizard's check that no angular
    acceleration of a turn was lost to a pause."""
    t = np.asarray(t_s, float)
    inside = t[(t >= start_s) & (t <= end_s)]
    edges = np.concatenate(([start_s], inside, [end_s]))
    return float(np.max(np.diff(edges)))


def turn_extent(t_s, counts, t0, t1, k_sigma: float = 8.0, min_counts: float = 10.0):
    """``(start, end)`` (s) of the turn seen in one gyro axis after the still phase that
    starts at ``t0``, or None if none is seen.

    The baseline is the first half of the nominal still phase [t0, t1] (a turn that starts
    early cannot pollute it); a sample counts as turning when it leaves the baseline mean
    by more than max(k_sigma × its std, min_counts). The gyro reads angular acceleration,
    which jumps at both ends of a turn, so the ends are sharp. The wizard widens its phase
    marks to this extent: a turn started late (a busy PC, a person's reaction) or early
    must not be cut out of the integral that gives c_p (§6.1.3).
    """
    t = np.asarray(t_s, float)
    g = np.asarray(counts, float)
    base = (t >= t0) & (t <= t0 + 0.5 * (t1 - t0))
    if base.sum() < 4:
        return None
    mean, sd = float(np.mean(g[base])), float(np.std(g[base]))
    moving = (t > t0) & (np.abs(g - mean) > max(k_sigma * sd, min_counts))
    if not moving.any():
        return None
    idx = np.flatnonzero(moving)
    return float(t[idx[0]]), float(t[idx[-1]])


# ---- checks -----------------------------------------------------------------------------

@dataclass(frozen=True)
class StillnessResult:
    ok: bool
    reason: str


def check_still(samples_counts, max_std_counts: float, max_drift_counts: float, names=None) -> StillnessResult:
    """Reject a phase in which the robot moved: per-axis spread or a mean shift too large."""
    s = np.asarray(samples_counts, float)
    if s.ndim == 1:
        s = s[:, None]
    names = names or [f"axis {i}" for i in range(s.shape[1])]
    if s.shape[0] < 4:
        return StillnessResult(False, f"only {s.shape[0]} samples")
    if not np.all(np.isfinite(s)):
        return StillnessResult(False, "non-finite samples")
    half = s.shape[0] // 2
    for i, n in enumerate(names):
        sd = float(np.std(s[:, i]))
        if sd > max_std_counts:
            return StillnessResult(False, f"{n}: std {sd:.1f} counts > {max_std_counts:g} (robot moved?)")
        drift = abs(float(np.mean(s[:half, i]) - np.mean(s[half:, i])))
        if drift > max_drift_counts:
            return StillnessResult(False, f"{n}: mean shifted {drift:.1f} counts > {max_drift_counts:g} (robot moved?)")
    return StillnessResult(True, "still")


def compare_calibrations(new: Calibration, old: Calibration, rel_tol: float = 0.10):
    """Rows (key, index, old, new, relative change, flagged) for every constant.

    Relative to |old| (offsets near zero: relative to the 1 g / scale magnitude of that
    sensor instead, so a zero does not flag every change).
    """
    rows = []
    ref_acc = max(abs(x) for x in old.acc_one_g_counts)
    for key, ref in (("acc_zero_counts", ref_acc), ("acc_one_g_counts", None),
                     ("acc_mounting_rotvec_deg", 10.0),  # rel_tol 0.1 → a 1° change flags
                     ("gyro_offset_counts", None), ("gyro_scale_deg_per_count_s2", None)):
        for i, (o, n) in enumerate(zip(getattr(old, key), getattr(new, key))):
            denom = ref if ref is not None else max(abs(o), 1e-12)
            rel = abs(n - o) / denom
            rows.append((key, i, o, n, rel, rel > rel_tol))
    return rows


# ---- plot (fig. 6.4) --------------------------------------------------------------------

def plot_gyro_calibration(t_s, counts, t_marks, path, result: GyroAxisCalibration | None = None,
                          axis_name: str = "x") -> None:
    """Raw angular acceleration, drifting ∫g, corrected velocity and angle, phase marks."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(t_s, float)
    if result is None:
        result = gyro_axis_constants(t, counts, *t_marks[:3])
    fig, axs = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    axs[0].plot(t, counts, lw=0.6)
    axs[0].set_ylabel("gyro (counts)")
    axs[1].plot(t, result.velocity_raw, label="∫g dt (with offset)")
    axs[1].plot(t, result.velocity, label="∫(g − offset) dt")
    axs[1].set_ylabel("velocity (count·s)")
    axs[1].legend(loc="best", fontsize=8)
    axs[2].plot(t, result.angle_counts_s2 * result.scale_deg_per_count_s2)
    axs[2].set_ylabel("angle (deg)")
    axs[2].set_xlabel("t (s)")
    for ax in axs:
        for tm in t_marks:
            ax.axvline(tm, color="k", ls=":", lw=0.8)
    fig.suptitle(f"gyro {axis_name}: offset {result.offset_counts:.3f} counts, "
                 f"c_p {result.scale_deg_per_count_s2:.4g} deg/s² per count")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
