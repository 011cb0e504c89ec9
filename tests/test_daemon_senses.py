"""The daemon's senses and links, end to end on the loopback twins (issue 3's scenarios)."""

from __future__ import annotations

import asyncio
import contextlib
import io
import math
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import pytest
import serial
from _daemon import QUICK_POSTURES

from trotd.daemon.app import Daemon
from trotd.daemon.backends import TwinDevices
from trotd.daemon.config import load_config
from trotd.daemon.safety import Mode
from trotd.drivers.dynamixel import protocol as p
from trotd.drivers.loopback.cmps11 import Cmps11Emulator, Fault


async def until(cond: Callable[[], bool], within_s: float = 20.0, step: float = 0.01) -> None:
    """Wait for a condition of the running daemon (real time, real threads), bounded."""
    async with asyncio.timeout(within_s):
        while not cond():  # noqa: ASYNC110 - the state lives in the daemon and its threads
            await asyncio.sleep(step)


def printed(daemon: Daemon) -> str:
    """What the daemon has printed (``running`` gives it a StringIO)."""
    assert isinstance(daemon.out, io.StringIO)
    return daemon.out.getvalue()


@contextlib.asynccontextmanager
async def running(tmp_path: Path, *overrides: str) -> AsyncIterator[Daemon]:
    # Quick postures: no scenario here checks the pace of standing up or sitting down.
    cfg = load_config(None, ["telemetry.zenoh.enabled=false", QUICK_POSTURES,
                             f"telemetry.mcap.dir='{tmp_path}'", *overrides])
    daemon = Daemon(cfg, out=io.StringIO())
    task = asyncio.create_task(daemon.run(None, None))
    try:
        await until(lambda: daemon.stats.ticks > 5 or task.done())
        assert not task.done(), printed(daemon)
        yield daemon
    finally:
        daemon.request_shutdown()
        assert await asyncio.wait_for(task, 30) == 0


async def command(daemon: Daemon, text: str) -> dict:
    answer = await daemon.handle_command(text, "test")
    return answer


async def settled(daemon: Daemon, within_s: float = 60.0) -> None:
    await until(lambda: daemon.controller.settled and daemon.controller.mode is not Mode.WALKING,
                within_s)


def torque(daemon: Daemon) -> list[int]:
    servos = daemon.backend.servos
    assert servos is not None  # the loopback backend's emulated servos
    return [servos.register(i, p.TORQUE_ENABLE) for i in daemon.servo_map.ids]


async def test_a_line_typed_into_the_bluetooth_pty_walks_the_robot(tmp_path: Path) -> None:
    async with running(tmp_path) as d:
        assert d.senses.link_path is not None and d.senses.link_path.startswith("/dev/pts/")
        assert f"link: {d.senses.link_path}" in printed(d)
        person = serial.Serial(d.senses.link_path, 9600, timeout=5)
        try:
            loop = asyncio.get_running_loop()

            async def say(line: bytes) -> str:
                await loop.run_in_executor(None, person.write, line)
                return (await loop.run_in_executor(None, person.readline)).decode()

            reply = await say(b"stand\r\n")
            assert reply.startswith("ok: stand")
            await settled(d)
            reply = await say(b"FORWARD 10\n")  # case-insensitive, cm by default
            assert reply.startswith("ok: forward 10cm"), reply
            await settled(d)
            assert d.controller.gait.odometry.x_m == pytest.approx(0.10, abs=0.005)
            assert d.backend.world.pose().x_m == pytest.approx(0.10, abs=0.01)
            reply = await say(b"forward ten\n")
            assert reply.startswith("error: ") and "expected a distance" in reply
            reply = await say(b"\xff\xfe garbage\n")
            assert reply.startswith("error: ")
        finally:
            person.close()


async def test_forward_200cm_with_the_wall_20cm_ahead_stops_at_the_stop_distance(
        tmp_path: Path) -> None:
    # The HC-SR04 sits 6 cm ahead of the body centre: a wall at 26 cm is 20 cm from it.
    async with running(tmp_path, "loopback.wall_x_m=0.26", "obstacle.stop_distance_m=0.10") as d:
        assert (await command(d, "stand"))["ok"]
        await settled(d)
        assert d.backend.world.range_m() == pytest.approx(0.20, abs=0.002)
        assert (await command(d, "forward 200cm"))["ok"]
        await settled(d)
        ahead = d.backend.world.range_m()
        assert ahead is not None
        # Stopped with the feet placed, never inside the stop distance, and within one step.
        assert 0.10 - 0.003 <= ahead <= 0.10 + d.params.max_step_m
        assert d.controller.mode is Mode.STANDING
        assert "obstacle" in printed(d)
        assert d.controller.feet is not None
        flat = [v for foot in d.controller.feet for v in foot]
        assert flat == pytest.approx([v for foot in d.controller.neutral_feet for v in foot])
        # A forward command into the wall is refused, and nothing moves.
        before = d.controller.gait.odometry
        answer = await command(d, "forward 5cm")
        assert not answer["ok"] and "obstacle" in answer["error"]
        assert d.controller.gait.odometry == before
        assert (await command(d, "backward 5cm"))["ok"]  # backing away is fine


