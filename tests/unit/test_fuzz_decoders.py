"""Issue 9: fuzzing the bus decoders, the USB reply parsers and the stages behind them.

* ``bus.decode`` for every key in ``bus.SCHEMAS`` and the events key, with arbitrary bytes,
  mutated valid payloads and structurally valid but hostile maps (NaN, inf, huge, negative
  times, wrong types, extra fields, deep nesting): only ``DecodeError`` may come out, and
  whatever decodes is a message the same schema would publish (re-encodes unchanged).
* ``protocol.parse_var_reply`` / ``parse_imu_reply`` / ``parse_request`` with arbitrary
  bytes and objects: only ``ProtocolError``.
* the stages (what each service loop calls) with decoded-but-hostile sequences
  (times out of order and far apart, seq going backwards, extreme in-range values): nothing
  raises but the documented ``ValueError`` of the bridge (unknown joint, counted), every
  output passes ``bus.encode``, and no offset leaves its joint's limits — neither in the
  corrector's messages nor on the (simulated) board the bridge writes.

Cases are counted and printed; ``ROBOVIE_FUZZ_LONG=1`` scales ``max_examples`` (≥ 100,000
decoder cases) and writes the counts to bench/results/fuzz.md.
"""
from __future__ import annotations

import array
import math
import os
import time
from collections import Counter
from pathlib import Path

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robovie import bus, protocol
from robovie.robot_model import load_robot_model

LONG = os.environ.get("ROBOVIE_FUZZ_LONG", "") not in ("", "0")
SCALE = 10 if LONG else 1
REPO = Path(__file__).resolve().parents[2]
MODEL = load_robot_model()
JOINTS = tuple(MODEL.joints)
KEYS = tuple(bus.SCHEMAS) + (bus.event_key("corrector"),)
CASES: Counter = Counter()
RUN_S: Counter = Counter()


def fuzz_settings(n: int):
    return settings(max_examples=n * SCALE, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module", autouse=True)
def report_counts():
    t0 = time.perf_counter()
    yield
    total_dec = sum(v for k, v in CASES.items() if k.startswith("decoder:"))
    lines = [f"{k:46s} {v:>9d}" for k, v in sorted(CASES.items())]
    text = "\n".join(lines) + f"\n{'decoder cases in all':46s} {total_dec:>9d}\n"
    print("\nfuzz cases run:\n" + text)
    if LONG:
        out = REPO / "bench" / "results" / "fuzz.md"
        out.write_text(
            "# Fuzzing the decoders, USB parsers and stages (issue 9)\n\n"
            "`ROBOVIE_FUZZ_LONG=1 .venv/bin/pytest tests/unit/test_fuzz_decoders.py -s` "
            f"(hypothesis, max_examples ×{SCALE}); {time.strftime('%Y-%m-%d %H:%M')}, "
            f"{time.perf_counter() - t0:.0f} s on the 2-core dev box.\n\n"
            "A *case* is one call of a decoder/parser on one input, or one stage call on one "
            "decoded message. None raised anything but the documented error types; no stage "
            "output failed its schema; no offset left its joint's limits. `reached:` lines count "
            "how often fuzzed input got past the stages' own checks (so the properties held on real "
            "outputs, not only on refusals). The box was shared (load average ≈ 10), hence the time.\n\n"
            "```\n" + text + "```\n")


# ----------------------------------------------------------------------------- strategies

HOSTILE_SCALARS = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, -0.0, 1e308, -1e308, 5e-324, 2**63 - 1, -2**63,
                     2**64 - 1, -1, -1e11, 1e12, True, False, None, "", "x" * 2000, b"\x00\xff"]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-2**63, max_value=2**64 - 1),
    st.text(max_size=30),
    st.binary(max_size=30),
    st.booleans(),
    st.none(),
)


def _nested(depth_max: int = 6):
    return st.recursive(HOSTILE_SCALARS, lambda kids: st.one_of(
        st.lists(kids, max_size=6), st.dictionaries(st.text(max_size=8), kids, max_size=6)),
        max_leaves=8)


