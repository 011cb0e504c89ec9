"""bench/bench_tick.py ``--breakdown`` times the real ``Daemon._tick`` by timing proxies on the
calls it makes (issue 10: it was an instrumented copy of the tick, which could drift). Here:
the calls ``_tick`` makes while walking (seen with ``sys.setprofile``, the tick's own frame
only) are exactly the breakdown's parts and its named rest, so a call added to the tick or
a part gone from it fails; each proxy is called once a walking tick, and uninstalling puts
the daemon back as it was. A daemon on a FakeClock with Zenoh on 127.0.0.1 (the telemetry
hand-over is a part), the loopback servos on a real pty."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import FrameType, ModuleType
from typing import Any

from _daemon import QUICK_POSTURES, Driven, driven, quiet_config

from trotd.daemon import records
from trotd.daemon.app import Daemon
from trotd.daemon.safety import Mode
from trotd.telemetry.testing import free_port

BENCH = Path(__file__).resolve().parent.parent / "bench" / "bench_tick.py"
WALKING_TICKS = 10


def _bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_tick_under_test", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _config(tmp_path: Path) -> Any:
    return quiet_config(tmp_path, QUICK_POSTURES, "telemetry.zenoh.enabled=true",
                        f"telemetry.zenoh.listen=['tcp/127.0.0.1:{free_port()}']")


async def _walking(d: Driven) -> None:
    daemon = d.daemon
    assert (await daemon.handle_command("stand", "test"))["ok"]
    await d.ticks_until(lambda: daemon.controller.settled)
    assert (await daemon.handle_command("forward 20cm", "test"))["ok"]
    await d.ticks_until(lambda: daemon.controller.mode is Mode.WALKING)


def _part_names(bench: ModuleType, daemon: Daemon) -> set[str]:
    """The qualified names of the functions the breakdown's parts time."""
    names = set()
    for _name, where, attr in bench.PARTS:
        owner = records if where == "records" else getattr(daemon, where)
        names.add(getattr(owner, attr).__qualname__)
    return names


async def test_the_breakdowns_parts_and_rest_are_the_calls_the_tick_makes(
        tmp_path: Path) -> None:
    bench = _bench()
    tick_code = Daemon._tick.__code__
    called: list[str] = []

    def profile(frame: FrameType, event: str, arg: Any) -> None:
        caller = frame.f_back if event == "call" else frame
        if caller is None or caller.f_code is not tick_code:
            return
        if event == "call":
            called.append(frame.f_code.co_qualname)
        elif event == "c_call":
            called.append(getattr(arg, "__qualname__", repr(arg)))

    async with driven(_config(tmp_path)) as d:
        await _walking(d)
        per_tick: list[set[str]] = []
        for _ in range(WALKING_TICKS):
            assert d.daemon.controller.mode is Mode.WALKING
            called.clear()
            sys.setprofile(profile)
            try:
                await d.tick()
            finally:
                sys.setprofile(None)
            per_tick.append(set(called))
        parts = _part_names(bench, d.daemon)
    assert parts == {"Controller.tracking_fault", "Senses.snapshot", "Controller.tick",
                     "BusWorker.post", "tick_snapshot", "Telemetry.hand_over"}
    for seen in per_tick:
        assert parts <= seen, f"a part the tick no longer calls: {sorted(parts - seen)}"
        extra = seen - parts - bench.REST
        assert not extra, f"the tick calls what the breakdown does not name: {sorted(extra)}"


async def test_each_proxy_is_called_once_a_walking_tick_and_uninstall_restores(
        tmp_path: Path) -> None:
    bench = _bench()
    async with driven(_config(tmp_path)) as d:
        daemon = d.daemon
        await _walking(d)
        split = bench.Breakdown(daemon)
        before = records.tick_snapshot
        split.install()
        try:
            for _ in range(WALKING_TICKS):
                split.begin()
                await d.tick()
                assert split.calls[:len(bench.PARTS)] == [1] * len(bench.PARTS)
                assert all(ns > 0 for ns in split.parts())
        finally:
            split.uninstall()
        assert records.tick_snapshot is before
        for _name, where, attr in bench.PARTS:
            if where != "records":
                assert attr not in vars(getattr(daemon, where))  # the class's method again
        assert bench.SECTIONS[-1].startswith("the rest")
        assert len(bench.SECTIONS) == len(bench.PARTS) + 1


def test_the_bench_sees_every_walking_ticks_goals_go_out_after_its_wake_up() -> None:
    # A short real run of the bench itself (real time: lower bounds only). The walking
    # ticks' SYNC_WRITEs are seen through the bus task's hook (all of them but a tick whose
    # goals a later tick's replaced before the bus task had its turn: a loaded machine), each
    # written after its tick woke (per tick, so the p50 too), the parts after the tick > 0.
    r = _bench().measure(1.0, telemetry=True, profile=False, breakdown=True)
    assert r["ticks"] > 10
    assert r["ticks"] // 2 < r["goals_ticks"] <= r["ticks"]
    assert r["goals_us_p50"] >= r["wake_us_p50"] > 0
    assert r["goals_us_p99"] >= r["goals_us_p50"]
    assert all(us > 0 for us in r["after_tick_us_p50"].values())
    assert set(r["breakdown_us_p50"]) == set(_bench().SECTIONS)
