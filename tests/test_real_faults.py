"""Issue 9's faults of a real robot, each shown by the emulator, against the real daemon.

1. An alarm shutdown leaves a servo limp (Torque Limit 0; ROBOTIS e-manual, AX-12A Alarm
   Shutdown and Torque Limit): bring-up names a servo found so and starts in FAULT; a joint
   that stops following its goal is a FAULT naming it; ``reset`` re-arms it and says so.
2. The error byte of every status: an overload is noticed at the servo's next position READ.
3. The USB adapter unplugged mid-stride and replugged behind the same symlink: FAULT all
   along, bring-up again, nothing sent until ``reset`` and ``stand``, then it walks.
7. The ``joints`` topic with torque off: before ``stand`` and after ``estop``, goals null,
   present positions following a horn moved by hand.

And in every scenario: no goal outside a servo's limits is ever sent (``GoalWatch`` sees every
SYNC_WRITE the emulator receives). Waits are bounded: real-time ones by a count of polls
(hang bounds only), fake-clock ones by ticks.
"""

from __future__ import annotations

import asyncio
import io
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from _daemon import POLL_S, QUICK_POSTURES, QUIET, GoalWatch, driven, poll, quiet_config, running

from trotd.daemon import grammar as g
from trotd.daemon.app import Daemon
from trotd.daemon.config import load_config
from trotd.daemon.safety import Mode
from trotd.drivers.dynamixel import protocol as p
from trotd.drivers.loopback.servos import ServoEmulator
from trotd.telemetry.mcap_read import read_messages

FAULT_SERVO = 5  # front_right.femur


async def _command(daemon: Daemon, text: str) -> dict[str, Any]:
    answer = await daemon.handle_command(text, "test")
    assert answer["ok"], answer
    return answer


def _emu(daemon: Daemon) -> ServoEmulator:
    emu = daemon.backend.servos
    assert emu is not None
    return emu


def _walking_mid_stride(daemon: Daemon) -> Callable[[], bool]:
    ctl = daemon.controller
    return lambda: ctl.mode is Mode.WALKING and ctl.gait.progress > 0.05


# --- 1. alarm shutdown: limp ----------------------------------------------------------------


