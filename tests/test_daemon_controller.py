"""The controller, ticked by hand: commands, refusals that change nothing, stop, estop, faults."""

from __future__ import annotations

import math
from typing import Any

import pytest

from trotd.daemon import grammar as g
from trotd.daemon.config import load_config
from trotd.daemon.controller import Controller
from trotd.daemon.safety import Mode

PERIOD_NS = 20_000_000


def flat(nested) -> list[float]:  # type: ignore[no-untyped-def]
    return [v for item in nested for v in item]


@pytest.fixture
def ctl() -> Controller:
    Clock.t = 0
    cfg = load_config()
    c = Controller(cfg.robot_geometry(), cfg.gait_params(), cfg.servo_map(), dt_s=0.02,
                   queue_size=3, deadman_s=0.5)
    c.present = c.sit_angles
    return c


class Clock:
    t = 0


def run_until_settled(ctl: Controller, clock: type[Clock], limit: int = 3000) -> list:
    outs = []
    for _ in range(limit):
        clock.t += PERIOD_NS
        outs.append(ctl.tick(clock.t))
        if ctl.settled:
            return outs
    pytest.fail("never settled")


def stand(ctl: Controller) -> None:
    assert ctl.submit(g.Stand(), Clock.t).ok
    run_until_settled(ctl, Clock)
    assert ctl.mode is Mode.STANDING


def standing(**options: Any) -> Controller:
    """A controller on the default config with ``options``, stood up (Clock.t from 0)."""
    Clock.t = 0
    cfg = load_config()
    c = Controller(cfg.robot_geometry(), cfg.gait_params(), cfg.servo_map(), dt_s=0.02,
                   **options)
    c.present = c.sit_angles
    stand(c)
    return c


def snapshot(ctl: Controller) -> tuple:
    return (ctl.mode, ctl.activity, tuple(ctl.queue), ctl.gait, ctl.motion_text, ctl.fault)


def test_starts_off_and_moves_are_refused_without_changing_anything(ctl: Controller) -> None:
    before = snapshot(ctl)
    r = ctl.submit(g.parse("forward 10cm"), 0)
    assert not r.ok and "stand first" in r.text
    assert snapshot(ctl) == before
    assert ctl.tick(PERIOD_NS).goals is None  # OFF: nothing is sent


def test_stand_turns_torque_on_then_reaches_the_neutral_stance(ctl: Controller) -> None:
    assert ctl.submit(g.Stand(), 0).ok
    outs = run_until_settled(ctl, Clock)
    assert outs[0].torque is True
    assert all(o.torque is None for o in outs[1:])
    assert flat(ctl.angles) == pytest.approx(flat(ctl.neutral_angles))
    assert outs[-1].goals == ctl.servo_map.goals(ctl.neutral_angles)
    # posture_s at 50 Hz
    assert len(outs) == pytest.approx(ctl.params.posture_s / 0.02, abs=2)


def test_a_distance_motion_ends_exact_with_feet_placed(ctl: Controller) -> None:
    stand(ctl)
    assert ctl.submit(g.parse("left 7cm"), Clock.t).ok
    run_until_settled(ctl, Clock)
    x, y, yaw = ctl.gait.odometry.as_tuple()
    assert (x, y, yaw) == pytest.approx((0.0, 0.07, 0.0), abs=1e-9)
    assert flat(ctl.feet) == pytest.approx(flat(ctl.neutral_feet))
    assert ctl.mode is Mode.STANDING


def test_motions_queue_and_a_full_queue_is_refused(ctl: Controller) -> None:
    stand(ctl)
    for _ in range(3):
        assert ctl.submit(g.parse("forward 5cm"), Clock.t).ok
    before = snapshot(ctl)
    r = ctl.submit(g.parse("forward 5cm"), Clock.t)
    assert not r.ok and "queue full" in r.text
    assert snapshot(ctl) == before
    run_until_settled(ctl, Clock)
    assert ctl.gait.odometry.x_m == pytest.approx(0.15, abs=1e-9)


