"""The daemon's senses: the attitude, range and button devices and the Bluetooth link.

Owns opening them (real or twins, as ``backend.devices`` makes them: a device that cannot be
opened is a warning, not a reason not to start), their tasks (``attitude``, ``range``,
``button``, ``link``; a task that fails is reported and restarted, the robot does not stop for
it), their health (a "not answering" warning once when a sensor stops answering, "answering
again" when it is back; the link's "lost" and "open again") and the latest value of each
(``Latest``). Once a tick the control loop takes ``snapshot(now_ns)``: the readings fresh
enough to act on, as the controller's ``SenseInputs``.

What a reading or a press means is not here: the controller decides about ranges and headings,
daemon/commands.py turns presses and lines into commands. Records are daemon/records.py's.

May import: asyncio, the standard library, daemon.backends, daemon.clock, daemon.config,
daemon.controller (SenseInputs), drivers. Not telemetry, not the app.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from typing import Any

from trotd.daemon.backends import Backend, aclose_quietly, close_quietly
from trotd.daemon.clock import Clock
from trotd.daemon.config import Config
from trotd.daemon.controller import NO_SENSES, SenseInputs
from trotd.drivers.button import ButtonEvent, run_button
from trotd.drivers.cmps11 import AttitudeReading
from trotd.drivers.errors import DriverError
from trotd.drivers.hcsr04 import RangeReading, run_range
from trotd.drivers.link import Link, LinkEvent
from trotd.drivers.polling import PollStats

__all__ = ["Latest", "Senses", "Warn", "fresh_inputs"]

Warn = Callable[[str, str, bool], None]  # (kind, message, active): a warning, or its end
_BACKOFF_MAX_S = 30.0


@dataclass(frozen=True, slots=True)
class Latest:
    """A sensor task's last word: its reading (None before the first good one; stale when
    ``stats.ok`` is False) and its poll statistics (``PollStats``: ok, age_ns, timeouts,
    errors, last_error)."""

    reading: Any
    stats: PollStats


class Senses:
    """The sensors and the link of one daemon run (see the module docstring).

    ``warn(kind, message, active)`` reports a warning (active) or its end; ``on_reading(kind,
    latest)`` sees every poll of "attitude" and "range"; ``on_button(event)`` every press;
    ``on_line(line)`` answers each line from the link.
    """

    def __init__(
        self,
        cfg: Config,
        backend: Backend,
        *,
        warn: Warn,
        on_reading: Callable[[str, Latest], None],
        on_button: Callable[[ButtonEvent], None],
        on_line: Callable[[str], Awaitable[str]],
    ) -> None:
        self._cfg = cfg
        self._backend = backend
        self.clock: Clock = backend.clock
        self._warn_out = warn
        self._on_reading = on_reading
        self._on_button = on_button
        self._on_line = on_line
        self.compass: Any = None
        self.ranger: Any = None
        self.button: Any = None
        self.link: Link | None = None
        self.link_path: str | None = None  # where a person connects to the link's twin
        self.attitude: Latest | None = None
        self.range: Latest | None = None
        self._health: dict[str, bool] = {}
        self._warnings: dict[str, str] = {}  # kind -> the warning said and not yet ended

    # --- opening ------------------------------------------------------------------------
    async def open(self, stack: contextlib.AsyncExitStack, say: Callable[[str], None]) -> None:
        """Open what the config enables; everything opened is closed by ``stack``."""
        cfg, devices, clock = self._cfg, self._backend.devices, self.clock
        twins = stack.enter_context(contextlib.ExitStack())
        if cfg.attitude.enabled:
            compass = devices.compass(cfg.attitude, clock, twins)
            stack.push_async_callback(aclose_quietly, compass.aclose)
            self.compass = compass
            try:
                await compass.open()
            except DriverError as e:
                self._warn("attitude", f"CMPS11 on {compass.port}: {e} (retrying in the "
                                       "background)", True)
        if cfg.range.enabled:
            try:
                self.ranger = devices.ranger(cfg.range, clock, twins)
            except DriverError as e:
                self._warn("range", f"HC-SR04 on {cfg.range.chip}: {e}; range is off", True)
            else:
                stack.push_async_callback(aclose_quietly, self.ranger.aclose)
        if cfg.button.enabled:
            try:
                self.button = devices.button(cfg.button, clock, twins)
            except DriverError as e:
                self._warn("button", f"button on {cfg.button.chip}: {e}; button is off", True)
            else:
                stack.callback(close_quietly, self.button.close)
        if cfg.link.enabled:
            self.link, self.link_path = devices.link(cfg.link, self._link_event, twins)
            if self.link_path is not None:
                say(f"link: {self.link_path}")

    @property
    def clock_tasks(self) -> int:
        """How many of the senses' tasks sleep on the clock (the link's waits for lines)."""
        return sum(x is not None for x in (self.compass, self.ranger, self.button))

    # --- tasks --------------------------------------------------------------------------
    def start(self, tg: asyncio.TaskGroup) -> list[asyncio.Task[None]]:
        """The senses' tasks, named after what they read."""
        cfg, clock = self._cfg, self.clock
        tasks = []
        if self.compass is not None:
            compass = self.compass
            tasks.append(tg.create_task(self._supervised("attitude", lambda: compass.run(
                cfg.attitude.rate_hz, self._attitude_sink, clock)), name="attitude"))
        if self.ranger is not None:
            ranger = self.ranger
            tasks.append(tg.create_task(self._supervised("range", lambda: run_range(
                ranger, cfg.range.rate_hz, self._range_sink, clock)), name="range"))
        if self.button is not None:
            button = self.button
            tasks.append(tg.create_task(self._supervised("button", lambda: run_button(
                button, self._on_button, clock,
                long_press_ns=int(cfg.button.long_press_s * 1e9))), name="button"))
        if self.link is not None:
            link = self.link
            tasks.append(tg.create_task(self._supervised(
                "link", lambda: link.run(self._on_line)), name="link"))
        return tasks

    async def _supervised(self, name: str, make: Callable[[], Awaitable[None]]) -> None:
        """Run a sensor or link task; a bug in one is reported and it restarts, the robot
        does not stop for it."""
        backoff = 1.0
        while True:
            try:
                await make()
                return
            except asyncio.CancelledError:
                raise
            except Exception as e:  # one place per task: report, keep the daemon running
                self._warn(name, f"task failed: {type(e).__name__}: {e}; restarting in "
                                 f"{backoff:g} s", True)
                await asyncio.sleep(backoff)
                backoff = min(_BACKOFF_MAX_S, backoff * 2)

    # --- latest values and health -------------------------------------------------------
    def _attitude_sink(self, reading: AttitudeReading | None, stats: PollStats) -> None:
        self.attitude = Latest(reading, stats)
        self._health_is("attitude", stats.ok, stats.last_error)
        self._on_reading("attitude", self.attitude)

    def _range_sink(self, reading: RangeReading | None, stats: PollStats) -> None:
        self.range = Latest(reading, stats)
        self._health_is("range", stats.ok, stats.last_error)
        self._on_reading("range", self.range)

    def _health_is(self, kind: str, ok: bool, why: str | None) -> None:
        was = self._health.get(kind)
        self._health[kind] = ok
        if ok and (was is False or kind in self._warnings):
            # Also the end of a warning from before its first good reading (the device did
            # not open, the task failed and restarted): it answers now.
            self._warn(kind, "answering again", False)
        elif was is None and ok:
            return
        elif not ok and was is not False:
            self._warn(kind, f"not answering: {why or 'no reply'}", True)

    def _link_event(self, event: LinkEvent) -> None:
        if event.kind == "lost":
            self._warn("link", f"{event.port} lost: {event.reason}", True)
        elif event.kind == "open" and self._health.get("link") is False:
            self._warn("link", f"{event.port} open again", False)
        elif event.kind == "stale":  # a half line dropped (drivers/link.py); H6
            self._warn("link", f"{event.port}: {event.reason}", True)
        elif event.kind == "resumed":
            self._warn("link", f"{event.port}: {event.reason}", False)
        if event.kind in ("lost", "open"):
            self._health["link"] = event.kind == "open"

    @property
    def health(self) -> Mapping[str, bool]:
        """Whether each sense answered last ("attitude", "range", "link"); absent: not yet."""
        return self._health

    def _warn(self, kind: str, message: str, active: bool) -> None:
        """Say a warning or its end, and keep the active ones for ``status``."""
        if active:
            self._warnings[kind] = message
        else:
            self._warnings.pop(kind, None)
        self._warn_out(kind, message, active)

    def status(self) -> dict[str, dict[str, object]]:
        """Each sense as the status answer shows it: ``state`` (``off``: not configured or
        not opened; ``waiting``: no word yet; ``ok`` / ``not answering`` for the compass and
        the range, ``open`` / ``lost`` for the link, ``on`` for the button), the ``warning``
        said and not yet ended (or None: the same text as the stderr line and the ``fault``
        record), and for the polled sensors the age of the reading the loop acts on and
        their counters."""
        out: dict[str, dict[str, object]] = {}
        for kind, device, latest in (("attitude", self.compass, self.attitude),
                                     ("range", self.ranger, self.range)):
            if device is None:
                out[kind] = {"state": "off", "warning": self._warnings.get(kind)}
                continue
            entry: dict[str, object] = {
                "state": "waiting" if latest is None else
                         "ok" if latest.stats.ok else "not answering",
                "warning": self._warnings.get(kind)}
            if latest is not None:
                st = latest.stats
                entry.update(age_s=None if st.age_ns is None else round(st.age_ns / 1e9, 3),
                             polls=st.polls, timeouts=st.timeouts, errors=st.errors)
            out[kind] = entry
        out["button"] = {"state": "off" if self.button is None else "on",
                         "warning": self._warnings.get("button")}
        link = self._health.get("link")
        out["link"] = {"state": "off" if self.link is None else "waiting" if link is None
                       else "open" if link else "lost", "warning": self._warnings.get("link")}
        return out

    # --- what a tick sees ---------------------------------------------------------------
    def snapshot(self, now_ns: int) -> SenseInputs:
        """The readings fresh enough to act on at ``now_ns`` (the rest None)."""
        range_, attitude = self.range, self.attitude
        if range_ is None and attitude is None:
            # No sensor, or none has read yet: as fresh_inputs says, without its arguments'
            # look-ups (issue 10: each costs on a tick's cold caches).
            return NO_SENSES
        return fresh_inputs(now_ns, range_, attitude,
                            range_stale_s=self._cfg.range.stale_s,
                            attitude_stale_s=self._cfg.attitude.stale_s)


