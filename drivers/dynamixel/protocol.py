"""Dynamixel Protocol 1.0 codec and stream parsers. Pure: no I/O, no clock.

Instruction packet: ``FF FF ID LEN INST P... CHK``; status packet: ``FF FF ID LEN ERR P... CHK``;
LEN = number of parameters + 2; CHK = ~(ID + LEN + INST/ERR + sum(P)) & 0xFF. The broadcast
id 0xFE gets no reply. This module knows the AX-12A control table (DESIGN §4, from the
ROBOTIS e-manual) but nothing about ports, timeouts or retries: that is ``bus.py``.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from itertools import chain

from trotd.drivers.errors import ChecksumError, FrameError

HEADER = b"\xff\xff"
BROADCAST_ID = 0xFE
MAX_ID = 0xFD  # 253: the highest id a servo can have
MAX_LENGTH = 0xFA  # longest LEN we accept; larger values are garbage, never a real AX-12A frame

# Instructions.
PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
RESET = 0x06
SYNC_WRITE = 0x83
INSTRUCTION_NAMES = {
    PING: "PING",
    READ: "READ",
    WRITE: "WRITE",
    REG_WRITE: "REG_WRITE",
    ACTION: "ACTION",
    RESET: "RESET",
    SYNC_WRITE: "SYNC_WRITE",
}

# Status error bits (bit number -> name).
ERROR_BITS = (
    "input_voltage",  # 0
    "angle_limit",  # 1
    "overheating",  # 2
    "range",  # 3
    "checksum",  # 4
    "overload",  # 5
    "instruction",  # 6
)
ERR_VOLTAGE = 1 << 0
ERR_ANGLE_LIMIT = 1 << 1
ERR_OVERHEAT = 1 << 2
ERR_RANGE = 1 << 3
ERR_CHECKSUM = 1 << 4
ERR_OVERLOAD = 1 << 5
ERR_INSTRUCTION = 1 << 6


def error_names(bits: int) -> list[str]:
    """Names of the error bits set in a status packet's ERR byte."""
    return [name for i, name in enumerate(ERROR_BITS) if bits & (1 << i)]


# AX-12A control table: (address, size in bytes).
MODEL_NUMBER = (0, 2)
FIRMWARE_VERSION = (2, 1)
ID = (3, 1)
BAUD_RATE = (4, 1)
RETURN_DELAY = (5, 1)
CW_ANGLE_LIMIT = (6, 2)
CCW_ANGLE_LIMIT = (8, 2)
TEMPERATURE_LIMIT = (11, 1)
MIN_VOLTAGE_LIMIT = (12, 1)
MAX_VOLTAGE_LIMIT = (13, 1)
MAX_TORQUE = (14, 2)
STATUS_RETURN_LEVEL = (16, 1)
ALARM_LED = (17, 1)
SHUTDOWN = (18, 1)
TORQUE_ENABLE = (24, 1)
LED = (25, 1)
CW_COMPLIANCE_MARGIN = (26, 1)
CCW_COMPLIANCE_MARGIN = (27, 1)
CW_COMPLIANCE_SLOPE = (28, 1)
CCW_COMPLIANCE_SLOPE = (29, 1)
GOAL_POSITION = (30, 2)
MOVING_SPEED = (32, 2)
TORQUE_LIMIT = (34, 2)
PRESENT_POSITION = (36, 2)
PRESENT_SPEED = (38, 2)
PRESENT_LOAD = (40, 2)
PRESENT_VOLTAGE = (42, 1)
PRESENT_TEMPERATURE = (43, 1)
REGISTERED = (44, 1)
MOVING = (46, 1)
LOCK = (47, 1)
PUNCH = (48, 2)
CONTROL_TABLE_SIZE = 50
EEPROM_END = 24  # addresses below this are EEPROM
AX12A_MODEL = 12  # model number of the AX-12A (and AX-12+)

# One READ from PRESENT_POSITION to PRESENT_TEMPERATURE covers the whole present state.
PRESENT_BLOCK = (36, 8)
# One READ of the whole table, EEPROM and RAM, Model Number (0) to Punch (48, 2 bytes): what
# bring-up looks at, in one transaction. ROBOTIS e-manual, AX-12A, "Control Table of RAM Area"
# (its last entry is Punch at 48, size 2) and Protocol 1.0, Read ("Param 1: Starting Address
# of the Data, Param 2: Length of Data to read"); the reply is 56 bytes, LEN 52, well inside
# the one-byte LEN. Reserved addresses (10, 19-23, 45) read as whatever the servo holds.
CONTROL_TABLE = (0, CONTROL_TABLE_SIZE)


