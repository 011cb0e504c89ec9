"""Closed-form leg kinematics (DESIGN §2). Pure: math on Python floats, no numpy, no I/O.

Runs in the 50 Hz tick, so it allocates nothing but its result tuples.

Inverse, in the leg frame (angles in the geometric convention of gait.geometry):
  coxa  = atan2(y, x)
  r     = hypot(x, y) - coxa_length,   d^2 = r^2 + z^2
  D     = (d^2 - Lf^2 - Lt^2) / (2 Lf Lt)
  tibia = acos(D) in [0, pi]            (knee bend; 0 = straight leg)
  femur = atan2(z, r) + atan2(Lt sin(tibia), Lf + Lt cos(tibia))   (knee above the foot)
Forward: r = coxa_length + Lf cos(femur) + Lt cos(femur - tibia),
         z = Lf sin(femur) + Lt sin(femur - tibia), x = r cos(coxa), y = r sin(coxa).
Mirrored (left) legs return the negated angles and forward_leg un-negates them.

Reachability is checked, never assumed: a target outside |Lf - Lt| <= d <= Lf + Lt (to
REACH_TOLERANCE_M; acos never sees |D| > 1), closer than NEAR_AXIS_M to the coxa axis, behind
the coxa (r < 0), not finite, or needing an angle outside a joint limit raises Unreachable
naming the leg, the target and why.

Not here: gait timing (gait.trot), workspace sampling (gait.workspace), servo units
(drivers.dynamixel.calibration).
"""

from __future__ import annotations

import math
from math import acos, atan2, cos, degrees, hypot, sin, sqrt

from trotd.gait.errors import Unreachable
from trotd.gait.geometry import NEAR_AXIS_M, LegGeometry, RobotGeometry

__all__ = [
    "FootTargets",
    "JointAngles",
    "LegAngles",
    "Vec3",
    "body_to_leg",
    "forward",
    "forward_leg",
    "inverse",
    "inverse_leg",
    "leg_to_body",
]

Vec3 = tuple[float, float, float]
"""A point, metres."""
FootTargets = tuple[Vec3, Vec3, Vec3, Vec3]
"""The four feet, body frame, metres, LEG_NAMES order."""
LegAngles = tuple[float, float, float]
"""(coxa, femur, tibia), radians, as sent to the leg (negated on mirrored legs)."""
JointAngles = tuple[LegAngles, LegAngles, LegAngles, LegAngles]
"""LEG_NAMES order."""


def body_to_leg(p_body_m: Vec3, leg: LegGeometry) -> Vec3:
    """A body-frame point in ``leg``'s frame."""
    dx = p_body_m[0] - leg.mount_x_m
    dy = p_body_m[1] - leg.mount_y_m
    c = leg._cos_yaw
    s = leg._sin_yaw
    return (c * dx + s * dy, c * dy - s * dx, p_body_m[2])


def leg_to_body(p_leg_m: Vec3, leg: LegGeometry) -> Vec3:
    """A point in ``leg``'s frame in the body frame."""
    x, y, z = p_leg_m
    c = leg._cos_yaw
    s = leg._sin_yaw
    return (leg.mount_x_m + c * x - s * y, leg.mount_y_m + s * x + c * y, z)


def _solve(p: Vec3, leg: LegGeometry, body: bool) -> LegAngles:
    """The solution for the foot at ``p``: in the body frame if ``body`` (moved into the leg
    frame first), else in the leg frame. Raises Unreachable naming ``p`` in its own frame,
    with the reason worked out in the leg frame.

    The one implementation behind inverse_leg and inverse (issue 10: one Python call a leg,
    the limits widened by the tolerance once in LegGeometry rather than every tick)."""
    if body:
        dx = p[0] - leg.mount_x_m
        dy = p[1] - leg.mount_y_m
        c = leg._cos_yaw
        s = leg._sin_yaw
        x = c * dx + s * dy
        y = c * dy - s * dx
        z = p[2]
    else:
        x, y, z = p
    rxy = hypot(x, y)
    r = rxy - leg.coxa_length_m
    d2 = r * r + z * z
    # NaN fails every comparison and inf fails the upper bound: both land in _refuse.
    if not (leg._d2_min <= d2 <= leg._d2_max) or rxy < NEAR_AXIS_M or r < 0.0:
        raise _in_frame(_refuse(x, y, z, leg), p, body)
    cos_t = (d2 - leg._lf2_plus_lt2) * leg._inv_2_lf_lt
    if cos_t > 1.0:
        cos_t = 1.0
    elif cos_t < -1.0:
        cos_t = -1.0
    tibia = acos(cos_t)
    lt = leg.tibia_length_m
    femur = atan2(z, r) + atan2(lt * sqrt(1.0 - cos_t * cos_t), leg.femur_length_m + lt * cos_t)
    coxa = atan2(y, x)
    if not (
        leg._coxa_lo <= coxa <= leg._coxa_hi
        and leg._femur_lo <= femur <= leg._femur_hi
        and leg._tibia_lo <= tibia <= leg._tibia_hi
    ):
        raise _in_frame(_limit_error(x, y, z, leg, (coxa, femur, tibia)), p, body)
    if leg.mirror:
        return (-coxa, -femur, -tibia)
    return (coxa, femur, tibia)