def fresh_inputs(now_ns: int, range_: Latest | None, attitude: Latest | None, *,
                 range_stale_s: float, attitude_stale_s: float) -> SenseInputs:
    """What a tick at ``now_ns`` may act on: a reading counts while its poll is younger than
    its ``stale_s``; the compass's clockwise bearing becomes a counter-clockwise yaw."""
    if range_ is None and attitude is None:
        return NO_SENSES
    range_m, range_age_s, range_stamp_ns = None, 0.0, 0
    if range_ is not None and _fresh(range_, range_stale_s * 1e9):
        range_m = range_.reading.range_m
        range_stamp_ns = range_.reading.stamp_ns
        range_age_s = (now_ns - range_stamp_ns) / 1e9
    yaw_rad, yaw_stamp_ns = None, 0
    if attitude is not None and _fresh(attitude, attitude_stale_s * 1e9):
        yaw_rad = -math.radians(attitude.reading.bearing_deg)
        yaw_stamp_ns = attitude.reading.stamp_ns
    return SenseInputs(range_m=range_m, range_age_s=range_age_s, range_stamp_ns=range_stamp_ns,
                       yaw_rad=yaw_rad, yaw_stamp_ns=yaw_stamp_ns)


def _fresh(latest: Latest, stale_ns: float) -> bool:
    age = latest.stats.age_ns
    return latest.reading is not None and age is not None and age < stale_ns
