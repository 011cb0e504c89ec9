"""The gait's outputs, bit for bit: scripted runs of every kind of motion hashed tick by tick.

Every tick's step result (state fields, foot targets, swing flags), every GaitState property
the daemon reads (phase, progress, half_fraction, odometry, idle, at_boundary, stopping,
motion_name, swinging, feet) and the joint angles of the feet, floats exact (float.hex).
The hash was recorded from the code before the gait's cost work of 2026-12-24 (issue 10):
making the tick cheaper must not move one bit of a foot, an angle or the odometry.

Also: inverse kinematics against the implementation before that work, kept here as the
reference, on random targets reachable or not (angles and Unreachable errors identical).
"""

from __future__ import annotations

import hashlib
import math
from math import acos, atan2, degrees, hypot, sqrt

import pytest
from _golden import CALIBRATED_STRIDE, words
from hypothesis import given, settings
from hypothesis import strategies as st

from trotd.gait import kinematics, trot
from trotd.gait.errors import GaitError, Unreachable
from trotd.gait.geometry import (
    LIMIT_TOLERANCE_RAD,
    NEAR_AXIS_M,
    GaitParams,
    LegGeometry,
    RobotGeometry,
)
from trotd.gait.motions import StrideGains, plan_turn, plan_walk

ROBOT = RobotGeometry.default()
# A second build: a coxa link and narrower limits, so other branches of IK are met.
ODD = RobotGeometry.square(side_m=0.1, femur_length_m=0.045, tibia_length_m=0.06,
                           coxa_length_m=0.01)
GAINS = CALIBRATED_STRIDE


def _record(h: hashlib._Hash, *values: object) -> None:  # type: ignore[name-defined]
    h.update(" ".join(w for v in values for w in words(v)).encode())
    h.update(b"\n")


def _observe(h: hashlib._Hash, state: trot.GaitState, robot: RobotGeometry) -> None:  # type: ignore[name-defined]
    half = state.half
    o = state.odometry
    _record(h, state.elapsed_ns, state.steps_taken, state.pose, state.stop_requested,
            state.yaw_bias_rad_s, state.phase, state.progress, state.half_fraction,
            (o.x_m, o.y_m, o.yaw_rad), state.idle, state.at_boundary, state.stopping,
            state.motion_name, state.swinging, state.feet)
    if half is not None:
        _record(h, half.pair, half.prev, half.twist, half.index, half.start, half.body,
                half.swing, half.start_pose, half.end_pose, half.odom, half.closing)
    try:
        _record(h, kinematics.inverse(state.feet, robot))
    except Unreachable as e:
        _record(h, str(e), e.leg, e.frame, e.target_m)


def _walk(h: hashlib._Hash, state: trot.GaitState, dt: float, robot: RobotGeometry,  # type: ignore[name-defined]
          ticks: int, every: object = None) -> trot.GaitState:
    for k in range(ticks):
        state, feet, swing = trot.step(state, dt)
        _record(h, feet, swing)
        _observe(h, state, robot)
        if callable(every):
            state = every(k, state)
        if state.idle:
            return state
    raise AssertionError("the motion did not end")


