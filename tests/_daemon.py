"""The quiet daemon of the tests, and two ways to run it: on real time, or tick by tick.

Not a test module (no ``test_`` prefix): tests import it as ``_daemon`` (pytest puts tests/
on the path). One place for what several daemon tests had each copied:

``QUIET``            overrides that leave only the servos running: no Zenoh, no log, no
                     compass, rangefinder, button or Bluetooth link, no wall, no heading hold
``EMULATOR_MARGIN``  the reply margin for the emulator, a thread of the test's own process
``QUICK_POSTURES``   standing up and sitting down in 0.5 s (1.5 s by default)
``quiet_config``     ``load_config`` of QUIET, the emulator's margin and a test's own overrides
``GoalWatch``        every goal and torque SYNC_WRITE and every PING the emulator receives
``poll``             a bounded wait on real time, for a daemon on real time
``running``          a daemon on real time without a script, shut down as SIGTERM does
``Driven``/``driven`` a daemon on a FakeClock that only the test moves, a tick at a time

Waits on real time are hang bounds only (a count of polls); daemon time is counted in ticks.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import io
import threading
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest

from trotd.daemon.app import Daemon
from trotd.daemon.clock import FakeClock
from trotd.daemon.config import Config, load_config
from trotd.drivers.dynamixel import protocol as p

QUIET: tuple[str, ...] = (
    "telemetry.zenoh.enabled=false",
    "telemetry.mcap.enabled=false",
    "attitude.enabled=false",
    "range.enabled=false",
    "button.enabled=false",
    "link.enabled=false",
    "loopback.wall=false",
    "heading_hold.enabled=false",
)
# The emulator is a thread of this process; on a loaded machine its replies get margin.
EMULATOR_MARGIN = "servos.timeout_margin_ms=20"
# For tests whose robot stands and sits on real time but which check nothing of the posture's
# pace: the gait and the bounds on joint speed are the same.
QUICK_POSTURES = "gait.posture_s=0.5"

POLL_S = 0.01
MAX_POLLS = 3000  # 30 s of polls: a hang bound only
MAX_TICKS = 5000  # bounds a hang only: every wait on a FakeClock is counted in ticks
TRACKING_OFF_DEG = 300.0  # control.tracking_error_deg's whole range: no tracking fault


def quiet_config(tmp: Path | None = None, *extra: str, mcap: bool = False) -> Config:
    """The quiet daemon's config; ``tmp``: where its log goes (``mcap``: if it writes one);
    ``extra`` overrides win over the quiet ones."""
    over = [*QUIET, EMULATOR_MARGIN]
    if tmp is not None:
        over.append(f"telemetry.mcap.dir='{tmp}'")
    if mcap:
        over.append("telemetry.mcap.enabled=true")
    return load_config(None, [*over, *extra])


class GoalWatch:
    """Every goal and torque SYNC_WRITE and every PING the emulator receives (on its thread):
    give it as the emulator's ``on_instruction``."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.goals: list[dict[int, int]] = []
        self.torques: list[dict[int, int]] = []
        self.pings: list[int] = []

    def __call__(self, ins: p.Instruction, t_ns: int) -> None:
        with self._lock:
            if ins.instruction == p.SYNC_WRITE and ins.params[0] == p.GOAL_POSITION[0]:
                _a, _w, data = p.parse_sync_write(ins.params)
                self.goals.append({sid: int.from_bytes(v, "little") for sid, v in data.items()})
            elif ins.instruction == p.SYNC_WRITE and ins.params[0] == p.TORQUE_ENABLE[0]:
                _a, _w, data = p.parse_sync_write(ins.params)
                self.torques.append({sid: v[0] for sid, v in data.items()})
            elif ins.instruction == p.PING:
                self.pings.append(ins.id)

    def count(self) -> int:
        """Goal writes so far."""
        with self._lock:
            return len(self.goals)

    def counts(self) -> tuple[int, int]:
        """Goal writes and PINGs so far."""
        with self._lock:
            return len(self.goals), len(self.pings)

    def torques_since(self, n: int) -> list[dict[int, int]]:
        with self._lock:
            return self.torques[n:]

    def pings_since(self, n: int) -> list[int]:
        with self._lock:
            return self.pings[n:]

    def goals_since(self, n: int) -> list[dict[int, int]]:
        with self._lock:
            return self.goals[n:]

    def assert_within_limits(self, cfg: Config) -> None:
        """Each goal inside its servo's configured unit range (the CW/CCW Angle Limits that
        bring-up writes), whatever fault was going on; and some goal was sent."""
        servo_map = cfg.servo_map()
        with self._lock:
            goals = list(self.goals)
        assert goals
        for goal in goals:
            for j in servo_map.joints:
                units = goal.get(j.servo_id)
                assert units is None or j.min_units <= units <= j.max_units, (j.joint, units)


