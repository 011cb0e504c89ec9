"""Clocks for the control loop, and the fixed-rate loop itself.

``Clock`` is what the daemon is given: ``now_ns()`` and ``sleep_until(t_ns)`` on the monotonic
clock. On Linux the real clock sleeps on a timerfd armed at the absolute deadline, so the loop
wakes within tens of microseconds of it; asyncio's own timers round every wait up to the next
millisecond (epoll's resolution), which alone would put ~1 ms of jitter on a 20 ms tick.
Elsewhere it falls back to ``asyncio.sleep``. ``FakeClock`` is for tests: time moves only
when the test says so. No busy-waiting anywhere.

``run_fixed_rate`` is the control loop: on the timerfd clock each tick runs in the timerfd's
reader callback (``TimerfdClock.run_ticks``), elsewhere the loop's coroutine sleeps and calls
it; one ``FixedRate`` keeps the deadlines, overruns and ``LoopStats`` for both.
"""

from __future__ import annotations

import asyncio
import collections
import ctypes
import ctypes.util
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int: ...

    async def sleep_until(self, t_ns: int) -> None: ...


class AsyncioClock:
    """The monotonic clock with asyncio.sleep (about 1 ms of wake-up jitter)."""

    def now_ns(self) -> int:
        return time.monotonic_ns()

    async def sleep_until(self, t_ns: int) -> None:
        await asyncio.sleep(max(0.0, (t_ns - time.monotonic_ns()) / 1e9))

    def close(self) -> None:
        """Nothing to release: asyncio owns the timers."""


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


_CLOCK_MONOTONIC = 1
_TFD_TIMER_ABSTIME = 1
_TFD_NONBLOCK = 0o4000
_TFD_CLOEXEC = 0o2000000


