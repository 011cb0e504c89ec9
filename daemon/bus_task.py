"""The 'bus' task: the only owner of the Dynamixel port.

The control tick posts the latest goals (and a torque change, when there is one) every tick,
in every mode, and returns at once; this task wakes, writes them with one SYNC_WRITE, then
spends the rest of its turn on reads spread over ticks: ``reads_per_tick`` present positions
round-robin, and the full state (temperature, voltage, load, error bits) of one servo whenever
it is due, so every servo's state is refreshed once per ``state_period_s``. The latest value
wins: goals the bus had no time to send are replaced, never queued.

Torque off goes out before anything else (estop); torque on goes out after the goals, so a
servo never jumps to a stale goal. A driver error is counted against the servo, reported, and
the task keeps running; a servo that fails ``missing_fault_after`` reads in a row is a fault.

The error byte of every status is looked at, the per-tick position READs' too (ROBOTIS
e-manual, Protocol 1.0, Status Packet, Error: "This field displays the error status occurred
during the operation of Dynamixel"): a servo protecting itself (an error bit that its Alarm
Shutdown (18) holds, overload and overheating by default) is a fault at its next READ, with
the bits named.
Each read also keeps how far the servo is from the goal last sent to it, and whether it has
moved toward that goal since its last read (``tracking``), for the controller's tracking
check: a joint that does not follow its goal is a fault too.

The bus's health is counted too: the share of attempts that failed (timed out, a bad
checksum; a retry that then succeeded counts as one) over the last ``health_window`` turns of
the task (a second of ticks; counted, not timed, so the fake clock and the robot agree). At
``HEALTH_WARN_RATE`` or more it is said once, one warning naming the rate and the likely
cause, and once more when it falls under ``HEALTH_CLEAR_RATE``: half the READs failing is
otherwise silent while the retries hide it and no servo misses ``missing_fault_after`` in a
row. The rate is in ``BusState.error_rate`` (no telemetry record has a field for it).

``reset`` re-arms (the controller asks through ``BusState.request_rearm``): every servo's
Torque Limit (34) is read, and each at 0 (an alarm shutdown: the motor gives no torque) is
written from its Max Torque (14) and read back; the task says which it re-armed, and which
could not be (still in alarm).

A lost port (USB brown-out, re-enumeration) is a fault ("bus lost": torque must be assumed
lost). The task then reopens the configured path (a udev by-id symlink follows the adapter)
with capped backoff, runs bring-up again (ping every servo, check the registers), says so,
and sends nothing more: the controller stays in FAULT until ``reset``, so the robot never
moves by itself after a reconnect. Torque is left as the servos have it, as a FAULT that holds
leaves it (after a brown-out it is off anyway; a re-enumeration alone leaves them holding the
last goal, the pose the FAULT holds; cutting it would drop the body), unless
``control.fault_action`` is "torque_off": then the reconnect turns it off. Until the bus is
back, ``reset`` is refused.
The systemd watchdog stays fed meanwhile, on purpose: the watchdog says the process is alive
and its loop ticks, which it is (it reports the fault, logs, answers ``status``, and reopens
by itself). Starving it would make systemd restart the daemon, which would then fail its
bring-up while the adapter is away (a restart loop, the log split in parts) and, once the
adapter is back, come up OFF having forgotten the FAULT the operator must acknowledge.

``open_bus`` opens the port and brings the servos up (the config's registers, torque off)
before the task runs; what stops it is a ``StartupError``. A servo found at Torque Limit 0
is named and is a fault from the start (``reset`` re-arms it).

May import: asyncio, the standard library, daemon.config, drivers. Not the controller.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections import deque
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass, field

from trotd.daemon.config import Config
from trotd.drivers.dynamixel.bus import DynamixelBus
from trotd.drivers.dynamixel.calibration import ServoMap
from trotd.drivers.dynamixel.errors import ServoMissing
from trotd.drivers.dynamixel.protocol import MAX_TORQUE, TORQUE_LIMIT, error_names
from trotd.drivers.dynamixel.servobus import FAULT_BITS, BusStats, ServoReading
from trotd.drivers.dynamixel.startup import BringUpReport, bring_up
from trotd.drivers.errors import DriverError, PortError
from trotd.drivers.portlock import PortBusy, PortLock

FaultSink = Callable[[str, str, "int | None"], None]
Reopen = Callable[[], Awaitable[tuple[DynamixelBus, BringUpReport]]]

# Reopening a lost port: first after this long, doubling up to the cap. The cap bounds how
# long a returned adapter waits to be noticed; a USB re-enumeration takes about a second.
REOPEN_FIRST_S = 0.1
REOPEN_MAX_S = 2.0
# A servo that moved this far toward its goal between two of its reads is following it, if
# late (a goal faster than it turns, a loaded leg): about 0.9 deg, above a pot's jitter.
CLOSING_UNITS = 3
# The bus's health over a window of turns: warn at this share of failed attempts, say it
# cleared under half of it (a rate hovering at the bound is said once, not at every turn).
# An FTDI adapter's 16 ms timer the bus was not told of fails about a quarter of them.
HEALTH_WARN_RATE = 0.10
HEALTH_CLEAR_RATE = 0.05
HEALTH_CAUSE = "USB latency timer or return delay: see servos.adapter_latency_ms"


@dataclass(slots=True)
class ServoHealth:
    online: bool = True
    comm_errors: int = 0
    consecutive: int = 0
    reading: ServoReading | None = None
    error_bits: int = 0  # the error byte of the latest status from this servo
    alarm_bits: int = 0  # alarm bits already reported (a fault is said once per alarm)


@dataclass(slots=True)
class BusState:
    """What the bus task knows, read by the control tick and telemetry (same thread)."""

    present_units: dict[int, int] = field(default_factory=dict)
    health: dict[int, ServoHealth] = field(default_factory=dict)
    last_bus_s: float = 0.0
    cycles: int = 0
    errors: int = 0
    torque_on: bool = False
    goals_sent: int = 0
    # The goals last sent, while torque is on (what the servos hold); empty with torque off.
    goal_units: dict[int, int] = field(default_factory=dict)
    # At each servo's latest position READ while goals go out: (|present - goal| units, stamp,
    # closing: it moved CLOSING_UNITS or more toward the goal since its read before).
    tracking: dict[int, tuple[int, int, bool]] = field(default_factory=dict)
    torque_limits: dict[int, int] = field(default_factory=dict)  # as last read; 0 = limp
    max_torques: dict[int, int] = field(default_factory=dict)
    shutdown_masks: dict[int, int] = field(default_factory=dict)
    lost: str | None = None  # why the port is gone; None while it is up
    reconnects: int = 0
    rearm_requested: bool = False
    # Failed attempts / attempts over the last health_window turns (0 until one is full).
    error_rate: float = 0.0
    error_rate_high: bool = False  # warned, not cleared yet

    def limp_ids(self) -> list[int]:
        """Servos known to give no torque: Torque Limit 0 as read, or an alarm since."""
        return sorted(i for i, h in self.health.items()
                      if self.torque_limits.get(i) == 0 or h.alarm_bits)

    def request_rearm(self) -> None:
        """Re-arm every servo at Torque Limit 0 at the bus task's next turn (``reset``)."""
        self.rearm_requested = True


