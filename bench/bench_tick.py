"""One control tick of the whole daemon (``Daemon._tick``): its wall time and its CPU time.

The daemon walks on the loopback driver on the real clock, with telemetry on (Zenoh on
127.0.0.1, the MCAP log in a temporary directory) or off; every tick while walking is timed
(``time.perf_counter_ns`` for the wall, ``time.thread_time_ns`` for the CPU of the loop's
thread). The wall time is what the ``loop`` record's ``compute_us`` shows; the wake-up is
the time from the deadline to the tick's start (``LoopStats.last_late_ns``: the timerfd, the
event loop, the control task resuming); the goals' latency is the time from the deadline to
the moment the bus task has written the tick's SYNC_WRITE (``BusWorker.after_goals``, the
bus task's own hook, on the loop clock): what the servos see. ``--profile`` adds a cProfile
of the timed ticks (its overhead inflates the times it prints). ``--breakdown`` times the
tick's parts too: timing proxies on the calls the real ``_tick`` makes (``PARTS``,
``Breakdown`` below), so the tick that runs is the daemon's own code; "the rest" is the
tick's wall time less its parts (tests/test_tick_path_breakdown.py keeps PARTS and REST
the calls ``_tick`` makes). The proxies cost a little each, counted in their parts.

A tick runs once every 20 ms, on caches other work has cooled in between: it costs several
times what the same code costs in a tight loop (``--hot`` shows that figure: the tick's
controller and its records' snapshot called back to back; the telemetry writer's thread
builds the records themselves from it).

    .venv/bin/python bench/bench_tick.py [--seconds 20] [--telemetry on|off] [--profile] [--hot]
                                         [--breakdown]
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import functools
import io
import json
import pstats
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _q(values: list[int], f: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, int(f * len(v)))] / 1e3 if v else float("nan")


#: The breakdown's parts: what ``Daemon._tick`` calls, each timed by a proxy put on the object
#: the tick calls it on (``Breakdown``), so the tick that runs is the daemon's own code.
#: (name, where the tick finds it: an attribute of the daemon or "records", the method).
PARTS = (("tracking check", "controller", "tracking_fault"),
         ("senses snapshot", "senses", "snapshot"),
         ("controller.tick", "controller", "tick"),
         ("bus post", "worker", "post"),
         ("records' snapshot", "records", "tick_snapshot"),
         ("telemetry hand-over", "telemetry", "hand_over"))
#: What else ``_tick`` calls while walking, left in "the rest" (events, flags: cheap), by
#: qualified name; tests/test_tick_path_breakdown.py checks that the tick calls nothing else,
#: so a call added to the tick must be named here or made a part.
REST = frozenset({"Event.set", "Event.clear", "tick_records_count", "Controller.settled",
                  "RateLimiter.pending", "Telemetry.dropped"})
SECTIONS = (*(name for name, _, _ in PARTS), "the rest (events, flags)")


class Breakdown:
    """Timing proxies on the calls ``Daemon._tick`` makes (PARTS): ``install`` puts them on
    the daemon's objects (instance attributes shadowing the methods; the records module's
    function for the tick's snapshot), ``uninstall`` takes them off. ``begin()`` before a
    tick, ``parts()`` after it: each part's time in ns (calls added up), in PARTS' order.
    Each proxy costs two ``perf_counter_ns`` and a call, counted in its part."""

    def __init__(self, daemon: Any) -> None:
        self.daemon = daemon
        self.acc = [0] * (len(PARTS) + 1)  # the last: probe()'s
        self.calls = [0] * (len(PARTS) + 1)
        self._undo: list[Callable[[], None]] = []
        self._probe: Callable[[], None] = _nothing

    def _owner(self, where: str) -> Any:
        if where == "records":
            from trotd.daemon import records
            return records
        return getattr(self.daemon, where)

    def _proxy(self, inner: Callable[..., Any], i: int) -> Callable[..., Any]:
        pc, acc, calls = time.perf_counter_ns, self.acc, self.calls

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = pc()
            try:
                return inner(*args, **kwargs)
            finally:
                acc[i] += pc() - t0
                calls[i] += 1

        return timed

    def install(self) -> None:
        for i, (_name, where, attr) in enumerate(PARTS):
            owner = self._owner(where)
            if owner is None:  # telemetry off: no part there
                continue
            inner = getattr(owner, attr)
            setattr(owner, attr, self._proxy(inner, i))
            self._undo.append(functools.partial(setattr, owner, attr, inner)
                              if where == "records" else functools.partial(delattr, owner, attr))
        self._probe = self._proxy(_nothing, len(PARTS))

    def probe(self) -> int:
        """What one proxy adds to a tick's wall time (ns): a proxied call of nothing, timed
        from outside (right after a tick, on the caches it left)."""
        pc = time.perf_counter_ns
        t0 = pc()
        self._probe()
        return pc() - t0

    def uninstall(self) -> None:
        while self._undo:
            self._undo.pop()()

    def begin(self) -> None:
        for i in range(len(PARTS)):
            self.acc[i] = self.calls[i] = 0

    def parts(self) -> list[int]:
        return self.acc[:len(PARTS)]


def _nothing() -> None:
    """The probe's inner call."""


