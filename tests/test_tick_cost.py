"""The tick's short cuts (issue 10: the tick's cost) give what the long way gives, to the bit:
the controller's goal units against ``ServoMap.goals``, the records' present angles against
``ServoMap.angles``, and the tick's records against ``tick_records`` without the short cuts."""

from __future__ import annotations

import math
import re
from dataclasses import replace

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trotd.daemon import grammar as g
from trotd.daemon import records
from trotd.daemon.bus_task import BusState, ServoHealth
from trotd.daemon.clock import LoopStats
from trotd.daemon.config import load_config
from trotd.daemon.controller import Controller, GoalUnits
from trotd.daemon.safety import Mode
from trotd.drivers.dynamixel.calibration import AX12_CENTRE_UNITS, UNITS_PER_RAD
from trotd.drivers.errors import ServoLimitError
from trotd.gait import kinematics

CFG = load_config()
MAP = CFG.servo_map()
# A map with mixed directions, odd centres and narrow limits, so every branch is met.
ODD = replace(MAP, joints=tuple(
    replace(j, direction=-j.direction if i % 2 else j.direction, centre_deg=j.centre_deg + 7.3 * i,
            min_units=300 + i, max_units=700 - i)
    for i, j in enumerate(MAP.joints)))

angles = st.floats(min_value=-4.0, max_value=4.0, allow_nan=False)
poses = st.tuples(*[st.tuples(angles, angles, angles)] * 4)


@pytest.mark.parametrize("servo_map", [MAP, ODD], ids=["default", "odd"])
@settings(max_examples=300, deadline=None)
@given(pose=poses)
def test_goal_units_are_the_servo_maps_goals_or_its_error(servo_map, pose) -> None:  # type: ignore[no-untyped-def]
    fast = GoalUnits(servo_map)
    try:
        expected = servo_map.goals(pose)
    except ServoLimitError as e:
        with pytest.raises(ServoLimitError) as got:
            fast(pose)
        assert str(got.value) == str(e)
    else:
        assert fast(pose) == expected
        assert list(fast(pose)) == list(expected)  # the same order of ids too


def test_goal_units_refuse_what_the_servo_map_refuses() -> None:
    for bad in (math.nan, math.inf):
        pose = ((bad, 0.0, 0.0),) + ((0.0, 0.0, 0.0),) * 3
        with pytest.raises((ValueError, OverflowError)) as slow:
            MAP.goals(pose)
        with pytest.raises(slow.type):
            GoalUnits(MAP)(pose)


@pytest.mark.parametrize("servo_map", [MAP, ODD], ids=["default", "odd"])
def test_present_angles_are_the_servo_maps_for_every_unit(servo_map) -> None:  # type: ignore[no-untyped-def]
    table = records.PresentAngles(servo_map)
    ids = servo_map.ids
    for u in [*range(0, 1024), -1, 1024, 5000]:
        units = {sid: (u + 37 * k) % 1024 if 0 <= u < 1024 else u for k, sid in enumerate(ids)}
        assert table(units) == servo_map.angles(units)
    partial = {sid: 512 for sid in ids[::2]}
    assert table(partial) == servo_map.angles(partial)
    assert table({}) == servo_map.angles({})


def test_the_ticks_records_are_the_same_with_and_without_the_short_cuts() -> None:
    ctl = Controller(CFG.robot_geometry(), CFG.gait_params(), MAP, dt_s=0.02)
    ctl.present = ctl.sit_angles
    bus = BusState(present_units={sid: 400 + 3 * sid for sid in MAP.ids})
    stats = LoopStats(ticks=7, last_period_ns=20_100_000, last_compute_ns=123_000)
    table = records.PresentAngles(MAP)
    now = 0
    ctl.submit(g.parse("stand"), now)
    ctl.submit(g.parse("forward 20cm"), now)
    for _ in range(120):
        now += 20_000_000
        out = ctl.tick(now)
        slow = records.tick_records(now, out, stats, bus, MAP, period_ns=20_000_000, dropped=3,
                                    servos_due=False)
        fast = records.tick_records(now, out, stats, bus, MAP, period_ns=20_000_000, dropped=3,
                                    servos_due=False, table=table,
                                    present=table(bus.present_units))
        assert fast == slow


