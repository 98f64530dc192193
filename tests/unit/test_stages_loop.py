"""The in-process closed loop (robovie.stages.loop): board packets → fusion → slope →
corrector → OffsetWriter → board variables, on a manual clock.

With the simulator's true torso orientation fed to the slope and corrector stages (a
diagnostic switch; fusion still runs), the loop checks the slope/corrector cores' signs,
gains and timing on the kinematic body: what is left to the closed loop with fusion is
fusion's own accuracy.
"""
from __future__ import annotations

import statistics

import numpy as np

import pytest

from robovie.stages.loop import ClosedLoop
from robovie.stages.slope import SlopeStage
from robovie.stages.config import service_config

from corrector_walks import only_knees_straightened


def _settle(rows, t0, limit=1.0):
    for i, r in enumerate(rows):
        if r.t >= t0 and all(x.torso_incl_deg < limit for x in rows[i:]):
            return r.t - t0
    return None


# both signs of pitch; roll both ways (the uphill leg raised on either side) at 10° and the
# 20° limit; pitch and roll together. (0, -10) is left out: its side is the one (0, -20) covers.
@pytest.mark.parametrize("pitch,roll", [(10, 0), (-10, 0), (0, 10), (10, 10), (0, 20), (0, -20)])
def test_true_orientation_loop_settles_standing_within_3_s(pitch, roll):
    loop = ClosedLoop(scenario=f"fixed:pitch_deg={pitch},roll_deg={roll}", walk="standing",
                      truth_orientation=True)
    rows = loop.run(4.6)     # corrections start at ≈ 1 s (200 samples at rest): 3 s + margin
    t_on = next(r.t for r in rows if r.offsets_active)
    assert rows[0].torso_incl_deg > 9.0
    st = _settle(rows, t_on)
    assert st is not None and st <= 3.0, st
    last = rows[-1]
    assert abs(last.slope_pitch_deg - pitch) < 0.5 and abs(last.slope_roll_deg - roll) < 0.5
    # the offsets are in the board's variables, and the bridge's clamp never acted
    board = loop.board_offsets_deg()
    sent = loop.last_offsets["offsets_deg"]
    assert max(abs(board[n] - sent[n]) for n in sent) <= 0.051
    assert loop.writer.clamped_counts == {}


def test_true_orientation_loop_walking_on_10_deg_keeps_torso_upright():
    loop = ClosedLoop(scenario="fixed:pitch_deg=10", walk="default", truth_orientation=True)
    rows = loop.run(7.6)
    walk = [r for r in rows if r.t > 5.0]     # the walk starts at 3 s, blended in over 1 s
    assert len({r.pose_index for r in walk}) > 4              # the walk plays
    assert abs(statistics.mean(r.torso_pitch_deg for r in walk)) < 1.0
    assert abs(statistics.mean(r.torso_roll_deg for r in walk)) < 1.0
    assert only_knees_straightened(loop.writer.clamped_counts, writes=round(7.6 * 50)), loop.writer.clamped_counts


def test_without_corrections_the_torso_stays_on_the_plane_and_the_slope_is_read():
    loop = ClosedLoop(scenario="fixed:roll_deg=10", walk="standing", corrections=False)
    rows = loop.run(3.0)
    assert not any(r.offsets_active for r in rows)
    assert abs(rows[-1].torso_roll_deg - 10.0) < 1e-6
    assert abs(rows[-1].slope_roll_deg - 10.0) < 0.5     # fusion in the loop, still robot


def _slope_stage(delay_s):
    cfg = service_config("slope-estimator", [f"stage.offsets_delay_s={delay_s}", 'walk.name="standing"'])
    return SlopeStage(cfg)


def test_offsets_in_force_are_those_acting_at_the_samples_time():
    """E fix: an orientation measured at t reflects the offsets computed before t − delay
    (bus, 50 Hz writes, motor-tick latch, servo response), not the newest message."""
    s = _slope_stage(0.04)
    assert s.offsets_in_force(100.0, 100.0) == {}                  # none received: none applied
    for k in range(10):
        s.on_offsets({"t": 100.0 + 0.02 * k, "offsets_deg": {"left_knee": float(k)}})
    now = 100.18
    assert s.offsets_in_force(now, 100.18)["left_knee"] == 7.0     # 100.14 ≤ 100.18 − 0.04
    assert s.offsets_in_force(now, 100.05)["left_knee"] == 0.0     # 100.00 ≤ 100.01
    assert s.offsets_in_force(now, 100.03) == {}                   # before the first message
    assert s.offsets_in_force(100.18 + 1.5, 100.18 + 1.5) == {}    # watchdog took them to zero
    s0 = _slope_stage(0.0)
    s0.on_offsets({"t": 5.0, "offsets_deg": {"left_knee": 2.0}})
    assert s0.offsets_in_force(5.0, 5.0)["left_knee"] == 2.0       # delay 0: the newest


