"""The controller: commands in, one tick of goals out. Synchronous: no I/O, no awaits.

It owns the safety mode (daemon.safety), the queue of motions, the gait state and the posture
moves (stand up, sit down). ``submit`` answers a command at once (accepted, or refused with a
reason and no change of state); ``tick(now_ns, senses)`` runs inside the 50 Hz loop with the
fresh sensor values of that tick (``SenseInputs``, from daemon/senses.py) and returns the goals
to send, the torque change to make and what telemetry needs. Every foot target goes through
``gait.kinematics.inverse`` and every joint angle through the servo calibration before it
becomes a goal; anything refused there never reaches a servo.

Every change of ``mode`` goes through the safety table (``safety.next_state``) in one place,
``_fire``; ``activity`` (an ``Activity``) says what the robot is doing within its mode.

What the controller knows of the servo bus comes through ``bus`` (a ``BusView``, the bus
task's state, set by the app): ``reset`` is refused while the bus is lost, re-arms every servo
at Torque Limit 0 (the bus task does the writes) and names the ones known limp; and
``tracking_fault`` says when a joint has not followed its goal (farther than
``tracking_error_deg`` for longer than ``tracking_error_s``, and not moving toward it): a
FAULT naming the servo,
whatever the cause (limp after an alarm shutdown, blocked, a slipped horn).

Issue 11: distance motions and turns are planned with the stride gains (``stride``,
gait.motions.StrideGains) and the odometry counts what they walk; a forward motion may end
on the range (``by range``, or ``range_closed``): its goal from the standing range, the rest
re-planned at each half-cycle boundary (gait.trot.replan) from a fit of the readings, and
``last_motion`` (in ``status``) and a "motion" event say what ended it. Heading hold judges
whole cycles (HEADING_DEAD_BAND_RAD).

May import: the standard library, numpy, daemon.grammar, daemon.safety, drivers' calibration and
errors, gait. Not asyncio, not telemetry, no clock: time comes in as ``now_ns``.
"""

from __future__ import annotations

import bisect
import enum
import math
import statistics
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from trotd.daemon import grammar as g
from trotd.daemon.safety import Event, Mode, Refused, next_state
from trotd.drivers.dynamixel.calibration import AX12_CENTRE_UNITS, UNITS_PER_RAD, ServoMap
from trotd.drivers.errors import ServoLimitError
from trotd.gait import kinematics, motions, posture, trot
from trotd.gait.errors import GaitError
from trotd.gait.geometry import GaitParams, RobotGeometry
from trotd.gait.kinematics import FootTargets, JointAngles
from trotd.gait.motions import DEFAULT_GAINS, StrideGains, StrideModel
from trotd.gait.odometry import Pose2


@dataclass(frozen=True, slots=True)
class Reply:
    ok: bool
    text: str

    def as_dict(self) -> dict[str, object]:
        return {"ok": True, "reply": self.text} if self.ok else {"ok": False, "error": self.text}


class Activity(enum.Enum):
    """What the robot is doing within its safety mode; ``.value`` is what the ``gait`` record
    and ``status`` show."""

    OFF = "off"  # torque off (OFF, or after a reset)
    HOLDING = "holding"  # torque on where the joints were
    STANDING_UP = "standing_up"
    STANDING = "standing"
    WALKING = "walking"
    STOPPING = "stopping"  # a stop was asked: the gait ends at the next step boundary
    SITTING_DOWN = "sitting_down"
    SITTING = "sitting"
    FAULT = "fault"


class SenseInputs(NamedTuple):
    """The senses as one tick sees them: only readings fresh enough to act on (None: off,
    stale or none yet). Built by daemon/senses.py ``Senses.snapshot``, every tick: immutable
    and built in one call, as ``TickOutput`` (issue 10)."""

    range_m: float | None = None
    range_age_s: float = 0.0  # how old the range reading is at the tick
    range_stamp_ns: int = 0  # when it was measured (0: unknown, taken as now - range_age_s)
    yaw_rad: float | None = None  # measured heading, counter-clockwise (the compass negated)
    yaw_stamp_ns: int = 0  # when it was measured


NO_SENSES = SenseInputs()
_new_tuple = tuple.__new__


class TickOutput(NamedTuple):
    """One tick's result: what goes to the bus, and what telemetry shows of the controller.

    Immutable, as a frozen dataclass would be, and built every tick with one call: a frozen
    dataclass's ``__init__`` sets each of its 12 fields through ``object.__setattr__``
    (issue 10: 17k of the tick's ~250k instructions, callgrind; ``_make`` costs ~2k)."""

    goals: Mapping[int, int] | None  # None: send nothing this tick
    torque: bool | None  # a torque change to make, or None
    angles: JointAngles | None
    feet: FootTargets | None
    swing: tuple[bool, bool, bool, bool]
    mode: Mode = Mode.OFF
    activity: Activity = Activity.OFF
    motion: str | None = None  # the motion running, as the grammar writes it
    progress: float = 0.0  # of the motion running, 0-1
    phase: float = 0.0  # of the gait cycle, 0-1
    queued: int = 0
    odometry: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x_m, y_m, yaw_rad


@dataclass(slots=True)
class _Posture:
    kind: str  # "stand" or "sit"
    elapsed_s: float  # advanced by dt_s a tick, like the gait: ticks, not wall time
    duration_s: float
    from_angles: JointAngles
    to_angles: JointAngles
    from_feet: FootTargets | None  # sit: interpolate feet (body lowers straight down)
    to_feet: FootTargets | None


class BusView(Protocol):
    """What the controller reads of the bus task's state (daemon/bus_task.py BusState)."""

    @property
    def lost(self) -> str | None: ...  # why the port is gone; None while it is up

    @property
    def tracking(self) -> Mapping[int, tuple[int, int, bool]]: ...
    # id -> (|present - goal| units, stamp of the read, moved toward the goal since the last)

    def limp_ids(self) -> Sequence[int]: ...

    def request_rearm(self) -> None: ...


DEG_PER_UNIT = 300.0 / 1023.0  # AX-12A position units (spec)
# A joint this far from its goal for this long does not follow it: a FAULT. The AX-12A turns
# at up to 354 deg/s (59 rpm, no load, 12 V; spec); the default gait asks at most ~220 deg/s
# of a tibia (a swing), so a healthy servo read one 20 ms tick after its goal moved lags
# ~4.4 deg, and a loaded one a few degrees more; 20 deg is four times that. A servo may fall
# behind for part of a swing (goal speed above what it gives under load): 0.5 s, the default
# gait's half cycle, is longer than any such swing, and a servo still moving toward its goal
# (bus_task.CLOSING_UNITS between its reads) is late, not lost: the clock starts again.
# Config: control.tracking_error_deg / _s.
TRACKING_ERROR_DEG = 20.0
TRACKING_ERROR_S = 0.5
_TRACKED = (Mode.SITTING, Mode.STANDING, Mode.WALKING)  # goals go out, torque on
# The modes the tick tests, as module names: on Python 3.11 reading ``Mode.WALKING`` costs
# ~1.3k instructions (EnumType defines __getattr__, so every attribute of an enum class is
# read through slot_tp_getattr_hook), a module global ~0.1k (callgrind, /tmp/h2).
_NO_GOALS = (Mode.OFF, Mode.FAULT)
_SITTING = Mode.SITTING
_WALKING = Mode.WALKING