# Baud register: bps = 2 000 000 / (value + 1).
def baud_from_register(value: int) -> int:
    return 2_000_000 // (value + 1)


def checksum(body: Iterable[int]) -> int:
    """~(sum of ID, LEN, INST/ERR and parameters) & 0xFF."""
    return (~sum(body)) & 0xFF


def _check_id(servo_id: int, *, broadcast_ok: bool = True) -> None:
    if not (0 <= servo_id <= MAX_ID or (broadcast_ok and servo_id == BROADCAST_ID)):
        raise ValueError(f"{servo_id} is not a servo id (0-253, or 254 broadcast)")


def _packet(servo_id: int, code: int, params: bytes) -> bytes:
    length = len(params) + 2
    if length > MAX_LENGTH:
        raise ValueError(f"packet of {len(params)} parameters is too long")
    body = bytes((servo_id, length, code)) + params
    return HEADER + body + bytes((checksum(body),))


def encode_instruction(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    _check_id(servo_id)
    return _packet(servo_id, instruction, bytes(params))


def encode_ping(servo_id: int) -> bytes:
    return encode_instruction(servo_id, PING)


def encode_read(servo_id: int, address: int, length: int) -> bytes:
    if not (0 <= address < 256 and 1 <= length < 256):
        raise ValueError(f"bad READ of {length} bytes at {address}")
    return encode_instruction(servo_id, READ, bytes((address, length)))


def encode_write(servo_id: int, address: int, data: bytes) -> bytes:
    return encode_instruction(servo_id, WRITE, bytes((address,)) + bytes(data))


def encode_reg_write(servo_id: int, address: int, data: bytes) -> bytes:
    return encode_instruction(servo_id, REG_WRITE, bytes((address,)) + bytes(data))


def encode_action(servo_id: int = BROADCAST_ID) -> bytes:
    return encode_instruction(servo_id, ACTION)


def encode_reset(servo_id: int) -> bytes:
    return encode_instruction(servo_id, RESET)


def value_bytes(value: int, width: int) -> bytes:
    """Little-endian register value; refuses what does not fit instead of truncating."""
    if width not in (1, 2):
        raise ValueError(f"register width {width} is not 1 or 2")
    if not 0 <= value < (1 << (8 * width)):
        raise ValueError(f"{value} does not fit in {width} byte(s)")
    return value.to_bytes(width, "little")


def encode_write_value(servo_id: int, register: tuple[int, int], value: int) -> bytes:
    address, width = register
    return encode_write(servo_id, address, value_bytes(value, width))


def encode_sync_write(address: int, width: int, values: Mapping[int, int]) -> bytes:
    """One SYNC_WRITE to the broadcast id: ``address, width, (id, data...)...``.

    ROBOTIS e-manual, Protocol 1.0, Sync Write: ``FF FF FE LEN 83``, then the parameters
    ``address width`` and per servo its id and ``width`` data bytes (little-endian: "Low
    byte first"), then the checksum ~(FE + LEN + 83 + the parameters) & 0xFF, where LEN =
    (width + 1) x servos + 4.

    The parameters are one ``struct.pack`` (``<BB`` then ``BH`` or ``BB`` per servo, made
    once per servo count and width: ``_SyncShape``), which also refuses an address, width,
    id or value that is not an int of its byte(s); the ids' bytes are then looked at for the
    two a byte can hold that are not servo ids (254, the broadcast id, and 255). The
    checksum is the fixed part's, kept, less the parameters' byte sum. Anything refused goes
    to ``_sync_write_refusal``, which checks the servos in order as the per-servo encoder
    this replaced did (``_check_id``, ``value_bytes``, ``_packet``), so a bad input gets the
    same exception and message (tests/test_dynamixel_encode_golden.py holds the bytes and
    the errors to that encoder's).
    """
    try:
        shape = _sync_shapes.get((len(values), width)) or _sync_shape(len(values), width)
        params = shape.params.pack(address, width, *chain.from_iterable(values.items()))
    except Exception:  # refused: say why as the per-servo checks do
        raise _sync_write_refusal(address, width, values) from None
    ids = params[2 :: width + 1]
    if BROADCAST_ID in ids or 0xFF in ids:
        raise _sync_write_refusal(address, width, values)
    return shape.head + params + bytes(((shape.head_sum_inv - sum(params)) & 0xFF,))


@dataclass(frozen=True, slots=True)
class _SyncShape:
    """What a SYNC_WRITE of n servos of a width has the same whatever is written: its first
    five bytes ``FF FF FE LEN 83``, ~(FE + LEN + 83), and the struct of its parameters."""

    head: bytes
    head_sum_inv: int
    params: struct.Struct


_sync_shapes: dict[tuple[int, int], _SyncShape] = {}
_VALUE_CODES = {1: "B", 2: "H"}  # struct's unsigned 8 and 16 bits: 0-255, 0-65535


def _sync_shape(n: int, width: int) -> _SyncShape:
    """Make (and keep) the shape of a SYNC_WRITE of n servos; KeyError or ValueError for a
    width or a count it cannot have (no servos, longer than MAX_LENGTH)."""
    code = _VALUE_CODES[width]
    length = n * (width + 1) + 4
    if not n or length > MAX_LENGTH:
        raise ValueError(f"no SYNC_WRITE of {n} servos of {width} byte(s)")
    body = (BROADCAST_ID, length, SYNC_WRITE)
    shape = _SyncShape(
        head=HEADER + bytes(body),
        head_sum_inv=~sum(body),
        params=struct.Struct("<BB" + ("B" + code) * n),
    )
    _sync_shapes[n, width] = shape  # at most 123 + 82 shapes: all kept
    return shape


def _sync_write_refusal(address: int, width: int, values: Mapping[int, int]) -> Exception:
    """The exception for a SYNC_WRITE that cannot be sent, as the per-servo encoder raised
    it: no servos; then the address and width bytes; then servo by servo its id
    (``_check_id``), the id as a byte, its value (``value_bytes``); then the length
    (``_packet``)."""
    try:
        if not values:
            raise ValueError("SYNC_WRITE needs at least one servo")
        params = bytearray((address, width))
        for servo_id, value in values.items():
            _check_id(servo_id, broadcast_ok=False)
            params.append(servo_id)
            params += value_bytes(value, width)
        if len(params) + 2 > MAX_LENGTH:
            raise ValueError(f"packet of {len(params)} parameters is too long")
    except Exception as e:  # whatever the checks raise is the answer
        return e
    # The checks refuse whatever struct refuses; an input they pass here is a bug.
    return ValueError(f"SYNC_WRITE of {dict(values)!r} at {address} cannot be encoded")


def encode_status(servo_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet, as a servo sends it (the emulator uses this)."""
    _check_id(servo_id, broadcast_ok=False)
    if not 0 <= error <= 0xFF:
        raise ValueError(f"error byte {error} out of range")
    return _packet(servo_id, error, bytes(params))


def status_length(n_params: int) -> int:
    """Bytes on the wire of a status packet with n parameters."""
    return 6 + n_params


def instruction_length(n_params: int) -> int:
    """Bytes on the wire of an instruction packet with n parameters."""
    return 6 + n_params


@dataclass(frozen=True, slots=True)
class Status:
    """A decoded status packet."""

    id: int
    error: int
    params: bytes

    @property
    def errors(self) -> list[str]:
        return error_names(self.error)

    def value(self, offset: int = 0, width: int = 1) -> int:
        """Little-endian value at ``offset`` of the parameters."""
        if offset + width > len(self.params):
            raise FrameError(
                f"servo {self.id}: status has {len(self.params)} parameter bytes, "
                f"wanted {width} at {offset}"
            )
        return int.from_bytes(self.params[offset : offset + width], "little")


@dataclass(frozen=True, slots=True)
class ControlTable:
    """A servo's whole control table (addresses 0-49) as one READ of CONTROL_TABLE gave it."""

    data: bytes

    def __post_init__(self) -> None:
        if len(self.data) != CONTROL_TABLE_SIZE:
            raise FrameError(
                f"control table of {len(self.data)} bytes, wanted {CONTROL_TABLE_SIZE}"
            )

    def value(self, register: tuple[int, int]) -> int:
        """One register (address, width), little-endian."""
        address, width = register
        return int.from_bytes(self.data[address : address + width], "little")

    @property
    def model(self) -> int:
        return self.value(MODEL_NUMBER)

    @property
    def firmware(self) -> int:
        return self.data[FIRMWARE_VERSION[0]]

    @property
    def baudrate(self) -> int:
        return baud_from_register(self.data[BAUD_RATE[0]])

    @property
    def return_delay_us(self) -> int:
        return 2 * self.data[RETURN_DELAY[0]]

    @property
    def locked(self) -> bool:
        """Lock (47) is 1: EEPROM writes are refused until the next power-on."""
        return bool(self.data[LOCK[0]])


@dataclass(frozen=True, slots=True)
class Instruction:
    """A decoded instruction packet."""

    id: int
    instruction: int
    params: bytes

    @property
    def name(self) -> str:
        return INSTRUCTION_NAMES.get(self.instruction, f"0x{self.instruction:02X}")


def _decode(frame: bytes) -> tuple[int, int, bytes]:
    if len(frame) < 6:
        raise FrameError(f"frame of {len(frame)} bytes is shorter than the 6 of a header")
    if frame[:2] != HEADER:
        raise FrameError(f"frame starts {frame[:2].hex(' ')}, not ff ff")
    servo_id, length = frame[2], frame[3]
    if servo_id == 0xFF:
        raise FrameError("id 0xFF is not valid")
    if length < 2 or len(frame) != length + 4:
        raise FrameError(f"LEN {length} does not match a frame of {len(frame)} bytes")
    body = frame[2:-1]
    expected = checksum(body)
    if frame[-1] != expected:
        raise ChecksumError(
            f"checksum 0x{frame[-1]:02X} should be 0x{expected:02X} in {frame.hex(' ')}"
        )
    return servo_id, frame[4], bytes(frame[5:-1])


def decode_status(frame: bytes) -> Status:
    """Decode one whole status frame; raises FrameError or ChecksumError."""
    servo_id, error, params = _decode(frame)
    return Status(servo_id, error, params)


def decode_instruction(frame: bytes) -> Instruction:
    """Decode one whole instruction frame; raises FrameError or ChecksumError."""
    servo_id, code, params = _decode(frame)
    return Instruction(servo_id, code, params)


class _FrameSplitter:
    """Splits a byte stream into checksum-valid frames.

    Resynchronises on garbage: bytes that cannot start a frame are dropped and counted; a
    frame with a bad checksum drops only its first header byte, so a good frame that follows
    garbage is still found. Partial frames wait for more bytes.
    """

    __slots__ = ("_buf", "discarded", "checksum_errors", "frames")

    def __init__(self) -> None:
        self._buf = bytearray()
        self.discarded = 0
        self.checksum_errors = 0
        self.frames = 0

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        self.discarded += len(self._buf)
        self._buf.clear()

    def _split(self, data: bytes) -> list[tuple[int, int, bytes]]:
        buf = self._buf
        buf += data
        out: list[tuple[int, int, bytes]] = []
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # Keep a trailing 0xFF: it may be the first half of a header.
                keep = 1 if buf.endswith(b"\xff") else 0
                self.discarded += len(buf) - keep
                del buf[: len(buf) - keep]
                return out
            if start:
                self.discarded += start
                del buf[:start]
            if len(buf) < 4:
                return out
            servo_id, length = buf[2], buf[3]
            if servo_id == 0xFF:  # FF FF FF...: the header starts one byte later
                self.discarded += 1
                del buf[0]
                continue
            if length < 2 or length > MAX_LENGTH:
                self.discarded += 2
                del buf[:2]
                continue
            end = length + 4
            if len(buf) < end:
                return out
            body = buf[2 : end - 1]
            if buf[end - 1] != checksum(body):
                self.checksum_errors += 1
                self.discarded += 1
                del buf[0]
                continue
            out.append((servo_id, buf[4], bytes(buf[5 : end - 1])))
            self.frames += 1
            del buf[:end]


class StatusParser(_FrameSplitter):
    """Streaming parser of status packets: ``feed(bytes) -> list[Status]``."""

    __slots__ = ()

    def feed(self, data: bytes) -> list[Status]:
        return [Status(i, e, p) for i, e, p in self._split(data)]


class InstructionParser(_FrameSplitter):
    """Streaming parser of instruction packets (the emulator's side of the bus)."""

    __slots__ = ()

    def feed(self, data: bytes) -> list[Instruction]:
        return [Instruction(i, c, p) for i, c, p in self._split(data)]


def parse_sync_write(params: bytes) -> tuple[int, int, dict[int, bytes]]:
    """Split SYNC_WRITE parameters into (address, width, {id: data}); FrameError if malformed."""
    if len(params) < 2:
        raise FrameError("SYNC_WRITE without address and width")
    address, width = params[0], params[1]
    if width == 0 or (len(params) - 2) % (width + 1):
        raise FrameError(
            f"SYNC_WRITE of {len(params) - 2} bytes is not a whole number of (id + {width}) blocks"
        )
    out: dict[int, bytes] = {}
    for i in range(2, len(params), width + 1):
        out[params[i]] = bytes(params[i + 1 : i + 1 + width])
    return address, width, out
