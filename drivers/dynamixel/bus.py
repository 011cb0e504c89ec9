"""Dynamixel Protocol 1.0 bus over a serial port, for asyncio. Implements ``ServoBus``.

The thin layer between the pure codec (protocol.py) and the daemon's bus task, on the drivers'
one serial transport (drivers.serialport, which the CMPS11 and the link use too): one
transaction at a time, each with a timeout computed from the bytes it moves at the baud rate
(10 bits a byte) plus the servo's return delay, the USB adapter's latency timer and a small
margin, so a dead servo costs a few milliseconds, never the tick. Before each transaction the
input is dropped and the parser reset, and a reply is taken only from the servo asked and only
with the length asked, so a late reply never answers the next question. Corrupt or missing
replies are retried a bounded number of times, counted, then raised (``ServoTimeout``,
``ServoChecksumError``, ``EchoError``). Error bits in a status are counted and returned with
the reading, or raised as ``ServoError`` for the bits in ``raise_error_bits``.

A tick costs one wake-up: a reply is assembled in the transport's read callback
(``_Collector``: echo discard, parser, checks), so the bus's coroutine wakes once, when it is
whole. An instruction that gets no reply (the tick's SYNC_WRITE) is written at once, without a
loop turn, so the next READ is built while it is on the wire (the servos' timing runs from its
first byte; holding it to send with the READ in one write was measured slower). Except with
``hold_unanswered`` (the sim's fast mode: no wire is modelled there, and what costs is each
wake-up of the emulator's thread, whose Python holds the GIL the loop waits for): then such an
instruction goes out with the next one that gets a reply, in one write, or at ``flush()``; the
bytes and their order are the same. At open the bus asks the adapter for low latency, and with
``echo="auto"`` finds out whether it echoes.

Not here: the packet codec (protocol.py), start-up checks (startup.py), scheduling reads over
ticks and deciding what a fault means (the daemon).
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType, TracebackType
from typing import Any

from trotd.drivers.dynamixel import latency
from trotd.drivers.dynamixel.errors import (
    EchoError,
    NoStatusReturn,
    ServoChecksumError,
    ServoError,
    ServoTimeout,
)
from trotd.drivers.dynamixel.protocol import (
    BROADCAST_ID,
    CONTROL_TABLE,
    ERR_CHECKSUM,
    GOAL_POSITION,
    HEADER,
    ID,
    MAX_ID,
    MODEL_NUMBER,
    PING,
    PRESENT_BLOCK,
    PRESENT_POSITION,
    RETURN_DELAY,
    STATUS_RETURN_LEVEL,
    TORQUE_ENABLE,
    ControlTable,
    Status,
    StatusParser,
    decode_status,
    encode_instruction,
    encode_read,
    encode_status,
    encode_sync_write,
    encode_write_value,
    status_length,
)
from trotd.drivers.dynamixel.servobus import BusStats, ServoReading, decode_present
from trotd.drivers.errors import DriverError, FrameError, PortError, ServoLimitError
from trotd.drivers.serialport import SerialChannel

BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit
DEFAULT_MARGIN_S = 0.002
DEFAULT_RETURN_DELAY_US = 500  # the AX-12A's factory setting: 250 x 2 us
DEFAULT_STATUS_RETURN_LEVEL = 2  # factory setting: every instruction is answered
MAX_GOAL_UNITS = 1023


class _Reply(enum.Enum):
    NONE = "none"  # broadcast, or the status return level says no reply
    REQUIRED = "required"
    OPTIONAL = "optional"  # writing the status return level itself: either may happen


class _Fail(enum.Enum):
    TIMEOUT = "timeout"
    CORRUPT = "corrupt"
    ECHO = "echo"


@dataclass(slots=True)
class _Counters:
    transactions: int = 0
    attempts: int = 0
    retries: int = 0
    failures: int = 0
    timeouts: int = 0
    stale_frames: int = 0
    stale_bytes: int = 0
    echo_errors: int = 0
    echo_suspects: int = 0
    error_frames: int = 0
    bytes_out: int = 0
    bytes_in: int = 0
    bus_s: float = 0.0
    ticks: int = 0
    in_tick: bool = False
    tick_bus_s: float = 0.0
    last_tick_bus_s: float = 0.0
    max_tick_bus_s: float = 0.0


def _scan(raw: bytes | bytearray, servo_id: int, n_params: int) -> Status | None:
    """Find the one frame we expect in raw bytes (used when the parser waits on a garbage LEN)."""
    prefix = HEADER + bytes((servo_id, n_params + 2))
    size = status_length(n_params)
    i = raw.find(prefix)
    while 0 <= i <= len(raw) - size:
        try:
            return decode_status(bytes(raw[i : i + size]))
        except FrameError:
            i = raw.find(prefix, i + 1)
    return None


class DynamixelBus:
    """An AX-12A bus on one serial port. Open with ``await DynamixelBus.open(port)``.

    Only one transaction is on the wire at a time (an asyncio.Lock); the daemon's bus task
    owns the port alone anyway. What the bus assumes of each servo (status return level,
    return delay) starts from the ``open`` arguments and follows what it reads and writes
    of those registers; ``assume()`` sets it outright.
    """

    def __init__(
        self,
        channel: SerialChannel,
        *,
        echo: bool,
        retries: int,
        margin_s: float,
        return_delay_us: int,
        status_return_level: int,
        raise_error_bits: int,
        adapter_latency_s: float,
        latency_warning: str | None,
        now_ns: Callable[[], int],
    ) -> None:
        self.port = channel.port
        self.baudrate = channel.baudrate
        self.echo = echo
        self.retries = retries
        self.margin_s = margin_s
        self.adapter_latency_s = adapter_latency_s
        self.latency_warning = latency_warning
        self.latency_report = ""  # one line for start-up: low-latency mode and timer (open)
        self.echo_report = "echo: assumed on" if echo else "echo: assumed off"
        self.raise_error_bits = raise_error_bits
        self.channel = channel
        self._now_ns = now_ns
        self._loop = asyncio.get_running_loop()
        self._lock = asyncio.Lock()
        self._parser = StatusParser()
        self._c = _Counters()
        self._servo_failures: dict[int, int] = {}
        self._default_level = status_return_level
        self._default_delay_us = return_delay_us
        self._levels: dict[int, int] = {}
        self._delays_us: dict[int, int] = {}
        self._last_errors: dict[int, int] = {}
        self._closing = False
        self._tx_busy_until = 0.0  # loop time when the bytes written so far are on the wire
        # Instructions that get no reply (the tick's SYNC_WRITE) held to go out with the next
        # one that does, in one write: see hold_unanswered.
        self.hold_unanswered = False
        self._held = bytearray()
        self._reads: dict[tuple[int, int, int], bytes] = {}

    # ----------------------------------------------------------------------------- opening

    @classmethod
    async def open(
        cls,
        port: str,
        baudrate: int = 1_000_000,
        *,
        echo: bool | str = False,
        retries: int = 2,
        margin_s: float = DEFAULT_MARGIN_S,
        return_delay_us: int = DEFAULT_RETURN_DELAY_US,
        status_return_level: int = DEFAULT_STATUS_RETURN_LEVEL,
        raise_error_bits: int = 0,
        adapter_latency_s: float | None = None,
        exclusive: bool = True,
        low_latency: bool = True,
        now_ns: Callable[[], int] = time.monotonic_ns,
        echo_probe_id: int | None = None,
    ) -> DynamixelBus:
        """Open ``port``; PortError (one line: the path and the OS's reason) if it can't be.

        ``return_delay_us`` and ``status_return_level`` are what the servos are assumed to be
        set to until the bus learns better. ``low_latency`` asks the adapter's driver for
        ASYNC_LOW_LATENCY, as the ROBOTIS C++ SDK does (port_handler_linux.cpp, SetupPort);
        a tty without it (a pty, a UART) refuses, which costs nothing: ``latency_report``
        says what took, ``latency_warning`` is set when the timer is still above 1 ms.
        ``adapter_latency_s`` is added to every timeout; None reads the adapter's latency
        timer from sysfs after that request (0 when there is none). ``raise_error_bits``:
        status error bits that raise ServoError (0: never; the bits are always in the
        readings and counted). ``echo``: True for an adapter that echoes what it sends (half
        duplex without direction control), "auto" to find out now (``detect_echo``; what was
        found is in ``echo_report``); ``echo_probe_id``: a servo expected on the bus, which
        lets "auto" find out from its answer instead of waiting out a silence.
        """
        if baudrate <= 0:
            raise ValueError(f"baud rate {baudrate} is not positive")
        if retries < 0:
            raise ValueError(f"retries {retries} is negative")
        if margin_s < 0:
            raise ValueError(f"margin {margin_s} s is negative")
        if echo not in (True, False, "auto"):
            raise ValueError(f"echo {echo!r} is not true, false or 'auto'")
        _check_delay(return_delay_us)
        _check_level(status_return_level)
        channel = await SerialChannel.open(
            port, baudrate=baudrate, what="servos", exclusive=exclusive, low_latency=low_latency
        )
        if adapter_latency_s is None:
            ms = latency.latency_timer_ms(port)
            adapter_latency_s = (ms or 0) / 1000.0
        bus = cls(
            channel,
            echo=echo is True,
            retries=retries,
            margin_s=margin_s,
            return_delay_us=return_delay_us,
            status_return_level=status_return_level,
            raise_error_bits=raise_error_bits,
            adapter_latency_s=adapter_latency_s,
            latency_warning=latency.latency_warning(
                port, low_latency_error=channel.low_latency_error
            ),
            now_ns=now_ns,
        )
        bus.latency_report = latency.latency_report(
            port, low_latency=channel.low_latency, low_latency_error=channel.low_latency_error
        )
        if echo == "auto":
            try:
                await bus.detect_echo(probe_id=echo_probe_id)
            except BaseException:
                await bus.aclose()
                raise
        return bus

    async def __aenter__(self) -> DynamixelBus:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.aclose()

    @property
    def closed(self) -> bool:
        return self._closing or not self.channel.is_open

    async def aclose(self) -> None:
        """Close the port (after what is held, if it can); returns once it is closed. Safe to
        call twice."""
        with contextlib.suppress(DriverError):
            self.flush()
        if not self._closing:
            self._closing = True
            async with self._lock:
                await self.channel.aclose()
        else:
            await self.channel.aclose()

    async def detect_echo(self, *, tries: int = 2, probe_id: int | None = None) -> bool:
        """Find out whether the adapter echoes what it sends, and set ``echo`` to that.

        A PING to the broadcast id goes out: no servo answers a broadcast (Protocol 1.0), so
        whatever comes back within the wire time of the bytes plus the margin is the
        adapter's: the same bytes, an echo (an adapter without direction control, whose
        echo would otherwise "answer" a PING to a missing servo); nothing, no echo. Anything
        else (noise, a servo answering broadcasts) is tried again, then reported and echo
        left off. ``echo_report`` says what was found, for start-up to print.

        That costs the whole wait when there is no echo (50 ms at start-up's margin), so with
        ``probe_id`` (a servo expected there) a READ of its ID (3) goes first: its answer
        (LEN 3) can never be mistaken for the instruction (LEN 4), so what comes back is
        either the servo's status alone (no echo) or the instruction's bytes and then the
        status (an echo), and it is known as soon as the status is in. Anything else (the
        servo silent, at status return level 0, garbled) falls back to the broadcast PING.
        """
        packet = encode_instruction(BROADCAST_ID, PING)
        found: bool | None = None
        got = b""
        async with self._lock:
            if self.closed:
                raise PortError(f"the bus on {self.port} is closed")
            if probe_id is not None:
                found = await self._probe_echo_read(probe_id)
            for _ in range(tries if found is None else 0):
                got = await self._probe_echo(packet)
                if got == packet:
                    found = True
                    break
                if not got:
                    found = False
                    break
        if found is None:
            self.echo = False
            self.echo_report = (
                f"echo: unclear on {self.port}: a broadcast PING brought back "
                f"{got.hex(' ')} (not its echo, and no servo answers a broadcast); echo off"
            )
            return False
        self.echo = found
        self.echo_report = (
            f"echo: {self.port} echoes what it sends (discarded before each reply)"
            if found
            else f"echo: none on {self.port}"
        )
        return found

    async def _probe_echo_read(self, servo_id: int) -> bool | None:
        """READ ID (3) of ``servo_id``: True if its answer came after the instruction's echo,
        False if it came alone, None if no whole answer came (let the broadcast decide)."""
        _check_unicast(servo_id)
        c = self._c
        channel = self.channel
        packet = encode_read(servo_id, ID[0], 1)
        n, reply = len(packet), status_length(1)
        c.stale_bytes += channel.discard_input()
        channel.write(packet)
        c.bytes_out += len(packet)
        got = bytearray()

        def feed(data: bytes) -> bool | None:
            got.extend(data)
            echoed = got[:n] == packet[: len(got)]
            if echoed and len(got) >= n + reply:
                return True
            if not echoed and len(got) >= reply:
                return False
            return None

        now = self._loop.time()
        start = now if now > self._tx_busy_until else self._tx_busy_until
        outcome = await channel.receive(feed, start + self.timeout_s(n, reply, servo_id))
        c.bytes_in += len(got)
        if outcome is None:
            return None
        frame = bytes(got[n : n + reply] if outcome else got[:reply])
        try:
            status = decode_status(frame)
        except FrameError:
            return None
        return outcome if status.id == servo_id and len(status.params) == 1 else None

    async def _probe_echo(self, packet: bytes) -> bytes:
        c = self._c
        channel = self.channel
        c.stale_bytes += channel.discard_input()
        channel.write(packet)
        c.bytes_out += len(packet)
        got = bytearray()
        n = len(packet)

        def feed(data: bytes) -> bytes | None:
            got.extend(data)
            # An echo is whole with the packet's length; a stray byte more is waited for
            # only until the deadline.
            return bytes(got) if len(got) >= n and bytes(got[:n]) != packet else None

        now = self._loop.time()
        start = now if now > self._tx_busy_until else self._tx_busy_until
        deadline = start + self.timeout_s(n, n)
        await channel.receive(feed, deadline)
        c.bytes_in += len(got)
        return bytes(got)

    # -------------------------------------------------------------------- what it assumes

    def status_return_level(self, servo_id: int) -> int:
        return self._levels.get(servo_id, self._default_level)

    def return_delay_us(self, servo_id: int) -> int:
        return self._delays_us.get(servo_id, self._default_delay_us)

    def assume(
        self,
        servo_id: int,
        *,
        status_return_level: int | None = None,
        return_delay_us: int | None = None,
    ) -> None:
        """Tell the bus how a servo (or BROADCAST_ID: all of them) is set, without I/O."""
        if status_return_level is not None:
            _check_level(status_return_level)
            if servo_id == BROADCAST_ID:
                self._default_level = status_return_level
                self._levels.clear()
            else:
                self._levels[servo_id] = status_return_level
        if return_delay_us is not None:
            _check_delay(return_delay_us)
            if servo_id == BROADCAST_ID:
                self._default_delay_us = return_delay_us
                self._delays_us.clear()
            else:
                self._delays_us[servo_id] = return_delay_us

    def _learn(self, servo_id: int, address: int, data: bytes) -> None:
        if address > STATUS_RETURN_LEVEL[0] or address + len(data) <= RETURN_DELAY[0]:
            return  # the per-tick reads (36 on) touch neither register
        for i, byte in enumerate(data):
            if address + i == STATUS_RETURN_LEVEL[0] and byte <= 2:
                self.assume(servo_id, status_return_level=byte)
            elif address + i == RETURN_DELAY[0]:
                self.assume(servo_id, return_delay_us=2 * byte)

    def timeout_s(self, n_out: int, n_in: int, servo_id: int | None = None) -> float:
        """Time to wait for a transaction moving n_out + n_in bytes (0 in: no reply)."""
        wire = (n_out + n_in) * BITS_PER_BYTE / self.baudrate
        delay_s = 0.0
        if n_in:
            us = self._default_delay_us if servo_id is None else self.return_delay_us(servo_id)
            delay_s = us * 1e-6
        return wire + delay_s + self.adapter_latency_s + self.margin_s

    # ---------------------------------------------------------------------------- stats

    @property
    def stats(self) -> BusStats:
        c = self._c
        return BusStats(
            transactions=c.transactions,
            attempts=c.attempts,
            retries=c.retries,
            failures=c.failures,
            timeouts=c.timeouts,
            checksum_errors=self._parser.checksum_errors,
            stale_frames=c.stale_frames,
            stale_bytes=c.stale_bytes,
            discarded_bytes=self._parser.discarded,
            echo_errors=c.echo_errors,
            echo_suspects=c.echo_suspects,
            error_frames=c.error_frames,
            bytes_out=c.bytes_out,
            bytes_in=c.bytes_in,
            bus_s=c.bus_s,
            ticks=c.ticks,
            tick_bus_s=c.tick_bus_s,
            last_tick_bus_s=c.last_tick_bus_s,
            max_tick_bus_s=c.max_tick_bus_s,
            servo_failures=MappingProxyType(dict(self._servo_failures)),
        )

    @property
    def bytes_out(self) -> int:
        """Bytes written to the port so far (``stats.bytes_out``, without the snapshot)."""
        return self._c.bytes_out

    def begin_tick(self) -> float:
        """Close the tick begun by the previous call and start one; its bus time (s) back.

        The first call only starts a tick (what came before, e.g. start-up, is not a tick).
        """
        c = self._c
        finished = c.tick_bus_s if c.in_tick else 0.0
        if c.in_tick:
            c.ticks += 1
            c.last_tick_bus_s = finished
            c.max_tick_bus_s = max(c.max_tick_bus_s, finished)
        c.in_tick = True
        c.tick_bus_s = 0.0
        return finished

    @property
    def last_errors(self) -> Mapping[int, int]:
        """The error byte of the latest status from each servo (0: none)."""
        return MappingProxyType(self._last_errors)

    # ----------------------------------------------------------------------- the servo bus

    async def write_goals(self, goals: Mapping[int, int]) -> None:
        """One SYNC_WRITE of GOAL_POSITION; goals outside 0-1023 are refused, never sent.

        The range is checked on the packet about to be sent: the codec packs each goal in two
        bytes, low byte first (ROBOTIS e-manual, Protocol 1.0, Sync Write; it refuses what
        is not 0-65535), and 0-1023 is 0-3 in the high byte, so one ``translate`` of the
        high bytes finds a goal past 1023. Only a refusal (a goal out of range, or anything
        the codec refuses) walks the goals servo by servo (``_refuse_goals``), so the error
        is the one it was: the first servo's in order, the range first, then the codec's.
        """
        if not goals:
            return
        try:
            packet = encode_sync_write(_GOAL_ADDRESS, _GOAL_WIDTH, goals)
        except Exception:  # refused: say why as the servo-by-servo checks do
            packet = None
        if packet is None or packet[_GOAL_HIGH_BYTES].translate(None, _GOAL_HIGH_OK):
            _refuse_goals(goals)  # raises ServoLimitError for the first goal out of range
            packet = encode_sync_write(_GOAL_ADDRESS, _GOAL_WIDTH, goals)  # or the codec's
            if packet[_GOAL_HIGH_BYTES].translate(None, _GOAL_HIGH_OK):  # never past 1023
                raise ServoLimitError(f"goals {dict(goals)} are outside 0-1023")
        if not self._write_unanswered(packet):
            await self._transact(packet, BROADCAST_ID, 0, _Reply.NONE, "SYNC_WRITE goals")

    async def set_torque(self, ids: Sequence[int], on: bool) -> None:
        """One SYNC_WRITE of TORQUE_ENABLE (no replies, so a missing servo changes nothing)."""
        if not ids:
            return
        address, width = TORQUE_ENABLE
        values = dict.fromkeys(ids, 1 if on else 0)
        await self._sync_write(encode_sync_write(address, width, values), "SYNC_WRITE torque")

    async def read_present(self, ids: Sequence[int]) -> dict[int, ServoReading]:
        """One READ of the present block (36..43) per servo, in order.

        A servo that fails does not stop the others: every id is tried, then the first
        failure is raised with ``readings`` holding what was read.
        """
        statuses, failure = await self._read_each(ids, PRESENT_BLOCK, "READ present")
        readings = {
            i: decode_present(i, status.error, status.params, stamp_ns)
            for i, (status, stamp_ns) in statuses.items()
        }
        self._raise_for(failure, statuses, readings, "READ present")
        return readings

    async def read_positions(self, ids: Sequence[int]) -> dict[int, int]:
        """One 2-byte READ of PRESENT_POSITION per servo: the cheap per-tick read.

        Failures are raised as by read_present; the error bits are in ``last_errors``.
        """
        statuses, failure = await self._read_each(ids, PRESENT_POSITION, "READ position")
        positions = {i: s.value(0, 2) for i, (s, _) in statuses.items()}
        self._raise_for(failure, statuses, positions, "READ position")
        return positions

    async def _read_each(
        self, ids: Sequence[int], register: tuple[int, int], what: str
    ) -> tuple[dict[int, tuple[Status, int]], DriverError | None]:
        address, length = register
        statuses: dict[int, tuple[Status, int]] = {}
        failure: DriverError | None = None
        for servo_id in ids:
            try:
                status = await self._read_status(servo_id, address, length, what)
            except (ServoTimeout, ServoChecksumError, EchoError, NoStatusReturn) as exc:
                failure = failure or exc
                continue
            statuses[servo_id] = (status, self._now_ns())
        return statuses, failure

    def _raise_for(
        self,
        failure: DriverError | None,
        statuses: Mapping[int, tuple[Status, int]],
        readings: Mapping[int, Any],
        what: str,
    ) -> None:
        if failure is not None:
            failure.readings = dict(readings)  # type: ignore[attr-defined]
            raise failure
        for servo_id, (status, _) in statuses.items():
            if status.error & self.raise_error_bits:
                raise ServoError(servo_id, status.error, what=what, readings=readings)

    async def ping(self, servo_id: int, *, retries: int | None = None) -> bool:
        """True if the servo answers a PING (any status return level answers it)."""
        _check_unicast(servo_id)
        try:
            await self._transact(
                encode_instruction(servo_id, PING), servo_id, 0, _Reply.REQUIRED, "PING", retries
            )
        except ServoTimeout:
            return False
        return True

    async def ping_model(self, servo_id: int, *, retries: int | None = None) -> int | None:
        """The model number of a servo that answers a PING (AX-12A: 12); None if none does."""
        if not await self.ping(servo_id, retries=retries):
            return None
        return await self.read(servo_id, MODEL_NUMBER)

    async def read(self, servo_id: int, register: tuple[int, int]) -> int:
        """One register (address, width) of one servo, little-endian."""
        address, width = register
        status = await self._read_status(servo_id, address, width, f"READ {address}")
        self._check_bits(status, f"READ {address}", {servo_id: status.value(0, width)})
        return status.value(0, width)

    async def read_table(self, servo_id: int) -> ControlTable:
        """The servo's whole control table (0-49, EEPROM and RAM) in one READ."""
        address, length = CONTROL_TABLE
        status = await self._read_status(servo_id, address, length, f"READ {address}-{length - 1}")
        self._check_bits(status, f"READ {address}-{length - 1}", {})
        return ControlTable(status.params)

    async def write(self, servo_id: int, register: tuple[int, int], value: int) -> int:
        """WRITE one register; waits for the status when the status return level sends one.

        Returns the status's error byte (0 when none came or none was due). Writing the
        status return level or the return delay updates what the bus assumes of the servo.
        """
        address, width = register
        packet = encode_write_value(servo_id, register, value)
        data = value.to_bytes(width, "little")
        level = self.status_return_level(servo_id)
        if servo_id == BROADCAST_ID:
            reply = _Reply.NONE
        elif address <= STATUS_RETURN_LEVEL[0] < address + width:
            new = data[STATUS_RETURN_LEVEL[0] - address]
            both = (level == 2, new == 2)
            reply = (
                _Reply.REQUIRED if all(both) else _Reply.NONE if not any(both) else _Reply.OPTIONAL
            )
        else:
            reply = _Reply.REQUIRED if level == 2 else _Reply.NONE
        if address <= RETURN_DELAY[0] < address + width and servo_id != BROADCAST_ID:
            # The reply may come after the old delay or the new one: wait for the longer.
            new_us = 2 * data[RETURN_DELAY[0] - address]
            self._delays_us[servo_id] = max(self.return_delay_us(servo_id), new_us)
        status = await self._transact(packet, servo_id, 0, reply, f"WRITE {address}")
        self._learn(servo_id, address, data)
        if status is None:
            return 0
        self._check_bits(status, f"WRITE {address}", {})
        return status.error

    # --------------------------------------------------------------------------- internals

    async def _sync_write(self, packet: bytes, what: str) -> None:
        if not self._write_unanswered(packet):
            await self._transact(packet, BROADCAST_ID, 0, _Reply.NONE, what)

    def _write_unanswered(self, packet: bytes) -> bool:
        """Write an instruction nothing answers (a SYNC_WRITE) now if the bus is free: True
        if it was, False if it must wait its turn as a transaction (another in progress, an
        echo to take back, the port closed: ``_transact`` raises)."""
        if self._lock.locked() or self.echo or self._closing or not self.channel.is_open:
            return False
        # The bus is free and nothing comes back: the write is the whole transaction, and
        # no other task runs before it is done (there is no await), so it needs no lock. It
        # goes out at once: the next READ is built while these bytes are on the wire.
        c = self._c
        loop = self._loop
        started = loop.time()
        c.transactions += 1
        c.attempts += 1
        c.bytes_out += len(packet)
        self._write_now(packet, started)
        spent = loop.time() - started
        c.bus_s += spent
        c.tick_bus_s += spent
        return True

    async def _read_status(self, servo_id: int, address: int, length: int, what: str) -> Status:
        _check_unicast(servo_id)
        level = self.status_return_level(servo_id)
        if level == 0:
            raise NoStatusReturn(servo_id, what, level)
        key = (servo_id, address, length)
        packet = self._reads.get(key)
        if packet is None:  # the same few READs every tick: encoded once
            packet = self._reads[key] = encode_read(servo_id, address, length)
        status = await self._transact(packet, servo_id, length, _Reply.REQUIRED, what)
        assert status is not None  # a required reply came, or _transact raised
        self._learn(servo_id, address, status.params)
        return status

    def _check_bits(self, status: Status, what: str, readings: Mapping[int, Any]) -> None:
        if status.error & self.raise_error_bits:
            raise ServoError(status.id, status.error, what=what, readings=readings)

    async def _transact(
        self,
        packet: bytes,
        servo_id: int,
        n_params: int,
        reply: _Reply,
        what: str,
        retries: int | None = None,
    ) -> Status | None:
        """Send ``packet`` and get its reply, retrying; raises once the tries are spent."""
        async with self._lock:
            if self.closed:
                raise PortError(f"the bus on {self.port} is closed")
            c = self._c
            loop = self._loop
            started = loop.time()
            c.transactions += 1
            tries = 1 + (self.retries if retries is None else retries)
            corrupt = echo_bad = 0
            try:
                for attempt in range(tries):
                    if attempt:
                        c.retries += 1
                    outcome = await self._attempt(packet, servo_id, n_params, reply)
                    if isinstance(outcome, Status):
                        # The servo saw a corrupt instruction: send it again while we may.
                        if outcome.error & ERR_CHECKSUM and attempt + 1 < tries:
                            continue
                        return outcome
                    if outcome is None:
                        return None
                    if outcome is _Fail.CORRUPT:
                        corrupt += 1
                    elif outcome is _Fail.ECHO:
                        echo_bad += 1
                    self._servo_failures[servo_id] = self._servo_failures.get(servo_id, 0) + 1
                c.failures += 1
                if corrupt:
                    raise ServoChecksumError(servo_id, what, port=self.port, attempts=tries)
                if echo_bad:
                    raise EchoError(
                        f"{what}: the echo of what was sent did not come back intact on "
                        f"{self.port} ({tries} tries); is echo=True right for this adapter?"
                    )
                n_in = status_length(n_params) if reply is _Reply.REQUIRED else 0
                raise ServoTimeout(
                    servo_id,
                    what,
                    port=self.port,
                    timeout_s=self.timeout_s(len(packet), n_in, servo_id),
                    attempts=tries,
                )
            finally:
                spent = loop.time() - started
                c.bus_s += spent
                c.tick_bus_s += spent

    async def _attempt(
        self, packet: bytes, servo_id: int, n_params: int, reply: _Reply
    ) -> Status | _Fail | None:
        """One try on the wire: a Status, a failure kind, or None when no reply was due."""
        c = self._c
        channel = self.channel
        c.bytes_out += len(packet)
        c.attempts += 1
        if reply is _Reply.NONE and not self.echo:
            # Nothing comes back; only the wire stays busy with it for a while.
            self._write_now(packet)
            return None
        # Whatever is waiting now (a late reply to an earlier question) is not our answer.
        c.stale_bytes += channel.discard_input()
        self._parser.reset()
        held = len(self._held)
        if held:  # held instructions first, in the same write (never with echo on)
            channel.write(bytes(self._held) + packet)
            self._held.clear()
        else:
            channel.write(packet)
        expected = status_length(n_params) if reply is not _Reply.NONE else 0
        # Bytes written before (a SYNC_WRITE needs no reply) are still going out ahead of ours.
        now = self._loop.time()
        if held:  # they went on the wire just now, ahead of ours
            busy = now + held * BITS_PER_BYTE / self.baudrate
            self._tx_busy_until = max(self._tx_busy_until, busy)
        start = now if now > self._tx_busy_until else self._tx_busy_until
        self._tx_busy_until = start + len(packet) * BITS_PER_BYTE / self.baudrate
        deadline = start + self.timeout_s(len(packet), expected, servo_id)
        if reply is _Reply.OPTIONAL and self.margin_s > DEFAULT_MARGIN_S:
            # Writing the status return level: the reply may not come (ROBOTIS does not say
            # whether the old level or the new one answers it), and none is no failure, so
            # the patience of a bring-up margin (50 ms, for a servo a moment late) is not
            # owed to it: a reply that would come comes within the wire, the return delay and
            # the adapter's latency; one later still is dropped as stale by the next
            # transaction. This wait was 0.6 s of a 12-servo start.
            deadline -= self.margin_s - DEFAULT_MARGIN_S
        collect = _Collector(self, packet, servo_id, n_params, reply, expected)
        outcome: Status | _Fail | _NoReply | None = await channel.receive(collect.feed, deadline)
        if outcome is not None:
            return None if isinstance(outcome, _NoReply) else outcome
        return collect.at_deadline()

    def _write_now(self, packet: bytes, now: float | None = None) -> None:
        """Put an instruction that gets no reply on the wire (or hold it, see
        ``hold_unanswered``) and note when the wire is free; ``now``: the loop's time, if the
        caller has just read it."""
        if now is None:
            now = self._loop.time()
        start = now if now > self._tx_busy_until else self._tx_busy_until
        self._tx_busy_until = start + len(packet) * BITS_PER_BYTE / self.baudrate
        if self.hold_unanswered and not self.echo:
            self._held += packet
            return
        self.channel.write(packet)

    def flush(self) -> None:
        """Write what ``hold_unanswered`` held now (nothing held: nothing). PortError if the
        port is gone."""
        if self._held and not self.closed:
            held = bytes(self._held)
            self._held.clear()
            self.channel.write(held)
        self._held.clear()

    @staticmethod
    def _echo_like(status: Status, packet: bytes) -> bool:
        return encode_status(status.id, status.error, status.params) == packet

    def _accept(self, status: Status) -> Status:
        self._last_errors[status.id] = status.error
        if status.error:
            self._c.error_frames += 1
        return status


class _NoReply(enum.Enum):
    NO_REPLY = "no reply"  # the echo came back whole and no status was due


_NO_REPLY = _NoReply.NO_REPLY


class _Collector:
    """One attempt's reply, put together from the chunks as the transport reads them.

    ``feed`` runs in the transport's read callback (SerialChannel.receive) and returns the
    outcome once there is one (None: not yet), so the bus's coroutine wakes once per reply;
    ``at_deadline`` decides when the deadline passed first.
    """

    __slots__ = (
        "_bus",
        "_packet",
        "_servo_id",
        "_n_params",
        "_reply",
        "_expected",
        "_echo_left",
        "_echoed",
        "_raw",
        "_suspect",
        "_checksum_errors",
    )

    def __init__(
        self,
        bus: DynamixelBus,
        packet: bytes,
        servo_id: int,
        n_params: int,
        reply: _Reply,
        expected: int,
    ) -> None:
        self._bus = bus
        self._packet = packet
        self._servo_id = servo_id
        self._n_params = n_params
        self._reply = reply
        self._expected = expected
        self._echo_left = len(packet) if bus.echo else 0
        self._echoed = 0
        self._raw = bytearray()
        self._suspect: Status | None = None
        self._checksum_errors = bus._parser.checksum_errors

    def feed(self, data: bytes) -> Status | _Fail | _NoReply | None:
        bus = self._bus
        c = bus._c
        c.bytes_in += len(data)
        if self._echo_left:
            part = data[: self._echo_left]
            if part != self._packet[self._echoed : self._echoed + len(part)]:
                c.echo_errors += 1
                return _Fail.ECHO
            self._echoed += len(part)
            self._echo_left -= len(part)
            data = data[len(part) :]
            if not self._echo_left and self._reply is _Reply.NONE:
                return _NO_REPLY
        if not data or self._reply is _Reply.NONE:
            return None
        parser = bus._parser
        servo_id = self._servo_id
        n_params = self._n_params
        expected = self._expected
        if (
            len(data) == expected
            and not parser.pending
            and data[2] == servo_id
            and data[3] == n_params + 2
            and data[:2] == HEADER
        ):
            # The usual case, the whole reply in one chunk: decode it without the stream
            # parser (a bad checksum falls through to it, which counts it).
            try:
                status = decode_status(data)
            except FrameError:
                pass
            else:
                if data != self._packet:  # not an echo nobody told us about (see below)
                    return bus._accept(status)
        self._raw += data
        frames = parser.feed(data)
        if not frames and parser.pending > expected:
            # The parser waits on a garbage LEN that swallowed our reply.
            rescued = _scan(self._raw, servo_id, n_params)
            if rescued is not None:
                parser.reset()
                frames = [rescued]
        for status in frames:
            if status.id != servo_id or len(status.params) != n_params:
                c.stale_frames += 1
            elif bus._echo_like(status, self._packet):
                # Byte for byte what we sent: an echo nobody told us about, or a late second
                # echo. Only a PING's can be a real answer (error bit 0, input voltage): that
                # one is taken if nothing else comes.
                c.echo_suspects += 1
                if self._packet[4] == PING:
                    self._suspect = self._suspect or status
            else:
                return bus._accept(status)
        if (
            self._suspect is None
            and parser.checksum_errors > self._checksum_errors
            and not parser.pending
            and len(self._raw) >= expected
        ):
            # Our reply came and was corrupt: try again now, not at the deadline.
            return _Fail.CORRUPT
        return None

    def at_deadline(self) -> Status | _Fail | None:
        bus = self._bus
        c = bus._c
        if self._echo_left:
            c.echo_errors += 1
            return _Fail.ECHO
        if self._suspect is not None:
            return bus._accept(self._suspect)
        if self._reply is _Reply.OPTIONAL:
            return None
        c.timeouts += 1
        if bus._parser.checksum_errors > self._checksum_errors:
            return _Fail.CORRUPT
        return _Fail.TIMEOUT


_GOAL_ADDRESS, _GOAL_WIDTH = GOAL_POSITION
# The goals' high bytes in their SYNC_WRITE: FF FF FE LEN 83 (5), address, width, then per
# servo id, low, high: the first high byte at 9, one every 3, the checksum last.
_GOAL_HIGH_BYTES = slice(9, -1, _GOAL_WIDTH + 1)
_GOAL_HIGH_OK = bytes(range((MAX_GOAL_UNITS >> 8) + 1))  # 0-3: a goal of 0-1023


def _refuse_goals(goals: Mapping[int, int]) -> None:
    """Servo by servo, in order: ServoLimitError for the first goal outside 0-1023."""
    for servo_id, units in goals.items():
        if not 0 <= units <= MAX_GOAL_UNITS:
            raise ServoLimitError(f"servo {servo_id}: goal {units} is outside 0-1023")


def _check_unicast(servo_id: int) -> None:
    if not 0 <= servo_id <= MAX_ID:
        raise ValueError(f"{servo_id} is not a servo id (0-253); broadcast gets no reply")


def _check_level(level: int) -> None:
    if level not in (0, 1, 2):
        raise ValueError(f"status return level {level} is not 0, 1 or 2")


def _check_delay(us: int) -> None:
    if not 0 <= us <= 508 or us % 2:
        raise ValueError(f"return delay {us} us is not an even number of us in 0-508")