async def test_a_walk_with_no_follow_up_stops_within_the_deadman_time(tmp_path: Path) -> None:
    async with running(tmp_path, "loopback.wall=false") as d:
        assert (await command(d, "stand"))["ok"]
        await settled(d)
        t0 = asyncio.get_running_loop().time()
        ticks0 = d.stats.ticks
        assert (await command(d, "walk 0.05 0 0"))["ok"]
        await until(lambda: d.controller.mode is Mode.WALKING, 20)
        await until(lambda: d.controller.mode is Mode.STANDING, 30)  # bounds a hang only
        took = asyncio.get_running_loop().time() - t0
        ticks = d.stats.ticks - ticks0
        # deadman 0.5 s, then the half cycle under way and the closing half step. The deadman
        # runs on the daemon's (real) clock, so the wall time is its lower bound; the gait
        # advances a tick at a time and the loop never bursts, so a loaded machine only
        # lowers the tick count: the upper bound is in ticks, not in seconds.
        assert took >= 0.5
        period_s = d.cfg.period_ns / 1e9
        assert ticks <= (0.5 + 2 * d.params.half_cycle_s) / period_s + 5
        assert d.controller.gait.odometry.x_m > 0.005


async def test_estop_mid_stride_cuts_torque_on_every_servo_within_one_tick(
        tmp_path: Path) -> None:
    async with running(tmp_path, "loopback.wall=false") as d:
        assert (await command(d, "stand"))["ok"]
        await settled(d)
        assert (await command(d, "forward 100cm"))["ok"]
        await until(lambda: d.controller.mode is Mode.WALKING and
                    0.3 < d.controller.gait.half_fraction < 0.7)
        assert all(torque(d))
        ticks0 = d.stats.ticks
        assert (await command(d, "estop"))["ok"]
        await until(lambda: not any(torque(d)), within_s=20.0, step=0.001)
        # Within a tick, counted in ticks (a loaded machine stretches seconds, not ticks); a
        # stop would wait for the step boundary, half a cycle away. The slack is for the
        # emulator thread, which may wait for the CPU before it applies the write.
        assert d.stats.ticks - ticks0 <= 5
        assert d.controller.mode is Mode.OFF


