"""A wider base on a sideways incline (issue 19, corrector gains.wide_stance_deg_per_deg): the
downhill leg abducts, its sole keeps its orientation; 0 is the thesis; capped; by the slope."""
import math
from types import SimpleNamespace

import pytest

from robovie import frames, kinematics
from robovie.corrector import Corrector, load_corrector_config
from robovie.robot_model import load_robot_model

MODEL = load_robot_model()
DT = 0.02
UP = frames.quat_from_roll_pitch(0.0, 0.0)


def standing(slope_roll_deg, n=400, **gains):
    """The standing corrector's offsets after n ticks on a plane of this roll (+ = left side up)."""
    cfg = load_corrector_config()
    cfg["gains"].update({k: v for k, v in gains.items() if k in cfg["gains"]})
    cfg["limits"].update({k: v for k, v in gains.items() if k in cfg["limits"]})
    c = Corrector(MODEL, None, cfg)
    slope = SimpleNamespace(slope_pitch_deg=0.0, slope_roll_deg=slope_roll_deg, ready=True)
    out = None
    for k in range(n):
        out = c.tick(k * DT, (UP, k * DT), (slope, k * DT), None)
    return out.offsets_deg


def sole(offsets, side):
    j = {n: MODEL.erect_pose_deg[n] + offsets.get(n, 0.0) for n in MODEL.erect_pose_deg}
    R, p = kinematics.sole_in_torso(MODEL, side, kinematics.leg_joints_rad(MODEL, side, j))
    return R, p


def test_zero_gain_is_the_thesis():
    assert load_corrector_config()["gains"]["wide_stance_deg_per_deg"] == 0.0
    assert standing(8.0) == standing(8.0, wide_stance_deg_per_deg=0.0)


@pytest.mark.parametrize("roll, low", [(8.0, "right"), (-8.0, "left")])
def test_the_downhill_foot_goes_out_and_its_sole_keeps_its_angle(roll, low):
    k = 0.25
    base, wide = standing(roll), standing(roll, wide_stance_deg_per_deg=k)
    high = "left" if low == "right" else "right"
    R0, p0 = sole(base, low)
    R1, p1 = sole(wide, low)
    outward = 1.0 if low == "left" else -1.0                # torso +y is the robot's left
    out_m = (p1[1] - p0[1]) * outward
    # the leg below the hip-roll axis (shorter than the torso's origin to the sole) turned by k·|roll|
    assert 0.8 * 0.10 < out_m / math.sin(math.radians(k * abs(roll))) < abs(p0[2])
    _, p2 = sole(standing(roll, wide_stance_deg_per_deg=2 * k), low)
    assert (p2[1] - p0[1]) * outward == pytest.approx(2 * out_m, rel=0.02)   # twice the gain, twice as far
    r0, _ = frames.roll_pitch_from_quat(frames.matrix_to_quat(R0))
    r1, _ = frames.roll_pitch_from_quat(frames.matrix_to_quat(R1))
    assert math.degrees(r1 - r0) == pytest.approx(0.0, abs=0.05)   # the sole stays on the plane
    # the uphill leg is the thesis' (raised by the IK), untouched by the term
    for j in ("hip_roll", "ankle_roll", "hip_pitch", "knee", "ankle_pitch"):
        assert wide[f"{high}_{j}"] == pytest.approx(base[f"{high}_{j}"], abs=1e-9)


def test_capped_by_wide_stance_max_deg():
    a = standing(16.0, n=1000, wide_stance_deg_per_deg=1.0, wide_stance_max_deg=3.0)
    b = standing(16.0, n=1000, wide_stance_deg_per_deg=3.0 / 16.0)   # exactly the cap (eq. 7.6 settled)
    assert a["right_hip_roll"] == pytest.approx(b["right_hip_roll"], abs=1e-6)


def test_out_of_range_gain_is_refused():
    cfg = load_corrector_config()
    cfg["gains"]["wide_stance_deg_per_deg"] = -0.1
    with pytest.raises(ValueError, match="wide_stance_deg_per_deg"):
        Corrector(MODEL, None, cfg)


def test_physics_the_wider_base_keeps_the_robot_standing_on_16_deg_sideways():
    # bench/results/hold.md: randomised seed 0 on 16° sideways (left side up) falls to the right
    # (downhill) standing, after the hand lets go; with the downhill (right) leg abducted it
    # still stands when the walk starts
    from robovie.physics.lockstep import run_lockstep

    def run(k):
        return run_lockstep("incline_sideways", 0, slope_deg=16.0, duration_s=0.3, robot="randomised",
                            overrides=[f"corrector:gains.wide_stance_deg_per_deg={k}"], trace=True)
    narrow, wide = run(0.0), run(0.25)
    assert narrow.fell and narrow.fall_t_s < 0.0 and narrow.fall_cause() == "fell to the right (standing, before the walk)"
    assert not wide.fell
    stood = [r for r in wide.extra["trace"] if r["walk_t"] is None and r["t"] > 3.5]   # alone, the hand gone at 3 s
    assert stood and all(r["offsets"]["right_hip_roll"] != 0.0 and abs(r["torso_roll_deg"]) < 3.0 for r in stood)