def test_stop_ends_at_a_step_boundary_with_feet_placed_and_clears_the_queue(
        ctl: Controller) -> None:
    stand(ctl)
    ctl.submit(g.parse("forward 100cm"), Clock.t)
    ctl.submit(g.parse("turn left 90"), Clock.t)
    for _ in range(37):  # mid-stride
        Clock.t += PERIOD_NS
        ctl.tick(Clock.t)
    assert ctl.mode is Mode.WALKING and 0 < ctl.gait.half_fraction < 1
    assert ctl.submit(g.Stop(), Clock.t).ok
    assert not ctl.queue
    run_until_settled(ctl, Clock)
    assert ctl.mode is Mode.STANDING
    assert flat(ctl.feet) == pytest.approx(flat(ctl.neutral_feet))
    assert ctl.gait.odometry.x_m < 0.2  # it did not walk the metre
    assert ctl.gait.odometry.yaw_rad == 0.0  # nor the queued turn


@pytest.mark.parametrize("when", ["off", "standing_up", "standing", "walking", "sitting"])
def test_estop_turns_torque_off_from_any_state_at_once(ctl: Controller, when: str) -> None:
    if when != "off":
        ctl.submit(g.Stand(), Clock.t)
        for _ in range(10):
            Clock.t += PERIOD_NS
            ctl.tick(Clock.t)
    if when in ("standing", "walking", "sitting"):
        run_until_settled(ctl, Clock)
    if when == "walking":
        ctl.submit(g.parse("forward 50cm"), Clock.t)
        for _ in range(13):
            Clock.t += PERIOD_NS
            ctl.tick(Clock.t)
    if when == "sitting":
        ctl.submit(g.Sit(), Clock.t)
        run_until_settled(ctl, Clock)
    assert ctl.submit(g.Estop(), Clock.t).ok
    out = ctl.tick(Clock.t + PERIOD_NS)
    assert out.torque is False and out.goals is None
    assert ctl.mode is Mode.OFF
    assert ctl.submit(g.parse("forward 5cm"), Clock.t).ok is False


def test_a_walk_stops_by_itself_after_the_deadman_time(ctl: Controller) -> None:
    stand(ctl)
    t0 = Clock.t
    assert ctl.submit(g.parse("walk 0.05 0 0"), Clock.t).ok
    outs = run_until_settled(ctl, Clock)
    assert ctl.mode is Mode.STANDING
    stopped_after_s = (Clock.t - t0) / 1e9
    # deadman 0.5 s, then at most the half cycle under way and a closing half step
    assert 0.5 < stopped_after_s <= 0.5 + 2 * ctl.params.half_cycle_s + 0.05
    assert flat(ctl.feet) == pytest.approx(flat(ctl.neutral_feet))
    assert any(o.swing != (False,) * 4 for o in outs)


def test_repeated_walks_keep_walking(ctl: Controller) -> None:
    stand(ctl)
    for i in range(100):  # 2 s of walk commands at 5 Hz
        if i % 10 == 0:
            assert ctl.submit(g.parse("walk 0.04 0 0"), Clock.t).ok
        Clock.t += PERIOD_NS
        ctl.tick(Clock.t)
        assert ctl.mode is Mode.WALKING
    assert ctl.gait.odometry.x_m > 0.04


def test_a_fault_holds_and_only_reset_leaves_it(ctl: Controller) -> None:
    stand(ctl)
    ctl.submit(g.parse("forward 50cm"), Clock.t)
    Clock.t += PERIOD_NS
    ctl.tick(Clock.t)
    ctl.on_fault("servo", "servo 4: overload")
    assert ctl.mode is Mode.FAULT and ctl.fault == "servo: servo 4: overload"
    out = ctl.tick(Clock.t + PERIOD_NS)
    assert out.goals is None and out.torque is None  # fault_action hold: nothing new sent
    for line in ("stand", "forward 5cm", "sit", "torque on"):
        r = ctl.submit(g.parse(line), Clock.t)
        assert not r.ok and "reset first" in r.text
    assert ctl.submit(g.Reset(), Clock.t).ok
    assert ctl.mode is Mode.OFF
    assert ctl.tick(Clock.t + 2 * PERIOD_NS).torque is False


def test_fault_action_torque_off(ctl: Controller) -> None:
    ctl.fault_action = "torque_off"
    stand(ctl)
    ctl.on_fault("loop", "overrun storm")
    assert ctl.tick(Clock.t + PERIOD_NS).torque is False


