"""The tick's records and the telemetry writer's wake-up (issue 10: the writer's wake-up off
the deadline-to-wire path). The tick hands its snapshot over without waking the writer
(``Telemetry.hand_over``); the bus task wakes it once the tick's SYNC_WRITE is out
(``BusWorker.after_goals``), the tick itself when the bus is lost, the next hand-over when
nobody did, and ``aclose()`` writes what is left. Checked: nothing is lost or left unpublished,
and the order holds, on the hub alone, on a daemon on a FakeClock (a tick at a time, so a
record left waiting shows) and on a daemon walking on real time with its MCAP log. Real Zenoh
on 127.0.0.1 (scouting off), real MCAP files, the loopback servos on a real pty. Waits on
real time are hang bounds only."""

from __future__ import annotations

import functools
import io
import json
from collections.abc import Sequence
from pathlib import Path

from _daemon import QUICK_POSTURES, Driven, driven, poll, quiet_config, running

from trotd.daemon.app import Daemon
from trotd.daemon.safety import Mode
from trotd.telemetry import schema
from trotd.telemetry.hub import Telemetry
from trotd.telemetry.mcap_log import McapReader
from trotd.telemetry.testing import free_port, hub_config, synthetic_walk


def _same(chunk: Sequence[object]) -> list[object]:
    return list(chunk)


def _zenoh_only(port: int, tmp_path: Path) -> Telemetry:
    # No MCAP: the writer then never wakes by itself for a flush, so a record nobody woke it
    # for stays in the buffer (and the test sees it).
    return Telemetry(hub_config(port, str(tmp_path), mcap={"enabled": False}))


def test_a_hand_over_queues_no_wake_up_and_wake_queues_one(tmp_path: Path) -> None:
    # Before start the writer does not run: the wake-ups queued are there to count.
    tel = _zenoh_only(free_port(), tmp_path)
    records = list(synthetic_walk(0.1))[:5]
    tel.hand_over(_same, tuple(records), len(records))
    assert tel._signal.qsize() == 0  # no syscall on the tick's path
    assert tel.stats()["pending"] == len(records)
    tel.wake()
    tel.wake()  # nothing more handed over: no second wake-up
    assert tel._signal.qsize() == 1
    tel.offer_later(_same, tuple(records), len(records))  # offer_later still wakes by itself
    assert tel._signal.qsize() == 1  # ... and the wake-up on its way serves it too
    assert tel.stats()["pending"] == 2 * len(records)


async def test_hand_overs_and_offers_reach_the_log_in_order(tmp_path: Path) -> None:
    records = list(synthetic_walk(1.0))
    tel = Telemetry(hub_config(free_port(), str(tmp_path)))
    await tel.start()
    i = 0
    woken = False
    while i < len(records):  # one offered, five handed over; every other group woken
        tel.offer(records[i])
        group = records[i + 1:i + 6]
        tel.hand_over(_same, tuple(group), len(group))
        if woken:
            tel.wake()
        woken = not woken
        i += 6
    await tel.aclose()
    assert tel.log_path is not None
    assert [m.data for m in McapReader(tel.log_path)] == [schema.to_json(r) for r in records]
    assert tel.dropped == 0


async def test_a_hand_over_nobody_woke_for_goes_out_with_the_next(tmp_path: Path) -> None:
    tel = _zenoh_only(free_port(), tmp_path)
    await tel.start()
    try:
        first = list(synthetic_walk(0.1))[:4]
        tel.hand_over(_same, tuple(first), len(first))
        tel.hand_over(_same, tuple(first[:1]), 1)  # wakes the writer for the first
        await poll(lambda: tel.stats()["published"] >= len(first), "the first hand-over sent")
        tel.wake()  # the second: by then drained with the first, or woken for here
        await poll(lambda: tel.stats()["published"] == len(first) + 1, "the second sent")
    finally:
        await tel.aclose()


def _telemetry_on(tmp_path: Path, *extra: str) -> list[str]:
    return ["telemetry.zenoh.enabled=true",
            f"telemetry.zenoh.listen=['tcp/127.0.0.1:{free_port()}']",
            f"telemetry.mcap.dir='{tmp_path}'", *extra]


def _drained(tel: Telemetry, published: int) -> bool:
    """Nothing left in the buffer and at least ``published`` records published."""
    stats = tel.stats()
    return bool(stats["pending"] == 0 and stats["published"] >= published)