class BusWorker:
    def __init__(
        self,
        bus: DynamixelBus,
        ids: Sequence[int],
        *,
        now_ns: Callable[[], int],
        reads_per_tick: int = 1,
        state_period_s: float = 1.0,
        missing_fault_after: int = 5,
        on_fault: FaultSink | None = None,
        say: Callable[[str], None] | None = None,
        warn: Callable[[str], None] | None = None,
        reopen: Reopen | None = None,
        names: Mapping[int, str] | None = None,
        reopen_torque_off: bool = True,
        health_window: int = 50,
    ) -> None:
        self.bus = bus
        self.ids = tuple(ids)
        self._now_ns = now_ns
        self._reads_per_tick = reads_per_tick
        self._state_interval_ns = int(state_period_s * 1e9 / max(1, len(self.ids)))
        self._next_state_ns = 0
        self._missing_after = missing_fault_after
        self._on_fault = on_fault or (lambda kind, msg, sid: None)
        self._say = say or (lambda text: None)
        self._warn = warn or self._say
        self._reopen = reopen
        self._reopen_torque_off = reopen_torque_off
        self._names = dict(names or {})
        self._goals: Mapping[int, int] | None = None
        self._torque: bool | None = None
        self._wake = asyncio.Event()
        self._idle = asyncio.Event()
        self._idle.set()
        self._pos_rr = 0
        self._state_rr = 0
        self._last_units: dict[int, int] = {}  # each servo's position at its read before
        # Per turn: (attempts, failed attempts); counted from the bus's own counters.
        self._health: deque[tuple[int, int]] = deque(maxlen=max(1, health_window))
        self._health_bus: DynamixelBus | None = None
        self._health_seen = (0, 0)  # the counters at the turn before
        self._health_peak = 0.0
        self.state = BusState(health={i: ServoHealth() for i in self.ids})
        # Called once a turn, right after its goals section (the SYNC_WRITE written, or
        # nothing to write), whatever it raised: the daemon wakes the telemetry writer here,
        # off the deadline-to-wire path (issue 10), and bench/bench_tick.py times the goals'
        # latency. None: nothing is called (no cost).
        self.after_goals: Callable[[], None] | None = None

    def _name(self, sid: int) -> str:
        joint = self._names.get(sid)
        return f"servo {sid} ({joint})" if joint else f"servo {sid}"

    def apply_report(self, report: BringUpReport) -> None:
        """What bring-up found: positions, Torque Limits, Max Torques, shutdown masks."""
        st = self.state
        st.present_units.update(report.positions)
        st.torque_limits.update(report.torque_limits)
        st.max_torques.update(report.max_torques)
        st.shutdown_masks.update(report.shutdown_masks)

    # --- called from the control tick (never awaits) ---------------------------------
    def post(self, goals: Mapping[int, int] | None, torque: bool | None = None) -> None:
        """The tick's goals and torque change (None: nothing new); wakes the task for its
        reads either way."""
        if goals is not None:
            self._goals = goals
        if torque is not None:
            # torque off always wins over a torque on that was not sent yet
            self._torque = False if (torque is False or self._torque is False) else True
            if torque is False:
                self._goals = None
        if self.state.lost is not None:
            # Nothing can go out; after the reconnect only reset sends anything.
            self._goals = self._torque = None
            return
        self._idle.clear()
        self._wake.set()

    async def flushed(self) -> None:
        """Wait until everything posted so far went out."""
        await self._idle.wait()

    async def aclose(self) -> None:
        """Close the port (the one in use now: a reconnect replaces it)."""
        await _aclose_quietly(self.bus)

    # --- the task ---------------------------------------------------------------------
    async def run(self) -> None:
        while True:
            if self.state.lost is not None:
                await self._reconnect()
                continue
            await self._wake.wait()
            self._wake.clear()
            await self.cycle()
            if self._goals is None and self._torque is None:
                self._idle.set()

    async def cycle(self) -> None:
        bus = self.bus
        bus.begin_tick()
        torque, self._torque = self._torque, None
        goals, self._goals = self._goals, None
        st = self.state
        try:
            if torque is False:
                await bus.set_torque(self.ids, False)
                st.torque_on = False
                st.goal_units.clear()
                st.tracking.clear()
            if st.rearm_requested:
                st.rearm_requested = False
                await self._rearm()
            if goals:
                await bus.write_goals(goals)
                st.goals_sent += 1
                if st.torque_on or torque is True:
                    st.goal_units.update(goals)
            if torque is True:
                await bus.set_torque(self.ids, True)
                st.torque_on = True
                if goals:
                    st.goal_units.update(goals)
        except PortError as e:
            st.errors += 1
            await self._lose(e)
            return
        except DriverError as e:
            st.errors += 1
            self._on_fault("bus", f"bus write failed: {e}", None)
        finally:
            if self.after_goals is not None:
                self.after_goals()
        if await self._reads():
            try:
                bus.flush()  # a held SYNC_WRITE that no READ took (hold_unanswered)
            except PortError as e:
                st.errors += 1
                await self._lose(e)
                return
            st.cycles += 1
            stats = bus.stats
            st.last_bus_s = stats.tick_bus_s
            self._count_health(stats)

    def _count_health(self, stats: BusStats) -> None:
        """This turn's attempts and failures into the window; warn or clear on its rate."""
        if self.bus is not self._health_bus:  # first turn, or a reconnect: new counters
            self._health_bus = self.bus
            self._health_seen = (0, 0)
            self._health.clear()
        # A transaction that succeeded did so at one attempt; every other attempt failed.
        failed = stats.attempts - (stats.transactions - stats.failures)
        seen_attempts, seen_failed = self._health_seen
        self._health_seen = (stats.attempts, failed)
        self._health.append((stats.attempts - seen_attempts, failed - seen_failed))
        if len(self._health) < (self._health.maxlen or 1):
            return
        attempts = sum(a for a, _ in self._health)
        rate = sum(f for _, f in self._health) / attempts if attempts else 0.0
        st = self.state
        st.error_rate = rate
        turns = len(self._health)
        if not st.error_rate_high and rate >= HEALTH_WARN_RATE:
            st.error_rate_high = True
            self._health_peak = rate
            self._warn(f"bus: {rate:.0%} of its attempts failed over the last {turns} turns "
                       f"(timed out or garbled, retried or not; likely cause: {HEALTH_CAUSE})")
        elif st.error_rate_high:
            self._health_peak = max(self._health_peak, rate)
            if rate < HEALTH_CLEAR_RATE:
                st.error_rate_high = False
                self._warn(f"bus: error rate back to {rate:.0%} over the last {turns} turns "
                           f"(it reached {self._health_peak:.0%})")

    async def _reads(self) -> bool:
        """This turn's reads; False if the port was lost meanwhile."""
        if not self.ids:
            return True
        now = self._now_ns()
        if self._state_interval_ns and now >= self._next_state_ns:
            self._next_state_ns = now + self._state_interval_ns
            sid = self.ids[self._state_rr % len(self.ids)]
            self._state_rr += 1
            return await self._read_one(sid, full=True)
        for _ in range(self._reads_per_tick):
            sid = self.ids[self._pos_rr % len(self.ids)]
            self._pos_rr += 1
            if not await self._read_one(sid, full=False):
                return False
        return True

    def _position(self, sid: int, units: int, error: int) -> None:
        """One servo's present position and the error byte of the status that carried it."""
        st = self.state
        st.present_units[sid] = units
        goal = st.goal_units.get(sid)
        if goal is not None and st.torque_on:
            prev = self._last_units.get(sid)
            closing = False
            if prev is not None and sid in st.tracking:
                step = units - prev
                closing = abs(step) >= CLOSING_UNITS and (step > 0) == (goal > prev)
            st.tracking[sid] = (abs(units - goal), self._now_ns(), closing)
        self._last_units[sid] = units
        self._check_error(sid, error)

    def _check_error(self, sid: int, error: int) -> None:
        h = self.state.health[sid]
        h.error_bits = error
        mask = self.state.shutdown_masks.get(sid, FAULT_BITS)
        alarm = error & (mask | FAULT_BITS)
        if error & mask:
            # The servo has zeroed its Torque Limit (e-manual, Alarm Shutdown): limp until
            # reset re-arms it, even once the bit is gone.
            self.state.torque_limits[sid] = 0
        if alarm & ~h.alarm_bits:
            self._on_fault("servo", f"{self._name(sid)}: {', '.join(error_names(alarm))} "
                           "(alarm shutdown: no torque until reset)", sid)
        h.alarm_bits = alarm

    async def _read_one(self, sid: int, *, full: bool) -> bool:
        h = self.state.health[sid]
        try:
            if full:
                readings = await self.bus.read_present([sid])
                r = readings[sid]
                h.reading = r
                self._position(sid, r.position_units, r.error)
            else:
                positions = await self.bus.read_positions([sid])
                self._position(sid, positions[sid], self.bus.last_errors.get(sid, 0))
        except PortError as e:
            self.state.errors += 1
            await self._lose(e)
            return False
        except DriverError as e:
            self.state.errors += 1
            h.comm_errors += 1
            h.consecutive += 1
            readings = getattr(e, "readings", None) or {}
            partial = readings.get(sid)
            if isinstance(partial, ServoReading):
                h.reading = partial
                self._position(sid, partial.position_units, partial.error)
                if partial.fault:
                    return True
            if h.consecutive >= self._missing_after and h.online:
                h.online = False
                self._on_fault("servo", f"{self._name(sid)} lost: {e}", sid)
            return True
        h.consecutive = 0
        if not h.online:
            h.online = True
        return True

    # --- reset: re-arm ------------------------------------------------------------------
    async def _rearm(self) -> None:
        """Every servo at Torque Limit 0 gets its Max Torque back (read back to check)."""
        st = self.state
        bus = self.bus
        done: list[str] = []
        failed: list[str] = []
        for sid in self.ids:
            h = st.health[sid]
            try:
                limit = await bus.read(sid, TORQUE_LIMIT)
                st.torque_limits[sid] = limit
                if limit:
                    h.alarm_bits = 0
                    continue
                max_torque = await bus.read(sid, MAX_TORQUE)
                st.max_torques[sid] = max_torque
                if not max_torque:
                    failed.append(f"{self._name(sid)} (its Max Torque (14) is 0)")
                    continue
                await bus.write(sid, TORQUE_LIMIT, max_torque)
                after = await bus.read(sid, TORQUE_LIMIT)
            except PortError:
                raise
            except DriverError as e:
                failed.append(f"{self._name(sid)} ({e})")
                continue
            st.torque_limits[sid] = after
            # Said again at the next READ if the alarm is still on.
            h.alarm_bits = 0
            if after:
                done.append(f"{self._name(sid)} (Torque Limit 0 -> {after})")
            else:
                failed.append(f"{self._name(sid)} (still in alarm: "
                              f"{', '.join(error_names(h.error_bits)) or 'Torque Limit 0'})")
        if done:
            self._say(f"reset: re-armed {', '.join(done)}")
        if failed:
            self._warn(f"reset: could not re-arm {', '.join(failed)}")

    # --- a lost port ----------------------------------------------------------------------
    async def _lose(self, e: PortError) -> None:
        st = self.state
        if st.lost is not None:
            return
        st.lost = str(e)
        st.torque_on = False  # assumed: a brown-out takes the servos' torque with it
        st.goal_units.clear()
        st.tracking.clear()
        self._goals = self._torque = None
        self._idle.set()
        self._on_fault("bus", f"bus lost: {e}; torque must be assumed lost", None)
        await _aclose_quietly(self.bus)

    async def _reconnect(self) -> None:
        """Reopen with capped backoff, bring the servos up again, stay quiet."""
        if self._reopen is None:  # nothing to reopen with: wait to be cancelled
            await asyncio.Event().wait()
        assert self._reopen is not None
        delay = REOPEN_FIRST_S
        last = ""
        while True:
            # Real time: the adapter comes back on its own clock, not the daemon's.
            await asyncio.sleep(delay)
            delay = min(2 * delay, REOPEN_MAX_S)
            try:
                bus, report = await self._reopen()
            except StartupError as e:
                if str(e) != last:
                    last = str(e)
                    self._warn(f"bus: still lost: {e}")
                continue
            break
        st = self.state
        self.bus = bus
        self.apply_report(report)
        for h in st.health.values():
            h.consecutive = 0
            h.online = True
        for warning in _other_warnings(report):
            self._warn(warning)
        st.lost = None
        st.reconnects += 1
        self._idle.set()
        limp = [i for i, v in report.torque_limits.items() if v == 0]
        extra = f"; at Torque Limit 0: {', '.join(self._name(i) for i in limp)}" if limp else ""
        torque = "torque off" if self._reopen_torque_off else "torque left as it was"
        self._say(f"bus: back on {bus.port}: {len(report.ids)} servos answered, bring-up done, "
                  f"{torque}{extra}; FAULT until reset")


