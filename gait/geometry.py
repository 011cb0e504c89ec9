"""Robot geometry and gait parameters: frozen values, no behaviour beyond derived constants.

Frames (DESIGN §2): body x forward, y left, z up, origin at the body centre at the height of
the femur axes. Leg frame: origin on the coxa axis at femur-axis height, x along the leg's
neutral (outward) direction, z up. Metres and radians throughout.

Joint angles, geometric convention (what the joint limits are written in, identical for the
left and the right legs):
  coxa  0 = leg along its neutral direction, + = toward the leg frame's +y (CCW seen from above);
  femur 0 = femur horizontal, + = femur raised (knee up);
  tibia 0 = leg straight, + = knee bent (foot folded under the knee); knee-above-foot solutions
        only, so the tibia angle is in [0, pi].
Left legs (``mirror=True``) report every angle negated (kinematics.inverse_leg returns the
negated angles, forward_leg un-negates them), so mirrored servos see mirrored commands; the
limits below are checked on the geometric angle, so one set of numbers reads the same on
both sides.

This module is not kinematics (gait.kinematics) and not validation of a parameter set
against the workspace (gait.workspace.check_params).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = [
    "JOINT_NAMES",
    "LEG_NAMES",
    "GaitParams",
    "JointLimits",
    "LegGeometry",
    "RobotGeometry",
    "leg_name",
]

LEG_NAMES: tuple[str, str, str, str] = ("front_left", "front_right", "rear_left", "rear_right")
JOINT_NAMES: tuple[str, str, str] = ("coxa", "femur", "tibia")

_ABBREVIATIONS = {"fl": "front_left", "fr": "front_right", "rl": "rear_left", "rr": "rear_right"}


def leg_name(text: str) -> str:
    """The canonical leg name for what a person typed: "FL", "fl", "front-left", "Front Left".

    Raises ValueError naming what was accepted.
    """
    key = "_".join(text.strip().lower().replace("-", " ").replace("_", " ").split())
    if key in LEG_NAMES:
        return key
    if key in _ABBREVIATIONS:
        return _ABBREVIATIONS[key]
    raise ValueError(
        f"unknown leg {text!r}: expected one of {', '.join(LEG_NAMES)} or FL, FR, RL, RR"
    )


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Allowed range of one joint, geometric convention (see the module docstring), radians."""

    min_rad: float
    max_rad: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_rad) and math.isfinite(self.max_rad)):
            raise ValueError(f"joint limits must be finite, got {self.min_rad}..{self.max_rad}")
        if self.min_rad > self.max_rad:
            raise ValueError(f"joint limits reversed: {self.min_rad} > {self.max_rad}")

    @staticmethod
    def deg(min_deg: float, max_deg: float) -> JointLimits:
        return JointLimits(math.radians(min_deg), math.radians(max_deg))

    def contains(self, angle_rad: float) -> bool:
        return self.min_rad <= angle_rad <= self.max_rad


# Default limits for this build (AX-12A, 300 degrees of travel, brackets of the paper's robot).
# coxa +-75 deg: neighbouring legs are 90 deg apart, so +-75 keeps a foot out of its
#   neighbour's sector with room to spare and the servo far from its 0/1023 ends.
# femur -90..+100 deg: from hanging straight down to just past vertical-up (stowing).
# tibia 0..150 deg: straight to folded; beyond ~150 the tibia bracket meets the femur.
COXA_LIMITS = JointLimits.deg(-75.0, 75.0)
FEMUR_LIMITS = JointLimits.deg(-90.0, 100.0)
TIBIA_LIMITS = JointLimits.deg(0.0, 150.0)

# Limit checks allow this much rounding beyond a limit, so IK(FK(q)) at a limit is accepted.
LIMIT_TOLERANCE_RAD = 1e-9
# Reach checks allow this much rounding beyond the annulus (acos argument then clamped).
REACH_TOLERANCE_M = 1e-9
# A foot closer than this to the coxa axis has no well-defined coxa angle.
NEAR_AXIS_M = 1e-3


