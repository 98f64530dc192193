"""Robovie-X USB packet codec (SPEC §2 = thesis §4). Pure: bytes in, bytes out, no bus.

Every packet, both directions, is 64 bytes (32 little-endian 16-bit words, §4.1):

* byte 00 = 0x55; byte 01 = packet count (high nibble = index of this packet, low
  nibble = total; 0x01 = single packet); bytes 02, 03, 05 = transaction code; byte 04
  "often an index". Unspecified bytes are zero.
* **Write variable** (§4.2.1): 02,03,05 = E0 08 02; 04 = index·2; 06,07 = value (LE).
* **Read variable** (§4.2.2): 02,03,05 = E0 08 02; 06 = index·2 (04 stays 0 — that is
  what tells a read from a write: there is no variable 0). Reply: 01 = 0x01,
  02,03 = E0 08, 04 = index·2, 06,07 = value.
* **Read IMU** (§4.2.3): 02..12 = E0 00 10 04 00 0B 20 00 8A EC 06, 13 = packet id
  (0x09), 14..16 = E9 02 0A. Reply: accel X,Y,Z at 04,06,08 and gyro X,Y at 10,12 (LE).

``index·2`` must fit one byte, so read/write packets reach variables 1–127 only
(§4.2.3); the IMU variables 129–133 are read through the IMU packet. Values are signed
16-bit: failed IMU reads show as 0 or ±32767 (§6.1.3) and offsets are signed.

ASSUMED where the thesis is silent (§4.2.3 says only that the IMU reply "contains"
the packet id): the IMU reply carries 55 01 E0 00 at 00..03 and the echoed id at
byte 14 (its data fills 04..13). The constants below are the one place to change that.
"""
from __future__ import annotations

import array
import struct

# --- constants (thesis §4) -------------------------------------------------------------
PACKET_SIZE = 64                      # §4.1: 32 words of 2 bytes
HEADER = 0x55                         # §4.1 byte 00
SINGLE_PACKET = 0x01                  # §4.1 byte 01: packet 0 of 1

VAR_CODE = (0xE0, 0x08, 0x02)         # §4.2.1/§4.2.2 bytes 02, 03, 05
VAR_WRITE_INDEX_BYTE = 4              # §4.2.1: index·2 at byte 04 (write)
VAR_READ_INDEX_BYTE = 6               # §4.2.2: index·2 at byte 06 (read request)
VAR_REPLY_INDEX_BYTE = 4              # §4.2.2: index·2 at byte 04 (reply)
VAR_VALUE_BYTE = 6                    # §4.2.1/§4.2.2: value LE at 06, 07

IMU_REQUEST_BODY = bytes([0xE0, 0x00, 0x10, 0x04, 0x00, 0x0B, 0x20, 0x00, 0x8A, 0xEC, 0x06])  # §4.2.3 02..12
IMU_PACKET_ID = 0x09                  # §4.2.3 byte 13, echoed in the answer
IMU_PACKET_ID_BYTE = 13
IMU_REQUEST_TAIL = bytes([0xE9, 0x02, 0x0A])  # §4.2.3 bytes 14..16
IMU_REPLY_CODE = (0xE0, 0x00)         # ASSUMED reply bytes 02, 03 (echo of the request's)
IMU_REPLY_ID_BYTE = 14                # ASSUMED position of the echoed id in the reply
IMU_DATA_BYTE = 4                     # §4.2.3: accel X,Y,Z, gyro X,Y from byte 04, LE
IMU_VALUE_COUNT = 5

VAR_INDEX_MIN = 1                     # §4.2: variables 1..256
VAR_INDEX_MAX = 256
ENCODABLE_INDEX_MAX = 127             # §4.2.3: 127·2 = 0xFE is the last that fits a byte
USER_RW_MIN = 66                      # §4.2: 66..128 user read/write (§4.2.3 says 65..128)
USER_RW_MAX = 128
READ_ONLY_RANGES = ((129, 133),)      # §4.2: accel X,Y,Z = 129..131, gyro X,Y = 132..133
# §4.2: "the variables immediately after are read-only too" (other sensor boards); how
# far is not said, so the simulated board's config carries the full read-only map.
IMU_VAR_FIRST = 129

VALUE_MIN = -32768                    # signed 16-bit word
VALUE_MAX = 32767

_VALUE = struct.Struct("<h")
_IMU_VALUES = struct.Struct("<5h")


# --- errors ------------------------------------------------------------------------------
class ProtocolError(Exception):
    """Anything wrong with a packet or a request; every codec failure is one of these."""