class StartupError(Exception):
    """The daemon cannot start; the message is the one line a person needs."""


BRING_UP_MARGIN_S = 0.05  # per reply at start-up and on a reconnect, beyond the wire time


def adapter_latency_s(cfg: Config) -> float | None:
    """``servos.adapter_latency_ms`` for ``DynamixelBus.open``: None ("auto") reads an FTDI
    adapter's latency timer from sysfs, as the bus does; an adapter without that file (a pty,
    a CH340, another bridge with its own buffering) is told its latency by the config."""
    ms = cfg.servos.adapter_latency_ms
    return None if ms == "auto" else ms / 1e3


async def _connect(cfg: Config, port: str, servo_map: ServoMap, *, torque_off: bool = True
                   ) -> tuple[DynamixelBus, BringUpReport]:
    """Open the port, bring the servos up, torque off (unless not ``torque_off``);
    StartupError (the port closed)."""
    s = cfg.servos
    margin_s = s.timeout_margin_ms / 1e3
    try:
        # Bring-up is patient (BRING_UP_MARGIN_S), the ticks are not: one late reply at start
        # (a loaded board, a slow USB adapter) must not read as a missing servo.
        bus = await DynamixelBus.open(port, s.baudrate, echo=s.echo, retries=s.retries,
                                      margin_s=max(margin_s, BRING_UP_MARGIN_S),
                                      adapter_latency_s=adapter_latency_s(cfg),
                                      echo_probe_id=servo_map.ids[0] if servo_map.ids else None)
    except DriverError as e:
        raise StartupError(str(e)) from None
    try:
        report = await bring_up(
            bus, servo_map.ids, return_delay_us=s.return_delay_us,
            status_return_level=s.status_return_level,
            goal_limits={j.servo_id: (j.min_units, j.max_units) for j in servo_map.joints})
        try:
            if torque_off:
                await bus.set_torque(servo_map.ids, False)
        except DriverError as e:
            raise StartupError(f"cannot turn torque off: {e}") from None
        fast_sim = cfg.servos.driver == "sim" and cfg.sim.fast
        # In the sim's fast mode simulated time stands still while the bus waits
        # (drivers/sim/clock.py), so a reply the emulator's thread sends late in real time (a
        # loaded machine) costs the robot nothing: wait for it as bring-up does rather than
        # retry it (a retry changes the run, and warns). Only a silent servo costs the wait.
        bus.margin_s = max(margin_s, BRING_UP_MARGIN_S) if fast_sim else margin_s
        # The sim's fast mode models no wire: the tick's SYNC_WRITE goes with its READ, one
        # wake-up of the emulator's thread instead of two (drivers/dynamixel/bus.py).
        bus.hold_unanswered = fast_sim
    except StartupError:
        await _aclose_quietly(bus)
        raise
    except ServoMissing as e:
        await _aclose_quietly(bus)
        raise StartupError(str(e)) from None
    except (DriverError, ValueError) as e:
        await _aclose_quietly(bus)
        raise StartupError(f"servo bring-up failed: {e}") from None
    except BaseException:
        await _aclose_quietly(bus)
        raise
    return bus, report


