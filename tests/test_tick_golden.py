"""The controller's tick, bit for bit: a long scripted run (stand, walks of every kind with a
compass and a range reading, heading hold, range-closed distance, velocity walks and their
follow-ups, a stop, a sit) hashed tick by tick, every field of every ``TickOutput``, floats
exact (``float.hex``).

It pins what the tick computes, not how (issue 10: making the tick cheaper must not change
one goal, one angle or one odometry bit). The hash was recorded from the code before the
tick's cost work of 2026-12-24; a change that moves it changes the robot's behaviour and
must say so, and record the new hash with the reason.
"""

from __future__ import annotations

import hashlib
import math
import random

from _golden import CALIBRATED_STRIDE, words

from trotd.daemon import grammar as g
from trotd.daemon.config import load_config
from trotd.daemon.controller import Controller, SenseInputs, TickOutput
from trotd.daemon.safety import Mode
from trotd.gait.motions import StrideGains

PERIOD_NS = 20_000_000
WALL_M = 1.2
STRIDE = CALIBRATED_STRIDE  # every stride model path


def _digest(outs: list[TickOutput]) -> str:
    h = hashlib.sha256()
    for out in outs:
        for field in out._fields:
            h.update(field.encode())
            h.update(" ".join(words(getattr(out, field))).encode())
    return h.hexdigest()


def _run(*, hold: bool, range_closed: bool,
         calibrated: bool) -> tuple[list[TickOutput], Controller]:
    cfg = load_config()
    ctl = Controller(cfg.robot_geometry(), cfg.gait_params(), cfg.servo_map(), dt_s=0.02,
                     obstacle_stop_m=0.10, heading_gain_per_s=1.0 if hold else None,
                     stride=STRIDE if calibrated else StrideGains(),
                     range_closed=range_closed)
    ctl.present = ctl.sit_angles
    rng = random.Random(7)
    t = 0
    compass = (0.0, 0)
    sonar = (WALL_M, 0)
    outs: list[TickOutput] = []

    def senses() -> SenseInputs:
        nonlocal compass, sonar
        odom = ctl.gait.odometry
        if t % 100_000_000 == 0:  # CMPS11 at 10 Hz: the body drifts 3 deg a metre
            deg = math.degrees(odom.yaw_rad + math.radians(3.0) * odom.x_m)
            compass = (math.radians(round(deg + rng.gauss(0.0, 0.3), 1)), t)
        if t % 60_000_000 == 0:  # HC-SR04 every 60 ms, 3 mm steps
            r = WALL_M - odom.x_m + rng.gauss(0.0, 0.002)
            sonar = (round(r / 0.003) * 0.003, t)
        return SenseInputs(range_m=sonar[0], range_age_s=(t - sonar[1]) / 1e9,
                           range_stamp_ns=sonar[1], yaw_rad=compass[0], yaw_stamp_ns=compass[1])

    def ticks(n: int) -> None:
        nonlocal t
        for _ in range(n):
            t += PERIOD_NS
            outs.append(ctl.tick(t, senses()))

    script: list[tuple[str, int]] = [
        ("stand", 120), ("forward 30cm", 400), ("turn left 90", 300),
        ("forward 20cm by range" if range_closed else "forward 12cm", 400),
        ("backward 10cm", 250), ("left 6cm", 200), ("turn right 45", 200),
    ]
    for text, n in script:
        assert ctl.submit(g.parse(text), t).ok, text
        ticks(n)
    # A velocity walk with follow-ups, then its deadman; a move stopped halfway; sit.
    for k in range(20):
        assert ctl.submit(g.parse(f"walk 0.04 0.0{k % 3} {0.1 * (k % 2)}"), t).ok
        ticks(10)
    ticks(150)
    assert ctl.submit(g.parse("forward 40cm"), t).ok
    ticks(60)
    assert ctl.submit(g.parse("stop"), t).ok
    ticks(150)
    assert ctl.submit(g.parse("sit"), t).ok
    ticks(150)
    return outs, ctl


CASES = {
    # (hold, range_closed, calibrated): digest of every tick's output
    (False, False, False): "c9c91e21ed1d4c752afcb33194d29f25f274dbc71234450566f177112c30abd9",
    (True, False, True): "44615be1d2d7a175ea8c6ab90cca1dd5c40cf986a37778ccc959b4d7ab3c7ed3",
    (True, True, True): "fc2c2b90a40ac39f3883ea84ba9da79e05cb071f0320c4287937d8af663f9965",
}


def test_the_scripted_runs_tick_for_tick_as_recorded() -> None:
    got = {}
    for (hold, rc, cal) in CASES:
        outs, ctl = _run(hold=hold, range_closed=rc, calibrated=cal)
        assert ctl.fault is None and len(outs) > 2500
        walked: list[str] = []
        for out in outs:
            if out.motion and (not walked or walked[-1] != out.motion):
                walked.append(out.motion)
        assert walked == ["forward 30cm", "turn left 90deg",
                          "forward 20cm by range" if rc else "forward 12cm", "backward 10cm",
                          "left 6cm", "turn right 45deg", "walk 0.04 0 0", "forward 40cm"]
        assert ctl.stop_reason == "stop" and outs[-1].mode is Mode.SITTING
        got[(hold, rc, cal)] = _digest(outs)
    assert got == CASES


def test_the_digest_sees_one_bit_of_one_goal() -> None:
    outs, _ = _run(hold=False, range_closed=False, calibrated=False)
    i = len(outs) // 2
    goals = dict(outs[i].goals or {})
    goals[1] ^= 1
    changed = [*outs[:i], outs[i]._replace(goals=goals), *outs[i + 1:]]
    assert _digest(changed) != _digest(outs)
    x, y, yaw = outs[i].odometry
    nudged = [*outs[:i], outs[i]._replace(odometry=(x, y, math.nextafter(yaw, 1.0))),
              *outs[i + 1:]]
    assert _digest(nudged) != _digest(outs)