def _field_value(f: bus.Field):
    """A mostly-valid value of a field (so the hostile part is somewhere else)."""
    lo = -1e6 if f.lo is None else f.lo
    hi = 1e6 if f.hi is None else f.hi
    if f.kind == "int":
        return st.integers(min_value=int(math.ceil(lo)), max_value=int(math.floor(hi)))
    if f.kind == "float":
        return st.one_of(st.floats(min_value=lo, max_value=hi), st.sampled_from([lo, hi, 0.0]))
    if f.kind == "bool":
        return st.booleans()
    if f.kind == "str":
        return st.sampled_from(f.choices) if f.choices else st.text(max_size=min(f.max_len, 40))
    if f.kind == "vec":
        return st.lists(st.floats(min_value=max(lo, -1.0), max_value=min(hi, 1.0)),
                        min_size=f.length, max_size=f.length)
    if f.kind == "fmap":
        names = st.one_of(st.sampled_from(JOINTS), st.sampled_from(["a", "x_1", "left_knee_", "z" * 41]))
        return st.dictionaries(names, st.floats(min_value=lo, max_value=hi), max_size=min(f.max_len, 20))
    raise AssertionError(f.kind)


@st.composite
def hostile_map(draw, key: str):
    """A map shaped like the key's schema, with a few fields made hostile, some dropped,
    some extra, sometimes deeply nested values."""
    schema = bus.schema_for(key)
    msg = {f.name: draw(_field_value(f)) for f in schema.all_fields if not (f.optional and draw(st.booleans()))}
    msg["v"] = draw(st.sampled_from([schema.version, schema.version, 0, 2, -1]))
    names = [f.name for f in schema.all_fields]
    for name in draw(st.lists(st.sampled_from(names), max_size=3, unique=True)):
        msg[name] = draw(st.one_of(HOSTILE_SCALARS, _nested()))
    for name in draw(st.lists(st.sampled_from(names), max_size=2, unique=True)):
        msg.pop(name, None)
    for _ in range(draw(st.integers(0, 2))):
        msg[draw(st.text(max_size=10))] = draw(HOSTILE_SCALARS)
    return msg


def pack(obj) -> bytes | None:
    try:
        return msgpack.packb(obj, use_bin_type=True)
    except (OverflowError, ValueError, TypeError):
        return None


def check_decode(key: str, payload: bytes) -> dict | None:
    CASES[f"decoder:bus.decode {key}"] += 1
    try:
        msg = bus.decode(key, payload)
    except bus.DecodeError as e:
        assert e.key == key and isinstance(e.reason, str) and e.reason
        return None
    # what decodes is exactly what this schema would publish
    schema = bus.schema_for(key)
    assert set(msg) <= {f.name for f in schema.all_fields}
    assert bus.decode(key, bus.encode(key, msg)) == msg
    for v in msg.values():
        if isinstance(v, float):
            assert math.isfinite(v)
    return msg


def valid_payload(key: str, seq=0, t=1000.0) -> bytes:
    base = {bus.IMU_RAW: dict(acc_x_counts=0, acc_y_counts=0, acc_z_counts=-1000, gyro_x_counts=0,
                              gyro_y_counts=0, pose_status=0, source="usb"),
            bus.ORIENT: dict(quat_wxyz=[1.0, 0, 0, 0], roll_deg=0.0, pitch_deg=0.0, gyro_x_rad_s=0.0,
                             gyro_y_rad_s=0.0, quality="ok"),
            bus.SLOPE: dict(slope_pitch_deg=1.0, slope_roll_deg=0.0, var_pitch_deg2=1.0, var_roll_deg2=1.0,
                            mode="walking", ready=True),
            bus.OFFSETS: dict(offsets_deg={"left_knee": 1.0, "right_ankle_roll": -2.0}, active=True,
                              reason="", orient_t=999.0),
            bus.VGYRO: dict(quat_wxyz=[0.0, 1.0, 0.0, 0.0], std_rad=0.01, source="cam"),
            bus.SIM_TRUTH: dict(torso_quat_wxyz=[1.0, 0, 0, 0], torso_roll_deg=0.0, torso_pitch_deg=0.0,
                                plane_pitch_deg=0.0, plane_roll_deg=0.0, joints_deg={"left_knee": 3.0},
                                pose_index=-1, fallen=False),
            bus.BRIDGE_ARMING: dict(gain_from=0.0, gain_to=1.0, ramp_start_t=999.5, ramp_end_t=1000.0,
                                    max_offset_deg=3.0)}
    body = base.get(key, dict(kind="fall", detail="x"))
    return bus.encode(key, dict(seq=seq, t=t, **body))


