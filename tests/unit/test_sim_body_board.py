"""Kinematic body, scenarios and the simulated board, with fake legs and a held pose so
they do not depend on the robot model; test_sim_model_walk.py uses the real model."""
import math

import numpy as np
import pytest

from robovie import protocol as p
from robovie.frames import GRAVITY_M_S2, quat_to_matrix
from robovie.sim.board import HeldPose, OffsetMap, SimBoard
from robovie.sim.body import KinematicBody
from robovie.sim.clock import ManualClock
from robovie.sim.config import load_board_config, load_calibration
from robovie.sim.imu_model import ImuQuirks, Vsix001Model, accel_counts_to_torso_g
from robovie.sim.scenarios import make_scenario

CFG = load_board_config()


def fake_sole(side, joints):
    """Legs straight down; 'lift_<side>' (deg, used as mm) raises that foot."""
    y = 0.03 if side == "left" else -0.03
    return np.eye(3), np.array([0.0, y, -0.2 + joints.get(f"lift_{side}", 0.0) / 1000.0])


def make_board(scenario, joints=None, quirks=None, seed=3, clock=None, **cfg):
    joints = joints or {"lift_left": 0.0, "lift_right": 0.0}
    clock = clock or ManualClock()
    body = KinematicBody(fake_sole, make_scenario(scenario), servo_max_speed_rad_s=9.52)
    imu = Vsix001Model(CFG["imu"], np.random.default_rng(seed), quirks)
    offsets = OffsetMap({"lift_left": 70, "lift_right": 71}, {"lift_left": 10.0, "lift_right": 10.0})
    board = SimBoard({**CFG["board"], **cfg}, imu, body, HeldPose(joints, status=5), offsets,
                     status_var=100, clock=clock)
    return board, clock


def test_scenarios_shapes():
    assert make_scenario({"kind": "fixed", "roll_deg": 10}).tilt_at(3.0) == (0.0, pytest.approx(math.radians(10)))
    r = make_scenario({"kind": "ramp", "pitch_deg": 4, "start_s": 1, "duration_s": 2})
    assert r.tilt_at(0.5) == (0, 0) and r.tilt_at(2.0)[0] == pytest.approx(math.radians(2))
    h = make_scenario("hand_tilt")
    assert h.tilt_at(0.0) == (0.0, 0.0)
    assert abs(math.degrees(h.tilt_at(4.0)[1]) - 12) <= 0.5 + 1e-9   # 12° ± wobble
    assert h.tilt_at(2.5)[1] != h.tilt_at(2.6)[1]
    f = make_scenario("flat_then_incline")
    assert f.tilt_at(1.0) == (0.0, 0.0) and f.tilt_at(10.0)[0] == pytest.approx(math.radians(-5))


@pytest.mark.parametrize("bad", [{"kind": "nope"}, {"kind": "ramp", "duration_s": 0},
                                 {"kind": "fixed", "rol_deg": 3}, {"roll_deg": 3},
                                 {"kind": "fixed", "roll_deg": "3"}])
def test_bad_scenarios(bad):
    with pytest.raises(ValueError):
        make_scenario(bad)


def test_body_on_fixed_plane_has_plane_orientation_and_gravity():
    body = KinematicBody(fake_sole, make_scenario({"kind": "fixed", "pitch_deg": 10}), 9.52)
    for k in range(5):
        body.step(k / 240, {"lift_left": 0.0, "lift_right": 0.0})
    t = body.truth()
    assert t["torso_pitch_rad"] == pytest.approx(math.radians(10), abs=1e-9)
    f, alpha = body.imu_inputs()
    R = quat_to_matrix(t["torso_quat"])
    np.testing.assert_allclose(R @ f, [0, 0, GRAVITY_M_S2], atol=1e-6)
    np.testing.assert_allclose(alpha, 0, atol=1e-6)


def test_stance_is_the_lower_foot():
    body = KinematicBody(fake_sole, make_scenario("fixed"), 9.52)
    body.step(0.0, {"lift_left": 20.0, "lift_right": 0.0})
    assert body.truth()["stance"] == "right"
    body = KinematicBody(fake_sole, make_scenario("fixed"), 9.52)
    body.step(0.0, {"lift_left": 0.0, "lift_right": 20.0})
    assert body.truth()["stance"] == "left"


def test_servo_speed_limits_joint_motion():
    body = KinematicBody(fake_sole, make_scenario("fixed"), servo_max_speed_rad_s=math.radians(100))
    body.step(0.0, {"lift_left": 0.0})
    body.step(0.1, {"lift_left": 50.0})
    assert body.truth()["joints_deg"]["lift_left"] == pytest.approx(10.0)