def test_an_out_of_range_goal_is_never_sent(ctl: Controller) -> None:
    from dataclasses import replace

    stand(ctl)
    # A servo whose configured range excludes the pose the gait is about to ask for.
    joints = list(ctl.servo_map.joints)
    joints[2] = replace(joints[2], max_units=joints[2].to_units(ctl.neutral_angles[0][2]) - 1,
                        min_units=0)
    ctl.servo_map = replace(ctl.servo_map, joints=tuple(joints))
    out = ctl.tick(Clock.t + PERIOD_NS)
    assert out.goals is None
    assert ctl.mode is Mode.FAULT and "front_left.tibia" in (ctl.fault or "")


def test_sit_from_standing_lowers_the_body_straight_down(ctl: Controller) -> None:
    stand(ctl)
    assert ctl.submit(g.Sit(), Clock.t).ok
    outs = run_until_settled(ctl, Clock)
    assert ctl.mode is Mode.SITTING
    for o in outs:
        for foot, neutral in zip(o.feet, ctl.neutral_feet, strict=True):
            assert foot[:2] == pytest.approx(neutral[:2], abs=1e-9)  # only z changes
    assert outs[-1].feet[0][2] == pytest.approx(-ctl.params.sit_height_m)


def test_status_reports_mode_and_odometry(ctl: Controller) -> None:
    stand(ctl)
    ctl.submit(g.parse("turn right 45"), Clock.t)
    run_until_settled(ctl, Clock)
    s = ctl.status()
    assert s["mode"] == "STANDING"
    odometry = s["odometry"]
    assert isinstance(odometry, dict)
    assert odometry["yaw_deg"] == pytest.approx(-45.0)
    assert math.isclose(ctl.gait.odometry.yaw_rad, -math.pi / 4, abs_tol=1e-9)
    r = ctl.submit(g.Status(), Clock.t)
    assert r.ok and "STANDING" in r.text and "yaw -45.0 deg" in r.text


@pytest.mark.parametrize(("text", "forward"), [
    ("forward 50cm", True), ("forward 50cm by steps", True), ("walk 0.04 0 0", True),
    ("walk 0.04 0.01 0.1", True), ("backward 20cm", False), ("left 10cm", False),
    ("turn left 45", False), ("walk 0 0 0.2", False), ("walk -0.03 0 0", False)])
def test_the_obstacle_stop_watches_forward_motions_only(text: str, forward: bool) -> None:
    """An obstacle 12 cm ahead (stop distance 10 cm) as a motion of each kind runs: a forward
    one stops at once with an "obstacle" event; any other walks on (the rangefinder looks
    forward). What the tick asks of the motion is worked out when it begins (issue 10)."""
    from trotd.daemon.controller import SenseInputs
    ctl = standing(obstacle_stop_m=0.10)
    assert ctl.submit(g.parse(text), Clock.t).ok  # no reading yet: not refused
    near = SenseInputs(range_m=0.12, range_age_s=0.0)
    for _ in range(10):
        Clock.t += PERIOD_NS
        ctl.tick(Clock.t, near)
    stopped = [e for e in ctl.events if e[0] == "obstacle"]
    assert bool(stopped) == forward, ctl.events
    assert (ctl.stop_reason == "obstacle") == forward
    if not forward:
        assert ctl.mode is Mode.WALKING and ctl.motion_text is not None


@pytest.mark.parametrize(("text", "turning"), [
    ("turn left 45", True), ("turn right 30", True), ("walk 0 0 0.2", True),
    ("walk 0 0 -0.2", True), ("walk 0.04 0 0.1", True), ("forward 10cm", False),
    ("left 5cm", False), ("walk 0.04 0 0", False)])
def test_the_compass_is_not_taken_while_the_body_turns(text: str, turning: bool) -> None:
    """The heading filter takes a bearing only if it was read after the last turning tick:
    the same run with and without a fresh bearing every tick ends on the same filtered
    heading while turning (a turn, a walk with a turn rate), not while walking straight."""
    from trotd.daemon.controller import SenseInputs

    def filtered(compass: bool) -> float | None:
        ctl = standing(heading_gain_per_s=1.0)
        assert ctl.submit(g.parse(text), Clock.t).ok
        Clock.t += PERIOD_NS
        ctl.tick(Clock.t, SenseInputs())  # a queued motion begins in this tick
        for _ in range(20):
            Clock.t += PERIOD_NS
            bearing = 0.3 if compass else None
            ctl.tick(Clock.t, SenseInputs(yaw_rad=bearing, yaw_stamp_ns=Clock.t))
        assert ctl.mode is Mode.WALKING
        return ctl._yaw_filtered

    assert (filtered(True) == filtered(False)) == turning
