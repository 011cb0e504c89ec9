"""Trot scheduler: frozen gait state, one pure step per tick (DESIGN §2). No I/O, no clock.

Legs FL, FR, RL, RR (LEG_NAMES order); diagonal pairs A = (FL, RR), B = (FR, RL) alternate
half cycles (gait.trajectory). Time is the dt_s the caller passes, kept in integer
nanoseconds so that half cycles end exactly on time whatever dt is (the remainder carries
over to the next half cycle).

Motion model. Each half cycle carries the step twist of the previous half cycle, a, and its
own, b (gait.motions; closing half steps have b = 0). With n a foot's neutral stance point
(body frame, on the ground plane) and G(xi, lam) = exp(lam xi) the SE(2) exponential:
  - the stance pair goes from exp(a/2) n to exp(-b/2) n while the body moves by
    M = exp(a/2) exp(b/2) at a constant body twist log(M): the stance feet are rigidly fixed
    in the world, at z = -body_height;
  - the swing pair goes from exp(-a/2) n to exp(b/2) n along the screw log(exp(b/2) exp(a/2)),
    lifted by step_height * sin(pi u) (u = swing fraction).
With a = b = xi this is exactly G(xi, lam) n with lam going +1/2 -> -1/2 in stance and
-1/2 -> +1/2 in swing, and M = exp(xi). A first half step (a = 0) moves the feet 0 -> +-1/2
and the body by exp(xi/2); a closing one (b = 0) brings them back to 0. A plan of k - 1 equal
steps therefore moves the body by exactly exp(xi)^(k - 1) and ends with every foot at n, and
any change of twist between half cycles (velocity mode, heading bias) stays continuous.

Odometry is the composition of the half cycles' walked M (interpolated inside a half cycle):
M with a and b mapped by the motion's StrideModel (gait.motions: walked = gain x commanded,
the drift added, the offset once at the closing half step), so it counts what the robot
walks rather than what it commands; with the default gains the walked M is M itself. The
optional yaw-rate bias (heading hold) adds bias * half_cycle to the dtheta of the step twist
of each non-closing half cycle that starts while it is set.

``replan`` (range-closed distance) replaces the rest of a straight planned motion with new
steps for a new remaining distance (gait.motions.plan_remaining): at a half-cycle boundary
the half cycle just begun is re-planned too, as request_stop does.

Not here: joint angles (gait.kinematics), planning (gait.motions), posture (gait.posture).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from math import cos, sin
from typing import Any, NamedTuple, final

from trotd.gait.errors import GaitError
from trotd.gait.geometry import GaitParams, RobotGeometry
from trotd.gait.kinematics import FootTargets, leg_to_body
from trotd.gait.motions import (
    DEFAULT_GAINS,
    IDENTITY_MODEL,
    Motion,
    PlannedMotion,
    StrideGains,
    StrideModel,
    VelocityMotion,
    plan_remaining,
    plan_velocity,
)
from trotd.gait.odometry import IDENTITY, Pose2, PoseT, Twist, compose, se2_exp, se2_log
from trotd.gait.trajectory import NO_SWING, SWING_FLAGS, swing_lift

__all__ = [
    "GaitState",
    "HalfCycle",
    "SwingFlags",
    "TrotConfig",
    "initial_state",
    "replan",
    "request_stop",
    "reset_odometry",
    "set_velocity",
    "set_yaw_bias",
    "start",
    "step",
]

SwingFlags = tuple[bool, bool, bool, bool]
"""True for a leg in swing, LEG_NAMES order."""

_ZERO: Twist = (0.0, 0.0, 0.0)
_SMALL = 1e-6


@dataclass(frozen=True, slots=True)
class TrotConfig:
    """Constants derived once from the robot and the parameters (shared by every state)."""

    robot: RobotGeometry
    params: GaitParams
    neutral: FootTargets
    half_ns: int
    ground_z_m: float
    step_height_m: float
    max_bias_rad_s: float

    @staticmethod
    def build(robot: RobotGeometry, params: GaitParams) -> TrotConfig:
        half_ns = round(params.cycle_s * 5e8)
        if not half_ns > 0:
            raise GaitError(f"cycle_s must be > 0, got {params.cycle_s!r}", field="cycle_s")
        z = -params.body_height_m
        neutral = tuple(leg_to_body((params.stance_radius_m, 0.0, z), leg) for leg in robot.legs)
        return TrotConfig(
            robot=robot,
            params=params,
            neutral=neutral,  # type: ignore[arg-type]
            half_ns=half_ns,
            ground_z_m=z,
            step_height_m=params.step_height_m,
            max_bias_rad_s=params.max_yaw_bias_rad_s,
        )


@dataclass(frozen=True, slots=True)
class HalfCycle:
    """One half cycle, planned at its start.

    pair: the swinging pair (0 = A, 1 = B); prev, twist: the step twists a and b; index: half
    cycles of the motion before this one; start: each foot's (x, y) at the start; body: the
    constant body twist (log M); swing: the swing feet's screw; odom: the walked body twist
    (log of the walked M, see the module docstring; ``body`` itself with the default gains);
    end_pose: odometry at the end.
    """

    pair: int
    prev: Twist
    twist: Twist
    index: int
    start: tuple[tuple[float, float], ...]
    body: Twist
    swing: Twist
    start_pose: PoseT
    end_pose: PoseT
    odom: Twist

    @property
    def closing(self) -> bool:
        return self.twist == _ZERO


class _Fields(NamedTuple):
    """GaitState's layout: its 8 fields, then what is worked out from them."""

    config: TrotConfig
    motion: Motion | None
    half: HalfCycle | None
    elapsed_ns: int
    steps_taken: int
    pose: PoseT
    stop_requested: bool
    yaw_bias_rad_s: float
    # Worked out from the fields above when the state is built (_state).
    idle: bool
    at_boundary: bool
    stopping: bool
    phase: float
    half_fraction: float
    progress: float