class IndexOutOfRange(ProtocolError, ValueError):
    """Variable index outside what the packet can address."""


class ValueOutOfRange(ProtocolError, ValueError):
    """Value does not fit a signed 16-bit word."""


class ReadOnlyVariable(ProtocolError, ValueError):
    """Write to a variable the board does not let the PC write."""


class MalformedPacket(ProtocolError):
    """Not a 64-byte Robovie-X packet (wrong length, header, count byte, ...)."""


class ForeignPacket(ProtocolError):
    """A well-formed packet that is not the reply being parsed (other code, index, id)."""


# --- helpers -----------------------------------------------------------------------------
def _check_int(name: str, v) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"{name} must be an int, got {type(v).__name__} {v!r}")
    return v


def _check_value(value) -> int:
    _check_int("value", value)
    if not VALUE_MIN <= value <= VALUE_MAX:
        raise ValueOutOfRange(f"value {value} outside signed 16-bit [{VALUE_MIN}, {VALUE_MAX}]")
    return value


def _check_encodable(index) -> int:
    _check_int("index", index)
    if not VAR_INDEX_MIN <= index <= VAR_INDEX_MAX:
        raise IndexOutOfRange(f"variable index {index} outside [{VAR_INDEX_MIN}, {VAR_INDEX_MAX}]")
    if index > ENCODABLE_INDEX_MAX:
        raise IndexOutOfRange(
            f"variable {index}: index·2 does not fit a byte (max {ENCODABLE_INDEX_MAX}, thesis §4.2.3);"
            " IMU variables 129-133 are read with read_imu_packet()")
    return index


def is_user_writable(index: int) -> bool:
    """True for the user read/write variables the PC may write (§4.2)."""
    return USER_RW_MIN <= index <= USER_RW_MAX


def _blank() -> bytearray:
    pkt = bytearray(PACKET_SIZE)
    pkt[0] = HEADER
    pkt[1] = SINGLE_PACKET
    return pkt


def _set_var_code(pkt: bytearray) -> None:
    pkt[2], pkt[3], pkt[5] = VAR_CODE


def _as_packet(packet) -> bytes:
    if isinstance(packet, array.array) and packet.typecode == "B":   # what pyusb's read returns
        packet = packet.tobytes()
    if not isinstance(packet, (bytes, bytearray, memoryview)):
        raise MalformedPacket(f"packet must be bytes, got {type(packet).__name__}")
    packet = bytes(packet)
    if len(packet) != PACKET_SIZE:
        raise MalformedPacket(f"packet is {len(packet)} bytes, expected {PACKET_SIZE}")
    if packet[0] != HEADER:
        raise MalformedPacket(f"byte 00 is 0x{packet[0]:02X}, expected 0x{HEADER:02X}")
    return packet


# --- multi-packet count byte (§4.1) ------------------------------------------------------
def packet_count_byte(i: int, n: int) -> int:
    """Byte 01 for packet ``i`` (0-based) of ``n``: 0x01 single, 0x03/0x13/0x23 for 3."""
    _check_int("i", i)
    _check_int("n", n)
    if not 1 <= n <= 15:
        raise ProtocolError(f"packet total {n} outside [1, 15] (one nibble)")
    if not 0 <= i < n:
        raise ProtocolError(f"packet index {i} outside [0, {n - 1}]")
    return (i << 4) | n


def parse_packet_count_byte(b: int) -> tuple[int, int]:
    """Inverse of :func:`packet_count_byte`: (index, total)."""
    _check_int("b", b)
    if not 0 <= b <= 0xFF:
        raise MalformedPacket(f"count byte {b} is not a byte")
    i, n = b >> 4, b & 0x0F
    if n == 0 or i >= n:
        raise MalformedPacket(f"count byte 0x{b:02X}: packet {i} of {n} is impossible")
    return i, n


# --- requests ----------------------------------------------------------------------------
def write_var_packet(index: int, value: int) -> bytes:
    """§4.2.1 write of a user variable (66–127; 128 cannot be encoded)."""
    _check_encodable(index)
    if not is_user_writable(index):
        raise ReadOnlyVariable(
            f"variable {index} is not user-writable (user R/W is {USER_RW_MIN}-{USER_RW_MAX}, thesis §4.2)")
    pkt = _blank()
    _set_var_code(pkt)
    pkt[VAR_WRITE_INDEX_BYTE] = index * 2
    pkt[VAR_VALUE_BYTE:VAR_VALUE_BYTE + 2] = _VALUE.pack(_check_value(value))
    return bytes(pkt)