async def _each_tick_published(d: Driven, ticks: int) -> None:
    """``ticks`` ticks, each one's records published before the next tick (pending drains)."""
    tel = d.daemon.telemetry
    assert tel is not None
    for _ in range(ticks):
        before = tel.stats()["published"]
        await d.tick()
        # Once the tick and its bus turn ran, no hand-over waits for a wake-up (the writer
        # might otherwise drain it by luck, with the next tick's wake-up before the append).
        assert not tel._held
        # The writer takes the records off the buffer before it counts them published:
        # wait for both (joints, gait, loop at least). Nobody woke it: this never holds.
        await poll(functools.partial(_drained, tel, before + 3), "the tick's records published")


async def test_every_tick_is_published_before_the_next_also_with_the_bus_lost(
        tmp_path: Path) -> None:
    # A FakeClock daemon with Zenoh and no MCAP: nothing but the wake-ups under test wakes the
    # writer, and nothing ticks between two ticks. Torque off, standing, then the adapter gone.
    cfg = quiet_config(tmp_path, *_telemetry_on(tmp_path), QUICK_POSTURES,
                       "telemetry.mcap.enabled=false")
    link = tmp_path / "usb-ROBOTIS_U2D2-if00-port0"
    async with driven(cfg, link_path=str(link)) as d:
        daemon = d.daemon
        worker, emu = daemon.worker, daemon.backend.servos
        assert worker is not None and emu is not None and daemon.telemetry is not None
        await _each_tick_published(d, 5)  # OFF: no goals, the bus task only reads
        assert (await daemon.handle_command("stand", "test"))["ok"]
        await _each_tick_published(d, 5)  # goals every tick
        emu.unplug_adapter()
        await d.ticks_until(lambda: worker.state.lost is not None, limit=50)
        assert daemon.controller.mode is Mode.FAULT
        await _each_tick_published(d, 5)  # no bus turn any more: the tick wakes the writer


async def test_a_walk_on_real_time_logs_and_publishes_every_tick_in_order(
        tmp_path: Path) -> None:
    cfg = quiet_config(tmp_path, *_telemetry_on(tmp_path), QUICK_POSTURES, mcap=True)
    daemon = Daemon(cfg, out=io.StringIO())
    async with running(daemon):
        assert (await daemon.handle_command("stand", "test"))["ok"]
        assert (await daemon.handle_command("forward 3cm", "test"))["ok"]
        ctl = daemon.controller
        await poll(lambda: ctl.mode is Mode.WALKING, "walking")
        await poll(lambda: ctl.settled and ctl.mode is Mode.STANDING, "walked")
    tel = daemon.telemetry
    assert tel is not None and tel.log_path is not None
    messages = list(McapReader(tel.log_path))
    loops = [json.loads(m.data) for m in messages if m.topic == "loop"]
    joints = [m for m in messages if m.topic == "joints"]
    ticks = daemon.stats.ticks
    assert ticks > 50
    # One loop and one joints record per tick, every tick, in the order of the ticks.
    assert [r["tick"] for r in loops] == list(range(ticks))
    assert len(joints) == ticks
    stamps = [m.log_time_ns for m in joints]
    assert stamps == sorted(stamps) and len(set(stamps)) == ticks
    # Every record recorded was published too (nothing left behind at the end).
    stats = tel.stats()
    assert stats["published"] == len(messages) and stats["dropped"] == 0
    assert stats["pending"] == 0


async def test_the_bus_turn_calls_after_goals_once_its_goals_are_written(
        tmp_path: Path) -> None:
    # The hook runs after the goals' SYNC_WRITE (goals_sent already counts it) and before the
    # turn's READs (more transactions come after it).
    cfg = quiet_config(tmp_path, QUICK_POSTURES)
    async with driven(cfg) as d:
        worker = d.daemon.worker
        assert worker is not None
        seen: list[tuple[int, int]] = []
        worker.after_goals = lambda: seen.append((worker.state.goals_sent,
                                                  worker.bus.stats.transactions))
        assert (await d.daemon.handle_command("stand", "test"))["ok"]
        for _ in range(5):
            sent, before = worker.state.goals_sent, worker.bus.stats.transactions
            await d.tick()
            goals_sent, at_hook = seen[-1]
            assert goals_sent == sent + 1
            assert before < at_hook < worker.bus.stats.transactions