@final
class GaitState(_Fields):
    """The whole gait state. Build with initial_state; change only through this module.

    motion: the motion being walked (None when idle); half: the current half cycle (None when
    idle); elapsed_ns: time into it; steps_taken: planned steps used; pose: odometry when
    idle; stop_requested; yaw_bias_rad_s: the heading-hold bias as clipped.

    Worked out once when the state is built, from those fields: idle (feet at the neutral
    stance and nothing to do: no half cycle); at_boundary (between half cycles; always true
    when idle); stopping (a stop requested and not idle yet); phase (position in the trot
    cycle, 0..1, pair A swings below 1/2; 0 when idle); half_fraction (fraction of the current
    half cycle done, 0..1); progress (the current motion's, 0..1: half cycles done / planned;
    0 when idle or in velocity mode, whose end is not known in advance).

    Immutable: a tuple (a NamedTuple's fields) rather than a frozen dataclass, because the
    tick builds one every 20 ms and reads its fields many times: a frozen dataclass's
    ``__init__`` sets each field through ``object.__setattr__`` (issue 10, callgrind: a frozen
    dataclass of 8 fields costs ~13k instructions to build, this tuple ~2.4k) and each
    property read is a Python call (0.7k instructions for ``idle``, 1.6k for ``phase``, 4.1k
    for ``progress``, against 0.2k for a field).
    Built only through ``GaitState(...)`` (the 8 fields above) or ``_state``, which work the
    others out: ``_make``/``_replace`` go through it too, and equality compares the fields.
    """

    __slots__ = ()

    def __new__(
        cls, config: TrotConfig, motion: Motion | None, half: HalfCycle | None,
        elapsed_ns: int, steps_taken: int, pose: PoseT, stop_requested: bool,
        yaw_bias_rad_s: float,
    ) -> GaitState:
        return _state(config, motion, half, elapsed_ns, steps_taken, pose, stop_requested,
                      yaw_bias_rad_s)

    @classmethod
    def _make(cls, iterable: Iterable[Any]) -> GaitState:  # type: ignore[override]
        # (mypy types a NamedTuple's _make from its own fields: the 8 fields go in here)
        return _state(*iterable)

    def _replace(self, **changes: Any) -> GaitState:
        fields = [changes.pop(name, value) for name, value in zip(_STATE_FIELDS, self,
                                                                  strict=False)]
        return _state(*fields, **changes)  # a name left over (not one of the 8): TypeError

    def __getnewargs__(self) -> tuple[Any, ...]:  # copy and pickle: the 8 fields
        return tuple(self[:8])

    def __repr__(self) -> str:
        fields = ", ".join(f"{n}={v!r}" for n, v in zip(_STATE_FIELDS, self, strict=False))
        return f"GaitState({fields})"

    @property
    def motion_name(self) -> str:
        return "idle" if self.motion is None else self.motion.name

    @property
    def swinging(self) -> SwingFlags:
        half = self.half
        return NO_SWING if half is None else SWING_FLAGS[half.pair]

    @property
    def odometry(self) -> Pose2:
        """Body pose in the odometry frame (x_m, y_m, yaw_rad), interpolated in a half cycle."""
        half = self.half
        if half is None:
            return Pose2.of(self.pose)
        tau = self.half_fraction
        bx, by, bw = half.odom
        return Pose2.of(compose(half.start_pose, se2_exp((tau * bx, tau * by, tau * bw))))

    @property
    def feet(self) -> FootTargets:
        """The foot targets now (what step returned)."""
        half = self.half
        if half is None:
            return self.config.neutral
        return _feet(self.config, half, self.half_fraction)