def test_rotating_plane_gives_angular_acceleration_about_torso_x():
    body = KinematicBody(fake_sole, make_scenario({"kind": "hand_tilt", "roll_deg": 12, "wobble_deg": 0}), 9.52)
    dt = 1 / 240
    for k in range(int(1.5 / dt)):
        body.step(k * dt, {})
    _, alpha = body.imu_inputs()
    # smoothstep 0→12° over 3 s starting at 1 s: α = 12°·6/9 (1−2x) at x = 1/6
    expected = math.radians(12) * 6 / 9 * (1 - 2 * (0.5 / 3))
    assert alpha[0] == pytest.approx(expected, rel=0.05)
    assert abs(alpha[1]) < 1e-3 * abs(expected)


def test_tilted_plane_accel_through_calibration_within_0p1_deg():
    board, clock = make_board({"kind": "fixed", "pitch_deg": 10.0}, quirks=ImuQuirks.all_off())
    clock.advance(0.1)
    ax, ay, az, _, _ = p.parse_imu_reply(board.handle(p.read_imu_packet())[0])
    g_torso = accel_counts_to_torso_g((ax, ay, az), board.imu.nominal_calibration(), CFG["imu"]["axes_in_torso"])
    truth = board.truth()
    up_torso = quat_to_matrix(truth["torso_quat"]).T @ [0, 0, 1]
    cos = np.dot(g_torso, up_torso) / np.linalg.norm(g_torso)
    assert math.degrees(math.acos(min(1, cos))) < 0.1
    assert truth["torso_pitch_rad"] == pytest.approx(math.radians(10))


def test_tilted_plane_with_shipped_calibration_and_zero_scale_quirks_on():
    quirks = ImuQuirks(misalignment=False, noise=False, dropouts=False, gyro_offset_shift=False)
    board, clock = make_board({"kind": "fixed", "roll_deg": 10.0}, quirks=quirks)
    clock.advance(0.1)
    ax, ay, az, _, _ = p.parse_imu_reply(board.handle(p.read_imu_packet())[0])
    g_torso = accel_counts_to_torso_g((ax, ay, az), load_calibration(), CFG["imu"]["axes_in_torso"])
    roll_meas = math.atan2(g_torso[1], g_torso[2])
    assert math.degrees(abs(roll_meas - board.truth()["torso_roll_rad"])) < 0.1


def test_write_then_read_var_and_status():
    board, clock = make_board("fixed")
    assert board.handle(p.write_var_packet(90, -1234)) == []
    assert p.parse_var_reply(board.handle(p.read_var_packet(90))[0]) == (90, -1234)
    assert p.parse_var_reply(board.handle(p.read_var_packet(100))[0]) == (100, 5)


def test_read_only_and_garbage_are_refused_and_counted():
    board, _ = make_board("fixed")
    crafted = bytearray(p.write_var_packet(70, 1))
    crafted[4] = 2 * 10                    # variable 10 is not user-writable
    assert board.handle(bytes(crafted)) == [] and board.var(10) == 0
    assert board.counters["refused_writes"] == 1
    assert board.handle(b"\x00" * 64) == [] and board.counters["dropped_packets"] == 1


def test_offset_variable_moves_the_motor_after_a_motor_tick():
    board, clock = make_board("fixed")
    board.handle(p.write_var_packet(70, 150))         # 150 units / 10 per deg = 15
    clock.advance(0.001)
    board.update()
    assert board.commanded_joints_deg(0.0)["lift_left"] == 0.0   # not latched before the tick
    clock.advance(0.03)
    board.update()
    assert board.commanded_joints_deg(0.0)["lift_left"] == pytest.approx(15.0)
    assert board.truth()["stance"] == "right"


def test_offsets_latched_per_pose_when_configured():
    board, clock = make_board("fixed", offset_latch="pose")
    board.handle(p.write_var_packet(70, 150))
    clock.advance(1.0)
    board.update()
    assert board.commanded_joints_deg(0.0)["lift_left"] == 0.0   # held pose never ends


def test_imu_faster_than_max_rate_repeats_last_conversion():
    board, clock = make_board({"kind": "hand_tilt"})
    clock.advance(1.5)
    a = board.handle(p.read_imu_packet())[0]
    clock.advance(0.5 / CFG["board"]["imu_max_rate_hz"])
    b = board.handle(p.read_imu_packet())[0]
    clock.advance(1.0 / CFG["board"]["imu_max_rate_hz"])
    c = board.handle(p.read_imu_packet())[0]
    assert a == b and b != c
    assert board.counters["imu_conversions"] == 2 and board.counters["imu_reads"] == 3