# the requests without a value are the same bytes every time (the bridge sends two per cycle):
# built once per index / id, after the same checks (an int, not a bool: ``type(x) is int``)
_READ_VAR_PACKETS: dict[int, bytes] = {}
_READ_IMU_PACKETS: dict[int, bytes] = {}


def read_var_packet(index: int) -> bytes:
    """§4.2.2 read request of variable 1–127 (index·2 at byte 06, byte 04 left 0)."""
    pkt = _READ_VAR_PACKETS.get(index) if type(index) is int else None
    if pkt is not None:
        return pkt
    _check_encodable(index)
    pkt = _blank()
    _set_var_code(pkt)
    pkt[VAR_READ_INDEX_BYTE] = index * 2
    pkt = _READ_VAR_PACKETS[index] = bytes(pkt)
    return pkt


def read_imu_packet(packet_id: int = IMU_PACKET_ID) -> bytes:
    """§4.2.3 request for accel X,Y,Z and gyro X,Y in one packet."""
    pkt = _READ_IMU_PACKETS.get(packet_id) if type(packet_id) is int else None
    if pkt is not None:
        return pkt
    _check_int("packet_id", packet_id)
    if not 0 <= packet_id <= 0xFF:
        raise ProtocolError(f"packet id {packet_id} is not a byte")
    pkt = _blank()
    pkt[2:2 + len(IMU_REQUEST_BODY)] = IMU_REQUEST_BODY
    pkt[IMU_PACKET_ID_BYTE] = packet_id
    pkt[IMU_PACKET_ID_BYTE + 1:IMU_PACKET_ID_BYTE + 1 + len(IMU_REQUEST_TAIL)] = IMU_REQUEST_TAIL
    pkt = _READ_IMU_PACKETS[packet_id] = bytes(pkt)
    return pkt


# --- replies (built by the simulated board, parsed by the bridge) -----------------------
# the two replies as one struct each (issue 18 step 7): the same 64 bytes as the bytearray
# building below, for plain ints in range; anything else takes that path and its checks
_VAR_REPLY = struct.Struct("<6Bh56x")       # 00 55, 01 count, 02 03 code, 04 index·2, 05 code, 06 07 value
_IMU_REPLY = struct.Struct("<4B5hB49x")     # 00..03, five words from 04, the id at 14, zeros to 63


def var_reply_packet(index: int, value: int) -> bytes:
    """§4.2.2 answer to a read of ``index`` (byte 05 set to the request's 0x02)."""
    if (type(index) is int and VAR_INDEX_MIN <= index <= ENCODABLE_INDEX_MAX
            and type(value) is int and VALUE_MIN <= value <= VALUE_MAX):
        return _VAR_REPLY.pack(HEADER, SINGLE_PACKET, VAR_CODE[0], VAR_CODE[1], index * 2, VAR_CODE[2], value)
    _check_encodable(index)
    pkt = _blank()
    _set_var_code(pkt)
    pkt[VAR_REPLY_INDEX_BYTE] = index * 2
    pkt[VAR_VALUE_BYTE:VAR_VALUE_BYTE + 2] = _VALUE.pack(_check_value(value))
    return bytes(pkt)


def imu_reply_packet(acc_x: int, acc_y: int, acc_z: int, gyro_x: int, gyro_y: int,
                     packet_id: int = IMU_PACKET_ID) -> bytes:
    """§4.2.3 answer: five signed words from byte 04, echoed id (ASSUMED at byte 14)."""
    if (type(packet_id) is int and 0 <= packet_id <= 0xFF
            and type(acc_x) is int and VALUE_MIN <= acc_x <= VALUE_MAX
            and type(acc_y) is int and VALUE_MIN <= acc_y <= VALUE_MAX
            and type(acc_z) is int and VALUE_MIN <= acc_z <= VALUE_MAX
            and type(gyro_x) is int and VALUE_MIN <= gyro_x <= VALUE_MAX
            and type(gyro_y) is int and VALUE_MIN <= gyro_y <= VALUE_MAX):
        return _IMU_REPLY.pack(HEADER, SINGLE_PACKET, IMU_REPLY_CODE[0], IMU_REPLY_CODE[1],
                               acc_x, acc_y, acc_z, gyro_x, gyro_y, packet_id)
    values = [_check_value(v) for v in (acc_x, acc_y, acc_z, gyro_x, gyro_y)]
    pkt = _blank()
    pkt[2], pkt[3] = IMU_REPLY_CODE
    pkt[IMU_DATA_BYTE:IMU_DATA_BYTE + _IMU_VALUES.size] = _IMU_VALUES.pack(*values)
    pkt[IMU_REPLY_ID_BYTE] = packet_id
    return bytes(pkt)