_STATE_FIELDS = _Fields._fields[:8]
# What round() calls for a float (dt_s * 1e9 is one), without round()'s look-up of
# __round__ on the type and the bound method it builds each call: the same int.
_round = float.__round__
_new_tuple = tuple.__new__


def _state(
    cfg: TrotConfig, motion: Motion | None, half: HalfCycle | None, elapsed_ns: int,
    steps_taken: int, pose: PoseT, stop_requested: bool, yaw_bias_rad_s: float,
) -> GaitState:
    """A GaitState with its worked-out fields (the expressions the properties had)."""
    half_ns = cfg.half_ns
    fraction = elapsed_ns / half_ns
    if half is None:
        return _new_tuple(GaitState, (cfg, motion, None, elapsed_ns, steps_taken, pose,
                                      stop_requested, yaw_bias_rad_s, True, elapsed_ns == 0,
                                      False, 0.0, fraction, 0.0))
    progress = 0.0
    if isinstance(motion, PlannedMotion):
        total = motion.half_cycles
        if stop_requested:  # ends after this half cycle, or after one closing step
            total = half.index + (1 if half.closing else 2)
        progress = (half.index + fraction) / total
        if not progress < 1.0:  # min(1.0, progress) without the call (NaN: 1.0, as min gives)
            progress = 1.0
    return _new_tuple(GaitState, (cfg, motion, half, elapsed_ns, steps_taken, pose,
                                  stop_requested, yaw_bias_rad_s, False, elapsed_ns == 0,
                                  stop_requested, (half.pair * half_ns + elapsed_ns) /
                                  (2 * half_ns), fraction, progress))


def initial_state(robot: RobotGeometry, params: GaitParams) -> GaitState:
    """Idle, feet at the neutral stance, odometry at the origin."""
    return GaitState(TrotConfig.build(robot, params), None, None, 0, 0, IDENTITY, False, 0.0)


def _model(motion: Motion | None) -> StrideModel:
    return IDENTITY_MODEL if motion is None else motion.model


def _walked_body(model: StrideModel, a: Twist, b: Twist, body: PoseT) -> PoseT:
    """The walked M of a half cycle (a, b) whose commanded M is ``body``."""
    if model.identity:
        return body
    wa = model.walked(a)
    wb = model.walked(b)
    walked = compose(se2_exp((0.5 * wa[0], 0.5 * wa[1], 0.5 * wa[2])),
                     se2_exp((0.5 * wb[0], 0.5 * wb[1], 0.5 * wb[2])))
    if b == _ZERO and a != _ZERO:  # the closing half step: the motion's offset, once
        walked = compose(walked, se2_exp(model.offset))
    return walked