def _in_frame(e: Unreachable, p: Vec3, body: bool) -> Unreachable:
    """The leg-frame error ``e`` about the target as the caller gave it (``p``)."""
    if body:
        return Unreachable(e.leg, p, e.reason, frame="body")
    return e


def _refuse(x: float, y: float, z: float, leg: LegGeometry) -> Unreachable:
    target = (x, y, z)
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return Unreachable(leg.name, target, "not a finite point")
    rxy = hypot(x, y)
    if rxy < NEAR_AXIS_M:
        return Unreachable(
            leg.name,
            target,
            f"on the coxa axis: {rxy * 1000.0:.1f} mm from it, "
            f"the leg needs at least {NEAR_AXIS_M * 1000.0:.1f} mm",
        )
    r = rxy - leg.coxa_length_m
    if r < 0.0:
        return Unreachable(
            leg.name,
            target,
            f"inside the coxa: {rxy * 1000.0:.1f} mm from the coxa axis, "
            f"the coxa is {leg.coxa_length_m * 1000.0:.1f} mm long",
        )
    lo, hi = leg.reach_m
    return Unreachable(
        leg.name,
        target,
        f"out of reach: {hypot(r, z) * 1000.0:.1f} mm from the femur axis, "
        f"the leg reaches {lo * 1000.0:.1f}-{hi * 1000.0:.1f} mm",
    )


def _limit_error(
    x: float, y: float, z: float, leg: LegGeometry, angles: tuple[float, float, float]
) -> Unreachable:
    for joint, angle, (lo, hi), lim in zip(
        ("coxa", "femur", "tibia"), angles, leg._limits_tol, leg.limits, strict=True
    ):
        if not (lo <= angle <= hi):
            return Unreachable(
                leg.name,
                (x, y, z),
                f"outside the {joint} limit: needs {degrees(angle):.1f} deg, "
                f"allowed {degrees(lim.min_rad):.1f}..{degrees(lim.max_rad):.1f} deg",
            )
    raise AssertionError("unreachable: no limit violated")  # pragma: no cover


def inverse_leg(foot_leg_m: Vec3, leg: LegGeometry) -> LegAngles:
    """(coxa, femur, tibia) radians for a foot target in the leg frame; raises Unreachable."""
    return _solve(foot_leg_m, leg, False)


def forward_leg(angles_rad: LegAngles, leg: LegGeometry) -> Vec3:
    """The foot in the leg frame for (coxa, femur, tibia) as inverse_leg returns them."""
    coxa, femur, tibia = angles_rad
    if leg.mirror:
        coxa, femur, tibia = -coxa, -femur, -tibia
    lt = leg.tibia_length_m
    lf = leg.femur_length_m
    shin = femur - tibia
    r = leg.coxa_length_m + lf * cos(femur) + lt * cos(shin)
    return (r * cos(coxa), r * sin(coxa), lf * sin(femur) + lt * sin(shin))


def inverse(feet_body_m: FootTargets, robot: RobotGeometry) -> JointAngles:
    """Joint angles for four body-frame foot targets; raises Unreachable (body-frame target)."""
    l0, l1, l2, l3 = robot.legs
    return (
        _solve(feet_body_m[0], l0, True),
        _solve(feet_body_m[1], l1, True),
        _solve(feet_body_m[2], l2, True),
        _solve(feet_body_m[3], l3, True),
    )


def forward(angles: JointAngles, robot: RobotGeometry) -> FootTargets:
    """Body-frame feet for joint angles as inverse returns them."""
    l0, l1, l2, l3 = robot.legs
    return (
        leg_to_body(forward_leg(angles[0], l0), l0),
        leg_to_body(forward_leg(angles[1], l1), l1),
        leg_to_body(forward_leg(angles[2], l2), l2),
        leg_to_body(forward_leg(angles[3], l3), l3),
    )