def measure(seconds: float, telemetry: bool, profile: bool, breakdown: bool = False) -> dict:
    from trotd.daemon import grammar as g
    from trotd.daemon.app import Daemon
    from trotd.daemon.config import load_config
    from trotd.daemon.safety import Mode

    with tempfile.TemporaryDirectory() as tmp:
        sets = [f"telemetry.mcap.dir='{Path(tmp)}'", "telemetry.zenoh.listen=['tcp/127.0.0.1:0']"]
        if not telemetry:
            sets += ["telemetry.zenoh.enabled=false", "telemetry.mcap.enabled=false"]
        cfg = load_config(None, sets)
        daemon = Daemon(cfg, quiet=True, out=io.StringIO())
        tick: Callable[[int, Any], None] = daemon._tick
        wall: list[int] = []
        cpu: list[int] = []
        late: list[int] = []
        goals: list[int] = []  # deadline to the tick's SYNC_WRITE written
        parts: list[tuple[int, ...]] = []
        split: Breakdown | None = None
        # (the deadline of the walking tick whose goals are on their way, goals_sent before,
        # the tick's end), and when the bus task's turn for them began (--breakdown)
        watch: list[tuple[int, int, int] | None] = [None]
        turn: list[int | None] = [None]
        after_tick: list[tuple[int, int]] = []  # (tick's end to the turn, turn to the write)
        prof = cProfile.Profile()
        clock_ns, thread_ns, mono_ns = time.perf_counter_ns, time.thread_time_ns, time.monotonic_ns

        def hook_goals(worker: Any) -> None:
            # The bus task's own hook (BusWorker.after_goals: right after the turn's goals
            # went out), chained to what the daemon put there (the telemetry writer's wake-up).
            then = worker.after_goals

            def after_goals() -> None:
                t = mono_ns()  # the loop clock is time.monotonic_ns (TimerfdClock.now_ns)
                w = watch[0]
                if w is not None and worker.state.goals_sent > w[1]:
                    goals.append(t - w[0])
                    began = turn[0]
                    if began is not None:
                        after_tick.append((began - w[2], t - began))
                    watch[0] = turn[0] = None
                if then is not None:
                    then()

            worker.after_goals = after_goals
            if not breakdown:
                return
            # --breakdown: when the bus task's turn began (its cycle, as the task calls it).
            cycle = worker.cycle

            async def timed_cycle() -> None:
                if watch[0] is not None and turn[0] is None:
                    turn[0] = mono_ns()
                await cycle()

            worker.cycle = timed_cycle

        def timed(now_ns: int, stats: Any) -> None:
            nonlocal split
            if split is None:  # the first tick: bring-up is done, the daemon's objects exist
                hook_goals(daemon.worker)
                split = Breakdown(daemon)
                if breakdown:
                    split.install()
            walking = daemon.controller.mode is Mode.WALKING
            if profile and walking:
                prof.enable()
            split.begin()
            c0, t0 = thread_ns(), clock_ns()
            tick(now_ns, stats)
            t1, c1 = clock_ns(), thread_ns()
            if profile and walking:
                prof.disable()
            if walking:
                wall.append(t1 - t0)
                cpu.append(c1 - c0)
                late.append(stats.last_late_ns)
                assert daemon.worker is not None
                watch[0] = (now_ns - stats.last_late_ns, daemon.worker.state.goals_sent,
                            mono_ns())
                turn[0] = None
                if breakdown:
                    each = split.parts()
                    parts.append((*each, t1 - t0 - sum(each), split.probe()))

        daemon._tick = timed  # type: ignore[method-assign]
        # forward at the default 10 cm/s, back and forth, until `seconds` of walking
        legs, left, way = [], seconds, "forward"
        while left > 0.5:
            d = min(300.0, left * 10.0)
            legs.append(f"{way} {d:.0f}cm")
            left -= d / 10.0
            way = "backward" if way == "forward" else "forward"
        try:
            code = asyncio.run(daemon.run(g.parse_script("stand; " + "; ".join(legs)), None))
        finally:
            if split is not None:
                split.uninstall()
        if code != 0:
            raise RuntimeError(f"the daemon exited {code}")
    result: dict[str, Any] = {"telemetry": telemetry, "ticks": len(wall),
              "wall_us_p50": _q(wall, 0.5), "wall_us_p99": _q(wall, 0.99),
              "cpu_us_p50": _q(cpu, 0.5), "cpu_us_p99": _q(cpu, 0.99),
              "wake_us_p50": _q(late, 0.5), "wake_us_p99": _q(late, 0.99),
              "goals_us_p50": _q(goals, 0.5), "goals_us_p99": _q(goals, 0.99),
              "goals_ticks": len(goals)}
    if breakdown:
        result["proxy_us_p50"] = _q([r[-1] for r in parts], 0.5)
        result["breakdown_us_p50"] = {name: _q([r[i] for r in parts], 0.5)
                                      for i, name in enumerate(SECTIONS)}
        result["after_tick_us_p50"] = {
            "the tick's end to the bus task's turn": _q([a for a, _ in after_tick], 0.5),
            "the bus task's turn to the SYNC_WRITE written": _q([b for _, b in after_tick], 0.5)}
    if profile:
        out = io.StringIO()
        pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(25)
        result["profile"] = out.getvalue()
    return result


