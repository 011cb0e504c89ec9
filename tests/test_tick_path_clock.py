"""The fixed-rate loop on the real clock runs each tick in the timerfd's reader callback
(issue 10: the wake-up path; daemon/clock.py ``TimerfdClock.run_ticks``), the coroutine path
stays for every other clock, and both share one implementation of the deadlines, overruns
and LoopStats (``FixedRate``). Checked on both paths alike: the deadline grid and the overruns
after a stall, max_ticks, cancellation (no tick after it), an exception in a tick (raised
from the loop, no tick after it), and a daemon on loopback: the watchdog's "loop alive", a
tick that raises, and the shutdown. Lower bounds only on real time (how late a wake-up is
depends on the machine); waits are hang bounds."""

from __future__ import annotations

import asyncio
import contextlib
import io
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from _daemon import QUICK_POSTURES, poll, quiet_config, running

from trotd.daemon.app import Daemon
from trotd.daemon.clock import FakeClock, LoopStats, TimerfdClock, run_fixed_rate, system_clock
from trotd.daemon.controller import SenseInputs, TickOutput
from trotd.daemon.safety import Mode

MS = 1_000_000
PERIOD = 5 * MS
HANG_S = 30  # real time: a hang bound only


@pytest.fixture(params=["callback", "coroutine"])
def path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Both paths on the real timerfd clock: "coroutine" takes ``run_ticks`` off the clock,
    so the loop sleeps on it with sleep_until as on any other clock."""
    if request.param == "coroutine":
        monkeypatch.delattr(TimerfdClock, "run_ticks")
    return str(request.param)


@pytest.fixture
def real_clock() -> Iterator[TimerfdClock]:
    clock = system_clock()
    if not isinstance(clock, TimerfdClock):
        pytest.skip("no timerfd on this platform")
    try:
        yield clock
    finally:
        clock.close()


async def test_the_tick_runs_in_the_reader_callback_on_the_real_clock_only(
        real_clock: TimerfdClock) -> None:
    tasks: list[asyncio.Task[object] | None] = []
    await run_fixed_rate(real_clock, PERIOD, lambda now, s: tasks.append(asyncio.current_task()),
                         LoopStats(), max_ticks=3)
    assert tasks == [None, None, None]  # no task: straight from the timerfd's callback
    fake = FakeClock()
    loop = asyncio.create_task(run_fixed_rate(
        fake, PERIOD, lambda now, s: tasks.append(asyncio.current_task()), LoopStats(),
        max_ticks=1))
    for _ in range(3):
        await asyncio.sleep(0)
    fake.advance(PERIOD)
    await asyncio.wait_for(loop, HANG_S)
    assert tasks[-1] is loop  # elsewhere the control task calls it


async def test_deadlines_stay_on_the_grid_and_a_stall_is_counted_not_replayed(
        real_clock: TimerfdClock, path: str) -> None:
    deadlines: list[int] = []
    stats = LoopStats()

    def tick(now: int, s: LoopStats) -> None:
        assert s is stats and now >= now - s.last_late_ns
        deadlines.append(now - s.last_late_ns)
        if len(deadlines) == 3:
            time.sleep(4 * PERIOD / 1e9)  # a tick stalls: three deadlines go by at least

    async with asyncio.timeout(HANG_S):
        await run_fixed_rate(real_clock, PERIOD, tick, stats, max_ticks=8)
    assert stats.ticks == 8 and len(deadlines) == 8
    assert all(late >= 0 for late in [stats.last_late_ns, stats.max_late_ns])
    steps = [b - a for a, b in zip(deadlines, deadlines[1:], strict=False)]
    assert all(step > 0 and step % PERIOD == 0 for step in steps)  # start + k * period
    # The late tick is the one of the deadline after the stall's (three or more gone by
    # then): the deadlines missed are skipped after it, never burst through.
    assert steps[2] == PERIOD and steps[3] >= 4 * PERIOD
    assert stats.overruns >= 3 and stats.overruns == sum(s // PERIOD - 1 for s in steps)
    assert stats.last_compute_ns >= 0 and stats.last_period_ns > 0


async def test_a_tick_that_raises_ends_the_loop_with_its_error_and_no_tick_follows(
        real_clock: TimerfdClock, path: str) -> None:
    stats = LoopStats()

    def tick(now: int, s: LoopStats) -> None:
        if s.ticks == 2:
            raise ValueError("tick 3 broke")

    with pytest.raises(ValueError, match="tick 3 broke"):
        async with asyncio.timeout(HANG_S):
            await run_fixed_rate(real_clock, PERIOD, tick, stats)
    assert stats.ticks == 2
    # The clock is free again, and nothing ticks on it any more.
    await real_clock.sleep_until(real_clock.now_ns() + 4 * PERIOD)
    assert stats.ticks == 2


async def test_cancelled_the_loop_ticks_no_more(real_clock: TimerfdClock, path: str) -> None:
    stats = LoopStats()
    me: list[asyncio.Task[None]] = []

    def tick(now: int, s: LoopStats) -> None:
        if s.ticks == 2:
            me[0].cancel()  # from the tick itself: this tick ends, no other one runs

    loop = asyncio.create_task(run_fixed_rate(real_clock, PERIOD, tick, stats))
    me.append(loop)
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(loop, HANG_S)
    assert stats.ticks == 3
    await real_clock.sleep_until(real_clock.now_ns() + 4 * PERIOD)
    assert stats.ticks == 3
    # And cancelled from outside while it sleeps; then the clock serves a new loop.
    again = asyncio.create_task(run_fixed_rate(real_clock, PERIOD, lambda n, s: None, stats))
    await poll(lambda: stats.ticks >= 5, "ticking again")
    again.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await again
    ticks = stats.ticks
    await real_clock.sleep_until(real_clock.now_ns() + 4 * PERIOD)
    assert stats.ticks == ticks
    await run_fixed_rate(real_clock, PERIOD, lambda n, s: None, LoopStats(), max_ticks=2)


async def test_max_ticks_already_reached_returns_at_once(real_clock: TimerfdClock,
                                                         path: str) -> None:
    stats = LoopStats(ticks=4)
    await run_fixed_rate(real_clock, PERIOD, lambda n, s: pytest.fail("ticked"), stats,
                         max_ticks=4)
    assert stats.ticks == 4


async def test_a_daemon_on_the_real_clock_stays_alive_and_shuts_down(
        tmp_path: Path, path: str) -> None:
    daemon = Daemon(quiet_config(tmp_path, QUICK_POSTURES), out=io.StringIO())
    assert isinstance(daemon.backend.loop_clock, TimerfdClock)
    async with running(daemon) as run:
        await poll(lambda: daemon.stats.ticks >= 5, "ticking")
        assert daemon._loop_alive()  # what the watchdog asks before it feeds systemd
        assert (await daemon.handle_command("stand", "test"))["ok"]
        await poll(lambda: daemon.controller.settled, "standing")
        assert daemon.controller.mode is Mode.STANDING
    assert run.result() == 0
    assert daemon.controller.mode is Mode.OFF  # the shutdown sat down and cut torque


async def test_a_daemon_whose_tick_raises_ends_with_that_error(tmp_path: Path,
                                                               path: str) -> None:
    daemon = Daemon(quiet_config(tmp_path, QUICK_POSTURES), out=io.StringIO())
    real = daemon.controller.tick
    calls = [0]

    def tick(now_ns: int, senses: SenseInputs | None = None) -> TickOutput:
        calls[0] += 1
        if calls[0] == 10:
            raise RuntimeError("the controller broke")
        return real(now_ns, senses)

    daemon.controller.tick = tick  # type: ignore[method-assign]
    with pytest.raises(ExceptionGroup) as info:
        async with asyncio.timeout(HANG_S):
            await daemon.run(None, None)
    assert info.group_contains(RuntimeError, match="the controller broke")
    assert daemon.stats.ticks == 9
