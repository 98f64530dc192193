"""The schemas' accepting path (bus.Schema.validate, issue 18) decides as the full check does.

validate() first tries per-field functions built once per schema that only accept what is
plainly valid; anything else goes to the full field-by-field check. These tests hold the
two to the same verdict, the same normalised output and the same error message, on valid
messages of every key and on messages with one field replaced by an arbitrary value.
"""
import math

import pytest
from hypothesis import given, settings, strategies as st

from robovie import bus

PID = "0123456789abcdef"
VALID = {
    bus.IMU_RAW: dict(v=2, seq=0, t=1.0, pub="usb-bridge", pub_id=PID, acc_x_counts=10, acc_y_counts=-5,
                      acc_z_counts=1000, gyro_x_counts=3, gyro_y_counts=-3, pose_status=2, source="sim"),
    bus.ORIENT: dict(v=2, seq=3, t=12.5, pub="fusion", pub_id=PID, quat_wxyz=[1.0, 0.0, 0.0, 0.0],
                     roll_deg=0.0, pitch_deg=1.5, gyro_x_rad_s=0.1, gyro_y_rad_s=-0.2, quality="ok",
                     mode="tilt", vgyro_used=False),
    bus.SLOPE: dict(v=1, seq=3, t=12.5, slope_pitch_deg=6, slope_roll_deg=-0.5, var_pitch_deg2=0.1,
                    var_roll_deg2=0.2, mode="walking", ready=True),
    bus.OFFSETS: dict(v=2, seq=1, t=2.0, pub="corrector", pub_id=PID,
                      offsets_deg={"left_ankle_pitch": 3, "right_ankle_pitch": -1.5}, active=True, reason="",
                      orient_t=1.99),
}

ANY = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=30) | st.sampled_from(["ok", "walking", "usb-bridge", PID, "left_ankle_pitch"]),
    lambda inner: st.lists(inner, max_size=5) | st.tuples(inner, inner, inner, inner)
    | st.dictionaries(st.text(max_size=20) | st.sampled_from(["left_ankle_pitch", "Bad"]), inner, max_size=4),
    max_leaves=8)


def _verdict(f, msg):
    try:
        return ("ok", f(msg))
    except Exception as e:      # the type and the message must agree too
        return (type(e).__name__, str(e))


def _same(a, b):
    """Equal verdicts, nan-aware and type-strict (1 and 1.0 are not the same output)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    return a == b


@pytest.mark.parametrize("key", sorted(VALID))
def test_valid_messages_take_the_accepting_path_with_the_full_checks_output(key):
    s = bus.schema_for(key)
    plain = s._validate_plain(VALID[key])          # accepted without the full check
    assert _same(plain, s._validate_full(VALID[key]))
    assert type(plain["t"]) is float and all(type(v) is float for v in plain.get("offsets_deg", {}).values())


@settings(max_examples=400, deadline=None)
@given(key=st.sampled_from(sorted(VALID)), field=st.text(min_size=1, max_size=3) | st.sampled_from(
    sorted({f.name for k in VALID for f in bus.schema_for(k).all_fields})), value=ANY, drop=st.booleans())
def test_one_field_changed_gets_the_same_verdict_and_message(key, field, value, drop):
    s = bus.schema_for(key)
    msg = dict(VALID[key])
    if drop:
        msg.pop(field, None)
    else:
        msg[field] = value
    assert _same(_verdict(s.validate, msg), _verdict(s._validate_full, msg))


@pytest.mark.parametrize("msg", [[1, 2], None, {"v": True}, {**VALID[bus.ORIENT], "quat_wxyz": [1.0, 1.0, 0, 0]},
                                 {**VALID[bus.ORIENT], "pitch_deg": math.inf}, {**VALID[bus.ORIENT], "v": 1}])
def test_refusals_keep_their_reason(msg):
    s = bus.schema_for(bus.ORIENT)
    assert _verdict(s.validate, msg)[0] == "ValueError"
    assert _same(_verdict(s.validate, msg), _verdict(s._validate_full, msg))


def test_the_accepting_path_is_one_function_per_schema_and_its_name_memo_stays_bounded():
    """Step 5 of issue 18 writes each schema's accepting path out as one function; a pub name or
    id that matched its pattern once is remembered (at most 256 per field), what did not
    match never is, and the verdicts stay the full check's."""
    s = bus.schema_for(bus.IMU_RAW)
    assert "def _validate_plain(msg):" in s._validate_plain.source
    for i in range(300):
        msg = {**VALID[bus.IMU_RAW], "pub": f"stage-{i}", "pub_id": f"{i:016x}"}
        assert _same(s._validate_plain(msg), s._validate_full(msg))
        assert s._validate_plain(msg) == s._validate_full(msg)      # a second time: from the memo
    for bad in ("Stage", "-x", "a" * 42, "stage 1"):
        msg = {**VALID[bus.IMU_RAW], "pub": bad}
        with pytest.raises(bus._NotPlain):
            s._validate_plain(msg)
        assert _same(_verdict(s.validate, msg), _verdict(s._validate_full, msg))
        assert _verdict(s.validate, msg)[0] == "ValueError"
    seen = [v for k, v in s._validate_plain.__globals__.items() if k.startswith("seen_")]
    assert seen and all(len(x) <= 256 for x in seen)


@settings(max_examples=300, deadline=None)
@given(key=st.sampled_from(sorted(VALID)), field=st.text(min_size=1, max_size=3) | st.sampled_from(
    sorted({f.name for k in VALID for f in bus.schema_for(k).all_fields})), value=ANY, drop=st.booleans())
def test_check_publication_is_encode_without_the_bytes(key, field, value, drop):
    """issue 18 step 7: the in-process pipeline with no tap checks its messages with
    check_publication; it must refuse what encode refuses, with the same error, and accept
    what encode packs."""
    import msgpack
    msg = dict(VALID[key])
    if drop:
        msg.pop(field, None)
    else:
        msg[field] = value
    enc, chk = _verdict(lambda m: bus.encode(key, m), msg), _verdict(lambda m: bus.check_publication(key, m), msg)
    assert enc[0] == chk[0] or (enc[0] == "ok" and chk == ("ok", None))
    if enc[0] == "ok":
        assert chk == ("ok", None)
        assert _same(msgpack.unpackb(enc[1], raw=False), bus._publishable(key, msg))
    else:
        assert enc == chk


def test_the_publisher_id_is_drawn_once_per_process_and_again_in_a_forked_child():
    """issue 18 step 7: the id is kept (no getpid per message) and a fork forgets it."""
    import os
    a = bus.identity()[1]
    assert bus.identity()[1] == a and bus.derived_id("fusion") == bus.derived_id("fusion")
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:        # the child: report its id and leave at once
        try:
            os.write(w, bus.identity()[1].encode() + b" " + bus.derived_id("fusion").encode())
        finally:
            os._exit(0)
    os.close(w)
    got = os.read(r, 200).decode().split()
    os.close(r)
    os.waitpid(pid, 0)
    assert len(got) == 2 and got[0] != a and len(got[0]) == 16 and got[1] != bus.derived_id("fusion")
    assert bus.identity()[1] == a