class TimerfdClock:
    """The monotonic clock, sleeping on a Linux timerfd at absolute deadlines.

    One sleeper at a time (the control loop owns it). ``time.monotonic_ns`` and the timerfd
    both read CLOCK_MONOTONIC, so deadlines and readings agree.

    The timerfd stays registered with the event loop from the first sleep to ``close``
    (issue 10: the tick's cost): adding and removing the reader every tick cost two
    ``epoll_ctl`` calls and asyncio's selector bookkeeping on each wake-up, on the cold path
    between the deadline and the tick. An expiry nobody waits for (a sleep cancelled) is
    read and dropped; re-arming clears any count left anyway (Linux fs/timerfd.c:
    ``timerfd_setup`` sets ``ticks = 0`` on every ``timerfd_settime``).
    """

    def __init__(self) -> None:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        self._settime = libc.timerfd_settime
        self._settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec),
                                  ctypes.c_void_p]
        fd = libc.timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self._fd = fd
        self._spec = _Itimerspec()
        self._spec_ref = ctypes.byref(self._spec)
        self._value = self._spec.it_value  # a view into _spec's buffer, made once
        self._loop: asyncio.AbstractEventLoop | None = None  # the one the reader is on
        self._waiter: asyncio.Future[None] | None = None
        self._ticks: Callable[[], None] | None = None  # run_ticks's callback, while it runs

    def now_ns(self) -> int:
        return time.monotonic_ns()

    async def sleep_until(self, t_ns: int) -> None:
        if t_ns <= time.monotonic_ns():
            await asyncio.sleep(0)
            return
        self._arm(t_ns)
        loop = asyncio.get_running_loop()
        self._attach(loop)
        fut = self._waiter = loop.create_future()
        try:
            await fut
        finally:
            self._waiter = None

    async def run_ticks(self, rate: FixedRate, max_ticks: int | None = None) -> None:
        """The fixed-rate loop with each tick run in the timerfd's reader callback, right
        after the expiry is read (``run_fixed_rate``): returns after ``max_ticks`` ticks, raises
        what a tick raised (no tick runs after it), and stops the ticks when cancelled. One
        loop at a time; not with ``sleep_until`` at the same time."""
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()
        stats = rate.stats

        def expired() -> None:  # the reader callback: no await, nothing scheduled
            if done.done():  # cancelled (Task.cancel cancels the future it awaits at once)
                return  # or ended: no tick after that, as on the coroutine path
            try:
                rate.fire(time.monotonic_ns())
                if max_ticks is not None and stats.ticks >= max_ticks:
                    self._ticks = None
                    done.set_result(None)
                    return
                self._arm(rate.due())
            except Exception as exc:  # the control task raises it, as the coroutine path
                self._ticks = None
                if not done.done():
                    done.set_exception(exc)

        if max_ticks is not None and stats.ticks >= max_ticks:
            return
        self._attach(loop)
        self._ticks = expired
        try:
            # A deadline already past expires at once (timer_settime(2): "If the specified
            # absolute time has already passed, then the timer expires immediately"; timerfd
            # arms the same hrtimer), so a late tick is followed by the next one at once, as
            # sleep_until's asyncio.sleep(0) does.
            self._arm(rate.due())
            await done
        finally:
            self._ticks = None
            self._disarm()

    def _arm(self, t_ns: int) -> None:
        value = self._value
        value.tv_sec, value.tv_nsec = divmod(max(t_ns, 1), 1_000_000_000)
        if self._settime(self._fd, _TFD_TIMER_ABSTIME, self._spec_ref, None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")

    def _disarm(self) -> None:
        if self._fd < 0:
            return
        value = self._value
        value.tv_sec = value.tv_nsec = 0  # it_value zero: disarmed
        self._settime(self._fd, 0, self._spec_ref, None)

    def _attach(self, loop: asyncio.AbstractEventLoop) -> None:
        if loop is not self._loop:
            self._detach()
            loop.add_reader(self._fd, self._expired)
            self._loop = loop

    def _expired(self) -> None:
        try:
            os.read(self._fd, 8)
        except BlockingIOError:
            return
        ticks = self._ticks
        if ticks is not None:
            ticks()
            return
        fut = self._waiter
        if fut is not None and not fut.done():
            fut.set_result(None)

    def _detach(self) -> None:
        loop, self._loop = self._loop, None
        if loop is not None and not loop.is_closed():
            loop.remove_reader(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            self._detach()
            os.close(self._fd)
            self._fd = -1


def system_clock() -> TimerfdClock | AsyncioClock:
    """The best real clock this machine has."""
    try:
        return TimerfdClock()
    except (OSError, AttributeError):
        return AsyncioClock()


class FakeClock:
    """A clock for tests: ``sleep_until`` returns once the test has advanced time past it."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now = start_ns
        self._waiters: list[tuple[int, asyncio.Future[None]]] = []

    def now_ns(self) -> int:
        return self._now

    async def sleep_until(self, t_ns: int) -> None:
        if t_ns <= self._now:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append((t_ns, fut))
        await fut

    @property
    def sleepers(self) -> int:
        """How many tasks sleep on this clock now (as the sim's clock counts them)."""
        return sum(not fut.done() for _, fut in self._waiters)

    def advance(self, dt_ns: int) -> None:
        self._now += dt_ns
        still = []
        for t, fut in self._waiters:
            if t <= self._now:
                if not fut.done():
                    fut.set_result(None)
            else:
                still.append((t, fut))
        self._waiters = still

    def close(self) -> None:
        """Nothing to release: time is the test's."""


@dataclass(slots=True)
class LoopStats:
    ticks: int = 0
    overruns: int = 0  # deadlines missed (skipped, never burst through)
    last_period_ns: int = 0
    last_late_ns: int = 0  # wake-up after the deadline
    last_compute_ns: int = 0
    max_late_ns: int = 0


class OverrunStorm:
    """Counts missed deadlines over the last second: ``check`` says how many when there are
    ``limit`` or more (``control.overrun_storm``, a FAULT), else None."""

    def __init__(self, limit: int, window_ns: int = 1_000_000_000) -> None:
        self.limit = limit
        self.window_ns = window_ns
        self._times: collections.deque[int] = collections.deque()
        self._seen = 0

    def check(self, now_ns: int, overruns: int) -> int | None:
        if overruns <= self._seen:
            return None
        window = self._times
        window.extend([now_ns] * (overruns - self._seen))
        self._seen = overruns
        cutoff = now_ns - self.window_ns
        while window and window[0] < cutoff:
            window.popleft()
        return len(window) if len(window) >= self.limit else None


class FixedRate:
    """The fixed-rate loop's arithmetic, one implementation for both ways of running it
    (``run_fixed_rate``): deadlines start + k*period, the overruns counted and skipped (never
    burst through), ``LoopStats`` kept, the tick called. ``due()`` is the next deadline;
    ``fire(now_ns)`` runs the tick woken for it at ``now_ns``."""

    __slots__ = ("clock", "period_ns", "tick", "stats", "start", "k", "prev", "deadline")

    def __init__(self, clock: Clock, period_ns: int, tick: Callable[[int, LoopStats], None],
                 stats: LoopStats) -> None:
        self.clock, self.period_ns, self.tick, self.stats = clock, period_ns, tick, stats
        self.start = self.prev = clock.now_ns()
        self.k = 0
        self.deadline = self.start

    def due(self) -> int:
        """The next deadline (the one after the last tick's, skipped ones excluded)."""
        self.k += 1
        self.deadline = self.start + self.k * self.period_ns
        return self.deadline

    def fire(self, now: int) -> None:
        stats, period_ns = self.stats, self.period_ns
        late = now - self.deadline
        if late >= period_ns:
            missed = late // period_ns
            stats.overruns += missed
            self.k += missed
        stats.last_late_ns = late
        if late > stats.max_late_ns:
            stats.max_late_ns = late
        stats.last_period_ns = now - self.prev
        self.prev = now
        self.tick(now, stats)
        stats.ticks += 1
        stats.last_compute_ns = self.clock.now_ns() - now


async def run_fixed_rate(
    clock: Clock,
    period_ns: int,
    tick: Callable[[int, LoopStats], None],
    stats: LoopStats,
    *,
    max_ticks: int | None = None,
) -> None:
    """Call ``tick(now_ns, stats)`` at absolute deadlines start + k*period.

    A tick that wakes after its next deadline has passed counts the missed deadlines as
    overruns and skips them: the loop never bursts to catch up. ``tick`` must not await.

    On the real clock (a clock with ``run_ticks``: ``TimerfdClock``) the tick runs in the
    timerfd's reader callback: no future set, no task step scheduled, no coroutine chain
    resumed between the expiry and the tick (issue 10: the wake-up path). Elsewhere (a
    FakeClock, the sim's clock) this coroutine sleeps on the clock and calls the tick itself.
    Either way this coroutine (the daemon's ``control`` task) lasts as long as the loop:
    cancelling it stops the ticks, and an exception from a tick is raised here.
    """
    rate = FixedRate(clock, period_ns, tick, stats)
    run_ticks = getattr(clock, "run_ticks", None)  # TimerfdClock's
    if run_ticks is not None:
        await run_ticks(rate, max_ticks)
        return
    while max_ticks is None or stats.ticks < max_ticks:
        await clock.sleep_until(rate.due())
        rate.fire(clock.now_ns())
