"""The daemon: one asyncio process, named tasks in a TaskGroup (DESIGN §3). The wiring only.

One tick, from the timer to the bus and to the records:

1. At each absolute deadline ``Daemon._tick`` below runs, and never awaits (daemon/clock.py
   ``run_fixed_rate``, the ``control`` task: on real time straight from the timerfd's reader
   callback; on the simulation's clock in fast mode, or a test's, the task sleeps and calls it).
2. ``_tick`` takes the senses' ``snapshot(now_ns)`` (daemon/senses.py: the fresh range and
   heading) and calls ``Controller.tick(now_ns, senses)`` (daemon/controller.py: safety mode
   through daemon/safety.py, gait and posture from gait/, inverse kinematics, calibration to
   servo units), which returns a ``TickOutput``.
3. The goals (and a torque change) are posted to the ``bus`` task (daemon/bus_task.py), which
   owns the port: one SYNC_WRITE, then READs spread over ticks (drivers/dynamixel/).
4. ``records.tick_snapshot`` (daemon/records.py) copies what the tick's records read of the
   output, the loop's stats and the bus state; ``telemetry`` (telemetry/hub.py: Zenoh and
   MCAP, off the loop's thread) gets it with ``hand_over`` and its writer thread, woken by
   the bus task once the tick's SYNC_WRITE is out, turns it into the typed records
   (``records.snapshot_records``, what ``tick_records`` gives).

Around it: the backend (daemon/backends.py: serial, loopback or sim, chosen by
``servos.driver``) says where the servos are and what the sensors read; commands from every
source go through daemon/commands.py; ``watchdog`` tells systemd (daemon/systemd.py);
``script`` runs ``--script``. Tasks hand each other the latest value, not a backlog. SIGTERM
or SIGINT: stop, sit, torque off, flush the log, exit 0. A second signal cuts torque at once.

Public, for the harness (daemon/harness.py) and tests: ``controller``, ``senses``,
``backend``, ``stats``, ``started``, ``stamp_ns()``, ``publish(record)``, ``status()``,
``handle_command(payload, source)``, ``request_shutdown()``; ``summary`` after ``run``.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import math
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import IO, Any

from trotd.daemon import grammar as g
from trotd.daemon import records
from trotd.daemon.backends import aclose_quietly, make_backend
from trotd.daemon.bus_task import BusWorker, StartupError, open_bus
from trotd.daemon.clock import Clock, LoopStats, OverrunStorm, run_fixed_rate
from trotd.daemon.commands import EXIT_FAILURE, EXIT_OK, Router, button_command, run_script
from trotd.daemon.config import Config
from trotd.daemon.controller import Controller
from trotd.daemon.ratelimit import RateLimiter
from trotd.daemon.safety import Mode
from trotd.daemon.senses import Latest, Senses
from trotd.daemon.systemd import Notifier, watchdog_task, wind_down_bound_s
from trotd.drivers.button import ButtonEvent
from trotd.telemetry.hub import Telemetry
from trotd.telemetry.runinfo import run_metadata
from trotd.telemetry.schema import Record

__all__ = ["EXIT_FAILURE", "EXIT_OK", "Daemon", "RunSummary", "StartupError", "run_daemon"]

SWITCH_INTERVAL_S = 0.0002
_STARTED_POLL_S = 0.002  # real time: bring-up runs on threads and ptys, off any clock
# The modes in which the tick reads the present angles into the controller (torque off, or
# sitting: what a stand starts from). A module name: on Python 3.11 ``Mode.OFF`` goes
# through EnumType's __getattr__ hook (~1.3k instructions a read; daemon/controller.py).
_PRESENT_MODES = (Mode.OFF, Mode.SITTING)


@dataclass(frozen=True, slots=True)
class RunSummary:
    """The last line a run prints: the gait's odometry, the loop, the bus, the world's pose."""

    odometry: tuple[float, float, float]  # x_m, y_m, yaw_rad
    ticks: int
    overruns: int
    bus_errors: int
    world: tuple[float, float, float] | None  # x_m, y_m, yaw_rad; None on hardware

    def line(self) -> str:
        x, y, yaw = self.odometry
        text = (f"summary: odometry x {x * 100:.1f} cm, y {y * 100:.1f} cm, "
                f"yaw {math.degrees(yaw):.1f} deg; ticks {self.ticks}; "
                f"overruns {self.overruns}; bus errors {self.bus_errors}")
        if self.world is not None:
            wx, wy, wyaw = self.world
            text += (f"; world x {wx * 100:.1f} cm, y {wy * 100:.1f} cm, "
                     f"yaw {math.degrees(wyaw):.1f} deg")
        return text


def _error(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class Daemon:
    """One run of the robot. ``clock``: the daemon's time (None: the backend's, the sim's in
    fast mode, else the system's); an injected clock serves the control loop and the sensor
    polls, so it must allow several sleepers (daemon/clock.py FakeClock does).
    ``servo_options``: extra arguments for the emulated servos (tests)."""

    def __init__(self, cfg: Config, *, clock: Clock | None = None, quiet: bool = False,
                 out: IO[str] | None = None, servo_options: dict[str, Any] | None = None
                 ) -> None:
        self.cfg = cfg
        self.quiet = quiet
        self.out = out or sys.stdout
        self.servo_map = cfg.servo_map()
        self.params = cfg.gait_params()
        self.controller = Controller(
            cfg.robot_geometry(), self.params, self.servo_map, dt_s=1.0 / cfg.control.rate_hz,
            queue_size=cfg.gait.queue_size, deadman_s=cfg.gait.deadman_s,
            fault_action=cfg.control.fault_action,
            tracking_error_deg=cfg.control.tracking_error_deg,
            tracking_error_s=cfg.control.tracking_error_s,
            obstacle_stop_m=cfg.obstacle.stop_distance_m if cfg.obstacle.enabled else None,
            heading_gain_per_s=cfg.heading_hold.gain_per_s if cfg.heading_hold.enabled
            else None, stride=cfg.stride_gains(), range_closed=cfg.range_closed.enabled,
            range_closed_max_m=cfg.range_closed.max_range_m)
        self._resources = contextlib.ExitStack()  # the backend's: closed by close()
        try:
            self.backend = make_backend(cfg, self._resources, clock=clock,
                                        start_angles=self.controller.sit_angles,
                                        **(servo_options or {}))
        except BaseException:
            self._resources.close()
            raise
        self.clock = self.backend.clock
        # Records are stamped on the daemon's clock shifted to the Unix epoch once, so stamps
        # are both monotonic and readable as wall time in the log.
        self._epoch_offset_ns = time.time_ns() - self.clock.now_ns()
        self.router = Router(self.controller, self.clock, publish=self.publish,
                             stamp_ns=self.stamp_ns, push_now=self._push_now,
                             limiter=RateLimiter(cfg.commands.rate_per_s, cfg.commands.burst))
        self.senses = Senses(cfg, self.backend, warn=self._warn, on_reading=self._on_reading,
                             on_button=self._on_button, on_line=self.router.link_line)
        self.notifier = Notifier()
        self.stats = LoopStats()
        self.worker: BusWorker | None = None
        self.telemetry: Telemetry | None = None
        self.summary: RunSummary | None = None
        self.started = asyncio.Event()  # bring-up done and the tasks run (see _announce)
        self._storm = OverrunStorm(cfg.control.overrun_storm)
        self._shutdown = asyncio.Event()
        self._settled = asyncio.Event()  # set after a tick with nothing running or waiting
        self._ticked = asyncio.Event()  # set after every tick
        self._signals = 0
        self._stop_why = "a shutdown request"  # what set _shutdown, for the script's last line
        self._exit_code = EXIT_OK
        self._last_tick_ns = 0
        self._faulted = False
        # Worked out once, not every tick.
        self._present_angles = records.PresentAngles(self.servo_map)
        self._period_ns = cfg.period_ns
        self._servos_every = max(1, round(cfg.control.rate_hz))  # the 1 Hz servos record

    # --- for everyone -------------------------------------------------------------------
    def stamp_ns(self) -> int:
        return self.clock.now_ns() + self._epoch_offset_ns

    def publish(self, record: Record) -> None:
        """Offer a record to telemetry, when it is on."""
        if self.telemetry is not None:
            self.telemetry.offer(record)

    async def handle_command(self, payload: str | dict, source: str) -> dict[str, Any]:
        """A command from code (the harness, tests), as from any link: see daemon/commands.py."""
        return self.router.submit(payload, source)

    def request_shutdown(self) -> None:
        """Stop, sit, torque off and return from run(), as SIGTERM does."""
        self._shutdown.set()

    def say(self, text: str) -> None:
        if not self.quiet:
            self._print(text)

    def _print(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    # --- bring-up -----------------------------------------------------------------------
    async def _bring_up(self, stack: contextlib.AsyncExitStack) -> None:
        backend = self.backend
        backend.start()
        if backend.servos is not None:
            self._print(f"servos: {backend.port}")
        self.worker = await open_bus(
            self.cfg, backend.port, self.servo_map, stack, now_ns=self.clock.now_ns,
            on_fault=self._fault, say=self.say, warn=lambda text: _error(f"warning: {text}"),
            warnings=backend.warnings)
        if backend.sim is not None:
            backend.sim.attach(self.worker, self.worker.bus)
        self.controller.present = self.servo_map.angles(self.worker.state.present_units)
        self.controller.bus = self.worker.state
        await self.senses.open(stack, self._print)
        await self._start_telemetry(stack)

    async def _start_telemetry(self, stack: contextlib.AsyncExitStack) -> None:
        tcfg = self.cfg.telemetry
        if not (tcfg.zenoh.enabled or tcfg.mcap.enabled):
            return
        # The log knows its robot: replay draws it from this, not from the defaults.
        metadata = run_metadata(self.controller.robot, self.params, self.servo_map,
                                robot_name=self.cfg.robot.name)
        telemetry = Telemetry(tcfg, clock_ns=self.stamp_ns, metadata=metadata)
        try:
            await telemetry.start()
        except Exception as e:  # zenoh raises its own ZError; a bad endpoint is a config error
            raise StartupError(f"telemetry: {e}") from None
        self.telemetry = telemetry
        stack.push_async_callback(aclose_quietly, telemetry.aclose)
        if self.worker is not None:  # the tick's records go once its goals are out (_tick)
            self.worker.after_goals = telemetry.wake
        if telemetry.log_path is not None:
            self._print(f"log: {telemetry.log_path}")
        if tcfg.zenoh.enabled:
            telemetry.serve(self.handle_command, self.status, gate=self.router.gate)
            if (session := telemetry.session) is not None:  # whose queries: commands.py, H6
                self.router.verify_with(lambda: [str(t.zid) for t in session.info.transports()])

    # --- what the senses and the bus report ---------------------------------------------
    def _warn(self, kind: str, message: str, active: bool = True) -> None:
        _error(f"{'warning' if active else 'ok'}: {kind}: {message}")
        self.publish(records.fault_record(self.stamp_ns(), kind, message, None, active))

    def _on_reading(self, kind: str, latest: Latest) -> None:
        if self.telemetry is not None:
            make = records.attitude_record if kind == "attitude" else records.range_record
            self.telemetry.offer(make(self.stamp_ns(), latest))

    def _on_button(self, event: ButtonEvent) -> None:
        # The button is a link like the others: same grammar, same record.
        payload = button_command(event, self.cfg.button.short_press, self.controller.mode)
        if payload is not None:
            self.router.submit(payload, "button")

    def _fault(self, kind: str, message: str, servo_id: int | None) -> None:
        self._faulted = True
        if self.controller.mode is not Mode.FAULT:
            _error(f"fault: {message}")
        self.controller.on_fault(kind, message)
        self.publish(records.fault_record(self.stamp_ns(), kind, message, servo_id, True))

    def _push_now(self) -> None:
        """Estop: hand the torque-off to the bus now, not at the next tick."""
        out = self.controller.tick(self.clock.now_ns())
        if self.worker is not None and (out.torque is not None or out.goals is not None):
            self.worker.post(out.goals, out.torque)

    # --- the control tick ---------------------------------------------------------------
    def _tick(self, now_ns: int, stats: LoopStats) -> None:
        # Lean on purpose (issue 10): a tick runs once every 20 ms on cold caches, so every call
        # and object costs several times what a warm benchmark says (bench/bench_tick.py). The
        # goals go to the bus first; the records' snapshot is handed over last and the tick
        # does not wake the telemetry writer: the bus task does, once the tick's SYNC_WRITE is
        # out (BusWorker.after_goals), so the writer's thread, which then wants the GIL to
        # build the records, never stands between the deadline and the goals on the wire.
        ctl, worker = self.controller, self.worker
        assert worker is not None
        state = worker.state
        present = None
        if ctl.mode in _PRESENT_MODES:
            present = ctl.present = self._present_angles(state.present_units)
        lag = ctl.tracking_fault(now_ns)
        if lag is not None:  # a joint that does not follow its goal (issue 9)
            self._fault("servo", *lag)
        out = ctl.tick(now_ns, self.senses.snapshot(now_ns))
        # Every tick, in every mode: the bus task reads present positions (and their error
        # bytes) with torque off too.
        worker.post(out.goals, out.torque)
        events = ctl.events
        if events:
            for kind, text in events:
                self.say(f"{kind}: {text}")
                self.publish(records.log_record(self.stamp_ns(), f"{kind}: {text}",
                                                "controller"))
            events.clear()
        self._last_tick_ns = now_ns
        if stats.overruns:
            storm = self._storm.check(now_ns, stats.overruns)
            if storm is not None:
                self._fault("loop", f"overrun storm: {storm} missed ticks in 1 s", None)
        self._ticked.set()
        if ctl.settled:
            self._settled.set()
        else:
            self._settled.clear()
        router = self.router
        if router.limiter is not None and router.limiter.pending:
            router.report_refusals(now_ns)
        telemetry = self.telemetry
        if telemetry is not None:
            # The tick's records are built on the telemetry writer's thread, from a snapshot
            # of what they read (issue 10: building them here cost ~50 us of a cold tick).
            due = stats.ticks % self._servos_every == 0
            telemetry.hand_over(records.snapshot_records, records.tick_snapshot(
                now_ns + self._epoch_offset_ns, out, stats, state, self.servo_map,
                period_ns=self._period_ns, dropped=telemetry.dropped, servos_due=due,
                table=self._present_angles, present=present),
                records.tick_records_count(out, due))
            if state.lost is not None:  # no bus turn comes to wake the writer: now
                telemetry.wake()

    # --- tasks --------------------------------------------------------------------------
    def status(self) -> dict[str, Any]:
        """What the ``status`` query answers (the hub adds ``telemetry``): the controller's
        state and each sense's (``Senses.status``: its state and the warning said and not
        yet ended, as stderr and the ``fault`` topic said it)."""
        return {**self.controller.status(), "senses": self.senses.status()}

    def _status_text(self) -> str:
        s = self.controller.status()
        return f"{s['mode']} {s['activity']}; ticks {self.stats.ticks}, overruns " \
               f"{self.stats.overruns}"

    def _loop_alive(self) -> bool:
        since = self.clock.now_ns() - self._last_tick_ns
        return since < max(10 * self.cfg.period_ns, 500_000_000)

    async def _script(self, script: Sequence[g.Command]) -> None:
        code = await run_script(script, self.router, self.controller, self.clock,
                                settled=self._settled, stop=self._shutdown, say=self.say,
                                err=_error, stop_why=lambda: self._stop_why)
        self._exit_code = code
        self._shutdown.set()

    async def _duration(self, duration_s: float) -> None:
        await asyncio.sleep(duration_s)
        self._stop_why = f"the end of --duration {duration_s:g} s"
        self._shutdown.set()

    async def _announce(self) -> None:
        """Set ``started`` once the loop has ticked or, on a clock that counts its sleepers
        (the sim's, a fake), once every task that sleeps on it is asleep on it: on a held
        sim clock, that is when all of them are ready to start at the same time."""
        participants = 1 + self.senses.clock_tasks  # the control loop and the sensors

        def asleep() -> bool:
            return bool(getattr(self.clock, "sleepers", -1) >= participants)

        # Polled: no clock signals its sleepers, and the tasks start on threads and ptys.
        while self.stats.ticks == 0 and not asleep():  # noqa: ASYNC110
            await asyncio.sleep(_STARTED_POLL_S)
        self.started.set()

    def _on_signal(self, signum: int) -> None:
        self._signals += 1
        if self._signals == 1:
            name = signal.Signals(signum).name
            self.say(f"{name}: stopping, sitting down, torque off")
            self._stop_why = name
            self._shutdown.set()
        else:
            self.controller.estop("second signal")
            self._push_now()

    async def _wind_down(self) -> None:
        """Stop at a step boundary, sit, torque off; bounded in time at every step."""
        ctl = self.controller
        timeout = wind_down_bound_s(self.params.cycle_s, self.params.posture_s)
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout):
                ctl.request_stop("shutdown")
                await self._wait_until(lambda: ctl.mode is not Mode.WALKING)
                if ctl.mode is Mode.STANDING:
                    ctl.submit(g.Sit(), self.clock.now_ns())
                    await self._wait_until(lambda: ctl.settled)
        if ctl.mode is not Mode.OFF and ctl.mode is not Mode.FAULT:
            ctl.submit(g.Torque(False), self.clock.now_ns())
        else:
            ctl.estop("shutdown")
        self._push_now()
        if self.worker is not None:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(1.0):
                    await self.worker.flushed()

    async def _wait_until(self, cond: Callable[[], bool]) -> None:
        # Checked once a tick: the control task sets _ticked after every tick.
        while not cond():
            self._ticked.clear()
            await self._ticked.wait()

    async def run(self, script: Sequence[g.Command] | None, duration_s: float | None) -> int:
        loop = asyncio.get_running_loop()
        # Telemetry encodes and compresses on worker threads; the loop thread must get the GIL
        # back within a fraction of a millisecond when its deadline comes, not the default 5 ms.
        switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._on_signal, sig)
        try:
            async with contextlib.AsyncExitStack() as stack:
                await self._bring_up(stack)
                # What bring-up made lives for the run: out of the collector's sight, so that a
                # full collection later walks only what the run itself makes (Python docs,
                # gc.freeze: moved to a permanent generation, "ignored in all the future
                # collections"). A full collection of the ~38k objects there took 36-45 ms on
                # a loaded 2-core VM, two missed ticks if it came mid-walk; after this, 34 us.
                gc.collect()
                gc.freeze()
                self.notifier.ready(self._status_text())
                async with asyncio.TaskGroup() as tg:
                    worker = self.worker
                    assert worker is not None
                    tasks = [
                        tg.create_task(run_fixed_rate(self.backend.loop_clock,
                                                      self.cfg.period_ns, self._tick,
                                                      self.stats), name="control"),
                        tg.create_task(worker.run(), name="bus"),
                        tg.create_task(watchdog_task(self.notifier, self._loop_alive,
                                                     self._status_text), name="watchdog"),
                    ]
                    if self.telemetry is not None:
                        tasks.append(tg.create_task(self.telemetry.run(), name="telemetry"))
                    tasks.extend(self.senses.start(tg))
                    if script:
                        tasks.append(tg.create_task(self._script(script), name="script"))
                    if duration_s is not None:
                        tasks.append(tg.create_task(self._duration(duration_s),
                                                    name="duration"))
                    tasks.append(tg.create_task(self._announce(), name="started"))
                    await self._shutdown.wait()
                    self.notifier.stopping()
                    await self._wind_down()
                    for t in tasks:
                        t.cancel()
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
            self.close()
            sys.setswitchinterval(switch)
            gc.unfreeze()  # collectable again: a process may run more than one daemon (tests)
        self.summary = self._summary()
        self._print(self.summary.line())
        if self._faulted and self._exit_code == EXIT_OK and script:
            self._exit_code = EXIT_FAILURE
        return self._exit_code

    def _summary(self) -> RunSummary:
        world = None
        if self.backend.world is not None:
            p = self.backend.world.pose()
            world = (p.x_m, p.y_m, p.yaw_rad)
        return RunSummary(self.controller.gait.odometry.as_tuple(), self.stats.ticks,
                          self.stats.overruns, self.worker.state.errors if self.worker else 0,
                          world)

    def close(self) -> None:
        """Close what the backend opened (emulators, the sim, the clock); idempotent."""
        self._resources.close()
        self.notifier.close()


async def run_daemon(cfg: Config, *, script: Sequence[g.Command] | None = None,
                     duration_s: float | None = None, quiet: bool = False,
                     out: IO[str] | None = None) -> int:
    daemon = Daemon(cfg, quiet=quiet, out=out)
    try:
        return await daemon.run(script, duration_s)
    except StartupError as e:
        _error(f"trotd: {e}")
        return EXIT_FAILURE