async def test_a_silent_compass_is_reported_and_the_robot_keeps_standing(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    async with running(tmp_path) as d:
        assert (await command(d, "stand"))["ok"]
        await settled(d)
        devices = d.backend.devices
        assert isinstance(devices, TwinDevices)  # the loopback backend's twins
        compass = next(e for e in devices.emulators if isinstance(e, Cmps11Emulator))
        await until(lambda: d.senses.attitude is not None and d.senses.attitude.stats.ok)
        compass.fault = Fault.SILENT
        # (waits on the real clock are bounded against a hang only: the default 20 s)
        await until(lambda: d.senses.attitude is not None and not d.senses.attitude.stats.ok)
        await until(lambda: "attitude: not answering" in capsys.readouterr().err or
                    d.senses.health.get("attitude") is False)
        assert d.senses.health["attitude"] is False
        seen = d.senses.status()["attitude"]  # what `trotd status` shows of it
        assert seen["state"] == "not answering" and isinstance(seen["warning"], str)
        assert seen["warning"].startswith("not answering: ")
        await asyncio.sleep(0.5)  # standing on, no compass
        assert d.controller.mode is Mode.STANDING and all(torque(d))
        # and the robot still walks, open loop
        assert (await command(d, "forward 3cm"))["ok"]
        await settled(d)
        assert d.controller.gait.odometry.x_m == pytest.approx(0.03, abs=0.002)
        compass.fault = Fault.NONE
        await until(lambda: d.senses.health.get("attitude") is True)
        seen = d.senses.status()["attitude"]
        assert seen["state"] == "ok" and seen["warning"] is None
        assert isinstance(seen["timeouts"], int) and seen["timeouts"] > 0


async def test_heading_hold_brings_a_disturbed_walk_back_to_its_start_heading(
        tmp_path: Path) -> None:
    async with running(tmp_path, "loopback.wall=false") as d:
        assert (await command(d, "stand"))["ok"]
        await settled(d)
        start = d.backend.world.pose().yaw_rad
        # 30 cm after the kick: the hold has it back under 2 deg ~12 cm after it (since
        # b4bd77a, without the whole-cycle hold's overshoot: lowest -0.5 deg, 0.0 at the end).
        assert (await command(d, "forward 35cm"))["ok"]
        await until(lambda: d.controller.gait.odometry.x_m > 0.05)
        d.backend.world.inject_yaw(math.radians(10.0))  # a kick: 10 deg off course
        await settled(d, within_s=90)
        error = math.degrees(math.remainder(d.backend.world.pose().yaw_rad - start, math.tau))
        assert abs(error) < 2.0


async def test_heading_hold_off_leaves_the_disturbance(tmp_path: Path) -> None:
    async with running(tmp_path, "loopback.wall=false", "heading_hold.enabled=false") as d:
        assert (await command(d, "stand"))["ok"]
        await settled(d)
        # 15 cm after the kick: a hold would have brought it back under 2 deg by then.
        assert (await command(d, "forward 20cm"))["ok"]
        await until(lambda: d.controller.gait.odometry.x_m > 0.05)
        d.backend.world.inject_yaw(math.radians(10.0))
        await settled(d)
        assert math.degrees(d.backend.world.pose().yaw_rad) > 8.0


async def test_the_button_stands_and_a_long_press_is_estop(tmp_path: Path) -> None:
    async with running(tmp_path) as d:
        assert d.controller.mode is Mode.OFF
        d.backend.world.press_button(0.2)  # short: stand (the robot is off)
        await until(lambda: d.controller.mode is Mode.STANDING)
        await settled(d)
        assert all(torque(d))
        d.backend.world.press_button(2.0)  # long: estop, while still held
        await until(lambda: not any(torque(d)))  # bounded against a hang only
        assert d.controller.mode is Mode.OFF


def test_the_status_shows_each_senses_state_and_the_warning_said_until_it_ends() -> None:
    """The link's events as drivers/link.py gives them, through the daemon's senses: the
    stale half line's warning is in the status (the same text as stderr's line) until the
    next whole line; a lost link is "lost" until it opens again; a sense never configured is
    "off"."""
    from trotd.drivers.link import LinkEvent

    daemon = Daemon(load_config(None, ['servos.driver="sim"']), quiet=True)
    daemon.publish = lambda record: None  # type: ignore[method-assign,assignment]
    try:
        senses = daemon.senses
        senses.link = object()  # type: ignore[assignment]  # as Senses.open sets it
        assert senses.status()["link"] == {"state": "waiting", "warning": None}
        senses._link_event(LinkEvent("open", "/dev/rfcomm0"))
        assert senses.status()["link"] == {"state": "open", "warning": None}
        senses._link_event(LinkEvent("stale", "/dev/rfcomm0", "dropped an unfinished line"))
        assert senses.status()["link"] == {
            "state": "open", "warning": "/dev/rfcomm0: dropped an unfinished line"}
        senses._link_event(LinkEvent("resumed", "/dev/rfcomm0", "a whole line again"))
        assert senses.status()["link"]["warning"] is None
        senses._link_event(LinkEvent("lost", "/dev/rfcomm0", "EIO"))
        assert senses.status()["link"] == {"state": "lost",
                                           "warning": "/dev/rfcomm0 lost: EIO"}
        senses._link_event(LinkEvent("open", "/dev/rfcomm0"))
        assert senses.status()["link"] == {"state": "open", "warning": None}
        # Nothing opened (the daemon has not started): every sensor "off", none warned.
        for kind in ("attitude", "range", "button"):
            assert senses.status()[kind] == {"state": "off", "warning": None}
    finally:
        daemon.close()


def test_a_compass_that_could_not_open_says_answering_again_once_it_reads() -> None:
    """A CMPS11 that failed to open at start (retried in the background) and then reads:
    its warning ends ("ok: attitude: answering again") and the status no longer shows it,
    though its health was never False (no reading had failed yet)."""
    from trotd.drivers.cmps11 import AttitudeReading
    from trotd.drivers.polling import PollStats

    daemon = Daemon(load_config(None, ['servos.driver="sim"']), quiet=True)
    said: list[tuple[str, str, bool]] = []
    senses = daemon.senses
    senses._warn_out = lambda kind, text, active: said.append((kind, text, active))
    senses.compass = object()  # as Senses.open sets it before trying to open it
    try:
        senses._warn("attitude", "CMPS11 on /dev/i2c-1: no ACK (retrying in the background)",
                     True)
        assert senses.status()["attitude"] == {
            "state": "waiting", "warning": "CMPS11 on /dev/i2c-1: no ACK (retrying in the "
                                           "background)"}
        good = PollStats(polls=1, good=1, ok=True, age_ns=0)
        senses._attitude_sink(AttitudeReading(10.0, 0.0, 0.0, 5), good)
        senses._attitude_sink(AttitudeReading(10.0, 0.0, 0.0, 6), good)
        assert said[1:] == [("attitude", "answering again", False)]  # once
        seen = senses.status()["attitude"]
        assert seen["state"] == "ok" and seen["warning"] is None and seen["age_s"] == 0.0
    finally:
        daemon.close()