# Heading hold (issue 11). The trot itself yaws the body back and forth each cycle (the sim:
# -0.3..+0.6 deg, not centred on the standing heading), so a low-passed bearing steers
# against a heading the robot does not keep: hold on and off differed by noise. The hold now
# compares like with like: the drift (bearing - odometry yaw) averaged over the last full
# cycle against its average over the first steady one (half cycles 2 and 3) gives the drift
# per metre walked, so the drift since the start (the sway's offset cancels); the bias turns
# it back, beyond a dead band at what those means can tell (CMPS11 noise 0.3 deg sd, 0.1 deg
# steps, ~10 readings a cycle: ~0.14 deg sd for a difference of two means). A kick beyond
# HEADING_KICK_RAD on the filtered bearing is corrected at once, as before.
HEADING_DEAD_BAND_RAD = math.radians(0.25)
HEADING_KICK_RAD = math.radians(2.0)
_HOLD_REF_HALVES = (2, 3)

_NO_SWING = (False, False, False, False)
PresentAngles = tuple[tuple[float | None, float | None, float | None], ...]


def _smooth(u: float) -> float:
    u = 0.0 if u < 0.0 else 1.0 if u > 1.0 else u
    return u * u * (3.0 - 2.0 * u)


def _lerp_angles(a: JointAngles, b: JointAngles, s: float) -> JointAngles:
    return tuple(  # type: ignore[return-value]
        tuple(x + (y - x) * s for x, y in zip(la, lb, strict=True))
        for la, lb in zip(a, b, strict=True)
    )


class GoalUnits:
    """``ServoMap.goals`` with each joint's constants worked out once (issue 10: the tick's
    cost), the same units bit for bit, and ``ServoMap.goals`` itself raises the same
    ServoLimitError (naming the joint) when a joint is out of its range.

    ``JointCalibration.to_units`` is ``round(512 + direction * (a - centre) * UNITS_PER_RAD)``;
    here it is ``round(512.0 + (a - centre) * (direction * UNITS_PER_RAD))``. For a direction
    of +1 or -1 the two are the same double: multiplying by -1 only flips the sign, and IEEE
    754 rounding to nearest is symmetric in sign, so (-t) * U == t * (-U) exactly; the int
    512 becomes the double 512.0 exactly in ``512 + x``, and addition commutes exactly. A map
    with any other direction (the config allows only +-1), or not 4 legs of 3 joints, goes
    the long way (``ServoMap.goals``). Rounding: ``float.__round__``, what ``round`` calls for
    a float, without ``round``'s look-up of ``__round__`` on the type (a bound method built
    and freed per joint). Written out per leg rather than a loop per joint: callgrind, a
    walking tick's goals 33.5k -> 20.9k instructions (/tmp/h2/micro_goal.py)."""

    __slots__ = ("servo_map", "_legs", "_ids")

    def __init__(self, servo_map: ServoMap) -> None:
        self.servo_map = servo_map
        joints = servo_map.joints
        self._ids = dict.fromkeys((j.servo_id for j in joints), 0)  # the goals' order
        # Per leg: (id, centre rad, units per rad signed, min units, max units) x 3, flat.
        self._legs: tuple[tuple[Any, ...], ...] | None = None
        if len(joints) == 12 and all(j.direction in (1, -1) for j in joints):
            self._legs = tuple(
                tuple(x for j in joints[i:i + 3] for x in (
                    j.servo_id, math.radians(j.centre_deg), j.direction * UNITS_PER_RAD,
                    j.min_units, j.max_units))
                for i in range(0, 12, 3))

    def __call__(self, angles: Sequence[Sequence[float]]) -> dict[int, int]:
        legs = self._legs
        if legs is None:
            return self.servo_map.goals(angles)
        out = self._ids.copy()  # 12 keys already: no resize as they are set
        r = _round
        for (a0, a1, a2), (s0, c0, d0, l0, h0, s1, c1, d1, l1, h1, s2, c2, d2, l2, h2) in zip(
                angles, legs, strict=True):
            u0 = r(_CENTRE + (a0 - c0) * d0)
            u1 = r(_CENTRE + (a1 - c1) * d1)
            u2 = r(_CENTRE + (a2 - c2) * d2)
            if not (l0 <= u0 <= h0 and l1 <= u1 <= h1 and l2 <= u2 <= h2):
                return self.servo_map.goals(angles)  # raises, naming the joint
            out[s0] = u0
            out[s1] = u1
            out[s2] = u2
        return out


_CENTRE = float(AX12_CENTRE_UNITS)
_round = float.__round__


# Range-closed distance (issue 11). The HC-SR04's spec: 3 mm resolution (drivers/hcsr04.py
# RESOLUTION_M); the sim's noise of one reading is 2 mm sd (range.noise_m as the experiment
# sets it; sd of a 3 mm step alone is 0.9 mm): together ~2.2 mm. Each estimate's uncertainty
# follows from it (see _RangeClosed.fit).
RANGE_SD_M = 0.0022
# How far the stride's gain may be off, as the fit takes it: +-10 % without a calibration
# (the sim walks 8-10 % short of gain 1), +-1 % with one (trotd calibrate stride fits it to
# ~0.5 %; a trial's feet, start and battery move it by about as much).
RANGE_GAIN_SD = 0.1
RANGE_GAIN_SD_CALIBRATED = 0.01
RANGE_GAIN_BOUNDS = (0.7, 1.3)
# Inside a half cycle the body does not move at the constant rate the odometry interpolates:
# the sim's hangs back through most of the stance and catches up near its end (~1 mm behind
# the odometry at the boundaries, 3-5 mm in between, whatever the step), and it is where the
# odometry says once standing. The fit takes it as an offset per fifth of the half cycle
# (RANGE_BOB_BINS) for the readings taken walking, none standing; each of about this size.
RANGE_BOB_SD_M = 0.004
# What the fit's model of that lag leaves unexplained, at a guess from the sim's trials.
RANGE_MODEL_SD_M = 0.001
RANGE_BOB_BINS = 5
# Standing readings taken within this before a motion starts give its start range.
RANGE_START_WINDOW_NS = 1_500_000_000
# A reading this far from what the others predict is another object (a leg, the floor).
RANGE_OUTLIER_M = 0.03