def test_a_ticks_snapshot_gives_its_records_after_the_loop_has_moved_on() -> None:
    """The writer thread builds the tick's records later (records.snapshot_records): what the
    bus task and the loop change meanwhile must not show in them."""
    ctl = Controller(CFG.robot_geometry(), CFG.gait_params(), MAP, dt_s=0.02)
    ctl.present = ctl.sit_angles
    table = records.PresentAngles(MAP)
    now = 0
    ctl.submit(g.parse("stand"), now)
    for n in range(60):  # standing up (goals), then torque off (no goals: what is held)
        now += 20_000_000
        if n == 40:
            ctl.submit(g.parse("torque off"), now)
        out = ctl.tick(now)
        bus = BusState(present_units={sid: 400 + 3 * sid + n for sid in MAP.ids},
                       goal_units={sid: 500 + sid for sid in MAP.ids} if n % 2 else {},
                       health={sid: ServoHealth(comm_errors=n) for sid in MAP.ids})
        stats = LoopStats(ticks=n, last_period_ns=20_000_000 + n, last_compute_ns=100_000 + n)
        due = n % 10 == 0
        expected = records.tick_records(now, out, stats, bus, MAP, period_ns=20_000_000,
                                        dropped=n, servos_due=due)
        snapshot = records.tick_snapshot(now, out, stats, bus, MAP, period_ns=20_000_000,
                                         dropped=n, servos_due=due, table=table)
        bus.present_units.update({sid: 1 for sid in MAP.ids})
        bus.goal_units.update({sid: 2 for sid in MAP.ids})
        bus.errors += 1
        bus.health[MAP.ids[0]].comm_errors += 1
        bus.last_bus_s += 1.0
        stats.ticks += 1
        stats.overruns += 1
        stats.last_period_ns += 1
        got = records.snapshot_records(snapshot)
        assert got == expected
        assert len(got) == records.tick_records_count(out, due)


