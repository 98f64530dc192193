"""Golden packets and error paths of the Robovie-X USB codec (SPEC §2, thesis §4)."""
import pytest
from hypothesis import given, strategies as st

from robovie import protocol as p


def golden(**bytes_at):
    pkt = bytearray(64)
    for k, v in bytes_at.items():
        pkt[int(k[1:])] = v
    return bytes(pkt)


def test_write_var_golden():
    # §4.2.1: 55 01 E0 08 idx*2 02 lo hi, rest zero
    assert p.write_var_packet(100, 0x1234) == golden(b0=0x55, b1=0x01, b2=0xE0, b3=0x08, b4=200,
                                                     b5=0x02, b6=0x34, b7=0x12)


def test_write_var_negative_value_is_twos_complement():
    pkt = p.write_var_packet(66, -2)
    assert pkt[6:8] == b"\xfe\xff"


def test_read_var_golden():
    # §4.2.2: index*2 at byte 06, byte 04 left zero
    assert p.read_var_packet(127) == golden(b0=0x55, b1=0x01, b2=0xE0, b3=0x08, b5=0x02, b6=0xFE)


def test_read_imu_golden():
    expected = bytearray(64)
    expected[0:17] = bytes([0x55, 0x01, 0xE0, 0x00, 0x10, 0x04, 0x00, 0x0B, 0x20, 0x00, 0x8A,
                            0xEC, 0x06, 0x09, 0xE9, 0x02, 0x0A])
    assert p.read_imu_packet() == bytes(expected)


@pytest.mark.parametrize("make", [lambda: p.write_var_packet(70, 1), lambda: p.read_var_packet(1),
                                  lambda: p.read_imu_packet(), lambda: p.var_reply_packet(5, -1),
                                  lambda: p.imu_reply_packet(1, 2, 3, 4, 5)])
def test_every_packet_is_64_bytes(make):
    assert len(make()) == 64


def test_var_reply_round_trip_and_golden():
    pkt = golden(b0=0x55, b1=0x01, b2=0xE0, b3=0x08, b4=2 * 90, b5=0x02, b6=0x18, b7=0xFC)
    assert p.parse_var_reply(pkt) == (90, -1000)
    assert p.var_reply_packet(90, -1000) == pkt


def test_imu_reply_parse_signed_little_endian():
    pkt = bytearray(64)
    pkt[0:4] = b"\x55\x01\xE0\x00"
    pkt[4:14] = bytes([0xE8, 0x03, 0x18, 0xFC, 0x00, 0x00, 0xFF, 0x7F, 0x01, 0x80])
    pkt[14] = 0x09
    assert p.parse_imu_reply(bytes(pkt)) == (1000, -1000, 0, 32767, -32767)
    assert p.imu_reply_packet(1000, -1000, 0, 32767, -32767) == bytes(pkt)


@pytest.mark.parametrize("index", [0, -1, 257, 1000])
def test_index_outside_memory(index):
    with pytest.raises(p.IndexOutOfRange):
        p.read_var_packet(index)


@pytest.mark.parametrize("index", [128, 129, 133, 256])
def test_index_not_encodable_in_one_byte(index):
    with pytest.raises(p.IndexOutOfRange, match="read_imu_packet"):
        p.read_var_packet(index)
    with pytest.raises(p.IndexOutOfRange):
        p.write_var_packet(index, 0)


@pytest.mark.parametrize("index", [1, 40, 65])
def test_write_outside_user_range_is_read_only(index):
    with pytest.raises(p.ReadOnlyVariable):
        p.write_var_packet(index, 0)


@pytest.mark.parametrize("value", [32768, -32769, 70000])
def test_value_out_of_range(value):
    with pytest.raises(p.ValueOutOfRange):
        p.write_var_packet(70, value)


def test_non_int_arguments_are_type_errors():
    with pytest.raises(TypeError):
        p.write_var_packet(70, 1.5)
    with pytest.raises(TypeError):
        p.read_var_packet(True)


def test_packet_count_byte_examples():
    assert p.packet_count_byte(0, 1) == 0x01
    assert [p.packet_count_byte(i, 3) for i in range(3)] == [0x03, 0x13, 0x23]
    assert p.parse_packet_count_byte(0x13) == (1, 3)
    for bad in [(3, 3), (0, 0), (0, 16), (-1, 2)]:
        with pytest.raises(p.ProtocolError):
            p.packet_count_byte(*bad)
    for bad in [0x00, 0x11, 0x30, 0x100]:
        with pytest.raises(p.MalformedPacket):
            p.parse_packet_count_byte(bad)