def test_offsets_history_restarts_when_the_corrector_clock_goes_back():
    s = _slope_stage(0.04)
    s.on_offsets({"t": 200.0, "offsets_deg": {"left_knee": 1.0}})
    s.on_offsets({"t": 50.0, "offsets_deg": {"left_knee": 3.0}})
    assert s.offsets_in_force(50.1, 50.1)["left_knee"] == 3.0


def test_offsets_in_force_are_what_the_bridge_writes_of_them():
    """robovie/bridge/arming: shadow mode writes none of the corrector's offsets, a ramp a
    share of each, the first-run limit clamps each; a state not repeated for arming_max_age_s
    is forgotten (the bridge writes them whole again, which it does not announce)."""
    from robovie import bus
    s = _slope_stage(0.0)
    for k in range(5):
        s.on_offsets({"t": 100.0 + 0.02 * k, "offsets_deg": {"left_knee": 4.0, "right_ankle_roll": -2.0}})
    assert s.offsets_in_force(100.08, 100.08) == {"left_knee": 4.0, "right_ankle_roll": -2.0}
    shadow = dict(t=100.0, gain_from=0.0, gain_to=0.0, ramp_start_t=0.0, ramp_end_t=0.0, max_offset_deg=0.0)
    s.on(bus.BRIDGE_ARMING, shadow, 100.0)
    assert s.offsets_in_force(100.08, 100.08) == {"left_knee": 0.0, "right_ankle_roll": 0.0}
    assert s.status()["offsets_written_share"] == 0.0
    ramp = dict(t=100.08, gain_from=0.0, gain_to=1.0, ramp_start_t=100.0, ramp_end_t=100.4, max_offset_deg=3.0)
    s.on(bus.BRIDGE_ARMING, ramp, 100.08)
    got = s.offsets_in_force(100.1, 100.1)              # a quarter of the way, each clamped to ±3° first
    assert got["left_knee"] == pytest.approx(0.25 * 3.0) and got["right_ankle_roll"] == pytest.approx(0.25 * -2.0)
    assert s.offsets_in_force(100.5, 100.5) == {"left_knee": 3.0, "right_ankle_roll": -2.0}
    gone = 100.08 + s.cfg["arming_max_age_s"] + 0.01
    s.on_offsets({"t": gone, "offsets_deg": {"left_knee": 4.0}})
    assert s.offsets_in_force(gone, gone) == {"left_knee": 4.0} and s.arming is None


def test_shadow_mode_does_not_wind_the_slope_estimate_up():
    """The bridge in shadow mode writes no offsets; the corrector still publishes them. On a
    5° uphill (kinematic body, the services' stages in the one event loop) the estimate used
    to follow the published offsets through the FK: −35° after 10 s, the corrector's ankle
    offsets 21°. With what the bridge writes in force it stays on the plane, and the corrector
    publishes what it would write armed."""
    from robovie.physics.lockstep import run_lockstep

    def run(shadow):
        s = run_lockstep("incline_uphill", 0, slope_deg=5.0, duration_s=6.0, body="kinematic", trace=True,
                         overrides=[f"usb-bridge:bridge.shadow={shadow}"])
        rows = [r for r in s.extra["trace"] if r["t"] > 2.0 and r["est_pitch_deg"] == r["est_pitch_deg"]]
        return rows
    armed, shadow = run("false"), run("true")
    assert max(abs(r["est_pitch_deg"] + 5.0) for r in shadow) < 1.0
    assert max(abs(a["offsets"].get("left_ankle_pitch", 0.0) - b["offsets"].get("left_ankle_pitch", 0.0))
               for a, b in zip(armed, shadow)) < 1.0
    assert max(abs(r["offsets"].get("left_ankle_pitch", 0.0)) for r in shadow) > 3.0   # it still corrects


