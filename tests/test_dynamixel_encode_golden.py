"""The bytes the bus puts on the wire each tick, and its refusals, held to what they were.

Recorded from the per-servo encoder at 7639d31 (before issue 10's lean encoding): the
SYNC_WRITE of the goals (12 servos, and other counts, ids, addresses and widths), the
SYNC_WRITE of torque, the READs of the present state, the checksum; and the exception (type
and message) for each bad input, of ``protocol.encode_sync_write``, ``encode_read`` and the
bus's ``write_goals``. That encoder is kept here (``old_*``) as the reference, and Hypothesis
compares the codec with it over random inputs, valid (the same bytes) and not (the same
exception). ``write_goals`` runs on a real pseudo-terminal: what comes out of the master end
is the reference's bytes. Packet format: ROBOTIS e-manual, Protocol 1.0 (Instruction Packet,
Sync Write, Read; checksum ~(ID + Length + Instruction + Parameters) & 0xFF).
"""

from __future__ import annotations

import asyncio
import hashlib
import os
import random
import select
from collections.abc import AsyncIterator, Iterable, Iterator, Mapping
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trotd.drivers.dynamixel import protocol as p
from trotd.drivers.dynamixel.bus import DynamixelBus
from trotd.drivers.errors import ServoLimitError

EXAMPLES = int(os.environ.get("TROTD_PROPERTY_EXAMPLES", "150"))
PROPERTY = settings(
    max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


# --- the reference: protocol.py's encoder and bus.py's goal check as they were at 7639d31 ---
def old_checksum(body: Iterable[int]) -> int:
    return (~sum(body)) & 0xFF


def old_check_id(servo_id: int, *, broadcast_ok: bool = True) -> None:
    if not (0 <= servo_id <= p.MAX_ID or (broadcast_ok and servo_id == p.BROADCAST_ID)):
        raise ValueError(f"{servo_id} is not a servo id (0-253, or 254 broadcast)")


def old_packet(servo_id: int, code: int, params: bytes) -> bytes:
    length = len(params) + 2
    if length > p.MAX_LENGTH:
        raise ValueError(f"packet of {len(params)} parameters is too long")
    body = bytes((servo_id, length, code)) + params
    return p.HEADER + body + bytes((old_checksum(body),))


def old_encode_instruction(servo_id: int, instruction: int, params: bytes = b"") -> bytes:
    old_check_id(servo_id)
    return old_packet(servo_id, instruction, bytes(params))


def old_encode_read(servo_id: int, address: int, length: int) -> bytes:
    if not (0 <= address < 256 and 1 <= length < 256):
        raise ValueError(f"bad READ of {length} bytes at {address}")
    return old_encode_instruction(servo_id, p.READ, bytes((address, length)))


def old_value_bytes(value: int, width: int) -> bytes:
    if width not in (1, 2):
        raise ValueError(f"register width {width} is not 1 or 2")
    if not 0 <= value < (1 << (8 * width)):
        raise ValueError(f"{value} does not fit in {width} byte(s)")
    return value.to_bytes(width, "little")


def old_encode_sync_write(address: int, width: int, values: Mapping[int, int]) -> bytes:
    if not values:
        raise ValueError("SYNC_WRITE needs at least one servo")
    params = bytearray((address, width))
    for servo_id, value in values.items():
        old_check_id(servo_id, broadcast_ok=False)
        params.append(servo_id)
        params += old_value_bytes(value, width)
    return old_packet(p.BROADCAST_ID, p.SYNC_WRITE, bytes(params))


def old_goal_check(goals: Mapping[int, int]) -> None:
    for servo_id, units in goals.items():
        if not 0 <= units <= 1023:
            raise ServoLimitError(f"servo {servo_id}: goal {units} is outside 0-1023")


def outcome(fn: Any, *args: Any) -> tuple[str, str] | bytes:
    """What a call gives: its bytes, or its exception's type name and message."""
    try:
        return bytes(fn(*args))
    except Exception as e:  # the point: every kind, compared
        return type(e).__name__, str(e)


# --- recorded at 7639d31 ----------------------------------------------------------------------
GOALS_12 = {i: 512 + 37 * i for i in range(1, 13)}
GOALS_12_FRAME = bytes.fromhex(
    "ff ff fe 28 83 1e 02 01 25 02 02 4a 02 03 6f 02 04 94 02 05 b9 02 06 de 02 07 03 03 08 "
    "28 03 09 4d 03 0a 72 03 0b 97 03 0c bc 03 84"
)
TORQUE_12_FRAME = bytes.fromhex(
    "ff ff fe 1c 83 18 01 01 01 02 01 03 01 04 01 05 01 06 01 07 01 08 01 09 01 0a 01 0b 01 "
    "0c 01 ef"
)
SYNC_DIGEST = "925f1a49654426b2de27e1b13e47e60e5dbee8a98a7037c94791bea7b1ea8fd8"
READ_DIGEST = "07a7700cca5b8e2f837d0fe34c16faa8f427113228be26f5019265d3fc992fc8"

MANY_2 = {i: 1 for i in range(1, 84)}  # 83 servos x 3 bytes + 2: LEN 253 > 250
MANY_1 = {i: 1 for i in range(1, 125)}  # 124 x 2 + 2: LEN 252
BYTE_RANGE = "byte must be in range(0, 256)"
SYNC_REFUSALS: list[tuple[int, int, dict[Any, Any], str, str]] = [
    (30, 2, {}, "ValueError", "SYNC_WRITE needs at least one servo"),
    (30, 2, {254: 1}, "ValueError", "254 is not a servo id (0-253, or 254 broadcast)"),
    (30, 2, {255: 1}, "ValueError", "255 is not a servo id (0-253, or 254 broadcast)"),
    (30, 2, {-1: 1}, "ValueError", "-1 is not a servo id (0-253, or 254 broadcast)"),
    (30, 2, {300: 1}, "ValueError", "300 is not a servo id (0-253, or 254 broadcast)"),
    (30, 2, {1: 65536}, "ValueError", "65536 does not fit in 2 byte(s)"),
    (30, 2, {1: -1}, "ValueError", "-1 does not fit in 2 byte(s)"),
    (24, 1, {1: 256}, "ValueError", "256 does not fit in 1 byte(s)"),
    (30, 3, {1: 1}, "ValueError", "register width 3 is not 1 or 2"),
    (30, 0, {1: 1}, "ValueError", "register width 0 is not 1 or 2"),
    (30, 3, {300: 1}, "ValueError", "300 is not a servo id (0-253, or 254 broadcast)"),
    # Servo by servo, in order: the first servo's bad value before the second's bad id ...
    (30, 2, {1: 99999, 300: 5}, "ValueError", "99999 does not fit in 2 byte(s)"),
    # ... and the other way round.
    (30, 2, {300: 5, 1: 99999}, "ValueError", "300 is not a servo id (0-253, or 254 broadcast)"),
    (30, 2, MANY_2, "ValueError", "packet of 251 parameters is too long"),
    (24, 1, MANY_1, "ValueError", "packet of 250 parameters is too long"),
    # Too many servos and a bad one: the servo's error first.
    (30, 2, {**MANY_2, 254: 1}, "ValueError", "254 is not a servo id (0-253, or 254 broadcast)"),
    (30, 2, {**MANY_2, 1: 70000}, "ValueError", "70000 does not fit in 2 byte(s)"),
    (256, 2, {1: 1}, "ValueError", BYTE_RANGE),
    (-1, 2, {1: 1}, "ValueError", BYTE_RANGE),
    (30, 2, {1: 1.5}, "AttributeError", "'float' object has no attribute 'to_bytes'"),
    (30, 2, {1: 5, 2: 1.5}, "AttributeError", "'float' object has no attribute 'to_bytes'"),
    (30, 2, {1: None}, "TypeError", "'<=' not supported between instances of 'int' and 'NoneType'"),
    (30, 2, {"a": 1}, "TypeError", "'<=' not supported between instances of 'int' and 'str'"),
    (30, 2, {1: "x"}, "TypeError", "'<=' not supported between instances of 'int' and 'str'"),
]
READ_REFUSALS = [
    ((1, 256, 2), "bad READ of 2 bytes at 256"),
    ((1, -1, 2), "bad READ of 2 bytes at -1"),
    ((1, 36, 0), "bad READ of 0 bytes at 36"),
    ((1, 36, 256), "bad READ of 256 bytes at 36"),
    ((255, 36, 2), "255 is not a servo id (0-253, or 254 broadcast)"),
    ((-1, 36, 2), "-1 is not a servo id (0-253, or 254 broadcast)"),
]
GOAL_REFUSALS: list[tuple[dict[Any, Any], type[Exception], str]] = [
    ({1: 500, 2: 1024}, ServoLimitError, "servo 2: goal 1024 is outside 0-1023"),
    ({1: -1}, ServoLimitError, "servo 1: goal -1 is outside 0-1023"),
    ({1: 1024, 2: -5}, ServoLimitError, "servo 1: goal 1024 is outside 0-1023"),
    ({1: 5, 2: -5, 3: 2000}, ServoLimitError, "servo 2: goal -5 is outside 0-1023"),
    ({300: 2000}, ServoLimitError, "servo 300: goal 2000 is outside 0-1023"),
    # In range, so the limit check passes it; the codec refuses the id.
    ({1: 5, 300: 500}, ValueError, "300 is not a servo id (0-253, or 254 broadcast)"),
    ({1: None}, TypeError, "'<=' not supported between instances of 'int' and 'NoneType'"),
    ({1: 5, 2: "x"}, TypeError, "'<=' not supported between instances of 'int' and 'str'"),
]


def sync_cases() -> Iterator[tuple[int, int, dict[int, int]]]:
    rng = random.Random(20261224)
    yield 30, 2, {i: 512 + 37 * i for i in range(1, 13)}
    yield 30, 2, {i: 0 for i in range(1, 13)}
    yield 30, 2, {i: 1023 for i in range(1, 13)}
    yield 24, 1, dict.fromkeys(range(1, 13), 1)
    yield 24, 1, dict.fromkeys(range(1, 13), 0)
    for _ in range(400):
        width = rng.choice((1, 2))
        n = rng.randint(1, (p.MAX_LENGTH - 4) // (width + 1))
        ids = rng.sample(range(0, p.MAX_ID + 1), n)
        address = rng.randrange(256)
        yield address, width, {i: rng.randrange(1 << (8 * width)) for i in ids}


class TestRecorded:
    def test_goals_of_twelve_servos(self) -> None:
        assert p.encode_sync_write(*p.GOAL_POSITION, GOALS_12) == GOALS_12_FRAME
        # Again, as each tick sends them (anything remembered gives the same bytes).
        assert p.encode_sync_write(*p.GOAL_POSITION, dict(GOALS_12)) == GOALS_12_FRAME

    def test_torque_of_twelve_servos(self) -> None:
        values = dict.fromkeys(range(1, 13), 1)
        assert p.encode_sync_write(*p.TORQUE_ENABLE, values) == TORQUE_12_FRAME

    def test_sync_writes_of_other_counts_ids_addresses_widths(self) -> None:
        h = hashlib.sha256()
        for address, width, values in sync_cases():
            h.update(p.encode_sync_write(address, width, values))
        assert h.hexdigest() == SYNC_DIGEST

    def test_the_longest_sync_writes(self) -> None:
        # LEN 250 exactly: 82 servos of 2 bytes, 123 of 1 byte.
        for width, n in ((2, 82), (1, 123)):
            values = {i: (7 * i) % (1 << (8 * width)) for i in range(n)}
            frame = p.encode_sync_write(30, width, values)
            assert frame[3] == p.MAX_LENGTH
            assert frame == old_encode_sync_write(30, width, values)

    def test_reads_of_the_present_state(self) -> None:
        assert p.encode_read(1, *p.PRESENT_POSITION) == bytes.fromhex("ff ff 01 04 02 24 02 d2")
        assert p.encode_read(12, *p.PRESENT_BLOCK) == bytes.fromhex("ff ff 0c 04 02 24 08 c1")
        h = hashlib.sha256()
        for sid in range(0, 254):
            for reg in (p.PRESENT_POSITION, p.PRESENT_BLOCK, p.CONTROL_TABLE, p.ID):
                h.update(p.encode_read(sid, *reg))
        assert h.hexdigest() == READ_DIGEST

    def test_checksum(self) -> None:
        assert p.checksum(GOALS_12_FRAME[2:-1]) == GOALS_12_FRAME[-1] == 0x84
        assert p.checksum(b"") == 0xFF
        assert p.checksum(bytes(range(256))) == old_checksum(bytes(range(256)))
        assert p.checksum([1, 2, 3]) == old_checksum([1, 2, 3])  # any iterable of ints

    @pytest.mark.parametrize(("address", "width", "values", "kind", "message"), SYNC_REFUSALS)
    def test_sync_write_refusals(
        self, address: int, width: int, values: dict[Any, Any], kind: str, message: str
    ) -> None:
        assert outcome(p.encode_sync_write, address, width, values) == (kind, message)
        assert outcome(old_encode_sync_write, address, width, values) == (kind, message)

    def test_a_refusal_after_the_same_ids_were_encoded(self) -> None:
        p.encode_sync_write(30, 2, {1: 1, 2: 2})
        got = outcome(p.encode_sync_write, 30, 2, {1: 1, 2: 70000})
        assert got == ("ValueError", "70000 does not fit in 2 byte(s)")
        got = outcome(p.encode_sync_write, 30, 2, {1: -1, 2: 2})
        assert got == ("ValueError", "-1 does not fit in 2 byte(s)")
        assert p.encode_sync_write(30, 2, {1: 1, 2: 2}) == old_encode_sync_write(
            30, 2, {1: 1, 2: 2}
        )

    @pytest.mark.parametrize(("args", "message"), READ_REFUSALS)
    def test_read_refusals(self, args: tuple[int, int, int], message: str) -> None:
        assert outcome(p.encode_read, *args) == ("ValueError", message)
        assert outcome(old_encode_read, *args) == ("ValueError", message)


# --- Hypothesis: the codec against the reference ----------------------------------------------
widths = st.sampled_from((1, 2))


@st.composite
def valid_sync_writes(draw: st.DrawFn) -> tuple[int, int, dict[int, int]]:
    width = draw(widths)
    n_max = (p.MAX_LENGTH - 4) // (width + 1)
    ids = draw(st.lists(st.integers(0, p.MAX_ID), min_size=1, max_size=n_max, unique=True))
    values = draw(st.lists(st.integers(0, (1 << (8 * width)) - 1), min_size=len(ids),
                           max_size=len(ids)))
    return draw(st.integers(0, 255)), width, dict(zip(ids, values, strict=True))


# Anything near the edges: bad ids, values, widths, addresses, too many servos, other types.
any_ids = st.one_of(
    st.integers(-3, 300), st.sampled_from((p.BROADCAST_ID, 255, True, False, 1.0, 2.5, "a"))
)
any_values = st.one_of(
    st.integers(-3, 70000), st.sampled_from((None, 1.5, "x", 255, 256, True, 65535, 65536))
)
any_sync_writes = st.tuples(
    st.one_of(st.integers(0, 255), st.sampled_from((-1, 256, None, 30.0))),
    st.one_of(st.integers(0, 3), st.sampled_from((2.0, None))),
    st.dictionaries(any_ids, any_values, max_size=130),
)


@PROPERTY
@given(valid_sync_writes())
def test_valid_sync_writes_are_the_reference_bytes(case: tuple[int, int, dict[int, int]]) -> None:
    address, width, values = case
    assert p.encode_sync_write(address, width, values) == old_encode_sync_write(
        address, width, values
    )


@PROPERTY
@given(any_sync_writes)
def test_any_sync_write_gives_what_the_reference_gives(
    case: tuple[int, int, dict[Any, Any]],
) -> None:
    assert outcome(p.encode_sync_write, *case) == outcome(old_encode_sync_write, *case)


@PROPERTY
@given(st.integers(-2, 256), st.integers(-2, 257), st.integers(-1, 257))
def test_any_read_gives_what_the_reference_gives(sid: int, address: int, length: int) -> None:
    assert outcome(p.encode_read, sid, address, length) == outcome(
        old_encode_read, sid, address, length
    )


@PROPERTY
@given(st.lists(st.integers(0, 255), max_size=300))
def test_checksum_is_the_reference(body: list[int]) -> None:
    assert p.checksum(bytes(body)) == p.checksum(body) == old_checksum(body)


# --- write_goals on a real pseudo-terminal ------------------------------------------------------
class Wire:
    """The master end of a pty: what the bus wrote to the slave end."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)

    def take(self, n: int) -> bytes:
        """Exactly n bytes (the bus wrote them synchronously: they are there already)."""
        got = b""
        for _ in range(100):  # bounded; each select waits at most 1 s for a slow machine
            if len(got) >= n or not select.select([self.master], [], [], 1.0)[0]:
                break
            got += os.read(self.master, n - len(got))
        return got

    def pending(self) -> bool:
        return bool(select.select([self.master], [], [], 0)[0])

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
async def wired() -> AsyncIterator[tuple[DynamixelBus, Wire]]:
    wire = Wire()
    bus = await DynamixelBus.open(wire.path, low_latency=False, adapter_latency_s=0.0)
    try:
        yield bus, wire
    finally:
        await bus.aclose()
        wire.close()


async def test_write_goals_puts_the_reference_bytes_on_the_wire(
    wired: tuple[DynamixelBus, Wire],
) -> None:
    bus, wire = wired
    rng = random.Random(5)
    for tick in range(40):  # goals tick after tick, the same ids; then other ids
        ids = range(1, 13) if tick < 30 else rng.sample(range(0, 254), rng.randint(1, 20))
        goals = {i: rng.randrange(1024) for i in ids}
        if tick == 0:
            goals = dict(GOALS_12)
        expected = old_encode_sync_write(*p.GOAL_POSITION, goals)
        await bus.write_goals(goals)
        assert wire.take(len(expected)) == expected
        if tick == 0:
            assert expected == GOALS_12_FRAME
    assert not wire.pending()
    assert bus.stats.transactions == 40


@pytest.mark.parametrize(("goals", "kind", "message"), GOAL_REFUSALS)
async def test_write_goals_refusals_send_nothing(
    wired: tuple[DynamixelBus, Wire], goals: dict[Any, Any], kind: type[Exception], message: str
) -> None:
    bus, wire = wired
    await bus.write_goals(GOALS_12)  # the usual ids encoded once before
    assert wire.take(len(GOALS_12_FRAME)) == GOALS_12_FRAME
    with pytest.raises(kind) as caught:
        await bus.write_goals(goals)
    assert type(caught.value) is kind and str(caught.value) == message
    with pytest.raises(kind) as ref:
        old_goal_check(goals)
        old_encode_sync_write(*p.GOAL_POSITION, goals)
    assert type(ref.value) is kind and str(ref.value) == message
    assert bus.stats.bytes_out == len(GOALS_12_FRAME)
    await asyncio.sleep(0)
    assert not wire.pending()


async def test_write_goals_of_nothing_writes_nothing(wired: tuple[DynamixelBus, Wire]) -> None:
    bus, wire = wired
    await bus.write_goals({})
    assert bus.stats.bytes_out == 0 and bus.stats.transactions == 0
    assert not wire.pending()


async def test_write_goals_refuses_exactly_past_1023(wired: tuple[DynamixelBus, Wire]) -> None:
    # The range is checked on the packet's high bytes: every high byte, both sides of 1023.
    bus, wire = wired
    values = sorted({*range(0, 65536, 251), *(256 * k + d for k in range(8) for d in (-1, 0, 1)),
                     1023, 1024, 65535} - {-1})
    for v in values:
        goals = {1: 512, 7: v, 12: 3}
        if v <= 1023:
            await bus.write_goals(goals)
            expected = old_encode_sync_write(*p.GOAL_POSITION, goals)
            assert wire.take(len(expected)) == expected
        else:
            with pytest.raises(ServoLimitError) as caught:
                await bus.write_goals(goals)
            assert str(caught.value) == f"servo 7: goal {v} is outside 0-1023"
    assert not wire.pending()


def test_an_integer_that_is_not_an_int_is_packed_as_its_value() -> None:
    # The one input the per-servo encoder refused and this one takes: a value with
    # __index__ but no to_bytes (numpy's integers); struct packs it as the int it is.
    np = pytest.importorskip("numpy")
    goals = {1: np.int64(300), 2: np.uint16(1023)}
    assert outcome(old_encode_sync_write, 30, 2, goals)[0] == "AttributeError"
    assert p.encode_sync_write(30, 2, goals) == old_encode_sync_write(30, 2, {1: 300, 2: 1023})


class _Lying(int):
    """An int whose comparisons always say yes (0 <= it <= 1023 whatever it is)."""

    def __ge__(self, other: object) -> bool:
        return True

    def __le__(self, other: object) -> bool:
        return True


async def test_a_goal_past_1023_is_refused_whatever_its_comparisons_say(
    wired: tuple[DynamixelBus, Wire],
) -> None:
    # The per-servo check asked the value (0 <= units <= 1023) and sent 2000 here; the range
    # is now checked on the bytes that would go out.
    bus, wire = wired
    goals = {1: 500, 2: _Lying(2000)}
    old_goal_check(goals)  # the old check passed it
    with pytest.raises(ServoLimitError, match="outside 0-1023"):
        await bus.write_goals(goals)
    assert bus.stats.bytes_out == 0
    assert not wire.pending()