def _script(robot: RobotGeometry, params: GaitParams, dt: float) -> str:
    h = hashlib.sha256()
    s = trot.initial_state(robot, params)
    _observe(h, s, robot)
    for direction in ("forward", "backward", "left", "right"):
        s = trot.start(s, plan_walk(direction, 0.13, params), lead_pair=len(direction) % 2)
        s = _walk(h, s, dt, robot, 2000)
    for gains in (StrideGains(), GAINS):
        s = trot.start(s, plan_walk("forward", 0.21, params, gains))
        s = _walk(h, s, dt, robot, 2000)
        s = trot.start(s, plan_turn(0.7, params, gains))
        s = _walk(h, s, dt, robot, 2000)
        s = trot.start(s, plan_turn(-0.5, params, gains), lead_pair=1)
        s = _walk(h, s, dt, robot, 2000)
    # Heading hold's bias changing mid-walk; a stop in the middle of a half cycle.
    s = trot.start(s, plan_walk("forward", 0.3, params, GAINS))

    def bias(k: int, st_: trot.GaitState) -> trot.GaitState:
        if k % 7 == 0:
            st_ = trot.set_yaw_bias(st_, 0.03 * math.sin(k))
        if k == 61:
            st_ = trot.request_stop(st_)
        return st_

    s = _walk(h, s, dt, robot, 2000, bias)
    # Range-closed: re-planned at boundaries and inside half cycles.
    s = trot.start(s, plan_walk("forward", 0.4, params, GAINS))

    def replans(k: int, st_: trot.GaitState) -> trot.GaitState:
        if k in (10, 25, 40, 77):
            st_ = trot.replan(st_, 0.25 - 0.002 * k)
        if st_.at_boundary and 90 < k < 120:
            st_ = trot.replan(st_, 0.05)
        return st_

    s = _walk(h, s, dt, robot, 2000, replans)
    # Velocity walks: updates, a stop at a boundary, zero velocity closing.
    s = trot.set_velocity(s, 0.06, 0.02, 0.3, gains=GAINS)

    def velocity(k: int, st_: trot.GaitState) -> trot.GaitState:
        if k == 30:
            st_ = trot.set_velocity(st_, -0.05, 0.0, -0.4, gains=GAINS)
        if k == 55:
            st_ = trot.set_yaw_bias(st_, -0.2)
        if k == 80:
            st_ = trot.set_velocity(st_, 0.0, 0.0, 0.0)
        return st_

    s = _walk(h, s, dt, robot, 2000, velocity)
    s = trot.set_velocity(s, 0.02, -0.03, 0.0)

    def stop_at_boundary(k: int, st_: trot.GaitState) -> trot.GaitState:
        if k > 40 and st_.at_boundary and not st_.stopping:
            st_ = trot.request_stop(st_)
        return st_

    s = _walk(h, s, dt, robot, 2000, stop_at_boundary)
    s = trot.reset_odometry(s)
    _observe(h, s, robot)
    return h.hexdigest()


# Recorded from the code before the gait's cost work (commit 51ff0a2).
GOLDEN = {
    "default-20ms": "255f32950eb595e5cad329f3f577ca7627279d3850a0f7768272d160fd4fa413",
    "default-13ms": "455dc3d24d86e4a0436ff9d438b5c56d50eb76290ce3a63fc2f959bfa793bf3f",
    "pinned-20ms": "b7a165c48dde4546afbbb15a9d0421b151f15157dd738151fc7e37384c0d7089",
    "odd-7ms": "f2fcdfee4ba97c285ae06311ebed02d6138e07c4878e27526c0806b9c231066e",
}
RUNS = {
    "default-20ms": (ROBOT, GaitParams(), 0.02),
    "default-13ms": (ROBOT, GaitParams(), 0.013),
    "pinned-20ms": (ROBOT, GaitParams(step_height_m=0.020, max_step_m=0.040, cycle_s=0.8,
                                      max_yaw_bias_rad_s=0.15), 0.02),
    "odd-7ms": (ODD, GaitParams(), 0.007),
}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_gait_outputs_are_bit_identical_to_before(name: str) -> None:
    robot, params, dt = RUNS[name]
    assert _script(robot, params, dt) == GOLDEN[name]


# --- inverse kinematics: the implementation before the cost work, as the reference ---------
_TOL = LIMIT_TOLERANCE_RAD


