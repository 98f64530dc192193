"""The thesis' correction laws as pure functions (§7.1.4, eq. 7.2–7.6).

Angles here use the thesis' senses: θ positive = falling forward (= frames pitch);
φ positive = the robot's RIGHT side up (= −frames roll, see robovie.frames).
"""
from __future__ import annotations

import math


def arm_pitch_deg(theta_deg: float, c_b: float) -> float:
    """Arm pitch relative to the torso, eq. 7.2: c_b·θ, saturated so θ + θ_arm stays in ±90°.

    The thesis prints ``c_p θ`` (read c_b, eq. 7.1) and ``θ − 90°`` for the negative case,
    which would put the arm at 2θ − 90° in the world; the symmetric ``−90° − θ`` (as in
    eq. 7.4) is what "no arm past 90° from vertical" requires.
    """
    w = theta_deg * (1.0 + c_b)
    if w > 90.0:
        return 90.0 - theta_deg
    if w < -90.0:
        return -90.0 - theta_deg
    return c_b * theta_deg


def arm_roll_right_deg(phi_deg: float, c_r: float) -> float:
    """Right arm (φ_dx), eq. 7.3: raised by c_r·φ only when the right side is up (φ > 0)."""
    if phi_deg < 0.0:
        return 0.0
    if phi_deg * (1.0 + c_r) > 90.0:
        return 90.0 - phi_deg
    return c_r * phi_deg


def arm_roll_left_deg(phi_deg: float, c_r: float) -> float:
    """Left arm (φ_sx), eq. 7.4: c_r·φ (≤ 0) only when the left side is up (φ < 0)."""
    if phi_deg > 0.0:
        return 0.0
    if phi_deg * (1.0 + c_r) < -90.0:
        return -90.0 - phi_deg
    return c_r * phi_deg


def raise_height_m(hip_spacing_m: float, roll_deg: float, pitch_deg: float = 0.0) -> float:
    """§7.1.1/§7.1.4: height (torso z, torso upright) between two sole points ``hip_spacing_m``
    apart sideways on a plane of slope (pitch, roll): spacing·tan|roll| / cos(pitch).

    The thesis writes ΔH = Δ_A·tan(roll) (pure roll); the 1/cos(pitch) makes it exact when
    the plane is also pitched (the plane's normal is Ry(pitch)·Rx(roll)·z).
    """
    return hip_spacing_m * math.tan(math.radians(abs(roll_deg))) / math.cos(math.radians(pitch_deg))


class Smoother:
    """First-order filter of eq. 7.6, y(t) = (1 − c)·y(t−1) + c·x(t), on a fixed-size vector."""

    __slots__ = ("c", "y")

    def __init__(self, c: float, n: int, y0: float = 0.0):
        self.c = float(c)
        self.y = [float(y0)] * n

    def step(self, x) -> list[float]:
        c, k = self.c, 1.0 - self.c
        self.y = [k * yi + c * xi for yi, xi in zip(self.y, x)]
        return self.y


# -- balance terms beyond the thesis (issue 19) ------------------------------------------------
# Each returns the GEOMETRIC rotation (deg, about torso +y for pitch, +x for roll, right-hand
# rule) of a leg joint that turns the torso back against its measured motion when the foot is
# on the ground: a positive rotation of the sole/leg relative to the torso about +y pitches the
# torso back (the same sense the slope correction turns the ankles on a plane that falls away
# ahead), about +x rolls the torso's left side down. The corrector multiplies by each motor's
# sign (robovie.kinematics.motor_axis_in_torso).

def rate_damping_deg(rate_rad_s: float, gain_rad_per_rad_s: float) -> float:
    """Gyro damping (OP3's walking balance, B-Human's gyro feedback): gain × the torso's rate
    about the joint's axis, rad per rad/s, as a geometric angle in degrees. A torso pitching
    forward (ω_y > 0) turns the ankle/hip so as to pitch it back; the same for roll (ω_x > 0 =
    left side going up)."""
    return math.degrees(gain_rad_per_rad_s * rate_rad_s)


def dead_band(x: float, band: float) -> float:
    """x less a dead-band of ±band: 0 inside, continuous at its edges."""
    if abs(x) <= band:
        return 0.0
    return x - math.copysign(band, x)


def lateral_balance_deg(torso_roll_deg: float, gain_deg_per_deg: float, deadband_deg: float = 0.0) -> float:
    """Lateral balance, proportional part: gain × the torso's roll away from upright (the
    slope-corrected target; frames roll, + = left side up) outside a dead-band of ±deadband_deg
    (the walk's own small sway is left alone), as a geometric roll in degrees."""
    return gain_deg_per_deg * dead_band(torso_roll_deg, deadband_deg)


def torso_pitch_integral_step(integral_deg: float, torso_pitch_deg: float, gain_deg_per_deg_s: float,
                              deadband_deg: float, dt_s: float, cap_deg: float) -> float:
    """rUNSWift's walk: the stance hip pitch integrates the torso's pitch away from upright
    beyond a dead-band (frames pitch, + = leaning forward), gain deg of hip per deg·s, the sum
    held to ±cap_deg (anti-windup). A persistent lean (servo offsets, a slope estimate biased by
    them) is pitched back; the gait's own pitch swing inside the dead-band is left alone."""
    return clamp_abs(integral_deg + gain_deg_per_deg_s * dead_band(torso_pitch_deg, deadband_deg) * dt_s, cap_deg)


def stance_sides(foot_dz_m: dict, tolerance_m: float) -> tuple:
    """The legs in stance from the walk's commanded feet: those whose sole (dz along torso z,
    negative down) is within tolerance_m of the lowest one; both in double support."""
    low = min(foot_dz_m.values())
    return tuple(s for s, dz in foot_dz_m.items() if dz <= low + tolerance_m)


def clamp_abs(x: float, cap: float) -> float:
    """x limited to ±cap."""
    return max(-cap, min(cap, x))


def gait_lag_step(lag_s: float, back_deg: float, slow_s_per_deg_s: float, deadband_deg: float, hold: bool,
                  catch_up: float, dt_s: float, max_lag_s: float) -> float:
    """Phase modulation through the offsets (issue 19; B-Human slows its gait when the torso
    tips back). The board's walk cannot be slowed (§2: a pose cannot be interrupted or
    parameterised), but the legs can play the walk ``lag_s`` behind it: offset = walk(t − lag)
    − walk(t). Here the lag's next value:

    * ``hold`` (a double support lengthened on steep ground): the legs' walk time stops, the
      lag grows by dt;
    * else the torso pitched back ``back_deg`` beyond ±deadband_deg: the legs' walk plays
      slower, the lag grows by slow_s_per_deg_s × (back − deadband) per second, at most 1 (the
      walk never plays backward);
    * else the lag is repaid: the legs' walk plays ``1 + catch_up`` times as fast.

    Held to [0, max_lag_s]: the legs never run more than that behind the board's walk, so
    the warp's offsets stay bounded and a stuck input cannot drift the phase."""
    if hold:
        rate = 1.0
    else:
        rate = min(1.0, slow_s_per_deg_s * max(0.0, back_deg - deadband_deg))
    if rate > 0.0:
        lag_s += rate * dt_s
    else:
        lag_s -= catch_up * dt_s
    return max(0.0, min(max_lag_s, lag_s))