def test_imu_variables_mirror_the_conversion():
    board, clock = make_board("fixed", quirks=ImuQuirks.all_off())
    values = p.parse_imu_reply(board.handle(p.read_imu_packet())[0])
    assert tuple(board.var(i) for i in range(129, 134)) == values


def test_board_rejects_non_user_offset_variable():
    with pytest.raises(ValueError):
        SimBoard(CFG["board"], None, None, HeldPose({}), OffsetMap({"a": 5}, {"a": 1.0}), 100, ManualClock())


def _walk_on_plane(scenario, seconds=4.0, dt=1 / 240):
    """The default walk on the real model's kinematic body: per-step (t, |f|/g, stance, p)."""
    from robovie.robot_model import load_robot_model
    from robovie.walk import load_walk
    body = KinematicBody.from_model(load_robot_model(), make_scenario(scenario), 9.52,
                                    stance_hysteresis_m=CFG["board"]["stance_hysteresis_m"])
    walk = load_walk("default")
    rows = []
    for k in range(int(seconds / dt)):
        body.step(k * dt, walk.joints_deg_at(k * dt))
        f, _ = body.imu_inputs()
        t = body.truth()
        rows.append((k * dt, float(np.linalg.norm(f)) / GRAVITY_M_S2, t["stance"], np.array(t["torso_pos_m"])))
    return rows[3:]       # the first steps have no finite-difference history


@pytest.mark.parametrize("scenario", ["fixed", {"kind": "fixed", "pitch_deg": 10.0, "roll_deg": -5.0}])
def test_walk_specific_force_stays_near_gravity_across_stance_switches(scenario):
    rows = _walk_on_plane(scenario)
    switches = [i for i in range(1, len(rows)) if rows[i][2] != rows[i - 1][2]]
    assert len(switches) >= 8                      # 4 gait cycles: at least two per cycle
    g = np.array([r[1] for r in rows])
    # a hard re-anchoring of the stance sole gave 3.7 g here; the walk's own bobbing is < 0.25 g
    assert np.all(np.abs(g - 1.0) < 0.3), f"|f| in [{g.min():.3f}, {g.max():.3f}] g"
    for i in switches:                             # no spike at (or right after) a switch
        assert np.all(np.abs(g[i - 1:i + 3] - 1.0) < 0.3)


def test_walk_torso_position_is_continuous_and_does_not_sink():
    dt = 1 / 240
    rows = _walk_on_plane("fixed", seconds=4.0, dt=dt)
    p = np.array([r[3] for r in rows])
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert step.max() < 0.001                      # < 0.24 m/s anywhere: no jump
    # velocity continuous too: each position within 0.05 mm (≈ 0.3 g·dt²) of the linear
    # extrapolation of the two before it, also at every stance switch
    switches = [i for i in range(2, len(rows)) if rows[i][2] != rows[i - 1][2]]
    assert switches
    resid = np.linalg.norm(p[2:] - (2 * p[1:-1] - p[:-2]), axis=1)
    assert resid.max() < 5e-5, f"max second difference {resid.max() * 1e3:.3f} mm"
    # the walk is periodic (1 s cycle): the torso height repeats, no sinking step by step
    per_cycle = int(round(1.0 / dt))
    dz = p[per_cycle:, 2] - p[:-per_cycle, 2]
    assert np.abs(dz).max() < 5e-5, f"torso height drifts {np.abs(dz).max() * 1e3:.3f} mm per cycle"


def test_update_at_a_time_already_brought_up_to_date_changes_nothing():
    """SimBoard.update skips a time it already brought up to date (issue 18 step 5: the packets
    of one bridge cycle): a board whose skip is disabled goes through the same packets, writes
    between them included, to the same replies, memory, latched offsets, counters and body."""
    a, ca = make_board({"kind": "hand_tilt"}, seed=5)
    b, cb = make_board({"kind": "hand_tilt"}, seed=5)
    b_update = SimBoard.update

    def no_skip():
        b._settled_s = None
        b_update(b)
    b.update = no_skip
    rng = np.random.default_rng(1)
    for k in range(600):
        dt = (0.005, 0.0, 0.0125, 1 / 60)[k % 4]      # repeated times, motor-tick multiples
        ca.advance(dt)
        cb.advance(dt)
        packets = [p.read_imu_packet(), p.write_var_packet(70 + k % 2, int(rng.integers(-300, 300))),
                   p.read_var_packet(100), p.read_var_packet(70)]
        for pkt in packets:
            assert a.handle(pkt) == b.handle(pkt)
        a.update()
        b.update()
        assert a._latched_deg == b._latched_deg and a.counters == b.counters
    assert a._mem.tolist() == b._mem.tolist() and a.truth() == b.truth()
    assert a.counters["motor_ticks"] > 100 and a.counters["imu_conversions"] > 100