def _ref_solve(x: float, y: float, z: float, leg: LegGeometry) -> tuple[float, float, float]:
    rxy = hypot(x, y)
    r = rxy - leg.coxa_length_m
    d2 = r * r + z * z
    if not (leg._d2_min <= d2 <= leg._d2_max) or rxy < NEAR_AXIS_M or r < 0.0:
        raise _ref_refuse(x, y, z, leg)
    cos_t = (d2 - leg._lf2_plus_lt2) * leg._inv_2_lf_lt
    if cos_t > 1.0:
        cos_t = 1.0
    elif cos_t < -1.0:
        cos_t = -1.0
    tibia = acos(cos_t)
    lt = leg.tibia_length_m
    femur = atan2(z, r) + atan2(lt * sqrt(1.0 - cos_t * cos_t), leg.femur_length_m + lt * cos_t)
    coxa = atan2(y, x)
    cl, fl, tl = leg.coxa_limits, leg.femur_limits, leg.tibia_limits
    if not (
        cl.min_rad - _TOL <= coxa <= cl.max_rad + _TOL
        and fl.min_rad - _TOL <= femur <= fl.max_rad + _TOL
        and tl.min_rad - _TOL <= tibia <= tl.max_rad + _TOL
    ):
        for joint, angle, lim in zip(("coxa", "femur", "tibia"), (coxa, femur, tibia),
                                     leg.limits, strict=True):
            if not (lim.min_rad - _TOL <= angle <= lim.max_rad + _TOL):
                raise Unreachable(
                    leg.name, (x, y, z),
                    f"outside the {joint} limit: needs {degrees(angle):.1f} deg, "
                    f"allowed {degrees(lim.min_rad):.1f}..{degrees(lim.max_rad):.1f} deg")
    if leg.mirror:
        return (-coxa, -femur, -tibia)
    return (coxa, femur, tibia)


def _ref_refuse(x: float, y: float, z: float, leg: LegGeometry) -> Unreachable:
    target = (x, y, z)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return Unreachable(leg.name, target, "not a finite point")
    rxy = hypot(x, y)
    if rxy < NEAR_AXIS_M:
        return Unreachable(leg.name, target,
                           f"on the coxa axis: {rxy * 1000.0:.1f} mm from it, "
                           f"the leg needs at least {NEAR_AXIS_M * 1000.0:.1f} mm")
    r = rxy - leg.coxa_length_m
    if r < 0.0:
        return Unreachable(leg.name, target,
                           f"inside the coxa: {rxy * 1000.0:.1f} mm from the coxa axis, "
                           f"the coxa is {leg.coxa_length_m * 1000.0:.1f} mm long")
    lo, hi = leg.reach_m
    return Unreachable(leg.name, target,
                       f"out of reach: {hypot(r, z) * 1000.0:.1f} mm from the femur axis, "
                       f"the leg reaches {lo * 1000.0:.1f}-{hi * 1000.0:.1f} mm")


def _ref_inverse(feet: kinematics.FootTargets, robot: RobotGeometry) -> kinematics.JointAngles:
    out = []
    for p, leg in zip(feet, robot.legs, strict=True):
        dx = p[0] - leg.mount_x_m
        dy = p[1] - leg.mount_y_m
        c, s = leg._cos_yaw, leg._sin_yaw
        try:
            out.append(_ref_solve(c * dx + s * dy, c * dy - s * dx, p[2], leg))
        except Unreachable as e:
            raise Unreachable(leg.name, p, e.reason, frame="body") from None
    return tuple(out)  # type: ignore[return-value]


def _outcome(f: object, *args: object) -> tuple[object, ...]:
    try:
        return ("ok", f(*args))  # type: ignore[operator]
    except Unreachable as e:
        return ("err", type(e), str(e), e.leg, e.frame, e.target_m, e.reason)


# Around the stance (most targets reachable), far out, on the axis, and not finite.
coord = st.one_of(
    st.floats(min_value=-0.16, max_value=0.16),
    st.floats(min_value=-1e-3, max_value=1e-3),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0]),
)
foot = st.tuples(coord, coord, st.one_of(st.floats(min_value=-0.11, max_value=0.06), coord))
near_stance = st.tuples(st.floats(-0.03, 0.03), st.floats(-0.03, 0.03), st.floats(-0.03, 0.03))


