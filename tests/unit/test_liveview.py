"""Issue 20, the live view's pure parts: the channels' schemas (the recorder's), the 3D
scene built from the forward kinematics, the mapping of the protocol's parameters and
services onto the stages' commands, and the shipped layout."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from robovie import bus, kinematics
from robovie.frames import quat_from_roll_pitch, quat_to_matrix
from robovie.liveview import control, layout_path, scene
from robovie.liveview.server import defaults
from robovie.recorder import layout as L
from robovie.robot_model import load_robot_model
from robovie.stages.corrector import LIVE_PARAMS

MODEL = load_robot_model()
STYLE = scene.SceneStyle.from_config(defaults()["scene"])


def _p(d):
    return np.array([d["x"], d["y"], d["z"]])


def _R(q):
    return quat_to_matrix([q["w"], q["x"], q["y"], q["z"]])


# -- channels ------------------------------------------------------------------------------

@pytest.mark.parametrize("key", sorted(bus.SCHEMAS) + [bus.event_key("corrector")])
def test_a_keys_live_channel_has_the_contracts_schema(key):
    topic, name, data = L.json_channel_spec(key)
    schema = bus.schema_for(key)
    assert topic == key and name == schema.name and json.loads(data) == schema.json_schema()


def test_the_recorder_writes_the_same_json_channel(tmp_path):
    """A layout made on a recording works live: same topic, schema name, schema bytes."""
    from mcap.reader import make_reader
    from robovie.recorder.writer import McapRecorder
    key = bus.IMU_RAW
    sample = dict(t=1.0, seq=0, acc_x_counts=0, acc_y_counts=0, acc_z_counts=-1000, gyro_x_counts=0,
                  gyro_y_counts=0, pose_status=0)
    with McapRecorder(tmp_path / "r.mcap") as rec:
        rec.record(key, bus.encode(key, sample), 1_000_000_000)
    with open(tmp_path / "r.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    ch = next(c for c in summary.channels.values() if c.topic == key)
    sch = summary.schemas[ch.schema_id]
    assert (ch.topic, sch.name, sch.encoding, sch.data) == (*L.json_channel_spec(key)[:2], "jsonschema",
                                                            L.json_channel_spec(key)[2])


# -- the scene -----------------------------------------------------------------------------

def test_erect_robot_stands_with_both_soles_at_the_origin_and_legs_of_the_models_length():
    joints = dict(MODEL.erect_pose_deg)
    mid = scene.feet_midpoint_m(MODEL, joints)
    hip = np.asarray(MODEL.hip_midpoint_from_imu_m)
    assert abs(mid[0] - hip[0]) < 1e-9 and abs(mid[1]) < 1e-9
    assert mid[2] == pytest.approx(hip[2] - (MODEL.leg.full_length_m - MODEL.erect_leg_shortening_m), abs=1e-9)
    tf = scene.placed_transform(0.0, scene.TORSO, [1.0, 0.0, 0.0, 0.0], MODEL, joints)
    assert np.allclose(_p(tf["translation"]) + mid, 0.0)
    cubes = scene.robot_cubes(MODEL, joints, STYLE)
    assert len(cubes) == 2 + 2 * 5          # torso, head; per leg hip block, thigh, shank, ankle, sole
    lengths = sorted(round(c["size"]["z"], 6) for c in cubes if c["size"]["x"] == STYLE.link_width_m)
    g = MODEL.leg
    assert lengths == sorted([round(x, 6) for x in (g.hip_roll_to_pitch_m, g.thigh_m, g.shank_m,
                                                    g.ankle_to_sole_m)] * 2)


def test_tilted_torso_keeps_the_soles_at_the_origin_and_the_legs_follow_the_knee():
    joints = dict(MODEL.erect_pose_deg)
    q = quat_from_roll_pitch(math.radians(4.0), math.radians(-7.0))
    tf = scene.placed_transform(2.5, scene.TORSO, q, MODEL, joints)
    R = _R(tf["rotation"])
    assert np.allclose(R, quat_to_matrix(q))
    assert np.allclose(R @ scene.feet_midpoint_m(MODEL, joints) + _p(tf["translation"]), 0.0, atol=1e-12)
    assert tf["timestamp"] == {"sec": 2, "nsec": 500_000_000}
    # bend the left knee: the left shank box turns, the right one does not
    bent = {**joints, "left_knee": joints["left_knee"] + 30.0}
    a, b = scene.robot_cubes(MODEL, joints, STYLE), scene.robot_cubes(MODEL, bent, STYLE)
    moved = [i for i, (x, y) in enumerate(zip(a, b)) if x["pose"] != y["pose"]]
    assert moved and all(i < 2 + 5 for i in moved)   # only the left leg's boxes (listed first)
    # each link box is centred between the chain's joints
    chain = kinematics.leg_chain_in_torso(MODEL, "left", kinematics.leg_joints_rad(MODEL, "left", bent))
    centres = [_p(c["pose"]["position"]) for c in b[2:6]]
    assert np.allclose(centres, [(p + p2) / 2 for (_R1, p), (_R2, p2) in zip(chain[:-1], chain[1:])])


def test_plane_frame_follows_the_slope_convention():
    # + pitch: the ground falls away ahead (its x axis points down); + roll: left side higher
    tf = scene.plane_transform(0.0, scene.GROUND, 10.0, 0.0)
    assert (_R(tf["rotation"]) @ [1, 0, 0])[2] < -0.1
    tf = scene.plane_transform(0.0, scene.GROUND, 0.0, 10.0)
    assert (_R(tf["rotation"]) @ [0, 1, 0])[2] > 0.1


def test_frame_transforms_use_the_truth_for_the_ground_in_the_sim_and_the_estimate_otherwise():
    joints = dict(MODEL.erect_pose_deg)
    orient = {"quat_wxyz": [1.0, 0.0, 0.0, 0.0]}
    slope = {"slope_pitch_deg": 3.0, "slope_roll_deg": -1.0, "ready": True}
    truth = {"torso_quat_wxyz": [1.0, 0.0, 0.0, 0.0], "plane_pitch_deg": 6.0, "plane_roll_deg": 0.0}
    with_truth = {t["child_frame_id"]: t for t in scene.frame_transforms(0.0, MODEL, joints, orient, slope, truth)["transforms"]}
    assert set(with_truth) == {scene.TORSO, scene.TORSO_TRUE, scene.GROUND, scene.GROUND_ESTIMATED}
    assert with_truth[scene.GROUND]["rotation"] == scene.plane_transform(0, "g", 6.0, 0.0)["rotation"]
    robot = {t["child_frame_id"]: t for t in scene.frame_transforms(0.0, MODEL, joints, orient, slope, None)["transforms"]}
    assert set(robot) == {scene.TORSO, scene.GROUND, scene.GROUND_ESTIMATED}
    assert robot[scene.GROUND]["rotation"] == robot[scene.GROUND_ESTIMATED]["rotation"]
    assert all(t["parent_frame_id"] == scene.WORLD for t in robot.values())


@pytest.mark.parametrize("pitch,roll,direction", [(5.0, 0.0, (1, 0)), (-5.0, 0.0, (-1, 0)), (0.0, 5.0, (0, -1)),
                                                  (0.0, -5.0, (0, 1))])
def test_slope_arrow_points_downhill_with_a_length_proportional_to_the_inclination(pitch, roll, direction):
    a = scene.slope_arrow({"slope_pitch_deg": pitch, "slope_roll_deg": roll, "ready": True}, STYLE)
    x_axis = _R(a["pose"]["orientation"]) @ [1, 0, 0]
    assert np.allclose(x_axis[:2], direction, atol=1e-9)
    assert a["shaft_length"] + a["head_length"] == pytest.approx(STYLE.arrow_m_per_deg * 5.0)
    assert a["color"] == dict(zip("rgba", STYLE.arrow_rgba))
    big = scene.slope_arrow({"slope_pitch_deg": 80.0, "slope_roll_deg": 0.0, "ready": False}, STYLE)
    assert big["shaft_length"] + big["head_length"] == pytest.approx(STYLE.arrow_max_m)
    assert big["color"] == dict(zip("rgba", STYLE.arrow_not_ready_rgba))
    assert scene.slope_arrow({"slope_pitch_deg": 0.0, "slope_roll_deg": 0.0, "ready": True}, STYLE) is None


def test_scene_update_has_the_plane_the_robot_and_the_arrow_in_their_frames():
    su = scene.scene_update(1.0, MODEL, dict(MODEL.erect_pose_deg),
                            {"slope_pitch_deg": 2.0, "slope_roll_deg": 0.0, "ready": True}, STYLE)
    ents = {e["id"]: e for e in su["entities"]}
    assert ents["plane"]["frame_id"] == scene.GROUND and len(ents["plane"]["cubes"]) == 1
    assert ents["robot"]["frame_id"] == scene.TORSO and len(ents["robot"]["cubes"]) == 12
    assert ents["slope_estimate"]["frame_id"] == scene.GROUND_ESTIMATED and len(ents["slope_estimate"]["arrows"]) == 1


def test_commanded_joints_are_the_walk_pose_plus_offsets():
    from robovie.walk import load_walk
    walk = load_walk("default", model=MODEL)
    j = scene.commanded_joints_deg(MODEL, walk, (1, 0.0), {"left_knee": 2.5, "unknown_joint": 9.0})
    base = walk.joints_deg_at(walk.time_of(1, 0.0))
    assert j["left_knee"] == pytest.approx(base["left_knee"] + 2.5) and "unknown_joint" not in j
    assert scene.commanded_joints_deg(MODEL, walk, None, None) == dict(MODEL.erect_pose_deg)


def test_the_sdk_builds_and_encodes_every_scene_message():
    pytest.importorskip("foxglove")
    from robovie.liveview.server import to_sdk
    joints = dict(MODEL.erect_pose_deg)
    slope = {"slope_pitch_deg": 2.0, "slope_roll_deg": 1.0, "ready": True}
    tf = scene.frame_transforms(1.0, MODEL, joints, {"quat_wxyz": [1.0, 0, 0, 0]}, slope, None)
    su = scene.scene_update(1.0, MODEL, joints, slope, STYLE)
    a, b = to_sdk("FrameTransforms", tf).encode(), to_sdk("SceneUpdate", su).encode()
    assert len(a) > 3 * 40 and len(b) > 12 * 40       # every transform and box made it into the bytes
    assert b"torso" in a and b"robot" in b and b"slope_estimate" in b


# -- control -------------------------------------------------------------------------------

def test_parameters_map_onto_the_corrector_commands():
    reqs = control.plan_set({"corrector.c": 0.1, "corrector.c_b": 0.6, "corrector.enabled": False}, LIVE_PARAMS)
    assert reqs == [control.Request("corrector", "set", {"c": 0.1, "c_b": 0.6}),
                    control.Request("corrector", "off", {})]
    assert control.plan_set({"corrector.enabled": True}, LIVE_PARAMS) == [control.Request("corrector", "on", {})]
    with pytest.raises(ValueError, match="not a live parameter"):
        control.plan_set({"corrector.tick_s": 0.1}, LIVE_PARAMS)
    with pytest.raises(ValueError, match="true or false"):
        control.plan_set({"corrector.enabled": 1}, LIVE_PARAMS)
    assert control.parameter_names(LIVE_PARAMS)[0] == control.ENABLED


def test_parameters_come_from_the_correctors_status():
    st = {"state": "active", "extra": {"enabled": True, "params": {"c": 0.05, "arm_input": "torso"}}}
    assert control.parameters_from_status(st) == {"corrector.c": 0.05, "corrector.arm_input": "torso",
                                                  "corrector.enabled": True}
    assert control.parameters_from_status(None) == {} and control.parameters_from_status({"extra": {}}) == {}
    state = control.corrector_state(3.0, {**st, "extra": {**st["extra"], "active": True, "reason": ""}})
    assert state["t"] == 3.0 and state["enabled"] and state["active"] and state["params"]["c"] == 0.05


def test_services_map_onto_the_stages_commands():
    assert control.service_request("slope-estimator/reset", b"") == control.Request("slope-estimator", "reset", {})
    assert control.service_request("corrector/set", b'{"c": 0.2}') == control.Request("corrector", "set", {"c": 0.2})
    with pytest.raises(ValueError, match="unknown service"):
        control.service_request("usb-bridge/arm", b"")
    with pytest.raises(ValueError, match="no arguments"):
        control.service_request("corrector/on", b'{"c": 1}')
    with pytest.raises(ValueError, match="JSON object"):
        control.service_request("corrector/set", b"[1]")


def test_the_live_view_may_command_the_corrector_and_slope_estimator_but_not_the_bridge():
    import zenoh
    from robovie.bus import security
    c = zenoh.Config()
    c.insert_json5("access_control", security.acl_text())
    acl = json.loads(c.get_json("access_control"))
    pol = next(p for p in acl["policies"] if p["subjects"] == ["foxglove"])
    rules = {r["id"]: r for r in acl["rules"]}
    queries = [k for r in pol["rules"] if "query" in rules[r]["messages"] for k in rules[r]["key_exprs"]]
    assert sorted(queries) == ["robovie/@cmd/corrector/**", "robovie/@cmd/slope-estimator/**"]
    assert "foxglove" in security.IDENTITIES
    assert not any("foxglove" in s.get("usernames", []) for s in acl["subjects"] if s["id"] == "operators")


# -- the layout ----------------------------------------------------------------------------

def test_the_shipped_layout_names_only_topics_the_live_view_serves():
    text = layout_path().read_text()
    lay = json.loads(text)
    assert lay["configById"] and lay["layout"]
    served = {*bus.SCHEMAS, "/tf", "/scene", "/corrector/state"}
    used = {m.split(".")[0] for cfg in lay["configById"].values() for m in _message_paths(cfg)}
    assert used and used <= served, used - served
    for key in (bus.ORIENT, bus.SLOPE, bus.OFFSETS, "/corrector/state"):
        assert key in used
    assert any(k.startswith("3D!") for k in lay["configById"])


def _message_paths(obj):
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in ("value", "topicPath", "path") and isinstance(v, str) and v and not v.startswith("/scene"):
                yield v
            else:
                yield from _message_paths(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _message_paths(v)


# -- the tool's own pieces ------------------------------------------------------------------

def test_slow_client_reports_from_the_sdk_log_are_counted_per_client():
    import logging
    from robovie.liveview.server import _SlowClientCounter
    h = _SlowClientCounter()
    log = logging.getLogger("test.liveview.sdk")
    log.addHandler(h)
    log.setLevel(logging.INFO)
    try:
        for addr in ("127.0.0.1:5000", "127.0.0.1:5000", "127.0.0.1:6000"):
            log.info("outbox for client %s full", addr)
        log.info("Registered client 127.0.0.1:7000")
    finally:
        log.removeHandler(h)
    assert dict(h.events) == {"127.0.0.1:5000": 2, "127.0.0.1:6000": 1}


def test_the_tools_config_is_range_checked():
    from robovie.config import ConfigError, layered
    from robovie.liveview.server import validate
    base = defaults()
    for bad in ("foxglove.port=70000", "scene.rate_hz=0", "foxglove.backlog_messages=0", "control.command_timeout_s=0"):
        with pytest.raises(ConfigError):
            layered(base, None, [bad], validate)
    assert layered(base, None, ["foxglove.port=9000"], validate)["foxglove"]["port"] == 9000


def test_up_foxglove_starts_the_live_view_beside_the_pipeline_with_its_address_and_walk():
    import argparse
    from robovie.cli import up
    p = argparse.ArgumentParser()
    up.add_arguments(p)
    names = lambda args: [c.name for c in up.build_children(args)]
    plain = names(p.parse_args([]))
    assert "foxglove" not in plain
    kids = {c.name: c for c in up.build_children(p.parse_args(["--foxglove", "--foxglove-port", "9100",
                                                                "--walk", "standing"]))}
    argv = kids["foxglove"].argv
    assert argv[argv.index("--port") + 1] == "9100" and argv[argv.index("--host") + 1] == "127.0.0.1"
    assert argv[argv.index("--walk") + 1] == "standing" and "foxglove" in argv
    assert set(kids) == set(plain) | {"foxglove"}    # beside the pipeline, not instead of a stage