def test_the_issues_reproduction_ends_in_fault_naming_servo_5(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # Servo 5 at Torque Limit 0 before the daemon starts (the ROBOTIS SDK wrote it), then the
    # issue's script: every command "done", exit 0, servo 5 never moving, before the fix.
    cfg = quiet_config(tmp_path)
    watch = GoalWatch()
    daemon = Daemon(cfg, out=io.StringIO(),
                    servo_options={"torque_limits": {FAULT_SERVO: 0}, "on_instruction": watch})
    code = asyncio.run(daemon.run(g.parse_script("stand; forward 5cm; sit"), None))
    err = capsys.readouterr().err
    assert code == 1
    assert daemon.controller.mode is Mode.FAULT
    assert "servo 5 (front_right.femur): Torque Limit 0" in (daemon.controller.fault or "")
    assert "fault: servo 5 (front_right.femur): Torque Limit 0" in err
    assert "stand: refused: stand: in FAULT: reset first" in err
    assert watch.goals == []  # nothing was sent to a robot with a limp servo
    emu = _emu(daemon)
    assert all(emu.register(sid, p.TORQUE_ENABLE) == 0 for sid in daemon.servo_map.ids)


async def test_a_joint_that_stops_following_mid_stride_is_a_fault_naming_it(
        tmp_path: Path) -> None:
    # Torque Limit written 0 by something else mid-stride: no error bit, no alarm; only the
    # joint not following its goal shows it.
    cfg = quiet_config(tmp_path, QUICK_POSTURES)
    watch = GoalWatch()
    daemon = Daemon(cfg, out=io.StringIO(), servo_options={"on_instruction": watch})
    ctl = daemon.controller
    emu = _emu(daemon)
    async with running(daemon):
        await _command(daemon, "stand")
        await _command(daemon, "forward 10cm")
        await poll(_walking_mid_stride(daemon), "walking")
        assert ctl.mode is Mode.WALKING
        emu.set_torque_limit(FAULT_SERVO, 0)
        # The rest of the walk: servo 5 stuck within the femur's small swing (a real limp leg
        # would sag; this one holds still), then the sit asks it to move 32 deg.
        await poll(lambda: ctl.settled or ctl.mode is Mode.FAULT, "the walk ended")
        if ctl.mode is not Mode.FAULT:
            await _command(daemon, "sit")
        t0 = daemon.clock.now_ns()
        await poll(lambda: ctl.mode is Mode.FAULT, "the tracking fault")
        took_s = (daemon.clock.now_ns() - t0) / 1e9
        assert ctl.fault is not None and ctl.fault.startswith(
            "servo: servo 5 (front_right.femur) is ")
        assert "deg from its goal" in ctl.fault and "does not follow" in ctl.fault
        # Not before the bound: 0.5 s past 20 deg (the sit needs a while to get that far).
        assert took_s >= cfg.control.tracking_error_s
        assert ctl.activity.value == "fault"
        # Every other joint followed: a healthy walk and sit do not trip it.
        assert daemon.worker is not None
        assert all(sid == FAULT_SERVO or (err * 300 / 1023) < cfg.control.tracking_error_deg
                   for sid, (err, _t, _c) in daemon.worker.state.tracking.items())
    watch.assert_within_limits(cfg)


async def test_reset_after_an_overload_mid_stride_re_arms_servo_5_and_stand_moves_it(
        tmp_path: Path) -> None:
    cfg = quiet_config(tmp_path, QUICK_POSTURES)
    watch = GoalWatch()
    out = io.StringIO()
    daemon = Daemon(cfg, out=out, servo_options={"on_instruction": watch})
    ctl = daemon.controller
    emu = _emu(daemon)
    async with running(daemon):
        await _command(daemon, "stand")
        await _command(daemon, "forward 40cm")
        await poll(_walking_mid_stride(daemon), "walking")
        emu.alarm(FAULT_SERVO, "overload")
        assert emu.register(FAULT_SERVO, p.TORQUE_LIMIT) == 0  # limp, as the manual says
        await poll(lambda: ctl.mode is Mode.FAULT, "the overload fault")
        assert "servo 5 (front_right.femur): overload" in (ctl.fault or "")
        answer = await _command(daemon, "reset")
        assert "re-arming servo 5 (front_right.femur)" in answer["reply"]
        await poll(lambda: emu.register(FAULT_SERVO, p.TORQUE_LIMIT) != 0, "re-armed")
        assert emu.register(FAULT_SERVO, p.TORQUE_LIMIT) == emu.register(
            FAULT_SERVO, p.MAX_TORQUE)
        await poll(lambda: "reset: re-armed servo 5" in out.getvalue(), "said")
        assert ctl.mode is Mode.OFF
        # Moved by hand while limp, so standing up has to move it back.
        emu.set_position(FAULT_SERVO, 700)
        await poll(lambda: daemon.worker is not None
                    and daemon.worker.state.present_units.get(FAULT_SERVO) == 700, "read")
        await _command(daemon, "stand")
        await poll(lambda: ctl.settled and ctl.mode is Mode.STANDING, "standing")
        stand_goal = daemon.servo_map.goals(ctl.neutral_angles)[FAULT_SERVO]
        assert abs(emu.positions()[FAULT_SERVO] - stand_goal) <= 3  # it moved again
        await _command(daemon, "forward 5cm")
        await poll(lambda: ctl.settled and ctl.mode is Mode.STANDING, "walked")
        assert ctl.fault is None
    watch.assert_within_limits(cfg)


# --- 2. the error byte of every status --------------------------------------------------------


async def test_an_overload_is_a_fault_within_one_round_of_position_reads(tmp_path: Path) -> None:
    # Full state reads once a minute: before the fix only they looked at the error byte, so
    # the overload waited for servo 5's turn (up to a minute); now its next position READ says.
    cfg = quiet_config(tmp_path, QUICK_POSTURES, "servos.state_period_s=60")
    watch = GoalWatch()
    async with driven(cfg, on_instruction=watch) as d:
        ctl = d.daemon.controller
        assert (await d.daemon.handle_command("stand", "test"))["ok"]
        await d.ticks_until(lambda: ctl.settled)
        assert (await d.daemon.handle_command("forward 100cm", "test"))["ok"]
        await d.ticks_until(lambda: ctl.mode is Mode.WALKING and ctl.gait.progress > 0.02)
        _emu(d.daemon).raise_error(FAULT_SERVO, p.ERR_OVERLOAD)
        ticks = await d.ticks_until(lambda: ctl.mode is Mode.FAULT)
        # One servo's position READ a tick, twelve servos (plus the tick that was under way).
        round_ticks = math.ceil(12 / cfg.servos.reads_per_tick) + 1
        assert ticks <= round_ticks, ticks
        assert "servo 5 (front_right.femur): overload" in (ctl.fault or "")
        assert d.daemon.worker is not None
        state = d.daemon.worker.state
        assert state.health[FAULT_SERVO].error_bits & p.ERR_OVERLOAD
        assert FAULT_SERVO in state.limp_ids()
    watch.assert_within_limits(cfg)


# --- 7. joints while torque is off ------------------------------------------------------------


def _read_log(tmp: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The run's gait and joints records, in order."""
    logs = list(tmp.glob("*.mcap"))
    assert len(logs) == 1
    gaits: list[dict[str, Any]] = []
    joints: list[dict[str, Any]] = []
    topics = set()
    for m in read_messages(logs[0]):
        topics.add(m.topic)
        if m.topic == "gait":
            gaits.append(json.loads(m.data))
        elif m.topic == "joints":
            joints.append(json.loads(m.data))
    assert gaits and joints, topics
    return gaits, joints


async def test_joints_are_published_in_off_and_after_estop_with_null_goals(
        tmp_path: Path) -> None:
    cfg = quiet_config(tmp_path, QUICK_POSTURES, mcap=True)
    moved: dict[str, int] = {}
    async with driven(cfg) as d:
        emu = _emu(d.daemon)
        worker = d.daemon.worker
        assert worker is not None
        for _ in range(5):
            await d.tick()
        emu.set_position(2, 400)  # a horn turned by hand, torque off
        await d.ticks_until(lambda: worker.state.present_units.get(2) == 400, limit=100)
        for _ in range(3):
            await d.tick()
        assert (await d.daemon.handle_command("stand", "test"))["ok"]
        await d.ticks_until(lambda: d.daemon.controller.settled)
        assert (await d.daemon.handle_command("estop", "test"))["ok"]
        for _ in range(3):
            await d.tick()
        emu.set_position(2, 600)
        await d.ticks_until(lambda: worker.state.present_units.get(2) == 600, limit=100)
        for _ in range(3):
            await d.tick()
        moved["ticks"] = d.daemon.stats.ticks
    gaits, joints = _read_log(tmp_path)
    # One joints record a tick, in every mode.
    assert len(joints) == len(gaits) >= moved["ticks"] - 1
    modes = [r["mode"] for r in gaits]
    off = [j for j, r in zip(joints, gaits, strict=True) if r["mode"] == "OFF"]
    assert off and all(j["goal_units"] == [None] * 12 for j in off)
    assert all(j["goal_rad"] == [None] * 12 for j in off)
    first_stand = modes.index("STANDING")
    before = [j["present_units"][1] for j in joints[:first_stand]]
    after = [j["present_units"][1] for j in joints[first_stand:]
             if j["goal_units"] == [None] * 12]
    assert 400 in before  # moved by hand before stand: seen
    assert after and after[-1] == 600  # and after estop
    standing = [j for j, r in zip(joints, gaits, strict=True) if r["mode"] == "STANDING"]
    assert standing and all(None not in j["goal_units"] for j in standing)


# --- 3. the adapter drops out -----------------------------------------------------------------


@pytest.mark.parametrize("fault_action", ["hold", "torque_off"])
async def test_the_adapter_unplugged_mid_stride_faults_reopens_and_waits_for_reset(
        tmp_path: Path, fault_action: str) -> None:
    link = tmp_path / "usb-ROBOTIS_U2D2-if00-port0"
    cfg = quiet_config(tmp_path, QUICK_POSTURES, f"control.fault_action='{fault_action}'")
    watch = GoalWatch()
    out = io.StringIO()
    daemon = Daemon(cfg, out=out, servo_options={"on_instruction": watch,
                                                 "link_path": str(link)})
    assert daemon.backend.port == str(link)  # the daemon opens the link, not /dev/pts/N
    ctl = daemon.controller
    emu = _emu(daemon)
    async with running(daemon):
        worker = daemon.worker
        assert worker is not None
        await _command(daemon, "stand")
        await _command(daemon, "forward 40cm")
        await poll(_walking_mid_stride(daemon), "walking")
        emu.unplug_adapter()
        await poll(lambda: ctl.mode is Mode.FAULT, "the bus-lost fault")
        assert (ctl.fault or "").startswith("bus: bus lost: ")
        assert "torque must be assumed lost" in (ctl.fault or "")
        assert worker.state.lost is not None
        # Refused while the bus is away: nothing to re-arm, nothing to stand with.
        answer = await daemon.handle_command("reset", "test")
        assert not answer["ok"] and "the servo bus is lost" in answer["error"]
        for _ in range(30):  # a while unplugged: still FAULT, still lost
            await asyncio.sleep(POLL_S)
            assert ctl.mode is Mode.FAULT and worker.state.lost is not None
        goals_before, pings_before = watch.counts()
        torques_before = len(watch.torques_since(0))
        emu.replug_adapter()
        await poll(lambda: worker.state.lost is None, "reopened")
        assert worker.state.reconnects == 1
        # Bring-up ran again on the new pty: every servo pinged.
        assert set(watch.pings_since(pings_before)) >= set(daemon.servo_map.ids)
        await poll(lambda: "bus: back on " in out.getvalue(), "said")
        assert "FAULT until reset" in out.getvalue()
        for _ in range(50):  # never moves by itself after a reconnect
            await asyncio.sleep(POLL_S)
            assert ctl.mode is Mode.FAULT
        assert watch.goals_since(goals_before) == []
        # A re-enumeration without a brown-out: the servos kept holding the last goal.
        # "hold" leaves them so (cutting torque would drop the body); "torque_off" cuts it.
        torque = [emu.register(sid, p.TORQUE_ENABLE) for sid in daemon.servo_map.ids]
        if fault_action == "hold":
            assert watch.torques_since(torques_before) == [] and torque == [1] * 12
        else:
            assert watch.torques_since(torques_before) == [dict.fromkeys(range(1, 13), 0)]
            assert torque == [0] * 12
        refused = await daemon.handle_command("stand", "test")
        assert not refused["ok"] and "reset first" in refused["error"]
        assert watch.goals_since(goals_before) == []
        await _command(daemon, "reset")
        await _command(daemon, "stand")
        await poll(lambda: ctl.settled and ctl.mode is Mode.STANDING, "standing")
        x0 = ctl.gait.odometry.x_m
        await _command(daemon, "forward 5cm")
        await poll(lambda: ctl.settled and ctl.mode is Mode.STANDING, "walked")
        assert ctl.gait.odometry.x_m - x0 == pytest.approx(0.05, abs=1e-6)
        assert watch.goals_since(goals_before)  # goals went out again, after reset and stand
    watch.assert_within_limits(cfg)


async def test_a_servo_still_hot_is_not_re_armed_and_faults_again_until_it_cools(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # e-manual, Torque Limit: "Once error conditions are resolved and Torque Limit is changed
    # to the value other than 0, the motor can be operated again": not before.
    cfg = quiet_config(tmp_path)
    async with driven(cfg) as d:
        ctl = d.daemon.controller
        emu = _emu(d.daemon)
        emu.alarm(6, "overheating")
        await d.ticks_until(lambda: ctl.mode is Mode.FAULT, limit=50)
        assert "servo 6 (front_right.tibia): overheating" in (ctl.fault or "")
        answer = await d.daemon.handle_command("reset", "test")
        assert answer["ok"] and "re-arming servo 6 (front_right.tibia)" in answer["reply"]
        await d.ticks_until(lambda: "could not re-arm servo 6" in capsys.readouterr().err,
                            limit=50)
        assert emu.register(6, p.TORQUE_LIMIT) == 0
        # Still hot: its next READ says so, and it is a FAULT again.
        await d.ticks_until(lambda: ctl.mode is Mode.FAULT, limit=50)
        emu.set_temperature(6, 40)
        assert (await d.daemon.handle_command("reset", "test"))["ok"]
        await d.ticks_until(lambda: emu.register(6, p.TORQUE_LIMIT) != 0, limit=50)
        for _ in range(30):  # a round of READs and more: no fault this time
            await d.tick()
        assert ctl.mode is Mode.OFF and ctl.fault is None
        assert (await d.daemon.handle_command("stand", "test"))["ok"]


def test_the_tracking_bound_and_its_time_are_both_needed() -> None:
    from trotd.daemon.bus_task import BusState, ServoHealth
    from trotd.daemon.controller import Controller

    cfg = load_config()
    ctl = Controller(cfg.robot_geometry(), cfg.gait_params(), cfg.servo_map(), dt_s=0.02,
                     tracking_error_deg=20.0, tracking_error_s=0.5)
    state = BusState(health={i: ServoHealth() for i in cfg.servo_map().ids})
    ctl.bus = state
    ctl.present = ctl.sit_angles
    ms = 1_000_000
    state.tracking[3] = (200, 0, False)  # far off, but torque is off: not looked at
    assert ctl.tracking_fault(2000 * ms) is None
    assert ctl.submit(g.Stand(), 0).ok
    bound = math.ceil(20.0 * 1023 / 300)
    state.tracking[3] = (bound - 1, 0, False)  # within the bound, however long
    assert ctl.tracking_fault(5000 * ms) is None
    state.tracking[3] = (bound + 1, 100 * ms, False)  # past it: counted from this read
    assert ctl.tracking_fault(599 * ms) is None
    fault = ctl.tracking_fault(600 * ms)
    assert fault is not None and fault[1] == 3
    assert fault[0].startswith("servo 3 (front_left.tibia) is 21 deg from its goal for 0.5 s")
    state.tracking[3] = (0, 700 * ms, False)  # back on track: the clock starts again
    assert ctl.tracking_fault(700 * ms) is None
    state.tracking[3] = (bound + 1, 800 * ms, False)
    assert ctl.tracking_fault(1200 * ms) is None
    # Far, but moving toward its goal at every read: late, not lost.
    for t in range(900, 3000, 240):
        state.tracking[3] = (bound + 50, t * ms, True)
        assert ctl.tracking_fault(t * ms) is None
    state.tracking[3] = (bound + 50, 3000 * ms, False)  # stopped: counted from here
    assert ctl.tracking_fault(3499 * ms) is None
    assert ctl.tracking_fault(3500 * ms) is not None


def test_reset_is_refused_while_the_bus_is_lost_and_names_the_limp_servos() -> None:
    from trotd.daemon.bus_task import BusState, ServoHealth
    from trotd.daemon.controller import Controller

    cfg = load_config()
    ctl = Controller(cfg.robot_geometry(), cfg.gait_params(), cfg.servo_map(), dt_s=0.02)
    state = BusState(health={i: ServoHealth() for i in cfg.servo_map().ids})
    ctl.bus = state
    ctl.on_fault("bus", "bus lost: servos: /dev/x: device disconnected")
    state.lost = "servos: /dev/x: device disconnected"
    answer = ctl.submit(g.Reset(), 0)
    assert not answer.ok and "the servo bus is lost" in answer.text
    assert ctl.mode is Mode.FAULT and not state.rearm_requested
    state.lost = None
    state.torque_limits[5] = 0
    answer = ctl.submit(g.Reset(), 0)
    assert answer.ok and ctl.mode is Mode.OFF and state.rearm_requested
    assert answer.text == ("reset: OFF, torque off; re-arming servo 5 (front_right.femur) "
                           "(Torque Limit 0 -> Max Torque); stand to continue")


async def test_a_servo_found_at_torque_limit_0_is_re_armed_by_reset(tmp_path: Path) -> None:
    cfg = quiet_config(tmp_path, QUICK_POSTURES)
    async with driven(cfg, torque_limits={FAULT_SERVO: 0}) as d:
        ctl = d.daemon.controller
        emu = _emu(d.daemon)
        assert ctl.mode is Mode.FAULT  # from bring-up, before any tick
        refused = await d.daemon.handle_command("stand", "test")
        assert not refused["ok"] and "reset first" in refused["error"]
        answer = await d.daemon.handle_command("reset", "test")
        assert answer["ok"] and "re-arming servo 5 (front_right.femur)" in answer["reply"]
        await d.ticks_until(lambda: emu.register(FAULT_SERVO, p.TORQUE_LIMIT) == 1023, limit=20)
        assert (await d.daemon.handle_command("stand", "test"))["ok"]
        await d.ticks_until(lambda: ctl.settled)
        assert ctl.mode is Mode.STANDING and ctl.fault is None


def test_the_issues_reproduction_through_the_cli_on_the_serial_driver(tmp_path: Path) -> None:
    """As the issue tried it: emulated servos on a pty, servo 5 at Torque Limit 0, and
    ``trotd run --driver serial ... --script "stand; forward 5cm; sit"``."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parent.parent
    watch = GoalWatch()
    with ServoEmulator(range(1, 13), torque_limits={FAULT_SERVO: 0},
                       on_instruction=watch) as emu:
        r = subprocess.run(
            [sys.executable, "-m", "trotd", "run", *(f"--set={o}" for o in QUIET),
             "--set", 'servos.driver="serial"', "--set", f'servos.port="{emu.path}"',
             "--set", f"telemetry.mcap.dir='{tmp_path}'", "--script", "stand; forward 5cm; sit"],
            cwd=root, capture_output=True, text=True, timeout=120)
        assert r.returncode == 1, (r.stdout, r.stderr)
        assert "fault: servo 5 (front_right.femur): Torque Limit 0" in r.stderr
        assert "stand: refused" in r.stderr and "done" not in r.stdout
        assert watch.goals == []
        assert emu.register(FAULT_SERVO, p.TORQUE_LIMIT) == 0  # left for reset to re-arm