@settings(max_examples=400, deadline=None)
@given(feet=st.tuples(foot, foot, foot, foot), odd=st.booleans())
def test_inverse_is_the_reference_anywhere(feet: kinematics.FootTargets, odd: bool) -> None:
    robot = ODD if odd else ROBOT
    assert _outcome(kinematics.inverse, feet, robot) == _outcome(_ref_inverse, feet, robot)


@settings(max_examples=400, deadline=None)
@given(d=st.tuples(near_stance, near_stance, near_stance, near_stance), odd=st.booleans())
def test_inverse_is_the_reference_around_the_stance(d: tuple, odd: bool) -> None:  # type: ignore[type-arg]
    robot = ODD if odd else ROBOT
    stance = trot.initial_state(robot, GaitParams()).feet
    feet = tuple((n[0] + e[0], n[1] + e[1], n[2] + e[2]) for n, e in zip(stance, d, strict=True))
    got = _outcome(kinematics.inverse, feet, robot)
    assert got == _outcome(_ref_inverse, feet, robot)


@settings(max_examples=300, deadline=None)
@given(p=foot, leg=st.integers(0, 3), odd=st.booleans())
def test_inverse_leg_is_the_reference(p: kinematics.Vec3, leg: int, odd: bool) -> None:
    g = (ODD if odd else ROBOT).legs[leg]
    assert _outcome(kinematics.inverse_leg, p, g) == _outcome(_ref_solve, *p, g)


def test_the_reference_is_met_in_both_outcomes() -> None:
    # The properties above are only as strong as their examples: both outcomes occur.
    stance = trot.initial_state(ROBOT, GaitParams()).feet
    assert _outcome(kinematics.inverse, stance, ROBOT)[0] == "ok"
    bad = (stance[0], stance[1], (0.3, 0.3, -0.05), stance[3])
    assert _outcome(kinematics.inverse, bad, ROBOT)[0] == "err"
    with pytest.raises(GaitError):
        kinematics.inverse(bad, ROBOT)


# --- GaitState and Pose2 as tuples: still immutable, the worked-out fields never stale ----
def _walking() -> trot.GaitState:
    s = trot.start(trot.initial_state(ROBOT, GaitParams()), plan_walk("forward", 0.2,
                                                                      GaitParams()))
    for _ in range(7):
        s, _, _ = trot.step(s, 0.02)
    return s


def test_gait_state_is_immutable_and_rebuilt_whole() -> None:
    import copy
    import pickle

    s = _walking()
    for name in ("elapsed_ns", "phase", "half", "progress"):
        with pytest.raises(AttributeError):
            setattr(s, name, 0)
    # Every way to build one works the derived fields out again from the 8 given.
    again = trot.GaitState(*s[:8])
    assert again == s and type(again) is trot.GaitState
    assert copy.copy(s) == s and copy.deepcopy(s) == s
    assert pickle.loads(pickle.dumps(s)) == s
    later = s._replace(elapsed_ns=0)
    assert later.at_boundary and later.half_fraction == 0.0 and not s.at_boundary
    assert later.phase == (s.half.pair * s.config.half_ns) / (2 * s.config.half_ns)  # type: ignore[union-attr]
    assert trot.GaitState._make(s[:8]) == s
    with pytest.raises(TypeError):
        s._replace(phase=0.5)  # a worked-out field is not set from outside
    assert repr(s).startswith("GaitState(config=") and "phase" not in repr(s)


def test_pose2_is_an_immutable_pose_tuple() -> None:
    from trotd.gait.odometry import Pose2

    p = Pose2.of((0.1, -0.2, 3 * math.pi))
    with pytest.raises(AttributeError):
        p.x_m = 1.0  # type: ignore[misc]
    x, y, yaw = p
    assert (x, y) == (0.1, -0.2) and yaw == math.remainder(3 * math.pi, math.tau)
    assert p.as_tuple() == (x, y, yaw) and type(p.as_tuple()) is tuple
    assert Pose2() == Pose2(0.0, 0.0, 0.0)