def _mutate(pkt, at, v):
    b = bytearray(pkt)
    b[at] = v
    return bytes(b)


@pytest.mark.parametrize("pkt, err", [
    (b"", p.MalformedPacket),
    (b"\x55" * 63, p.MalformedPacket),
    (p.var_reply_packet(90, 1) + b"\x00", p.MalformedPacket),
    (_mutate(p.var_reply_packet(90, 1), 0, 0x54), p.MalformedPacket),
    (_mutate(p.var_reply_packet(90, 1), 1, 0x00), p.MalformedPacket),
    (_mutate(p.var_reply_packet(90, 1), 1, 0x13), p.ForeignPacket),
    (_mutate(p.var_reply_packet(90, 1), 4, 181), p.MalformedPacket),
    (p.read_var_packet(90), p.ForeignPacket),            # our own request echoed back
    (p.imu_reply_packet(1, 2, 3, 4, 5), p.ForeignPacket),  # an IMU reply is not a var reply
    ("not bytes", p.MalformedPacket),
])
def test_parse_var_reply_rejects(pkt, err):
    with pytest.raises(err):
        p.parse_var_reply(pkt)


@pytest.mark.parametrize("pkt, err", [
    (p.imu_reply_packet(1, 2, 3, 4, 5)[:32], p.MalformedPacket),
    (p.var_reply_packet(90, 1), p.ForeignPacket),
    (p.imu_reply_packet(1, 2, 3, 4, 5, packet_id=0x0A), p.ForeignPacket),
    (_mutate(p.imu_reply_packet(1, 2, 3, 4, 5), 0, 0), p.MalformedPacket),
])
def test_parse_imu_reply_rejects(pkt, err):
    with pytest.raises(err):
        p.parse_imu_reply(pkt)


def test_parse_request_classifies_the_three_requests():
    assert p.parse_request(p.write_var_packet(70, -5)) == ("write", 70, -5)
    assert p.parse_request(p.read_var_packet(70)) == ("read", 70)
    assert p.parse_request(p.read_imu_packet()) == ("imu", 0x09)
    with pytest.raises(p.ForeignPacket):
        p.parse_request(p.imu_reply_packet(0, 0, 0, 0, 0))


@given(st.integers(66, 127), st.integers(-32768, 32767))
def test_write_then_board_decode_round_trip(index, value):
    assert p.parse_request(p.write_var_packet(index, value)) == ("write", index, value)
    assert p.parse_var_reply(p.var_reply_packet(index, value)) == (index, value)


@given(st.lists(st.integers(-32768, 32767), min_size=5, max_size=5))
def test_imu_round_trip(values):
    assert p.parse_imu_reply(p.imu_reply_packet(*values)) == tuple(values)


packets = st.one_of(st.binary(max_size=80), st.binary(min_size=64, max_size=64),
                    st.binary(min_size=62, max_size=62).map(lambda b: b"\x55\x01" + b))


@given(packets)
def test_arbitrary_bytes_raise_only_protocol_error(data):
    for parse in (p.parse_var_reply, p.parse_imu_reply, p.parse_request):
        try:
            parse(data)
        except p.ProtocolError:
            pass


def test_requests_built_once_are_the_same_bytes_and_the_checks_still_refuse():
    """The value-less requests (issue 18 step 5) come from a table after the first build: the
    same bytes as a fresh build, and a bool or a bad index is still refused."""
    import robovie.protocol as p
    p._READ_VAR_PACKETS.clear()
    p._READ_IMU_PACKETS.clear()
    first, again = p.read_var_packet(1), p.read_var_packet(1)
    assert first == again and p.parse_request(again) == ("read", 1)
    assert p.read_imu_packet() == p.read_imu_packet() and p.parse_request(p.read_imu_packet())[0] == "imu"
    with pytest.raises(TypeError):
        p.read_var_packet(True)
    with pytest.raises(TypeError):
        p.read_imu_packet(True)
    with pytest.raises(p.IndexOutOfRange):
        p.read_var_packet(0)
    with pytest.raises(p.ProtocolError):
        p.read_imu_packet(256)


