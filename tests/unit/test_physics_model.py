"""Physics model (issue 8): the generated MJCF, the PhysicsBody and its board. Short runs."""
import math

import mujoco
import numpy as np
import pytest

from robovie import kinematics as kin
from robovie import protocol as proto
from robovie.frames import quat_to_matrix
from robovie.sim.factory import build_board, default_spec
from robovie.physics.body import PhysicsBody
from robovie.physics.mjcf import Floor, build_mjcf, load_physics_config
from robovie.sim.motion import STANDING_STATUS
from robovie.physics.scenarios import scenario_dict
from robovie.robot_model import load_robot_model
from robovie.sim.clock import ManualClock

MODEL = load_robot_model()
ERECT = dict(MODEL.erect_pose_deg)


def stand(body, seconds, dt=0.005, t0=0.0):
    n = int(round(seconds / dt))
    for k in range(1, n + 1):
        body.step(t0 + k * dt, ERECT)
    return t0 + n * dt


@pytest.mark.parametrize("floor", [Floor.fixed(), Floor.moving(), Floor.flat_then_incline(-0.1, 0.0, 0.1)])
def test_mjcf_loads_with_17_servos_and_the_robot_mass(floor):
    m = mujoco.MjModel.from_xml_string(build_mjcf(MODEL, floor=floor))
    assert m.nu == 17
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    assert m.body_subtreemass[torso] == pytest.approx(MODEL.mass_kg, abs=1e-9)
    for name, j in MODEL.joints.items():
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert np.allclose(m.jnt_axis[jid], j.axis_in_torso)
        assert np.allclose(np.degrees(m.jnt_range[jid]), [j.min_deg, j.max_deg])
    assert all(m.geom_condim[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_foot_geom")] in (4, 6)
               for s in ("left", "right"))


def test_mjcf_forward_kinematics_matches_the_leg_kinematics():
    m = mujoco.MjModel.from_xml_string(build_mjcf(MODEL))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    pose = {n: v + rng.uniform(-10, 10) for n, v in ERECT.items()}
    for name in MODEL.joints:
        d.qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = math.radians(pose[name])
    mujoco.mj_forward(m, d)
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    R_wt, p_wt = d.xmat[torso].reshape(3, 3), d.xpos[torso]
    for side in ("left", "right"):
        R, p = kin.sole_in_torso(MODEL, side, kin.leg_joints_rad(MODEL, side, pose))
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{side}_sole")
        assert np.allclose(R_wt.T @ (d.site_xpos[site] - p_wt), p, atol=1e-9)
        assert np.allclose(R_wt.T @ d.site_xmat[site].reshape(3, 3), R, atol=1e-9)


def test_all_numbers_come_from_the_toml():
    cfg = load_physics_config(overrides={"servo": {"stall_torque_nm": 0.5}})
    m = mujoco.MjModel.from_xml_string(build_mjcf(MODEL, cfg))
    assert np.allclose(m.actuator_ctrlrange, [[-0.5, 0.5]] * 17)
    assert m.dof_damping[6] == pytest.approx(0.5 / cfg["servo"]["no_load_speed_rad_s"])


def test_standing_still_on_flat_ground_does_not_drift():
    body = PhysicsBody(MODEL)
    body.step(0.005, ERECT)
    p0, R0 = body.torso_pos().copy(), body.torso_matrix().copy()
    stand(body, 3.0, t0=0.005)
    drift = np.linalg.norm(body.torso_pos() - p0)
    turn = math.degrees(math.acos(min(1.0, (np.trace(R0.T @ body.torso_matrix()) - 1) / 2)))
    assert drift < 0.005 and turn < 1.0
    assert not body.fallen


@pytest.mark.parametrize("pitch_deg, roll_deg", [(-8.0, 0.0), (6.0, -5.0)])
def test_accelerometer_reads_gravity_direction_on_a_fixed_tilt(pitch_deg, roll_deg):
    body = PhysicsBody(MODEL, floor=Floor.fixed(math.radians(pitch_deg), math.radians(roll_deg)))
    stand(body, 1.0)
    f, alpha = body.imu_inputs()
    R_et = quat_to_matrix(body.truth()["torso_quat"])
    up_torso = R_et.T @ np.array([0.0, 0.0, 1.0])
    angle = math.degrees(math.acos(float(f @ up_torso) / np.linalg.norm(f)))
    assert angle < 1.0
    assert np.linalg.norm(f) == pytest.approx(9.80665, rel=0.01)
    assert np.linalg.norm(alpha) < 0.5
    # standing erect, the torso leans with the plane (a few degrees of servo compliance)
    tr = body.truth()
    assert abs(math.degrees(tr["torso_pitch_rad"]) - pitch_deg) < 3.0
    assert abs(math.degrees(tr["torso_roll_rad"]) - roll_deg) < 3.0


def test_servo_options_deadband_and_backlash_run():
    cfg = load_physics_config(overrides={"servo": {"deadband_deg": 0.5, "backlash_deg": 1.0}})
    body = PhysicsBody(MODEL, cfg)
    stand(body, 0.5)
    assert not body.fallen


def test_moving_floor_follows_the_hand_tilt_profile():
    board = build_board(default_spec(body="physics", scenario="hand_tilt", seed=0, slope_deg=6.0, stand_s=0.1, blend_s=0.1),
                        ManualClock())
    sc = board.scenario
    assert sc["kind"] == "hand_tilt" and sc["pitch_deg"] == -6.0 and sc["start_s"] == pytest.approx(1.2)
    body = board.physics
    clock = board.clock
    for _ in range(200):
        clock.advance(0.025)
        board.update()
    tr = body.truth()
    expected = board.physics.tilt_fn(body.physics_time_s())
    assert tr["plane_pitch_rad"] == pytest.approx(expected[0])
    R = body.d.xmat[body.m.geom_bodyid[mujoco.mj_name2id(body.m, mujoco.mjtObj.mjOBJ_GEOM, "floor")]].reshape(3, 3)
    assert math.degrees(math.atan2(-R[2, 0], R[2, 2])) == pytest.approx(math.degrees(expected[0]), abs=0.01)


def test_flat_then_incline_has_two_floor_boxes_meeting_at_the_edge():
    m = mujoco.MjModel.from_xml_string(build_mjcf(MODEL, floor=Floor.flat_then_incline(math.radians(-5), 0.0, 0.1)))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for name in ("floor", "floor_incline"):
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        R, c, h = d.geom_xmat[gid].reshape(3, 3), d.geom_xpos[gid], m.geom_size[gid]
        # the edge point (0.1, 0, 0) lies on each box's top face plane
        assert float(R[:, 2] @ (np.array([0.1, 0.0, 0.0]) - c)) == pytest.approx(h[2], abs=1e-9)


def test_scenario_presets():
    assert scenario_dict("incline_uphill", 4) == {"kind": "fixed", "pitch_deg": -4.0, "roll_deg": 0.0}
    assert scenario_dict("incline_sideways", 3)["roll_deg"] == 3.0
    assert scenario_dict({"kind": "flat_then_incline", "change_s": 3}, 6)["pitch_deg"] == -6.0
    with pytest.raises(ValueError):
        scenario_dict("nope")


def test_board_plays_stand_then_walk_and_the_offsets_reach_the_motors():
    clock = ManualClock()
    board = build_board(default_spec(body="physics", scenario="flat", seed=0, stand_s=0.2, blend_s=0.1), clock)
    status = lambda: proto.parse_var_reply(board.handle(proto.read_var_packet(MODEL.status_var))[0])[1]  # noqa: E731
    assert status() == STANDING_STATUS
    var = MODEL.joints["left_ankle_pitch"].offset_var
    board.handle(proto.write_var_packet(var, 30))         # 3.0 deg in servo units
    clock.advance(0.05)
    board.update()
    cmd = board.truth()["commanded_joints_deg"]["left_ankle_pitch"]
    assert cmd == pytest.approx(ERECT["left_ankle_pitch"] + 3.0)
    acc = proto.parse_imu_reply(board.handle(proto.read_imu_packet())[0])
    assert -1100 < acc[2] < -850                           # standing: IMU z (to the feet) reads about -1 g
    clock.advance(0.4)
    board.update()
    assert status() != STANDING_STATUS