def _plan_half(
    cfg: TrotConfig, pair: int, a: Twist, b: Twist, index: int, pose: PoseT,
    model: StrideModel = IDENTITY_MODEL,
) -> HalfCycle:
    ha = (0.5 * a[0], 0.5 * a[1], 0.5 * a[2])
    hb = (0.5 * b[0], 0.5 * b[1], 0.5 * b[2])
    ea = se2_exp(ha)
    eb = se2_exp(hb)
    ea_inv = se2_exp((-ha[0], -ha[1], -ha[2]))
    body = compose(ea, eb)
    swing = compose(eb, ea)
    starts = []
    swing_flags = SWING_FLAGS[pair]
    for i, foot in enumerate(cfg.neutral):
        # Stance feet landed at exp(a/2) n; swing feet were in stance and ended at exp(-a/2) n.
        e = ea_inv if swing_flags[i] else ea
        c = cos(e[2])
        s = sin(e[2])
        starts.append((e[0] + c * foot[0] - s * foot[1], e[1] + s * foot[0] + c * foot[1]))
    walked = _walked_body(model, a, b, body)
    log_body = se2_log(body)
    return HalfCycle(
        pair=pair,
        prev=a,
        twist=b,
        index=index,
        start=tuple(starts),
        body=log_body,
        swing=se2_log(swing),
        start_pose=pose,
        end_pose=compose(pose, walked),
        odom=log_body if walked is body else se2_log(walked),
    )


def _exp_coeffs(t: float, twist: Twist) -> tuple[float, float, float, float]:
    """(cos, sin, tx, ty) of exp(t * twist)."""
    vx = t * twist[0]
    vy = t * twist[1]
    w = t * twist[2]
    c = cos(w)
    s = sin(w)
    if -_SMALL < w < _SMALL:
        ww = w * w
        a = 1.0 - ww / 6.0
        b = w * (0.5 - ww / 24.0)
    else:
        a = s / w
        b = (1.0 - c) / w
    return c, s, a * vx - b * vy, b * vx + a * vy


def _feet(cfg: TrotConfig, half: HalfCycle, tau: float) -> FootTargets:
    # Stance: the body moves by exp(tau log M), so a stance foot is exp(-tau log M) start.
    c, s, tx, ty = _exp_coeffs(-tau, half.body)
    # Swing: exp(tau swing) start, lifted.
    c2, s2, tx2, ty2 = _exp_coeffs(tau, half.swing)
    z = cfg.ground_z_m
    lift = z + swing_lift(tau, cfg.step_height_m)
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = half.start
    if half.pair == 0:  # FL, RR swing
        return (
            (tx2 + c2 * x0 - s2 * y0, ty2 + s2 * x0 + c2 * y0, lift),
            (tx + c * x1 - s * y1, ty + s * x1 + c * y1, z),
            (tx + c * x2 - s * y2, ty + s * x2 + c * y2, z),
            (tx2 + c2 * x3 - s2 * y3, ty2 + s2 * x3 + c2 * y3, lift),
        )
    return (
        (tx + c * x0 - s * y0, ty + s * x0 + c * y0, z),
        (tx2 + c2 * x1 - s2 * y1, ty2 + s2 * x1 + c2 * y1, lift),
        (tx2 + c2 * x2 - s2 * y2, ty2 + s2 * x2 + c2 * y2, lift),
        (tx + c * x3 - s * y3, ty + s * x3 + c * y3, z),
    )


def _biased(state: GaitState, twist: Twist) -> Twist:
    bias = state.yaw_bias_rad_s
    if bias == 0.0:
        return twist
    return (twist[0], twist[1], twist[2] + bias * state.config.half_ns * 1e-9)


def _next_twist(state: GaitState, a: Twist) -> tuple[Twist | None, int]:
    """(b, steps_taken) for the half cycle after one whose twist was a; None = motion over."""
    motion = state.motion
    taken = state.steps_taken
    if not state.stop_requested:
        if isinstance(motion, PlannedMotion):
            if taken < len(motion.steps):
                return _biased(state, motion.steps[taken]), taken + 1
        elif isinstance(motion, VelocityMotion) and motion.moving:
            return _biased(state, motion.step), taken + 1
    if a != _ZERO:
        return _ZERO, taken  # closing half step: feet back to neutral
    return None, taken


def _advance(state: GaitState, elapsed: int, half: HalfCycle) -> GaitState:
    """Cross one or more half-cycle boundaries; ``elapsed`` >= half_ns into ``half``."""
    cfg = state.config
    half_ns = cfg.half_ns
    while elapsed >= half_ns:
        elapsed -= half_ns
        b, taken = _next_twist(state, half.twist)
        if b is None:
            return _state(cfg, None, None, 0, 0, half.end_pose, False, state.yaw_bias_rad_s)
        half = _plan_half(cfg, 1 - half.pair, half.twist, b, half.index + 1, half.end_pose,
                          _model(state.motion))
        state = _state(
            cfg,
            state.motion,
            half,
            elapsed,
            taken,
            state.pose,
            state.stop_requested,
            state.yaw_bias_rad_s,
        )
    return state