async def poll(cond: Callable[[], bool], what: str) -> None:
    """Until ``cond()``, polled on real time; fails the test naming ``what`` after MAX_POLLS."""
    for _ in range(MAX_POLLS):
        if cond():
            return
        await asyncio.sleep(POLL_S)
    pytest.fail(f"never: {what}")


@contextlib.asynccontextmanager
async def running(daemon: Daemon) -> AsyncIterator[asyncio.Task[int]]:
    """The daemon running on real time, without a script; shut down (as SIGTERM) at the end."""
    run = asyncio.create_task(daemon.run(None, None))
    await poll(lambda: daemon.started.is_set() or run.done(), "started")
    if run.done():
        run.result()
    try:
        yield run
    finally:
        daemon.request_shutdown()
        await asyncio.wait_for(run, 60)


class Driven:
    """A daemon running on a FakeClock, one tick at a time."""

    def __init__(self, daemon: Daemon, clock: FakeClock, run: asyncio.Task[int]) -> None:
        self.daemon = daemon
        self.clock = clock
        self.run = run
        self.period_ns = daemon.cfg.period_ns

    async def tick(self) -> None:
        """Move time to the next deadline; return once that tick ran and the bus sent it."""
        d = self.daemon
        before = d.stats.ticks
        self.clock.advance(self.period_ns)
        async with asyncio.timeout(10):  # real time, a hang only
            while d.stats.ticks == before and not self.run.done():  # noqa: ASYNC110 - a pass of the loop
                await asyncio.sleep(0)
            assert d.worker is not None
            await d.worker.flushed()

    async def ticks_until(self, cond: Callable[[], bool], limit: int = MAX_TICKS) -> int:
        """Ticks until ``cond()``: how many it took; fails the test past ``limit``."""
        for n in range(limit):
            if cond():
                return n
            await self.tick()
        pytest.fail(f"not within {limit} ticks")


@contextlib.asynccontextmanager
async def driven(cfg: Config, **servo_options: Any) -> AsyncIterator[Driven]:
    """The daemon on a FakeClock at 1 s; leaving shuts it down on daemon time too (``run``
    has its exit code then).

    The loopback servos move on real time while daemon time moves as fast as the test ticks
    (a walking tick and its bus turn take ~1 ms of real time for 20 ms of daemon time), so a
    servo "lags" its goals by the test's speed, not by its own: the tracking check (issue 9,
    ``control.tracking_error_deg``) cannot be judged here and is widened to the whole range
    (as test_real_faults' driven tests already set it). Tracking faults are tested on real
    time (tests/test_real_faults.py)."""
    cfg = dataclasses.replace(cfg, control=dataclasses.replace(
        cfg.control, tracking_error_deg=TRACKING_OFF_DEG))
    clock = FakeClock(start_ns=1_000_000_000)
    daemon = Daemon(cfg, clock=clock, out=io.StringIO(), servo_options=servo_options)
    run = asyncio.create_task(daemon.run(None, None))
    started = asyncio.ensure_future(daemon.started.wait())
    async with asyncio.timeout(30):  # real time: bring-up over the pty
        await asyncio.wait({run, started}, return_when=asyncio.FIRST_COMPLETED)
    started.cancel()
    assert daemon.started.is_set(), run.result()
    d = Driven(daemon, clock, run)
    try:
        yield d
    finally:
        daemon.request_shutdown()
        await d.ticks_until(run.done)  # the wind-down sits on daemon time too