async def open_bus(cfg: Config, port: str, servo_map: ServoMap,
                   stack: contextlib.AsyncExitStack, *, now_ns: Callable[[], int],
                   on_fault: FaultSink, say: Callable[[str], None],
                   warn: Callable[[str], None], warnings: Sequence[str] = ()) -> BusWorker:
    """Open the servo port, bring every servo up to the config (return delay, status return
    level, goal limits: kept in EEPROM), turn torque off (the robot starts OFF), and return
    the bus task's worker, which knows every servo's present position. The port is closed
    by ``stack``. ``warnings``: the backend's, said once the port is open. A servo at Torque
    Limit 0 is reported to ``on_fault``: the daemon starts in FAULT, and ``reset`` re-arms."""
    s = cfg.servos
    # One owner per port (drivers/portlock.py): `trotd servo` and a second daemon are refused
    # with this daemon's pid. Held across reconnects, released with the stack. Only for a real
    # adapter: an emulator's pty is this process's own, and pty numbers are reused the moment
    # one closes (an unplugged emulator's), so a lock by its name would outlive the device.
    if cfg.servos.driver == "serial":
        try:
            stack.enter_context(PortLock.acquire(port, owner="trotd run"))
        except PortBusy as e:
            raise StartupError(str(e)) from None
    bus, report = await _connect(cfg, port, servo_map)
    if cfg.servos.driver == "serial" and bus.latency_report:
        told = ("" if s.adapter_latency_ms == "auto"
                else f"; adapter latency {s.adapter_latency_ms:g} ms (servos.adapter_latency_ms)")
        say(f"servos: {bus.latency_report}{told}")
    say(f"servos: {bus.echo_report}")
    reopen_off = cfg.control.fault_action == "torque_off"
    names = {j.servo_id: j.joint for j in servo_map.joints}
    worker = BusWorker(bus, servo_map.ids, now_ns=now_ns, reads_per_tick=s.reads_per_tick,
                       state_period_s=s.state_period_s,
                       missing_fault_after=s.missing_fault_after, on_fault=on_fault,
                       say=say, warn=warn, names=names,
                       reopen=lambda: _connect(cfg, port, servo_map, torque_off=reopen_off),
                       reopen_torque_off=reopen_off,
                       health_window=max(1, round(cfg.control.rate_hz)))
    stack.push_async_callback(worker.aclose)
    for warning in warnings:
        warn(warning)
    for warning in _other_warnings(report):
        warn(warning)
    if report.writes:
        say(f"servos: set {len(report.writes)} registers to the config (return delay, "
            "status return level, limits; kept in the servos' EEPROM)")
    worker.apply_report(report)
    for sid, limit in report.torque_limits.items():
        if limit == 0:
            on_fault("servo", f"{worker._name(sid)}: Torque Limit 0 at start-up: it gives no "
                     "torque (an alarm shutdown, or written so); reset re-arms it", sid)
    return worker


def _other_warnings(report: BringUpReport) -> list[str]:
    """Bring-up's warnings less the Torque Limit 0 ones: those are said as a fault."""
    limp = tuple(f"servo {sid}: Torque Limit 0" for sid, v in report.torque_limits.items()
                 if v == 0)
    return [w for w in report.warnings if not w.startswith(limp)] if limp \
        else list(report.warnings)


async def _aclose_quietly(bus: DynamixelBus) -> None:
    # At exit a port that fails to close has nothing left to tell: it is gone.
    with contextlib.suppress(Exception):
        await bus.aclose()