@dataclass(frozen=True, slots=True)
class LegGeometry:
    """One leg: where it is mounted on the body and its link lengths and joint limits.

    mount_x_m, mount_y_m: the coxa axis in the body frame; mount_yaw_rad: the leg's neutral
    direction (the leg frame's x axis) in the body frame; mirror: True for left legs.
    """

    name: str
    mount_x_m: float
    mount_y_m: float
    mount_yaw_rad: float
    mirror: bool
    coxa_length_m: float
    femur_length_m: float
    tibia_length_m: float
    coxa_limits: JointLimits
    femur_limits: JointLimits
    tibia_limits: JointLimits
    # Derived constants for the 50 Hz path (kinematics); not part of the value's identity.
    _cos_yaw: float = field(init=False, repr=False, compare=False)
    _sin_yaw: float = field(init=False, repr=False, compare=False)
    _reach_min_m: float = field(init=False, repr=False, compare=False)
    _reach_max_m: float = field(init=False, repr=False, compare=False)
    _d2_min: float = field(init=False, repr=False, compare=False)
    _d2_max: float = field(init=False, repr=False, compare=False)
    _lf2_plus_lt2: float = field(init=False, repr=False, compare=False)
    _inv_2_lf_lt: float = field(init=False, repr=False, compare=False)
    # Each joint's limits widened by LIMIT_TOLERANCE_RAD (what kinematics checks against).
    _coxa_lo: float = field(init=False, repr=False, compare=False)
    _coxa_hi: float = field(init=False, repr=False, compare=False)
    _femur_lo: float = field(init=False, repr=False, compare=False)
    _femur_hi: float = field(init=False, repr=False, compare=False)
    _tibia_lo: float = field(init=False, repr=False, compare=False)
    _tibia_hi: float = field(init=False, repr=False, compare=False)
    _limits_tol: tuple[tuple[float, float], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.name not in LEG_NAMES:
            raise ValueError(f"unknown leg name {self.name!r}: expected one of {LEG_NAMES}")
        if not (self.femur_length_m > 0.0 and self.tibia_length_m > 0.0):
            raise ValueError(f"{self.name}: femur and tibia lengths must be > 0")
        if not self.coxa_length_m >= 0.0:
            raise ValueError(f"{self.name}: coxa length must be >= 0")
        lf, lt = self.femur_length_m, self.tibia_length_m
        lo, hi = abs(lf - lt), lf + lt
        d_lo = max(lo - REACH_TOLERANCE_M, 0.0)
        d_hi = hi + REACH_TOLERANCE_M
        s = object.__setattr__
        s(self, "_cos_yaw", math.cos(self.mount_yaw_rad))
        s(self, "_sin_yaw", math.sin(self.mount_yaw_rad))
        s(self, "_reach_min_m", lo)
        s(self, "_reach_max_m", hi)
        s(self, "_d2_min", d_lo * d_lo)
        s(self, "_d2_max", d_hi * d_hi)
        s(self, "_lf2_plus_lt2", lf * lf + lt * lt)
        s(self, "_inv_2_lf_lt", 1.0 / (2.0 * lf * lt))
        tol = LIMIT_TOLERANCE_RAD
        widened = tuple((lim.min_rad - tol, lim.max_rad + tol) for lim in self.limits)
        s(self, "_limits_tol", widened)
        for joint, (lo, hi) in zip(("coxa", "femur", "tibia"), widened, strict=True):
            s(self, f"_{joint}_lo", lo)
            s(self, f"_{joint}_hi", hi)

    @property
    def limits(self) -> tuple[JointLimits, JointLimits, JointLimits]:
        """(coxa, femur, tibia) limits."""
        return (self.coxa_limits, self.femur_limits, self.tibia_limits)

    @property
    def reach_m(self) -> tuple[float, float]:
        """(min, max) distance from the femur axis to the foot: |Lf - Lt|, Lf + Lt."""
        return (self._reach_min_m, self._reach_max_m)


@dataclass(frozen=True, slots=True)
class RobotGeometry:
    """The four legs, in LEG_NAMES order."""

    legs: tuple[LegGeometry, LegGeometry, LegGeometry, LegGeometry]

    def __post_init__(self) -> None:
        names = tuple(leg.name for leg in self.legs)
        if names != LEG_NAMES:
            raise ValueError(f"legs must be in the order {LEG_NAMES}, got {names}")

    def leg(self, name: str) -> LegGeometry:
        """The leg called ``name`` (any spelling leg_name accepts)."""
        return self.legs[LEG_NAMES.index(leg_name(name))]

    @staticmethod
    def square(
        side_m: float,
        femur_length_m: float,
        tibia_length_m: float,
        coxa_length_m: float = 0.0,
        coxa_limits: JointLimits = COXA_LIMITS,
        femur_limits: JointLimits = FEMUR_LIMITS,
        tibia_limits: JointLimits = TIBIA_LIMITS,
    ) -> RobotGeometry:
        """Coxa axes on the corners of a square of side ``side_m`` centred on the body centre.

        Each leg's neutral direction is radial (mount_yaw = atan2(mount_y, mount_x): FL 45 deg,
        FR -45, RL 135, RR -135), so the robot is 4-fold symmetric. Left legs mirror.
        """
        h = side_m / 2.0
        corners = {
            "front_left": (h, h),
            "front_right": (h, -h),
            "rear_left": (-h, h),
            "rear_right": (-h, -h),
        }
        legs = tuple(
            LegGeometry(
                name=name,
                mount_x_m=x,
                mount_y_m=y,
                mount_yaw_rad=math.atan2(y, x),
                mirror=y > 0.0,
                coxa_length_m=coxa_length_m,
                femur_length_m=femur_length_m,
                tibia_length_m=tibia_length_m,
                coxa_limits=coxa_limits,
                femur_limits=femur_limits,
                tibia_limits=tibia_limits,
            )
            for name, (x, y) in corners.items()
        )
        return RobotGeometry(legs=legs)  # type: ignore[arg-type]

    @staticmethod
    def default() -> RobotGeometry:
        """This robot (DESIGN §1): femur 40 mm, tibia 56 mm, coxa 0, mounts 94.05 mm apart.

        Limits: coxa -75..+75 deg, femur -90..+100 deg, tibia 0..150 deg (geometric).
        """
        return RobotGeometry.square(side_m=0.09405, femur_length_m=0.040, tibia_length_m=0.056)


@dataclass(frozen=True, slots=True)
class GaitParams:
    """Trot gait parameters. The defaults are the daemon's (its config schema, daemon/config.py
    GaitSection, is their one source; a test keeps every field equal), so what a test or a
    benchmark measures with GaitParams() is the robot the daemon runs. They pass
    workspace.check_params for RobotGeometry.default().

    body_height_m: femur axes above the ground while standing (feet at z = -body_height_m).
        45 mm: the knee bends ~65 deg at neutral, leaving reach for steps in every direction.
    stance_radius_m: neutral foot distance from its coxa axis, along the leg's neutral
        direction. 60 mm: a 20 mm half step straight outward still leaves the leg 4 mm short of
        full stretch; the feet sit 126.5 mm from the body centre (wide, stable support).
    step_height_m: swing lift amplitude (half-rectified sine peak). 15 mm.
    max_step_m: longest body translation per half cycle (the feet move +-max_step/2 about
        neutral). 30 mm: 0.06 m/s at the default cycle.
    max_turn_rad: largest body rotation per half cycle. 15 deg: 30 deg/s; 90 deg in 7 half
        cycles. A combined velocity command is scaled so |step|/max_step + |turn|/max_turn <= 1.
    cycle_s: full trot cycle (each diagonal pair swings for cycle_s/2). 1.0 s: 25 ticks at
        50 Hz per half cycle, within the AX-12A's speed for these joint excursions.
    sit_height_m: femur axes above the ground when sitting (body resting on its belly).
        20 mm; calibrate to the real chassis.
    posture_s: duration of stand-up and sit-down. 1.5 s.
    max_yaw_bias_rad_s: bound on the heading-hold yaw-rate bias. 8.6 deg/s (0.15 rad/s, i.e.
        4.3 deg per half cycle on top of a step's own turn).
    """

    body_height_m: float = 0.045
    stance_radius_m: float = 0.060
    step_height_m: float = 0.015
    max_step_m: float = 0.03
    max_turn_rad: float = math.radians(15.0)
    cycle_s: float = 1.0
    sit_height_m: float = 0.020
    posture_s: float = 1.5
    max_yaw_bias_rad_s: float = math.radians(8.6)

    @property
    def half_cycle_s(self) -> float:
        return self.cycle_s / 2.0