def test_the_struct_replies_are_the_bytearray_built_ones_and_refuse_the_same():
    """issue 18 step 7: var/imu replies for plain ints in range are one struct pack each; the
    same 64 bytes as the bytearray path (which every other input still takes, with its errors)."""
    import random
    rng = random.Random(7)

    def slow_var(index, value):
        pkt = p._blank()
        p._set_var_code(pkt)
        pkt[p.VAR_REPLY_INDEX_BYTE] = index * 2
        pkt[p.VAR_VALUE_BYTE:p.VAR_VALUE_BYTE + 2] = p._VALUE.pack(value)
        return bytes(pkt)

    def slow_imu(values, packet_id):
        pkt = p._blank()
        pkt[2], pkt[3] = p.IMU_REPLY_CODE
        pkt[p.IMU_DATA_BYTE:p.IMU_DATA_BYTE + p._IMU_VALUES.size] = p._IMU_VALUES.pack(*values)
        pkt[p.IMU_REPLY_ID_BYTE] = packet_id
        return bytes(pkt)

    edges = [p.VALUE_MIN, p.VALUE_MIN + 1, -1, 0, 1, p.VALUE_MAX - 1, p.VALUE_MAX]
    for _ in range(3000):
        index = rng.choice([1, 2, 66, 127, rng.randint(1, 127)])
        value = rng.choice(edges + [rng.randint(p.VALUE_MIN, p.VALUE_MAX)])
        got = p.var_reply_packet(index, value)
        assert type(got) is bytes and got == slow_var(index, value)
        values = [rng.choice(edges + [rng.randint(p.VALUE_MIN, p.VALUE_MAX)]) for _ in range(5)]
        pid = rng.choice([0, 9, 255, rng.randint(0, 255)])
        got = p.imu_reply_packet(*values, packet_id=pid)
        assert type(got) is bytes and got == slow_imu(values, pid)
    for bad in [(0, 1), (128, 1), (1, p.VALUE_MAX + 1), (1, p.VALUE_MIN - 1), (True, 1), (1, 1.0), (1, True)]:
        with pytest.raises((p.ProtocolError, TypeError)):
            p.var_reply_packet(*bad)
    for bad in [(p.VALUE_MAX + 1, 0, 0, 0, 0), (0, 0, 0, 0, 1.0), (0, 0, 0, False, 0)]:
        with pytest.raises((p.ProtocolError, TypeError)):
            p.imu_reply_packet(*bad)
    with pytest.raises(ValueError):
        p.imu_reply_packet(0, 0, 0, 0, 0, packet_id=256)       # bytearray's own refusal, as before
    assert p.imu_reply_packet(0, 0, 0, 0, 0, packet_id=True)[p.IMU_REPLY_ID_BYTE] == 1


def test_parse_request_keeps_what_it_parsed_and_refuses_as_before():
    """issue 18 step 7: a request's parse is kept per packet bytes (bounded); the same tuples,
    and refused packets raise every time."""
    p._PARSED_REQUESTS.clear()
    pkts = [p.write_var_packet(i, v) for i in (66, 90, 127) for v in (-32768, -1, 0, 5, 32767)]
    pkts += [p.read_var_packet(i) for i in (1, 66, 127)] + [p.read_imu_packet(), p.read_imu_packet(0x0A)]
    first = [p._parse_request(x) for x in pkts]
    for _ in range(2):
        assert [p.parse_request(x) for x in pkts] == first
        assert [p.parse_request(bytearray(x)) for x in pkts] == first
    for bad in (p.imu_reply_packet(0, 0, 0, 0, 0), p.var_reply_packet(90, 1)[:32], b"\x00" * 64):
        for _ in range(2):
            with pytest.raises(p.ProtocolError):
                p.parse_request(bad)
            assert bad not in p._PARSED_REQUESTS
    old = p._PARSED_REQUESTS_MAX
    try:
        p._PARSED_REQUESTS_MAX = 4
        p._PARSED_REQUESTS.clear()
        for x in pkts:
            p.parse_request(x)
            assert len(p._PARSED_REQUESTS) <= 4
        assert [p.parse_request(x) for x in pkts] == first
    finally:
        p._PARSED_REQUESTS_MAX = old