def step(state: GaitState, dt_s: float) -> tuple[GaitState, FootTargets, SwingFlags]:
    """Advance by dt_s: (new state, body-frame foot targets, swing flags), LEG_NAMES order."""
    # The 8 fields in one unpacking rather than 8 attribute reads (issue 10: ~0.5k
    # instructions a tick, callgrind).
    cfg, motion, half, elapsed, taken, pose, stop, bias = state[:8]
    if half is None:
        return state, cfg.neutral, NO_SWING
    if not 0.0 <= dt_s < 3600.0:
        raise GaitError(f"dt_s must be a finite time >= 0, got {dt_s!r}")
    elapsed += _round(dt_s * 1e9)
    if elapsed >= cfg.half_ns:
        state = _advance(state, elapsed, half)
        half = state.half
        if half is None:
            return state, cfg.neutral, NO_SWING
    else:
        state = _state(cfg, motion, half, elapsed, taken, pose, stop, bias)
    return state, _feet(cfg, half, state.half_fraction), SWING_FLAGS[half.pair]


def _begin(state: GaitState, motion: Motion, b: Twist, lead_pair: int) -> GaitState:
    cfg = state.config
    half = _plan_half(cfg, lead_pair, _ZERO, b, 0, state.pose, motion.model)
    return _state(cfg, motion, half, 0, 1, state.pose, False, state.yaw_bias_rad_s)


def start(state: GaitState, motion: Motion, lead_pair: int = 0) -> GaitState:
    """Begin ``motion`` from idle (the first half cycle starts now; lead_pair 0 = pair A
    (FL, RR) swings first, 1 = pair B). An empty plan or a zero velocity is a no-op.

    Raises GaitError when not idle: stop first (request_stop) and wait for ``idle``;
    velocity updates go through set_velocity.
    """
    if state.half is not None:
        raise GaitError(f"gait busy with {state.motion_name}: request_stop and wait for idle first")
    if lead_pair not in (0, 1):
        raise GaitError(f"lead_pair must be 0 (FL+RR) or 1 (FR+RL), got {lead_pair!r}")
    if isinstance(motion, PlannedMotion):
        if not motion.steps:
            return state
        return _begin(state, motion, _biased(state, motion.steps[0]), lead_pair)
    if not motion.moving:
        return state
    return _begin(state, motion, _biased(state, motion.step), lead_pair)


def set_velocity(
    state: GaitState, vx_m_s: float, vy_m_s: float, wz_rad_s: float, lead_pair: int = 0,
    gains: StrideGains = DEFAULT_GAINS,
) -> GaitState:
    """Command a body velocity: starts walking from idle, or updates a velocity walk (the
    next half cycle uses it). Zero velocity closes the walk (feet placed, then idle).
    ``gains``: the stride gains its odometry counts with.

    Raises GaitError while a planned motion runs or a stop is in progress.
    """
    motion = plan_velocity(vx_m_s, vy_m_s, wz_rad_s, state.config.params, gains)
    if state.half is None:
        return start(state, motion, lead_pair)
    if not isinstance(state.motion, VelocityMotion):
        raise GaitError(f"gait busy with {state.motion_name}: request_stop and wait for idle")
    if state.stop_requested:
        raise GaitError("gait stopping: wait for idle before a new velocity")
    return _state(
        state.config,
        motion,
        state.half,
        state.elapsed_ns,
        state.steps_taken,
        state.pose,
        False,
        state.yaw_bias_rad_s,
    )


def request_stop(state: GaitState) -> GaitState:
    """End the motion at the next step boundary with the feet placed: the current half cycle
    finishes, then a closing half step if the feet are not at neutral. At a boundary the
    current half cycle is re-planned as the closing one (or the gait goes idle at once)."""
    half = state.half
    if half is None or state.stop_requested:
        return state
    cfg = state.config
    if state.elapsed_ns == 0 and not half.closing:
        if half.prev == _ZERO:  # nothing moved yet: the feet are at neutral
            return _state(cfg, None, None, 0, 0, half.start_pose, False, state.yaw_bias_rad_s)
        half = _plan_half(cfg, half.pair, half.prev, _ZERO, half.index, half.start_pose,
                          _model(state.motion))
    return _state(
        cfg,
        state.motion,
        half,
        state.elapsed_ns,
        state.steps_taken,
        state.pose,
        True,
        state.yaw_bias_rad_s,
    )