@dataclass(slots=True)
class _RangeClosed:
    """One range-closed forward motion: where it started (odometry pose), the range goal,
    and every reading as (progress along the start heading at its stamp, range)."""

    text: str
    distance_m: float  # as asked
    goal_m: float  # the range at which the body is to stop
    start_m: float
    origin: tuple[float, float, float]  # odometry at the start (x_m, y_m, yaw_rad)
    # (progress_m, half-cycle fraction, that half cycle's travel / max_step (0: standing),
    # range_m)
    readings: list[tuple[float, float, float, float]]
    gain_sd: float = RANGE_GAIN_SD
    last_half: int = -1
    lost: str | None = None
    replans: int = 0
    extra_halves: int = 0
    weight: float = 1.0  # of the range against the step count, at the last re-plan

    def progress(self, x_m: float, y_m: float) -> float:
        x0, y0, w0 = self.origin
        return (x_m - x0) * math.cos(w0) + (y_m - y0) * math.sin(w0)

    def fit(self, s_now: float) -> tuple[float, float, float]:
        """(range now, k, sd): least squares of range = R0 - k s + c[bin(f)] through the
        readings (s: progress; f: the half-cycle fraction at the reading, in RANGE_BOB_BINS
        bins, walking readings only; k: walked metres per odometry metre, pulled toward 1 by
        ``gain_sd``; each c toward 0 by RANGE_BOB_SD_M), at progress s_now once standing,
        and the sd of that estimate."""
        n = len(self.readings)
        nb = RANGE_BOB_BINS
        x = np.zeros((n + nb + 1, nb + 2))
        y = np.zeros(n + nb + 1)
        for i, (p, f, w, r) in enumerate(self.readings):
            x[i, 0], x[i, 1] = 1.0, -p
            if w > 0.0:  # walking
                x[i, 2 + round(f * nb) % nb] = 1.0
            y[i] = r
        wk = RANGE_SD_M / self.gain_sd
        x[n, 1], y[n] = wk, wk  # prior k = 1
        for b in range(nb):
            x[n + 1 + b, 2 + b] = RANGE_SD_M / RANGE_BOB_SD_M
        a = x.T @ x
        beta = np.linalg.solve(a, x.T @ y)
        r0, k = float(beta[0]), float(beta[1])
        lo, hi = RANGE_GAIN_BOUNDS
        if not lo <= k <= hi:
            k = min(hi, max(lo, k))
            keep = [0, *range(2, nb + 2)]
            b2 = np.linalg.solve(a[np.ix_(keep, keep)], x[:, keep].T @ (y - x[:, 1] * k))
            r0 = float(b2[0])
        v = np.zeros(nb + 2)
        v[0], v[1] = 1.0, -s_now
        var = float(v @ np.linalg.solve(a, v))
        return r0 - k * s_now, k, RANGE_SD_M * math.sqrt(max(var, 0.0))