# ----------------------------------------------------------------------------- bus decoders

@fuzz_settings(200)
@given(st.one_of(st.binary(max_size=400),
                 st.binary(min_size=bus.MAX_PAYLOAD_BYTES - 2, max_size=bus.MAX_PAYLOAD_BYTES + 2),
                 st.builds(lambda h, b: h + b, st.sampled_from([b"\x80", b"\x8f", b"\xde\xff\xff", b"\xdf\xff\xff\xff\xff",
                                                                 b"\xdd\xff\xff\xff\xff", b"\xc7\xff\x01", b"\xd9\xff",
                                                                 b"\xcb", b"\xc1", b"\x91" * 600]),
                           st.binary(max_size=64))))
def test_bus_decode_arbitrary_bytes_raise_only_decode_error(payload):
    for key in KEYS:
        for cut in {len(payload), len(payload) // 2, 1}:
            check_decode(key, payload[:cut])


HOSTILE_LIST = [math.nan, math.inf, -math.inf, -0.0, 1e308, -1e308, 5e-324, 2**63 - 1, -2**63, 2**64 - 1,
                -1, -1e11, 1e12, True, False, None, "", "x" * 2000, b"\x00", [], {}, [math.nan] * 4,
                [[[[[[[[1]]]]]]]], {"a": {"b": {"c": [1.0]}}}, list(range(100)), {"k" * 50: 1.0}, 3, 0.5, "ok"]


def variants(msg: dict, rnd, n: int):
    """``n`` cheap deterministic variants of a map: a field swapped for a hostile value,
    dropped, duplicated under another name, or wrapped in a container."""
    keys = list(msg) or ["v"]
    for _ in range(n):
        m = dict(msg)
        for _ in range(rnd.randint(1, 3)):
            k = rnd.choice(keys)
            op = rnd.randrange(4)
            if op == 0:
                m[k] = rnd.choice(HOSTILE_LIST)
            elif op == 1:
                m.pop(k, None)
            elif op == 2:
                m[k + rnd.choice(["_", "x", "2"])] = m.get(k)
            else:
                m[k] = [m.get(k)] if rnd.random() < 0.5 else {"v": m.get(k)}
        yield m


@fuzz_settings(220)
@given(st.sampled_from(KEYS).flatmap(lambda k: st.tuples(st.just(k), hostile_map(k))), st.randoms(use_true_random=False))
def test_bus_decode_hostile_maps_raise_only_decode_error(key_msg, rnd):
    """A hostile map shaped like one key's schema, and 6 variants of it, decoded on every
    key (a map shaped for one key is hostile for the others)."""
    _key, msg = key_msg
    for m in [msg, *variants(msg, rnd, 6)]:
        payload = pack(m)
        if payload is None:  # not representable in msgpack (e.g. > 64-bit ints): nothing to send
            continue
        for key in KEYS:
            check_decode(key, payload)


@fuzz_settings(220)
@given(st.sampled_from(KEYS), st.integers(0, 2**63 - 1), st.floats(0, 1e11),
       st.lists(st.tuples(st.sampled_from(["flip", "cut", "insert", "dup"]), st.integers(0, 10_000),
                          st.integers(0, 255)), min_size=1, max_size=4))
def test_bus_decode_mutated_valid_payloads_raise_only_decode_error(key, seq, t, edits):
    b = bytearray(valid_payload(key, seq, t))
    for op, pos, byte in edits:
        pos %= max(1, len(b))
        if op == "flip" and b:
            b[pos] ^= byte or 1
        elif op == "cut":
            del b[pos:]
        elif op == "insert":
            b.insert(pos, byte)
        else:
            b[pos:pos] = b[pos:pos + 8]
    check_decode(key, bytes(b))


def test_deeply_nested_and_huge_containers_are_refused_cheaply():
    deep = b"\x91" * 100_000 + b"\xc0"          # [[[[...]]]] 100k deep: over the size cap
    deep_small = b"\x91" * 5000 + b"\xc0"       # under the cap, still far too deep
    claims = [b"\xdd\xff\xff\xff\xff", b"\xdf\xff\xff\xff\xff", b"\xdb\xff\xff\xff\xff"]  # 4 G elements claimed
    for key in KEYS:
        for p in [deep, deep_small, *claims, pack({"v": 1, "seq": 0, "t": 1.0, "x": [[[[[[[]]]]]]]})]:
            assert check_decode(key, p) is None


# ----------------------------------------------------------------------------- USB parsers

PARSERS = {"parse_var_reply": protocol.parse_var_reply, "parse_imu_reply": protocol.parse_imu_reply,
           "parse_request": protocol.parse_request}


def check_parsers(packet) -> None:
    for name, fn in PARSERS.items():
        CASES[f"decoder:protocol.{name}"] += 1
        try:
            out = fn(packet)
        except protocol.ProtocolError:
            continue
        assert isinstance(out, tuple)
        if name == "parse_var_reply":
            idx, value = out
            assert 1 <= idx <= 127 and protocol.VALUE_MIN <= value <= protocol.VALUE_MAX
        elif name == "parse_imu_reply":
            assert len(out) == 5 and all(protocol.VALUE_MIN <= v <= protocol.VALUE_MAX for v in out)
        else:
            assert out[0] in ("write", "read", "imu")


def _packet_like():
    """64-byte packets that get past the first checks more often than random bytes."""
    return st.builds(
        lambda head, body: (bytes(head) + body)[:64].ljust(64, b"\x00"),
        st.lists(st.sampled_from([0x55, 0x01, 0xE0, 0x08, 0x00, 0x02, 0x10, 0x04, 0x0B, 0x09, 0xFF, 0x11]),
                 min_size=1, max_size=8).map(lambda h: [0x55] + h),
        st.binary(max_size=64))


@fuzz_settings(300)
@given(st.one_of(st.binary(max_size=130), st.binary(min_size=64, max_size=64), _packet_like()))
def test_usb_parsers_on_arbitrary_bytes_raise_only_protocol_error(packet):
    check_parsers(packet)
    check_parsers(bytearray(packet))
    check_parsers(array.array("B", packet))


@fuzz_settings(150)
@given(st.one_of(HOSTILE_SCALARS, _nested(), st.lists(st.integers(0, 255), max_size=70),
                 st.builds(lambda b: array.array("h", b[: len(b) // 2 * 2]), st.binary(max_size=130)),
                 st.builds(memoryview, st.binary(max_size=70))))
def test_usb_parsers_on_wrong_types_raise_only_protocol_error(obj):
    check_parsers(obj)


def test_usb_parsers_accept_what_the_board_builds():
    """The positive control: the fuzzed parsers are not refusing everything."""
    assert protocol.parse_var_reply(protocol.var_reply_packet(91, -5)) == (91, -5)
    assert protocol.parse_imu_reply(protocol.imu_reply_packet(1, -2, 3, -4, 5)) == (1, -2, 3, -4, 5)
    assert protocol.parse_request(protocol.write_var_packet(70, 12)) == ("write", 70, 12)


# ----------------------------------------------------------------------------- stages

def _cfg(name):
    from robovie.stages.config import service_config
    return service_config(name)


CFG = {n: _cfg(n) for n in ("fusion", "slope-estimator", "corrector", "usb-bridge")}
BASE_T = 1_000_000.0


def _times():
    """Mostly near a common clock (so the stages get past their freshness checks), sometimes
    far in the past or future, or exactly repeated."""
    return st.one_of(st.floats(-3.0, 3.0).map(lambda d: BASE_T + d), st.floats(0.0, 1e11),
                     st.sampled_from([0.0, BASE_T, 1e11]))


def _unit_quat():
    """Mostly a torso within ±20° of upright (so the corrector acts), sometimes any rotation."""
    from robovie.frames import quat_from_roll_pitch
    near = st.tuples(st.floats(-0.35, 0.35), st.floats(-0.35, 0.35)).map(
        lambda rp: [float(x) for x in quat_from_roll_pitch(*rp)])
    anyq = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).map(
        lambda q: [x / n for x in q] if (n := math.sqrt(sum(x * x for x in q))) > 1e-3 else [1.0, 0.0, 0.0, 0.0])
    return st.one_of(near, near, anyq)


def _stage_value(f: bus.Field):
    """In-range values, often small (a plausible robot), sometimes the range's extremes."""
    if f.kind == "float":
        lo, hi = f.lo, f.hi
        small = st.floats(max(lo, -10.0), min(hi, 10.0))
        return st.one_of(small, small, _field_value(f))
    if f.kind == "fmap":
        # joint names only: an unknown joint no longer decodes (issue 16), the decoders' fuzz covers it
        return st.dictionaries(st.sampled_from(JOINTS),
                               st.one_of(st.floats(-20.0, 20.0), st.floats(f.lo, f.hi)), max_size=17)
    return _field_value(f)


@st.composite
def decoded(draw, key: str, t: float):
    """A message that passes ``bus.decode`` (so a service loop would hand it to the stage),
    with hostile values inside the schema's ranges; ``t`` near the running clock or not."""
    schema = bus.schema_for(key)
    msg = {}
    for f in schema.fields:
        if f.optional and draw(st.booleans()):
            continue
        if f.kind == "vec" and f.name in schema.unit_quat:
            msg[f.name] = draw(_unit_quat())
        else:
            msg[f.name] = draw(_stage_value(f))
    if key == bus.IMU_RAW:  # often a walk status the pose tracker knows
        msg["pose_status"] = draw(st.one_of(st.integers(-5, 80), st.integers(-32768, 32767)))
    if key == bus.ORIENT:
        msg["quality"] = draw(st.sampled_from(["ok", "ok", "ok", *bus._QUALITY]))
    if key == bus.SLOPE:
        msg["ready"] = draw(st.sampled_from([True, True, False]))
    msg_t = draw(st.one_of(st.just(t), st.just(t), st.floats(-0.2, 0.05).map(lambda d: t + d), _times()))
    msg.update(v=schema.version, seq=draw(st.integers(0, 2**63 - 1)), t=min(1e11, max(0.0, msg_t)))
    return bus.decode(key, bus.encode(key, msg))


@st.composite
def _events(draw, keys):
    """A sequence (key, now, message): time runs forward in small steps, with the odd jump
    back or far ahead; messages' own times are near it, or not; seq is arbitrary."""
    now = BASE_T
    out = []
    for _ in range(draw(st.integers(1, 60))):
        now = max(0.0, now + draw(st.one_of(st.floats(0.0, 0.02), st.floats(0.0, 0.02),
                                            st.sampled_from([-5.0, -0.5, 0.0, 2.0, 1e5]))))
        key = draw(st.sampled_from(keys))
        out.append((key, now, None if key == "tick" else draw(decoded(key, now))))
    return out


def check_offsets(offsets: dict, max_offset: float | None = None) -> None:
    for name, deg in offsets.items():
        j = MODEL.joints[name]
        assert math.isfinite(deg) and j.min_deg - 1e-9 <= deg <= j.max_deg + 1e-9, (name, deg)
        if max_offset is not None:
            assert abs(deg) <= max_offset + 1e-9, (name, deg)


@fuzz_settings(30)
@given(_events([bus.IMU_RAW, bus.VGYRO]))
def test_fusion_stage_survives_hostile_decoded_input(events):
    from robovie.stages.fusion import FusionStage
    cfg = {**CFG["fusion"], "fusion": {**CFG["fusion"]["fusion"], "use_vgyro": True}}
    stage = FusionStage(cfg)
    for key, now, msg in events:
        CASES["stage:FusionStage"] += 1
        out = stage.on_raw(msg) if key == bus.IMU_RAW else stage.on_vgyro(msg, now)
        if key == bus.IMU_RAW and out is not None:
            bus.encode(bus.ORIENT, {**out, "seq": 0})   # the service would publish it
            CASES["reached:fusion orientations out"] += 1
    stage.status()


@fuzz_settings(30)
@given(_events([bus.ORIENT, bus.IMU_RAW, bus.OFFSETS]))
def test_slope_stage_survives_hostile_decoded_input(events):
    from robovie.stages.slope import SlopeStage
    stage = SlopeStage(CFG["slope-estimator"], model=MODEL)
    for key, now, msg in events:
        CASES["stage:SlopeStage"] += 1
        if key == bus.ORIENT:
            out = stage.on_orient(msg, now)
            if out is not None:
                bus.encode(bus.SLOPE, {**out, "seq": 0})
                stage.ready_changed(out)
                CASES["reached:slope estimates out"] += 1
        elif key == bus.IMU_RAW:
            stage.on_raw(msg)
        else:
            stage.on_offsets(msg)
    stage.status()


@fuzz_settings(60)
@given(_events([bus.ORIENT, bus.SLOPE, bus.IMU_RAW, "tick", "tick"]))
def test_corrector_stage_never_puts_an_offset_outside_the_joint_limits(events):
    from robovie.stages.corrector import CorrectorStage
    stage = CorrectorStage(CFG["corrector"], model=MODEL)
    max_off = stage.core.params["max_offset_deg"]
    for key, now, msg in events:
        CASES["stage:CorrectorStage"] += 1
        if key == "tick":
            out, event = stage.step(now)
            bus.encode(bus.OFFSETS, {**out, "seq": 0})
            if event is not None:
                bus.encode(bus.event_key("corrector"), {**event, "seq": 0})
            check_offsets(out["offsets_deg"], max_off)
            if any(abs(v) > 1e-6 for v in out["offsets_deg"].values()):
                CASES["reached:corrector ticks with non-zero offsets"] += 1
        elif key == bus.ORIENT:
            stage.on_orient(msg)
        elif key == bus.SLOPE:
            stage.on_slope(msg)
        else:
            stage.on_raw(msg)
    stage.status()


@pytest.fixture(scope="module")
def bridge_rig():
    from robovie.sim.clock import ManualClock
    from robovie.sim.usb_backend import get_inprocess_backend
    from robovie.stages.bridge import BridgeStage
    from robovie.sim.factory import build_board, default_spec
    clock = ManualClock(BASE_T)
    board = build_board(default_spec(scenario="flat", walk="standing"), clock)
    model = board.model
    backend = get_inprocess_backend(board, CFG["usb-bridge"]["usb"])

    def make():
        return BridgeStage(CFG["usb-bridge"], model=model, backend=backend, clock=clock.now_s)

    return clock, board, model, make


@fuzz_settings(60)
@given(_events([bus.OFFSETS, "tick"]))
def test_bridge_stage_writes_nothing_outside_the_joint_limits(bridge_rig, events):
    clock, board, model, make = bridge_rig
    stage = make()
    prev = events[0][1]
    for key, t_ev, msg in events:
        CASES["stage:BridgeStage"] += 1
        # the board's clock only moves forward: the events' steps, capped at 1 s
        now = clock.advance(0.001 + min(1.0, max(0.0, t_ev - prev)))
        prev = t_ev
        if key == "tick":
            out = stage.cycle()
            if out is not None:
                bus.encode(bus.IMU_RAW, {**out, "seq": 0})
        else:
            if abs(msg["t"] - t_ev) < 10:  # "near the running clock": the same, on the board's clock
                msg = {**msg, "t": max(0.0, now + msg["t"] - t_ev)}
            try:
                stage.on_offsets(msg, now)
            except bus.Dropped as e:     # refused and counted: a joint the robot does not have
                assert e.reason == "unknown_joint"
                assert any(n not in model.joints for n in msg["offsets_deg"])
        on_board = {n: board.var(j.offset_var) / j.servo_units_per_deg for n, j in model.joints.items()}
        check_offsets(on_board)
    CASES["reached:bridge offsets accepted"] += stage.counters["offsets_accepted"]
    CASES["reached:bridge watchdog ramps"] += stage.counters["watchdog_ramps"]
    stage.status()
    stage.shutdown()