def replan(state: GaitState, rest_m: float, model: StrideModel | None = None) -> GaitState:
    """Range-closed distance: re-plan the rest of the straight (+x) planned motion being
    walked so that, from now, the body walks ``rest_m`` more (walked metres by ``model``,
    default the motion's own; the closing half step and the motion's offset included).

    At a half-cycle boundary the half cycle just begun is re-planned too (its feet have not
    moved yet), so the body can stop one half step on, or a closing half step can become
    one more step; inside a half cycle only the steps after it change. Steps are never
    longer than max_step; a rest the body cannot help walking (the current half cycle's, the
    closing half step's) is walked: the caller keeps its estimate ahead of the goal by the
    estimate's own uncertainty. The odometry keeps counting with the motion's own model.
    Does nothing while stopping or idle; GaitError for a velocity walk or a motion with
    steps that are not straight forward.
    """
    motion, half = state.motion, state.half
    if half is None or state.stop_requested:
        return state
    if not isinstance(motion, PlannedMotion) or any(s[0] <= 0.0 or s[1] != 0.0
                                                    for s in motion.steps):
        raise GaitError(f"replan: {state.motion_name} is not a straight forward motion")
    rest = _finite_rest(rest_m)
    m = motion.model if model is None else model
    cfg = state.config
    params = cfg.params
    wa = m.walked(half.prev)[0]
    if state.elapsed_ns == 0:
        base = state.steps_taken - (0 if half.closing else 1)
        new = plan_remaining(rest - 0.5 * wa, params, m)
        steps = motion.steps[:base] + new
        if not new and half.prev == _ZERO:  # nothing moved yet, nothing to walk
            return _state(cfg, None, None, 0, 0, half.start_pose, False,
                             state.yaw_bias_rad_s)
        planned = PlannedMotion(motion.name, steps, motion.displacement, motion.model,
                                motion.note)
        b = _biased(state, new[0]) if new else _ZERO
        half = _plan_half(cfg, half.pair, half.prev, b, half.index, half.start_pose,
                          motion.model)
        return _state(cfg, planned, half, 0, base + (1 if new else 0), state.pose, False,
                         state.yaw_bias_rad_s)
    if half.closing:
        return state
    wb = m.walked(half.twist)[0]
    tau = state.elapsed_ns / cfg.half_ns
    future = rest - (1.0 - tau) * 0.5 * (wa + wb) - 0.5 * wb
    taken = state.steps_taken
    new = plan_remaining(future, params, m)
    planned = PlannedMotion(motion.name, motion.steps[:taken] + new, motion.displacement,
                            motion.model, motion.note)
    return _state(cfg, planned, half, state.elapsed_ns, taken, state.pose, False,
                     state.yaw_bias_rad_s)


def _finite_rest(rest_m: float) -> float:
    if not math.isfinite(rest_m):
        raise GaitError(f"replan: rest_m must be finite, got {rest_m!r}")
    return float(rest_m)


def set_yaw_bias(state: GaitState, rate_rad_s: float) -> GaitState:
    """Set the heading-hold yaw-rate bias (clipped to +-max_yaw_bias_rad_s; 0 = off). It adds
    rate * half_cycle to the dtheta of each non-closing half cycle that starts while set."""
    if not math.isfinite(rate_rad_s):
        raise GaitError(f"yaw bias must be finite, got {rate_rad_s!r}")
    lim = state.config.max_bias_rad_s
    rate = min(lim, max(-lim, float(rate_rad_s))) + 0.0
    return _state(
        state.config,
        state.motion,
        state.half,
        state.elapsed_ns,
        state.steps_taken,
        state.pose,
        state.stop_requested,
        rate,
    )


def reset_odometry(state: GaitState, pose: Pose2 | None = None) -> GaitState:
    """Idle only: put the odometry at ``pose`` (default the origin)."""
    if state.half is not None:
        raise GaitError("odometry can only be reset while idle")
    p = IDENTITY if pose is None else pose.as_tuple()
    return _state(state.config, None, None, 0, 0, p, state.stop_requested, state.yaw_bias_rad_s)