class Controller:
    def __init__(
        self,
        robot: RobotGeometry,
        params: GaitParams,
        servo_map: ServoMap,
        *,
        dt_s: float,
        queue_size: int = 16,
        deadman_s: float = 0.5,
        fault_action: str = "hold",
        limits: g.Limits | None = None,
        obstacle_stop_m: float | None = None,
        heading_gain_per_s: float | None = None,
        tracking_error_deg: float = TRACKING_ERROR_DEG,
        tracking_error_s: float = TRACKING_ERROR_S,
        stride: StrideGains = DEFAULT_GAINS,
        range_closed: bool = False,
        range_closed_max_m: float = 2.0,
    ) -> None:
        self.robot = robot
        self.params = params
        self.servo_map = servo_map
        self._goal_units = GoalUnits(servo_map)
        self.dt_s = dt_s
        self.deadman_ns = int(deadman_s * 1e9)
        self.fault_action = fault_action
        self.limits = limits or g.Limits()
        self.mode = Mode.OFF
        self.activity = Activity.OFF
        self.queue: deque[g.Move | g.Turn] = deque()
        self.queue_size = queue_size
        self.gait = trot.initial_state(robot, params)
        self.motion_text: str | None = None
        self.fault: str | None = None
        self.neutral_feet = posture.neutral_feet(robot, params)
        self.neutral_angles = kinematics.inverse(self.neutral_feet, robot)
        self.sit_feet = posture.sit_feet(robot, params)
        self.sit_angles = kinematics.inverse(self.sit_feet, robot)
        # The last IK's feet and angles (of ``robot``, the controller's for its life), and the
        # last goals and their angles (by ``_goal_units``): standing, the same ones come again
        # (tick). Held, so compared by identity they cannot be stale.
        self._ik_feet: FootTargets | None = None
        self._ik_angles = self.neutral_angles
        self._goals_of: JointAngles | None = None
        self._goals: dict[int, int] = {}
        self.angles: JointAngles | None = None  # last commanded
        self.feet: FootTargets | None = None
        # The latest known present angles per leg; None where a servo has not answered yet.
        self.present: PresentAngles | None = None
        self._posture: _Posture | None = None
        self._torque: bool | None = None  # pending torque change
        self._walk_until_ns = 0
        self._walking_velocity = False
        self.stop_reason: str | None = None  # why the last motion stopped early, if it did
        # Senses: each tick brings the fresh ones (SenseInputs); the decisions about them are
        # made here. A command between ticks is judged on the last tick's.
        self.obstacle_stop_m = obstacle_stop_m
        self.heading_gain_per_s = heading_gain_per_s
        self.senses = NO_SENSES
        self._current: g.Move | g.Turn | g.Walk | None = None  # set by _set_current only
        self._turning = False  # _current turns (a turn, or a walk with a turn rate)
        self._current_forward = False  # _current walks forward (the rangefinder sees ahead)
        self._hold_yaw_rad: float | None = None
        # (progress_m, bearing - hold - odometry yaw) of each fresh compass reading of the
        # straight motion being walked, by the index of the half cycle it was taken in; the
        # stamp of the last one; the last half cycle judged; the odometry at the start (x_m,
        # y_m, yaw_rad).
        self._hold_samples: dict[int, list[tuple[float, float]]] = {}
        self._hold_origin = (0.0, 0.0, 0.0)
        self._hold_kicked = False  # a kick this motion: held on the filtered bearing
        self._hold_stamp = -1
        self._hold_half = -1
        self._yaw_filtered: float | None = None
        self._last_odom_yaw = 0.0
        # The last tick's odometry and the gait state it is of: the next tick's yaw filter
        # starts from the same state, so it need not work it out again (issue 10: the cost).
        self._odom_gait: trot.GaitState | None = None
        self._odom: Pose2 | None = None
        self._turned_at_ns = -1
        self._yaw_alpha = 1.0 - math.exp(-dt_s / params.half_cycle_s)
        self._half_cycle_s = params.half_cycle_s  # a property of GaitParams: a call a read
        self.events: list[tuple[str, str]] = []  # (kind, text) for telemetry, drained by the app
        self.bus: BusView | None = None  # the bus task's state (set by the app)
        self.tracking_error_units = tracking_error_deg / DEG_PER_UNIT
        self.tracking_error_ns = int(tracking_error_s * 1e9)
        self._off_track: dict[int, int] = {}  # id -> stamp of its first read past the bound
        # Stride calibration and range-closed distance (issue 11).
        self.stride = stride
        self.range_closed = range_closed
        self.range_closed_max_m = range_closed_max_m
        self._ranges: deque[tuple[int, float]] = deque(maxlen=32)  # (stamp_ns, range_m)
        self._range_stamp = -1
        # (now_ns, x_m, y_m) of the odometry each walking tick: where the body was when a
        # reading was taken.
        # (now_ns, x_m, y_m, half-cycle fraction, the half cycle's travel / max_step)
        self._odom_hist: deque[tuple[int, float, float, float, float]] = deque(maxlen=200)
        self._idle_since_ns = 0
        self._rc: _RangeClosed | None = None
        self.last_motion: dict[str, object] | None = None  # how the last motion ended

    # --- state views -----------------------------------------------------------------
    @property
    def settled(self) -> bool:
        """Nothing running or waiting: the next script line may go."""
        if self.mode is _WALKING or self._posture is not None or self.queue:
            return False
        return True

    def status(self) -> dict[str, object]:
        x, y, yaw = self.gait.odometry.as_tuple()
        return {
            "mode": self.mode.value,
            "activity": self.activity.value,
            "motion": self.motion_text,
            "queue": len(self.queue),
            "fault": self.fault,
            "odometry": {"x_m": round(x, 5), "y_m": round(y, 5),
                         "yaw_deg": round(math.degrees(yaw), 3)},
            "last_motion": self.last_motion,
        }

    # --- commands --------------------------------------------------------------------
    def submit(self, cmd: g.Command, now_ns: int) -> Reply:
        """Answer a command at once. A refusal changes nothing."""
        try:
            return self._submit(cmd, now_ns)
        except Refused as e:
            return Reply(False, f"{g.format_command(cmd)}: {e}")
        except GaitError as e:
            return Reply(False, f"{g.format_command(cmd)}: {e}")

    def _allowed(self, event: Event) -> None:
        """Refused (nothing changed) unless the safety table allows ``event`` now."""
        next_state(self.mode, event)

    def _fire(self, event: Event) -> Mode:
        """The one place the mode changes: through the safety table."""
        self.mode = next_state(self.mode, event)
        return self.mode

    def _submit(self, cmd: g.Command, now_ns: int) -> Reply:
        text = g.format_command(cmd)
        if isinstance(cmd, g.Status):
            return Reply(True, self._status_line())
        if isinstance(cmd, g.Estop):
            self.estop("estop")
            return Reply(True, "estop: torque off")
        if isinstance(cmd, g.Reset):
            self._allowed(Event.RESET)
            bus = self.bus
            if bus is not None and bus.lost is not None:
                return Reply(False, f"reset: the servo bus is lost ({bus.lost}); waiting "
                                    "for it to come back")
            self._fire(Event.RESET)
            self.fault = None
            self.activity = Activity.OFF
            self._posture = None
            self.queue.clear()
            self._torque = False
            self._off_track.clear()
            rearm = ""
            if bus is not None:
                bus.request_rearm()
                limp = list(bus.limp_ids())
                if limp:
                    rearm = "; re-arming " + ", ".join(self._servo_name(i) for i in limp) + \
                        " (Torque Limit 0 -> Max Torque)"
            return Reply(True, f"reset: OFF, torque off{rearm}; stand to continue")
        if isinstance(cmd, g.Stop):
            if self.request_stop("stop"):
                return Reply(True, "stop: ending at the next step boundary")
            return Reply(True, "stop: nothing moving")
        if isinstance(cmd, g.Torque):
            if cmd.on:
                self._allowed(Event.TORQUE_ON)
                if self.mode is Mode.OFF:
                    self._hold_present()
                    self.activity = Activity.HOLDING
                self._fire(Event.TORQUE_ON)
                return Reply(True, "torque on")
            self._fire(Event.TORQUE_OFF)
            self._posture = None
            self.activity = self._limp()
            self._torque = False
            return Reply(True, "torque off")
        if isinstance(cmd, g.Stand):
            self._allowed(Event.STAND)
            if self.mode in (Mode.STANDING, Mode.WALKING) and (
                    self._posture is None or self._posture.kind == "stand"):
                return Reply(True, "stand: already standing")
            self._begin_posture("stand", now_ns)
            self._fire(Event.STAND)
            return Reply(True, "stand: standing up")
        if isinstance(cmd, g.Sit):
            self._allowed(Event.SIT)
            if (self.mode is Mode.SITTING and self._posture is None
                    and self.activity is Activity.SITTING):
                return Reply(True, "sit: already sitting")
            self.queue.clear()
            self._begin_posture("sit", now_ns)
            self._fire(Event.SIT)
            return Reply(True, "sit: sitting down")
        if isinstance(cmd, g.Walk):
            self._allowed(Event.MOVE)
            self.queue.clear()
            vx, vy, wz = cmd.vx_m_s, cmd.vy_m_s, cmd.wz_rad_s
            blocked = self._obstacle_refusal(cmd)
            if blocked:
                return Reply(False, f"{text}: {blocked}")
            if self.mode is Mode.WALKING and self._walking_velocity:
                self.gait = trot.set_velocity(self.gait, vx, vy, wz, gains=self.stride)
                self._begin_motion(cmd)
            else:
                if self.mode is Mode.WALKING:
                    what = "stopping" if self.gait.stopping else "a distance motion is running"
                    return Reply(False, f"{text}: {what}: wait until it ends, or stop")
                self.gait = trot.set_velocity(self.gait, vx, vy, wz, gains=self.stride)
                self._walking_velocity = True
                self._begin_motion(cmd)
                self.motion_text = text
                if self._posture is None:  # else it walks once it has stood up
                    self.activity = Activity.WALKING
            self._walk_until_ns = now_ns + self.deadman_ns
            self._fire(Event.MOVE)
            return Reply(True, f"{text}: walking (stops {self.deadman_ns / 1e9:g} s after the "
                               "last walk)")
        if isinstance(cmd, (g.Move, g.Turn)):
            self._allowed(Event.MOVE)
            if self._walking_velocity:
                return Reply(False, f"{text}: a walk is running: stop first")
            if len(self.queue) >= self.queue_size:
                return Reply(False, f"{text}: queue full ({self.queue_size} motions): "
                                    "wait, or stop")
            blocked = self._obstacle_refusal(cmd)
            if blocked:
                return Reply(False, f"{text}: {blocked}")
            self._plan(cmd)  # validates: an unreachable plan is refused here, not mid-stride
            self.queue.append(cmd)
            if self._posture is None:  # the next tick starts it; after standing up, if not
                self._fire(Event.MOVE)
            return Reply(True, f"{text}: queued ({len(self.queue)} waiting)")
        return Reply(False, f"{text}: not a command the controller knows")

    def status_brief(self) -> str:
        x, y, yaw = self.gait.odometry.as_tuple()
        return (f"{self.mode.value}, odometry x {x * 100:.1f} cm, y {y * 100:.1f} cm, "
                f"yaw {math.degrees(yaw):.1f} deg")

    def set_yaw_bias(self, rate_rad_s: float) -> None:
        """Heading hold's yaw-rate correction; the gait clips it and applies it per step."""
        self.gait = trot.set_yaw_bias(self.gait, rate_rad_s)

    def _status_line(self) -> str:
        x, y, yaw = self.gait.odometry.as_tuple()
        parts = [self.mode.value, self.activity.value]
        if self.motion_text:
            parts.append(self.motion_text)
        if self.queue:
            parts.append(f"{len(self.queue)} queued")
        if self.fault:
            parts.append(f"fault: {self.fault}")
        parts.append(f"odometry x {x * 100:.1f} cm, y {y * 100:.1f} cm, "
                     f"yaw {math.degrees(yaw):.1f} deg")
        return "; ".join(parts)

    def _plan(self, cmd: g.Move | g.Turn) -> motions.PlannedMotion:
        if isinstance(cmd, g.Move):
            return motions.plan_walk(cmd.direction, cmd.distance_m, self.params, self.stride)
        return motions.plan_turn(cmd.angle_rad, self.params, self.stride)

    def _idle_gait(self) -> trot.GaitState:
        """An idle gait (feet at neutral) that keeps the odometry so far."""
        fresh = trot.initial_state(self.robot, self.params)
        return trot.reset_odometry(fresh, self.gait.odometry)

    # --- faults and estop ---------------------------------------------------------------
    def estop(self, why: str) -> None:
        self._fire(Event.ESTOP)
        self._abandon_motion()
        self._torque = False
        self.activity = self._limp()
        self.events.append(("estop", why))

    def on_fault(self, kind: str, message: str) -> None:
        if self.mode is Mode.FAULT:
            return
        self._fire(Event.FAULT)
        self._abandon_motion()
        self.fault = f"{kind}: {message}"
        self.activity = Activity.FAULT
        if self.fault_action == "torque_off":
            self._torque = False

    def _servo_name(self, servo_id: int) -> str:
        try:
            return f"servo {servo_id} ({self.servo_map.by_id(servo_id).joint})"
        except KeyError:
            return f"servo {servo_id}"

    def tracking_fault(self, now_ns: int) -> tuple[str, int] | None:
        """(message, servo id) when a joint has been farther than the bound from its goal
        for longer than the bound without moving toward it, by the bus task's reads; None
        otherwise. Looks only while
        goals go out with torque on (SITTING, STANDING, WALKING); changes no mode: the app
        reports it as a fault, as it does the bus's."""
        bus = self.bus
        if bus is None or self.mode not in _TRACKED:
            self._off_track.clear()
            return None
        off = self._off_track
        bound = self.tracking_error_units
        tracking = bus.tracking
        # Every joint within the bound and none counted off (every tick of a healthy walk):
        # nothing to look at or to forget. The largest error is the first field of the
        # largest value (tuples compare field by field); one C loop rather than a Python one
        # a servo (issue 10: the check 10.4k -> 7.3k instructions a tick, callgrind).
        if not off and (not tracking or max(tracking.values())[0] <= bound):
            return None
        worst: tuple[int, int, int] | None = None  # (error units, id, since)
        for sid, (error_units, stamp_ns, closing) in tracking.items():
            # A servo still closing in is late, not lost: a goal faster than it turns, a
            # loaded leg. One that stays far and does not move is limp, blocked, or slipped.
            if error_units <= bound or closing:
                if off:  # issue 10: no dict.pop a servo a tick while every joint follows
                    off.pop(sid, None)
                continue
            since = off.setdefault(sid, stamp_ns)
            if now_ns - since >= self.tracking_error_ns and (
                    worst is None or error_units > worst[0]):
                worst = (error_units, sid, since)
        if worst is None:
            return None
        error_units, sid, since = worst
        return (f"{self._servo_name(sid)} is {error_units * DEG_PER_UNIT:.0f} deg from its goal "
                f"for {(now_ns - since) / 1e9:.1f} s: it does not follow (limp after an alarm "
                "shutdown, blocked, or a slipped horn?)", sid)

    def _limp(self) -> Activity:
        """The activity once torque is off: OFF, or still FAULT (only reset leaves it)."""
        return Activity.FAULT if self.mode is Mode.FAULT else Activity.OFF

    def _abandon_motion(self) -> None:
        """Drop whatever was moving or waiting, at once (estop, fault): no step boundary."""
        if self._current is not None and self.last_motion is not None:
            self.last_motion["ended_on"] = "stop"
            self.last_motion["why"] = "abandoned (estop or fault)"
        self._set_current(None)
        self._hold_yaw_rad = None
        self._rc = None
        self._idle_since_ns = -1
        self._posture = None
        self.queue.clear()
        self._walking_velocity = False
        self.gait = self._idle_gait()
        self.motion_text = None

    # --- posture -------------------------------------------------------------------------
    def _hold_present(self) -> None:
        angles = self._present_or(self.sit_angles)
        self.angles = angles
        self._torque = True

    def _present_or(self, fallback: JointAngles) -> JointAngles:
        if self.present is None:
            return self.angles or fallback
        return tuple(  # type: ignore[return-value]
            tuple(fb if p is None else p for p, fb in zip(lp, lf, strict=True))
            for lp, lf in zip(self.present, fallback, strict=True)
        )

    def _begin_posture(self, kind: str, now_ns: int) -> None:
        duration = self.params.posture_s
        if self.mode is Mode.OFF:
            start = self._present_or(self.sit_angles)
            self._torque = True
        else:
            start = self.angles or self._present_or(self.sit_angles)
        if kind == "stand":
            self._posture = _Posture(kind, 0.0, duration, start, self.neutral_angles,
                                     None, None)
            self.activity = Activity.STANDING_UP
        else:
            from_feet = self.feet if (self.mode is Mode.STANDING and self._posture is None
                                      and self.feet is not None) else None
            self._posture = _Posture(kind, 0.0, duration, start, self.sit_angles,
                                     from_feet, self.sit_feet if from_feet else None)
            self.activity = Activity.SITTING_DOWN
        self.gait = self._idle_gait()
        self.angles = start

    # --- the tick --------------------------------------------------------------------------
    def _filter_yaw(self, now_ns: int) -> None:
        # Low-pass the compass all the time (it is noisy, and each half cycle takes the bias it
        # sees at its start, so one noisy sample would steer a whole step); a straight motion
        # holds the filtered heading it started with.
        # A complementary filter: the gait's own yaw (what it commanded) carries the fast part,
        # so a turn does not leave the filter behind; the compass corrects the slow part.
        # A reading taken while the body turned describes a heading already left behind, so
        # only readings stamped after the last turning tick correct it.
        gait = self.gait
        odom = self._odom if gait is self._odom_gait else gait.odometry  # a pure function
        odom_yaw = odom.yaw_rad  # type: ignore[union-attr]
        turned = math.remainder(odom_yaw - self._last_odom_yaw, math.tau)
        self._last_odom_yaw = odom_yaw
        if self._yaw_filtered is not None:
            self._yaw_filtered += turned
        if self._turning:
            self._turned_at_ns = now_ns  # a turn, not heading hold's own small corrections
        measured = self.senses.yaw_rad
        if measured is None or self.senses.yaw_stamp_ns <= self._turned_at_ns:
            return
        if self._yaw_filtered is None:
            self._yaw_filtered = measured
        else:
            self._yaw_filtered += self._yaw_alpha * math.remainder(
                measured - self._yaw_filtered, math.tau)

    def tick(self, now_ns: int, senses: SenseInputs | None = None) -> TickOutput:
        """One control tick at ``now_ns`` with this tick's ``senses`` (None: the last tick's,
        for an extra tick between two, as estop pushes)."""
        if senses is not None:
            self.senses = senses
            if senses.range_m is not None:
                self._note_range(now_ns, senses)
        self._filter_yaw(now_ns)
        torque, self._torque = self._torque, None
        if self.mode in _NO_GOALS:
            return self._output(None, torque, self.angles, self.feet, _NO_SWING)
        swing = _NO_SWING
        try:
            if self._posture is not None:
                angles, feet = self._posture_step(now_ns)
            elif self.mode is _SITTING:
                angles, feet = self.angles or self.sit_angles, self.feet
            else:
                feet, swing = self._gait_step(now_ns)
                # IK is a pure function: standing, the gait gives the same feet (its neutral
                # stance, the same object) tick after tick, and they have the same angles.
                if feet is self._ik_feet:
                    angles = self._ik_angles
                else:
                    angles = kinematics.inverse(feet, self.robot)
                    self._ik_feet, self._ik_angles = feet, angles
            goal_units = self._goal_units
            if goal_units.servo_map is not self.servo_map:
                goal_units = self._goal_units = GoalUnits(self.servo_map)
                self._goals_of = None
            if angles is self._goals_of:
                # The same angles (standing, sitting, holding) by the same map: the same units
                # (GoalUnits is pure), a copy (each tick's goals are its own).
                goals = self._goals.copy()
            else:
                goals = goal_units(angles)
                self._goals_of, self._goals = angles, goals
        except (GaitError, ServoLimitError) as e:
            # Never send a pose that is out of reach or out of a servo's range: hold the last
            # one and fault.
            self.on_fault("gait", str(e))
            return self._output(None, torque if torque is not None else self._torque,
                                self.angles, self.feet, _NO_SWING)
        self.angles = angles
        self.feet = feet
        return self._output(goals, torque, angles, feet, swing)

    def _output(self, goals: Mapping[int, int] | None, torque: bool | None,
                angles: JointAngles | None, feet: FootTargets | None,
                swing: tuple[bool, bool, bool, bool]) -> TickOutput:
        gait = self.gait
        if gait is not self._odom_gait:  # GaitState is frozen: its odometry cannot change
            self._odom_gait, self._odom = gait, gait.odometry
        odom = self._odom
        assert odom is not None
        x_m, y_m, yaw_rad = odom  # a Pose2 is a NamedTuple: Pose2.as_tuple without the call
        # TickOutput._make without its frame: _make is tuple.__new__ and a length check.
        return _new_tuple(TickOutput, (goals, torque, angles, feet, swing, self.mode,
                                       self.activity, self.motion_text, gait.progress,
                                       gait.phase, len(self.queue), (x_m, y_m, yaw_rad)))

    def _posture_step(self, now_ns: int) -> tuple[JointAngles, FootTargets | None]:
        p = self._posture
        assert p is not None
        p.elapsed_s += self.dt_s
        u = p.elapsed_s / p.duration_s + 1e-9 if p.duration_s > 0 else 1.0
        s = _smooth(u)
        if p.from_feet is not None and p.to_feet is not None:
            feet = posture.interpolate_feet(p.from_feet, p.to_feet, s)
            angles = kinematics.inverse(feet, self.robot)
        else:
            angles = _lerp_angles(p.from_angles, p.to_angles, s)
            feet = kinematics.forward(angles, self.robot)
        if u >= 1.0:
            # The mode changed when the posture was asked for (STAND, SIT): only what the
            # robot is doing changes now.
            self._posture = None
            if p.kind == "stand":
                # A walk asked for while standing up starts now.
                walking = self.mode is Mode.WALKING
                self.activity = Activity.WALKING if walking else Activity.STANDING
                self.gait = self._idle_gait()
            else:
                self.activity = Activity.SITTING
        return angles, feet

    def _gait_step(self, now_ns: int) -> tuple[FootTargets, tuple[bool, bool, bool, bool]]:
        if self._walking_velocity and now_ns > self._walk_until_ns:
            self.request_stop("deadman")
            self.events.append(("deadman", "walk: no new walk within the deadman time"))
        if self.gait.idle and not self._walking_velocity:
            if self.queue:
                cmd = self.queue.popleft()
                plan = self._plan(cmd)
                self.gait = trot.start(self.gait, plan)
                self._begin_motion(cmd)
                self.motion_text = g.format_command(cmd)
                self._start_range_closed(cmd, plan, now_ns)
                self._fire(Event.MOVE)
                self.activity = Activity.WALKING
            elif self.mode is Mode.WALKING:
                self._motion_done()
        if self.mode is _WALKING:
            self._sense()
        self.gait, feet, swing = trot.step(self.gait, self.dt_s)
        gait = self.gait
        half = gait.half
        if half is not None:
            odom = gait.odometry
            self._odom_gait, self._odom = gait, odom  # _output and the next yaw filter's
            x_m, y_m, _ = odom
            self._odom_hist.append((now_ns, x_m, y_m, gait.half_fraction,
                                    abs(half.odom[0]) / self.params.max_step_m))
            self._idle_since_ns = -1
            return feet, swing  # not idle: nothing ends this tick
        if self._idle_since_ns < 0:
            self._idle_since_ns = now_ns  # standing from now
        if gait.idle and not self._walking_velocity:
            if self.mode is Mode.WALKING and not self.queue:
                self._motion_done()
            if self._current is not None:
                self._end_motion()
        return feet, swing

    def _motion_done(self) -> None:
        self._fire(Event.MOTION_DONE)
        self.motion_text = None
        self.activity = Activity.STANDING

    # --- senses ------------------------------------------------------------------------
    def _forward(self, cmd: g.Command | None) -> bool:
        if isinstance(cmd, g.Move):
            return cmd.direction == "forward"
        if isinstance(cmd, g.Walk):
            return cmd.vx_m_s > 0
        return False

    def _obstacle_refusal(self, cmd: g.Command) -> str | None:
        stop = self.obstacle_stop_m
        range_m = self.senses.range_m
        if stop is None or range_m is None or not self._forward(cmd):
            return None
        # The least a forward motion travels: its first step (a half step out, a half back).
        least = self.params.max_step_m
        if isinstance(cmd, g.Move):
            least = min(least, cmd.distance_m)
        if range_m - least < stop:
            return (f"obstacle {range_m * 100:.1f} cm ahead: a step would end inside the "
                    f"{stop * 100:.0f} cm stop distance")
        return None

    def _set_current(self, cmd: g.Move | g.Turn | g.Walk | None) -> None:
        """The motion running, and what the tick asks of it, worked out once (issue 10)."""
        self._current = cmd
        self._turning = isinstance(cmd, g.Turn) or (isinstance(cmd, g.Walk)
                                                    and cmd.wz_rad_s != 0)
        self._current_forward = self._forward(cmd)

    def _begin_motion(self, cmd: g.Move | g.Turn | g.Walk) -> None:
        self._set_current(cmd)
        self.stop_reason = None
        straight = isinstance(cmd, g.Move) or (isinstance(cmd, g.Walk) and cmd.wz_rad_s == 0)
        if straight and self.heading_gain_per_s is not None:
            if self._hold_yaw_rad is None or not isinstance(cmd, g.Walk):
                self._hold_yaw_rad = self._yaw_filtered
                self._hold_samples = {}
                self._hold_half = -1
                self._hold_origin = self.gait.odometry.as_tuple()
                self._hold_kicked = False
        else:
            self._hold_yaw_rad = None
            if self.gait.yaw_bias_rad_s:
                self.gait = trot.set_yaw_bias(self.gait, 0.0)

    def _end_motion(self) -> None:
        self._finish_range_closed()
        self._set_current(None)
        self._hold_yaw_rad = None
        if self.gait.yaw_bias_rad_s:
            self.gait = trot.set_yaw_bias(self.gait, 0.0)

    def _sense(self) -> None:
        """Obstacle stop and heading hold, once a tick while walking."""
        gait = self.gait
        stop = self.obstacle_stop_m
        range_m = self.senses.range_m
        if (stop is not None and range_m is not None and not gait.stopping
                and self.stop_reason is None and self._current_forward
                and (half := gait.half) is not None):
            # Travel still to come if the stop is asked now: the rest of this half cycle,
            # then the closing half step.
            # max(0.0, x) without the call (it returns 0.0 unless x > 0.0, NaN too)
            step_x = half.twist[0]
            step_x = step_x if step_x > 0.0 else 0.0
            body_x = half.body[0]
            body_x = body_x if body_x > 0.0 else 0.0
            # The reading is range_age_s old: the body has come closer since.
            ahead = range_m - self.senses.range_age_s * body_x / self._half_cycle_s
            if gait.at_boundary:
                # Stopping now ends half a step on; the next chance, a step and a half on.
                # Stop now if waiting would end inside the stop distance: never past it.
                stop_now = ahead - 1.5 * step_x < stop
            else:  # already late for this half cycle: stop as soon as it ends
                stop_now = ahead - ((1.0 - gait.half_fraction) * body_x + 0.5 * step_x) < stop
            if stop_now:
                self.request_stop("obstacle")
                self.events.append(("obstacle", f"obstacle {range_m * 100:.1f} cm ahead: "
                                    f"stopping at {stop * 100:.0f} cm"))
        if self._rc is not None:
            self._close_on_range()
        hold = self._hold_yaw_rad
        if hold is not None and self.heading_gain_per_s is not None:
            if self.senses.yaw_rad is None or self._yaw_filtered is None:
                bias = 0.0  # no fresh bearing: walk open loop rather than on a stale one
            else:
                error = math.remainder(hold - self._yaw_filtered, math.tau)
                if abs(error) > HEADING_KICK_RAD or self._hold_kicked:
                    # A kick: at once, and on the filtered bearing to the motion's end (a
                    # step is not a drift rate; the sway's bias is small beside it).
                    bias = self.heading_gain_per_s * error
                    self._hold_kicked = True
                else:
                    bias = self._held_bias(hold)
            if bias != self.gait.yaw_bias_rad_s:
                self.gait = trot.set_yaw_bias(self.gait, bias)

    def _held_bias(self, hold: float) -> float:
        """Heading hold's bias from whole cycles (see HEADING_DEAD_BAND_RAD), judged at the
        start of each half cycle: the drift per metre from the last cycle's mean against the
        first steady one's, the heading error = what the gait turned + that drift over the
        distance walked; 0 within the dead band; unchanged in between."""
        gait = self.gait
        half = gait.half
        bias = gait.yaw_bias_rad_s
        if half is None:
            return bias
        senses = self.senses
        yaw_rad = senses.yaw_rad
        fresh = yaw_rad is not None and senses.yaw_stamp_ns != self._hold_stamp
        i = half.index
        if not fresh and i == self._hold_half:
            return bias  # no new reading, and this half cycle judged (most ticks)
        x0, y0, w0 = self._hold_origin
        odom = self._odom if gait is self._odom_gait else gait.odometry  # a pure function
        assert odom is not None
        x_m, y_m, odom_yaw = odom
        progress = (x_m - x0) * math.cos(w0) + (y_m - y0) * math.sin(w0)
        turned = math.remainder(odom_yaw - w0, math.tau)
        if fresh:
            assert yaw_rad is not None
            self._hold_stamp = senses.yaw_stamp_ns
            sample = (progress, math.remainder(yaw_rad - hold - turned, math.tau))
            samples = self._hold_samples.get(i)
            if samples is None:
                self._hold_samples[i] = [sample]
            else:
                samples.append(sample)
        if i == self._hold_half:
            return bias
        self._hold_half = i
        if i < 6 or half.closing:
            return 0.0
        # The samples of the reference halves and of the last two, by half cycle: not a walk
        # through every sample of the motion at each half cycle (issue 10: that grew with the
        # walk's length). The same means: fmean is fsum (exact, whatever the order) / count.
        by_half = self._hold_samples
        ref = [s for k in _HOLD_REF_HALVES for s in by_half.get(k, ())]
        cur = [s for k in range(i - 2, i) for s in by_half.get(k, ())]
        if not ref or not cur:
            return 0.0
        p_ref = statistics.fmean([p for p, _ in ref])
        p_cur = statistics.fmean([p for p, _ in cur])
        if abs(p_cur - p_ref) < 0.01:  # not walked far enough (or sideways) to tell a rate
            return 0.0
        change = statistics.fmean([d for _, d in cur]) - statistics.fmean([d for _, d in ref])
        # The drift before the first steady cycle, at the rate since.
        error = -(turned + change * p_cur / (p_cur - p_ref))
        if abs(error) < HEADING_DEAD_BAND_RAD:
            return 0.0
        assert self.heading_gain_per_s is not None
        return self.heading_gain_per_s * error

    # --- range-closed distance (issue 11) ---------------------------------------------
    def _note_range(self, now_ns: int, senses: SenseInputs) -> None:
        """Keep each new reading (a reading is new when its stamp is); a range-closed motion
        takes it as (progress at its stamp, range)."""
        stamp = senses.range_stamp_ns or now_ns - round(senses.range_age_s * 1e9)
        if stamp == self._range_stamp:
            return
        self._range_stamp = stamp
        r = senses.range_m
        assert r is not None
        self._ranges.append((stamp, r))
        rc = self._rc
        if rc is None or rc.lost is not None:
            return
        x, y, f, w = self._odom_at(stamp)
        p = rc.progress(x, y)
        predicted, _, _ = rc.fit(p)
        if abs(r - predicted) > RANGE_OUTLIER_M:
            return  # something else crossed the beam
        half = self.gait.half
        if half is not None and (half.index == 0 or half.closing):
            # The first and the closing half steps move the body unlike the full steps
            # between (from and to a stand): their lag is not the others', so they are left
            # out rather than given bins of their own from a reading or two.
            return
        rc.readings.append((p, f, w, r))

    def _odom_at(self, stamp_ns: int) -> tuple[float, float, float, float]:
        """The odometry (x_m, y_m) at ``stamp_ns``, interpolated between walking ticks (the
        body stood still before the first and since the last), and the half-cycle fraction
        and travel (in max steps) of the tick before (0, 0 standing)."""
        hist = self._odom_hist
        gait = self.gait
        if not hist or stamp_ns >= hist[-1][0]:
            o = gait.odometry
            half = gait.half
            w = 0.0 if half is None else abs(half.odom[0]) / self.params.max_step_m
            return o.x_m, o.y_m, gait.half_fraction, w
        i = bisect.bisect_left(hist, (stamp_ns,))
        if i == 0:
            return hist[0][1], hist[0][2], 0.0, 0.0
        (t0, x0, y0, f0, w0), (t1, x1, y1, _, _) = hist[i - 1], hist[i]
        u = (stamp_ns - t0) / (t1 - t0) if t1 > t0 else 1.0
        return x0 + u * (x1 - x0), y0 + u * (y1 - y0), f0, w0

    def _start_range_closed(self, cmd: g.Move | g.Turn, plan: motions.PlannedMotion,
                            now_ns: int) -> None:
        """Decide at a motion's start whether it ends on the range (and its goal), or on its
        step count (and why); last_motion says which until the motion ends."""
        text = g.format_command(cmd)
        self._rc = None
        wanted = isinstance(cmd, g.Move) and (
            cmd.by == "range" or (cmd.by is None and self.range_closed))
        self.last_motion = {"name": text, "ended_on": None, "why": plan.note or None,
                            "goal_m": None, "range_end_m": None}
        if not wanted:
            return
        assert isinstance(cmd, g.Move)
        if cmd.direction != "forward":
            self._steps_because(f"{cmd.direction} is not seen by the rangefinder (it looks "
                                "forward)")
            return
        if not plan.steps:
            self._steps_because(plan.note or "no steps to walk")
            return
        since = max(self._idle_since_ns, now_ns - RANGE_START_WINDOW_NS)
        standing = [r for t, r in self._ranges if t >= since]
        far = self.range_closed_max_m
        if not standing:
            self._steps_because("no fresh range reading while standing")
            return
        start = statistics.median(standing)
        if start > far:
            self._steps_because(f"no target ahead within {far:.2f} m")
            return
        # The obstacle stop must not end it first: it stops 1.5 steps before its distance.
        margin = 0.0 if self.obstacle_stop_m is None else \
            self.obstacle_stop_m + 1.5 * self.params.max_step_m
        if start - cmd.distance_m <= margin:
            self._steps_because(f"the target {start:.3f} m ahead is too near for "
                                f"{cmd.distance_m * 100:.4g} cm (the obstacle stop would end "
                                "it first)")
            return
        o = self.gait.odometry
        rc = _RangeClosed(text, cmd.distance_m, start - cmd.distance_m, start,
                          (o.x_m, o.y_m, o.yaw_rad), [(0.0, 0.0, 0.0, r) for r in standing],
                          RANGE_GAIN_SD if self.stride == DEFAULT_GAINS else
                          RANGE_GAIN_SD_CALIBRATED)
        self._rc = rc
        self.last_motion = {"name": text, "ended_on": "range", "why": None,
                            "goal_m": round(rc.goal_m, 4), "range_start_m": round(start, 4),
                            "range_end_m": None}

    def _steps_because(self, why: str) -> None:
        lm = self.last_motion
        assert lm is not None
        lm["ended_on"] = "steps"
        lm["why"] = why

    def _close_on_range(self) -> None:
        """At each half-cycle boundary: the range now (the fit of every reading of the
        motion, each at the odometry of its stamp), and the rest of the motion re-planned to
        stop the body at the goal. No fresh reading: the motion ends on its step count."""
        rc = self._rc
        gait = self.gait
        half = gait.half
        if rc is None or rc.lost is not None or half is None or gait.stopping:
            return
        if half.index == rc.last_half:
            return
        rc.last_half = half.index
        odom = gait.odometry
        s_now = rc.progress(odom.x_m, odom.y_m)
        if self.senses.range_m is None:
            # Finish on the step count: the rest of the distance by the stride's own gains
            # (not by a gain fitted to a few readings).
            rc.lost = "target lost mid-walk (no fresh reading)"
            self.gait = trot.replan(gait, rc.distance_m - s_now)
            return
        range_now, k, sd = rc.fit(s_now)
        # The range's rest and the stride's (the step count's), each by its uncertainty: a
        # calibrated stride is known to ~1 mm + 1 % of the distance, the range's fit to its
        # sd and ~1 mm of model (the lag inside a step): so a short walk trusts the steps
        # more, a long one or an uncalibrated stride the range.
        sd_range = math.hypot(sd, RANGE_MODEL_SD_M)
        sd_steps = math.hypot(RANGE_MODEL_SD_M, rc.gain_sd * rc.distance_m)
        w = sd_steps**2 / (sd_steps**2 + sd_range**2)
        rest = w * (range_now - rc.goal_m) + (1.0 - w) * (rc.distance_m - s_now)
        k = 1.0 + w * (k - 1.0)
        sd = 1.0 / math.sqrt(1.0 / sd_range**2 + 1.0 / sd_steps**2)
        rc.weight = w
        motion = gait.motion
        assert isinstance(motion, motions.PlannedMotion)
        m = motion.model
        model = StrideModel(m.gain_x * k, m.gain_theta, m.yaw_per_m, m.offset)
        if half.closing:
            # One more step only if the body would stop short by more than the estimate's
            # uncertainty; at most a few (a body that does not advance is not walked on).
            if gait.elapsed_ns or rest - 0.5 * model.walked(half.prev)[0] - m.offset[0] \
                    <= max(sd, 0.001) or rc.extra_halves >= 4:
                return
            rc.extra_halves += 2
        self.gait = trot.replan(gait, rest, model)
        rc.replans += 1

    def _finish_range_closed(self) -> None:
        lm = self.last_motion
        rc, self._rc = self._rc, None
        if lm is None:
            return
        if self.stop_reason is not None:
            lm["ended_on"] = "stop"
            lm["why"] = f"stopped ({self.stop_reason})"
        elif rc is not None:
            odom = self.gait.odometry
            range_end, _, _ = rc.fit(rc.progress(odom.x_m, odom.y_m))
            lm["range_end_m"] = round(range_end, 4)
            lm["range_weight"] = round(rc.weight, 3)
            if rc.lost is not None:
                lm["ended_on"], lm["why"] = "steps", rc.lost
        elif lm["ended_on"] is None:
            lm["ended_on"] = "steps"
        if lm["ended_on"] == "range" or rc is not None or lm["why"]:
            self.events.append(("motion", self._motion_line(lm)))

    @staticmethod
    def _motion_line(lm: Mapping[str, object]) -> str:
        name, ended, why = lm["name"], lm["ended_on"], lm["why"]
        if ended == "range":
            return (f"{name}: ended on range (goal {lm['goal_m']:.3f} m, measured "
                    f"{lm['range_end_m']:.3f} m)")
        what = "step count" if ended == "steps" else "a stop"
        return f"{name}: ended on {what}" + (f" ({why})" if why else "")

    def request_stop(self, reason: str) -> bool:
        """Stop at the next step boundary with the feet placed, and drop what is queued (a
        stop command, the deadman, an obstacle, shutdown). True if something was moving."""
        self.queue.clear()
        walking = self.mode is Mode.WALKING
        self._fire(Event.STOP)  # WALKING stays WALKING until the feet are placed
        if walking:
            self.gait = trot.request_stop(self.gait)
            self._walking_velocity = False
            self.activity = Activity.STOPPING
            self.stop_reason = reason
        return walking