@pytest.mark.parametrize("servo_map", [MAP, ODD], ids=["default", "odd"])
def test_goal_units_at_every_rounding_tie(servo_map) -> None:  # type: ignore[no-untyped-def]
    """The folded scale (``(a - centre) * (direction * UNITS_PER_RAD)``) against ``to_units``
    where a difference of one ulp decides the unit: each joint at the angle of every half
    unit of its range, and one ulp either side of it."""
    fast = GoalUnits(servo_map)
    rest = [[math.radians(j.centre_deg) for j in servo_map.joints[i:i + 3]]
            for i in range(0, 12, 3)]
    checked = 0
    for k, j in enumerate(servo_map.joints):
        c, d = math.radians(j.centre_deg), j.direction
        for n in range(j.min_units, j.max_units + 1):
            tie = c + (n + 0.5 - AX12_CENTRE_UNITS) / (d * UNITS_PER_RAD)
            for a in (math.nextafter(tie, -math.inf), tie, math.nextafter(tie, math.inf)):
                pose = [list(leg) for leg in rest]
                pose[k // 3][k % 3] = a
                try:
                    expected = servo_map.goals(pose)
                except ServoLimitError as e:
                    with pytest.raises(ServoLimitError, match=re.escape(str(e))):
                        fast(pose)
                    continue
                assert fast(pose) == expected
                checked += 1
    assert checked > 12 * 500 * 2


def test_goal_units_of_a_map_with_another_direction_go_the_long_way() -> None:
    """A direction other than +-1 (the config refuses it; a ServoMap need not): the scale is
    not folded, the units are the map's."""
    odd = replace(MAP, joints=tuple(replace(j, direction=2 if i == 4 else j.direction)
                                    for i, j in enumerate(MAP.joints)))
    fast = GoalUnits(odd)
    for t in range(-50, 51):
        pose = tuple(tuple(0.01 * t * (1 + i) + 0.003 * k for k in range(3)) for i in range(4))
        try:
            expected = odd.goals(pose)
        except ServoLimitError:
            with pytest.raises(ServoLimitError):
                fast(pose)
        else:
            assert fast(pose) == expected


def _tracking_fault_before(ctl: Controller, off: dict[int, int], tracking, now_ns: int):  # type: ignore[no-untyped-def]
    """Controller.tracking_fault as it was before its short cut (issue 10), with ``off`` for
    the controller's ``_off_track``: the reference."""
    bound = ctl.tracking_error_units
    worst = None
    for sid, (error_units, stamp_ns, closing) in tracking.items():
        if error_units <= bound or closing:
            if off:
                off.pop(sid, None)
            continue
        since = off.setdefault(sid, stamp_ns)
        if now_ns - since >= ctl.tracking_error_ns and (worst is None or error_units > worst[0]):
            worst = (error_units, sid, since)
    if worst is None:
        return None
    error_units, sid, since = worst
    return (f"{ctl._servo_name(sid)} is {error_units * 300.0 / 1023.0:.0f} deg from its goal "
            f"for {(now_ns - since) / 1e9:.1f} s: it does not follow (limp after an alarm "
            "shutdown, blocked, or a slipped horn?)", sid)


# Errors in units (the default bound is 20 deg: 68.2 units), the values either side of it
# most often.
errors = st.one_of(st.sampled_from([0, 3, 67, 68, 69, 70]), st.integers(0, 140))
reads = st.lists(st.tuples(st.sampled_from(MAP.ids), errors, st.booleans()), max_size=14)


def _compare_tracking(steps) -> int:  # type: ignore[no-untyped-def]
    """Tick by tick against the reference: the same answers and the same servos counted off.
    Returns how many ticks answered a fault."""
    ctl = Controller(CFG.robot_geometry(), CFG.gait_params(), MAP, dt_s=0.02)
    bus = BusState(present_units={sid: 512 for sid in MAP.ids})
    ctl.bus = bus
    ctl.mode = Mode.WALKING
    off: dict[int, int] = {}
    now = 0
    faults = 0
    for batch, clear, dt in steps:
        now += dt
        if clear:
            bus.tracking.clear()
        for sid, error, closing in batch:
            bus.tracking[sid] = (error, now, closing)
        expected = _tracking_fault_before(ctl, off, dict(bus.tracking), now)
        assert ctl.tracking_fault(now) == expected
        assert ctl._off_track == off
        assert list(ctl._off_track) == list(off)
        faults += expected is not None
    return faults


@settings(max_examples=200, deadline=None)
@given(steps=st.lists(st.tuples(reads, st.booleans(), st.integers(0, 400_000_000)),
                      min_size=1, max_size=40))
def test_tracking_fault_is_what_it_was_before_its_short_cut(steps) -> None:  # type: ignore[no-untyped-def]
    """Whatever the bus reads: errors either side of the bound, closing or not, servos read
    or dropped."""
    _compare_tracking(steps)


def test_tracking_fault_as_before_through_each_case() -> None:
    """One run that meets each case for certain: all within the bound (68.2 units), one just
    past it (69) until it faults, one far but closing, back within, the reads dropped."""
    assert _compare_tracking([
        ([(1, 3, False), (2, 68, False)], False, 20_000_000),
        ([(2, 69, False)], False, 20_000_000),
        ([(2, 69, False), (3, 120, True)], False, 300_000_000),
        ([(2, 69, False)], False, 300_000_000),
        ([(2, 3, False)], False, 20_000_000),
        ([(4, 90, False)], True, 20_000_000),
        ([(4, 90, False)], False, 600_000_000)]) == 2


def test_standing_ticks_reuse_the_ik_and_goals_but_not_across_a_new_servo_map() -> None:
    """Standing, the tick gives the same goals as the long way (IK of the feet, the map's
    goals), each tick its own dict (a change to one is not in the next); a servo map set
    meanwhile is the one the next goals come from."""
    ctl = Controller(CFG.robot_geometry(), CFG.gait_params(), MAP, dt_s=0.02)
    ctl.present = ctl.sit_angles
    now = 0
    ctl.submit(g.parse("stand"), now)
    for _ in range(100):
        now += 20_000_000
        out = ctl.tick(now)
    assert ctl.mode is Mode.STANDING and out.activity.value == "standing"
    seen = []
    for _ in range(3):
        now += 20_000_000
        out = ctl.tick(now)
        assert out.feet is not None and out.goals is not None
        assert out.angles == kinematics.inverse(out.feet, ctl.robot)
        assert out.goals == MAP.goals(out.angles)
        seen.append(out.goals)
        out.goals[MAP.ids[0]] = -1  # type: ignore[index]
    assert len({id(x) for x in seen}) == 3
    shifted = replace(MAP, joints=tuple(replace(j, centre_deg=j.centre_deg + 1.0)
                                        for j in MAP.joints))
    ctl.servo_map = shifted
    now += 20_000_000
    out = ctl.tick(now)
    assert out.angles is not None
    assert out.goals == shifted.goals(out.angles) != MAP.goals(out.angles)
