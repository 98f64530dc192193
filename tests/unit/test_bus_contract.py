"""The bus contract: encode/decode round trips and strict rejection of bad payloads."""
import math

import msgpack
import pytest

from robovie import bus


def _orient(**kw):
    m = dict(seq=3, t=12.5, quat_wxyz=[1.0, 0.0, 0.0, 0.0], roll_deg=0.0, pitch_deg=1.5,
             gyro_x_rad_s=0.1, gyro_y_rad_s=-0.2, quality="ok")
    m.update(kw)
    return m


def test_round_trip_every_key_sets_version():
    raw = dict(seq=0, t=1.0, acc_x_counts=10, acc_y_counts=-5, acc_z_counts=1000,
               gyro_x_counts=3, gyro_y_counts=-3, pose_status=2)
    out = bus.decode(bus.IMU_RAW, bus.encode(bus.IMU_RAW, raw))
    assert out["v"] == bus.SCHEMA_VERSION == 2 and out["acc_z_counts"] == 1000 and out["pose_status"] == 2
    assert (out["pub"], out["pub_id"]) == bus.identity()      # the publisher's identity, filled in
    o = bus.decode(bus.ORIENT, bus.encode(bus.ORIENT, _orient()))
    assert o["pitch_deg"] == 1.5 and o["quality"] == "ok"
    off = dict(seq=1, t=2.0, offsets_deg={"left_ankle_pitch": 3.0}, active=True, reason="")
    assert bus.decode(bus.OFFSETS, bus.encode(bus.OFFSETS, off))["offsets_deg"] == {
        "left_ankle_pitch": 3.0}


@pytest.mark.parametrize("payload,reason", [
    (b"\xc1garbage", "not msgpack"),
    (msgpack.packb([1, 2, 3]), "must be a map"),
    (msgpack.packb({"v": 1}), "missing field"),
    (msgpack.packb({**_orient(), "v": 1, "roll_deg": "x"}), "must be a number"),
    (msgpack.packb({**_orient(), "v": 1, "roll_deg": math.nan}), "not finite"),
    (msgpack.packb({**_orient(), "v": 1, "roll_deg": 400.0}), "outside"),
    (msgpack.packb({**_orient(), "v": 1, "quat_wxyz": [1.0] * 60}), "4 elements"),
    (msgpack.packb({**_orient(), "v": 1, "quat_wxyz": [1.0, 1.0, 0.0, 0.0]}), "unit quat"),
    (msgpack.packb({**_orient(), "v": 3}), "schema version"),
    (msgpack.packb({**_orient(), "v": 2}), "missing field pub"),            # v2 names its publisher
    (msgpack.packb({**_orient(), "v": 2, "pub": "fusion", "pub_id": "xyz"}), "pub_id"),
    (msgpack.packb({**_orient(), "v": 1, "pub": "fusion", "pub_id": "0" * 16}), "version-1"),
    (msgpack.packb({**_orient(), "v": 1, "extra": 1}), "unknown field"),
    (msgpack.packb({**_orient(), "v": 1, "seq": True}), "must be an int"),
    (msgpack.packb({**_orient(), "v": 1, "quality": "great"}), "not one of"),
    (msgpack.packb({**_orient(), "v": 1, "t": -1.0}), "outside"),
    (b"\x00" * (bus.MAX_PAYLOAD_BYTES + 1), "bytes >"),
    (msgpack.packb(list(range(100))), "not msgpack"),  # over the array cap
])
def test_bad_payloads_raise_decode_error_with_reason(payload, reason):
    with pytest.raises(bus.DecodeError) as ei:
        bus.decode(bus.ORIENT, payload)
    assert reason in ei.value.reason


def test_encode_refuses_what_decode_would_refuse():
    with pytest.raises(bus.EncodeError):
        bus.encode(bus.ORIENT, _orient(pitch_deg=float("inf")))
    with pytest.raises(bus.EncodeError):
        bus.encode(bus.OFFSETS, dict(seq=0, t=0.0, offsets_deg={"Bad Key": 1.0}, active=True,
                                     reason=""))


def test_control_keys_are_outside_the_data_wildcard():
    # '@' chunks are matched verbatim only, so robovie/** never sees them.
    for k in (bus.alive_key("fusion"), bus.status_key("fusion"), bus.cmd_key("slope-estimator", "reset")):
        assert "/@" in k
    for k in bus.data_keys():
        assert "@" not in k and k.startswith("robovie/")
    with pytest.raises(ValueError):
        bus.status_key("../evil")


def test_json_schema_lists_every_field_and_validates_a_sample():
    jsonschema = pytest.importorskip("jsonschema")
    for key, schema in bus.SCHEMAS.items():
        js = schema.json_schema()
        assert set(js["properties"]) == {f.name for f in schema.all_fields}
    jsonschema.validate(bus.decode(bus.ORIENT, bus.encode(bus.ORIENT, _orient())),
                        bus.SCHEMAS[bus.ORIENT].json_schema())


def test_event_keys_use_the_event_schema():
    k = bus.event_key("corrector")
    m = bus.decode(k, bus.encode(k, dict(seq=0, t=1.0, kind="fall", detail="tilt 50 deg")))
    assert m["kind"] == "fall"