def _check_single(packet: bytes) -> None:
    if packet[1] == SINGLE_PACKET:     # packet 0 of 1: every reply the board sends
        return
    i, n = parse_packet_count_byte(packet[1])
    if (i, n) != (0, 1):
        raise ForeignPacket(f"packet {i} of {n} of a multi-packet transfer, not a single reply")


def parse_var_reply(packet) -> tuple[int, int]:
    """(index, signed value) of a §4.2.2 read reply. Raises ForeignPacket for an IMU reply
    or a read request (byte 04 = 0), MalformedPacket for garbage."""
    packet = _as_packet(packet)
    _check_single(packet)
    if (packet[2], packet[3]) != VAR_CODE[:2]:
        raise ForeignPacket(f"code {packet[2]:02X} {packet[3]:02X} is not a variable reply (E0 08)")
    raw = packet[VAR_REPLY_INDEX_BYTE]
    if raw == 0:
        raise ForeignPacket("byte 04 is 0: a read request, not a reply")
    if raw % 2:
        raise MalformedPacket(f"byte 04 = 0x{raw:02X} is odd; it carries index·2")
    (value,) = _VALUE.unpack_from(packet, VAR_VALUE_BYTE)
    return raw // 2, value


def parse_imu_reply(packet, packet_id: int = IMU_PACKET_ID) -> tuple[int, int, int, int, int]:
    """(acc_x, acc_y, acc_z, gyro_x, gyro_y) signed counts, IMU axes, of a §4.2.3 reply.
    Dropout values (0, ±32767) are passed through: conditioning is the fusion's job."""
    packet = _as_packet(packet)
    _check_single(packet)
    if (packet[2], packet[3]) != IMU_REPLY_CODE:
        raise ForeignPacket(f"code {packet[2]:02X} {packet[3]:02X} is not an IMU reply (E0 00)")
    if packet[IMU_REPLY_ID_BYTE] != packet_id:
        raise ForeignPacket(f"IMU reply id 0x{packet[IMU_REPLY_ID_BYTE]:02X}, expected 0x{packet_id:02X}")
    return _IMU_VALUES.unpack_from(packet, IMU_DATA_BYTE)


# --- request decoding (the simulated board's side) --------------------------------------
# parse_request is a function of the packet's bytes: what it returned for a packet is kept
# (the bridge sends the same two requests every cycle, and a few hundred distinct writes);
# bounded, emptied when full. Packets it refuses are not kept (they raise every time).
_PARSED_REQUESTS: dict[bytes, tuple] = {}
_PARSED_REQUESTS_MAX = 4096


def parse_request(packet) -> tuple:
    """Classify a PC→board packet: ("write", index, value), ("read", index) or ("imu", id)."""
    if type(packet) is bytes:
        req = _PARSED_REQUESTS.get(packet)
        if req is not None:
            return req
        req = _parse_request(packet)
        if len(_PARSED_REQUESTS) >= _PARSED_REQUESTS_MAX:
            _PARSED_REQUESTS.clear()
        _PARSED_REQUESTS[packet] = req
        return req
    return _parse_request(packet)


def _parse_request(packet) -> tuple:
    packet = _as_packet(packet)
    _check_single(packet)
    if (packet[2], packet[3], packet[5]) == VAR_CODE:
        w, r = packet[VAR_WRITE_INDEX_BYTE], packet[VAR_READ_INDEX_BYTE]
        if w:  # a write names its variable at byte 04 (§4.2.1)
            if w % 2:
                raise MalformedPacket(f"write index byte 0x{w:02X} is odd")
            (value,) = _VALUE.unpack_from(packet, VAR_VALUE_BYTE)
            return ("write", w // 2, value)
        if r == 0 or r % 2:
            raise MalformedPacket(f"read index byte 0x{r:02X} is not index·2 of a variable")
        return ("read", r // 2)
    if (packet[2:2 + len(IMU_REQUEST_BODY)] == IMU_REQUEST_BODY
            and packet[IMU_PACKET_ID_BYTE + 1:IMU_PACKET_ID_BYTE + 4] == IMU_REQUEST_TAIL):
        return ("imu", packet[IMU_PACKET_ID_BYTE])
    raise ForeignPacket(f"unknown request code {packet[2]:02X} {packet[3]:02X} {packet[5]:02X}")