def hot(n: int = 5000) -> dict:
    """The controller's tick and the tick's records' snapshot, back to back (warm caches)."""
    from trotd.daemon import grammar as g
    from trotd.daemon import records
    from trotd.daemon.bus_task import BusState
    from trotd.daemon.clock import LoopStats
    from trotd.daemon.config import load_config
    from trotd.daemon.controller import Controller

    cfg = load_config()
    smap = cfg.servo_map()
    ctl = Controller(cfg.robot_geometry(), cfg.gait_params(), smap, dt_s=0.02)
    ctl.present = ctl.sit_angles
    bus = BusState(present_units={i: 512 for i in smap.ids})
    stats = LoopStats(ticks=1, last_period_ns=cfg.period_ns)
    now = 0
    ctl.submit(g.parse("stand"), now)
    for _ in range(100):
        now += cfg.period_ns
        ctl.tick(now)
    ctl.submit(g.parse("forward 500cm"), now)
    times = []
    for _ in range(n):
        now += cfg.period_ns
        t0 = time.perf_counter_ns()
        out = ctl.tick(now)
        # What the tick does on its thread: the snapshot; the writer builds the records.
        records.tick_snapshot(now, out, stats, bus, smap, period_ns=cfg.period_ns, dropped=0,
                              servos_due=False)
        times.append(time.perf_counter_ns() - t0)
    return {"hot_us_p50": _q(times, 0.5), "hot_us_p99": _q(times, 0.99)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="of walking")
    ap.add_argument("--telemetry", choices=("on", "off"), default="on")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--hot", action="store_true")
    ap.add_argument("--breakdown", action="store_true", help="time the tick's parts")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    r = measure(a.seconds, a.telemetry == "on", a.profile, a.breakdown)
    if a.hot:
        r.update(hot())
    if a.json:
        print(json.dumps({k: v for k, v in r.items() if k != "profile"}, indent=2))
        return 0
    print(f"one tick of the daemon walking on loopback, telemetry {a.telemetry}, "
          f"{a.seconds:g} s ({r['ticks']} ticks)")
    print("| tick | p50 | p99 |")
    print("|---|---|---|")
    print(f"| wall (compute_us) | {r['wall_us_p50']:.0f} us | {r['wall_us_p99']:.0f} us |")
    print(f"| CPU of the loop's thread | {r['cpu_us_p50']:.0f} us | {r['cpu_us_p99']:.0f} us |")
    print(f"| wake-up, deadline to the tick's start | {r['wake_us_p50']:.0f} us | "
          f"{r['wake_us_p99']:.0f} us |")
    print(f"| goals' latency, deadline to the SYNC_WRITE written | {r['goals_us_p50']:.0f} us | "
          f"{r['goals_us_p99']:.0f} us |")
    for name, us in r.get("breakdown_us_p50", {}).items():
        print(f"| part: {name} (p50) | {us:.1f} us | |")
    for name, us in r.get("after_tick_us_p50", {}).items():
        print(f"| goals' latency, part: {name} (p50) | {us:.1f} us | |")
    if "proxy_us_p50" in r:
        print(f"| the breakdown's own cost: one proxy, {len(PARTS)} a tick (p50) | "
              f"{r['proxy_us_p50']:.1f} us | |")
    if a.hot:
        print(f"| warm, back to back (controller + records' snapshot) | {r['hot_us_p50']:.1f} us | "
              f"{r['hot_us_p99']:.1f} us |")
    if a.profile:
        print(r["profile"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