def _walking_turn_fusion_error(keep_tilt_rate: bool, walking_leak_tau_s: float | None = 0.0) -> float:
    """Walking on 10° (every quirk on), the corrector switched on after 8 s turns the torso
    upright over ~3 s: fusion's largest 1 s mean pitch error during that turn.
    ``walking_leak_tau_s`` None = the shipped leak."""
    leak = [] if walking_leak_tau_s is None else [f"fusion:bias.walking_leak_tau_s={walking_leak_tau_s}"]
    loop = ClosedLoop(scenario="fixed:pitch_deg=10", walk="default", corrections=False,
                      overrides=[f"fusion:bias.keep_tilt_rate={str(keep_tilt_rate).lower()}", *leak])
    loop.run(8.0)
    loop.corrector.set_enabled(True)
    rows = loop.run(5.0)
    err = np.array([r.est_pitch_deg - r.torso_pitch_deg for r in rows])
    return float(max(abs(err[k:k + 200].mean()) for k in range(0, len(err) - 200, 50)))


def test_walking_bias_removal_keeps_the_rotation_the_corrector_makes():
    """§8.2.2's moving average alone strips a slow real rotation with the drift; the
    tilt-rate reference gives it back (bias.keep_tilt_rate). The mechanism alone (walking
    leak off: 0.96° vs 2.51°), then with the shipped leak, which costs the turn some of it
    (the leak forgets the lost samples' Δω, and part of the turn with them): 2.41° vs 3.0° with
    the shipped β walking 0.3 (robovie tune s3), which passes more of the walk's sway into fusion
    than s2's 0.171 did (1.87° vs 2.60° there)."""
    with_ref, without = _walking_turn_fusion_error(True), _walking_turn_fusion_error(False)
    assert with_ref < 1.5, with_ref
    assert without > 2.0 and with_ref < 0.6 * without, (with_ref, without)
    shipped, shipped_without = _walking_turn_fusion_error(True, None), _walking_turn_fusion_error(False, None)
    assert shipped < 2.6 and shipped < 0.9 * shipped_without, (shipped, shipped_without)


def _fusion_error_after_stalls(max_step_s: float, stall_s: float = 0.06, mode: str = "projected") -> float:
    """Standing on −10° (every quirk on): five single reads ``stall_s`` late (a USB stall under
    fusion's max_gap_s), 0.6 s apart; fusion's largest error after them."""
    loop = ClosedLoop(scenario="fixed:pitch_deg=-10", walk="standing", corrections=False,
                      overrides=[f"fusion:filter.max_step_s={max_step_s}", f'fusion:filter.mode="{mode}"'])
    loop.run(5.0)
    n0 = len(loop.fusion_err_deg)
    for _ in range(5):
        loop.dt = stall_s
        loop.step()
        loop.dt = 1.0 / 200.0
        loop.run(0.6)
    return max(loop.fusion_err_deg[n0:])


def test_a_usb_stall_does_not_throw_the_standing_estimate_off():
    """One 60 ms Δt at the standing β: in the Madgwick modes a single normalised-gradient
    step of 2β·Δt would overshoot the accelerometer by ~2°; the substeps (filter.max_step_s)
    hold it. The tilt EKF's correction is proportional to the residual: no overshoot."""
    sub, single = _fusion_error_after_stalls(0.006), _fusion_error_after_stalls(0.0)
    assert sub < 1.0, sub
    assert single > 1.5 and single > 2.5 * sub, (single, sub)
    assert _fusion_error_after_stalls(0.0, mode="tilt") < 1.0


def test_fusion_follows_a_hand_tilt_through_usb_stalls():
    """The plane tilts from −10° pitch to 5° roll over 1 s (smoothstep, as the process tests
    do) while 3 % of the reads come 20–150 ms late (a loaded machine), seeded. Seed 4 once
    re-initialised from a zero-Z dropout after a gap: 68°."""
    import random

    from robovie.sim.scenarios import make_scenario
    from robovie.sim.scenarios import BlendedScenario, parse_scenario
    rnd = random.Random(4)
    loop = ClosedLoop(scenario="fixed:pitch_deg=-10", walk="standing", seed=4, corrections=False)
    loop.run(5.0)
    body = loop.board.body
    body.scenario = BlendedScenario(body.scenario, make_scenario(parse_scenario("fixed:roll_deg=5")),
                                    body.t_s, 1.0)
    n0 = len(loop.fusion_err_deg)
    stalls = 0
    for _ in range(600):
        late = rnd.random() < 0.03
        stalls += late
        loop.dt = rnd.uniform(0.02, 0.15) if late else 0.005
        loop.step()
    assert stalls >= 10
    assert max(loop.fusion_err_deg[n0:]) < 3.0, max(loop.fusion_err_deg[n0:])
