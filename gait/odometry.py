"""Planar rigid motions (SE(2)): poses, twists, exp/log and composition. Pure math, no state.

A pose (x_m, y_m, yaw_rad) maps body-frame points into the parent frame: p' = R(yaw) p + t.
A twist (dx_m, dy_m, dtheta_rad) is a constant body-frame velocity integrated over one unit
of time; se2_exp turns it into the pose it reaches (translation along an arc when dtheta != 0),
se2_log is its inverse for |dtheta| < pi. The hot-path functions take and return plain
tuples; Pose2 is the value type for everyone else.

Not here: when the gait moves (gait.trot) or any sensor fusion (the gait's odometry is
dead reckoning of its own commands).
"""

from __future__ import annotations

import math
from math import cos, sin
from typing import NamedTuple

__all__ = [
    "IDENTITY",
    "Pose2",
    "Twist",
    "apply",
    "compose",
    "invert",
    "se2_exp",
    "se2_log",
    "wrap_angle",
]

Twist = tuple[float, float, float]
"""(dx_m, dy_m, dtheta_rad): body-frame motion over one unit of time (a step, a second)."""
PoseT = tuple[float, float, float]
"""(x_m, y_m, yaw_rad) as a plain tuple (hot path)."""

IDENTITY: PoseT = (0.0, 0.0, 0.0)

# Below this |angle| the series forms replace sin(w)/w etc. (their error is ~w^4/120).
_SMALL = 1e-6


def wrap_angle(angle_rad: float) -> float:
    """The angle in [-pi, pi] (IEEE remainder: exact, +pi stays +pi)."""
    return math.remainder(angle_rad, math.tau)


def se2_exp(twist: Twist) -> PoseT:
    """The pose reached by moving with the body-frame twist for one unit of time."""
    vx, vy, w = twist
    if -_SMALL < w < _SMALL:
        ww = w * w
        a = 1.0 - ww / 6.0
        b = w * (0.5 - ww / 24.0)
    else:
        a = sin(w) / w
        b = (1.0 - cos(w)) / w
    return (a * vx - b * vy, b * vx + a * vy, w)


def se2_log(pose: PoseT) -> Twist:
    """The twist whose se2_exp is ``pose`` (yaw taken as given, |yaw| < 2 pi)."""
    x, y, w = pose
    half = 0.5 * w
    if -_SMALL < w < _SMALL:
        hc = 1.0 - w * w / 12.0
    else:
        hc = half * cos(half) / sin(half)
    return (hc * x + half * y, hc * y - half * x, w)


def compose(a: PoseT, b: PoseT) -> PoseT:
    """a then b (b expressed in a's frame). Yaw is not wrapped."""
    ax, ay, aw = a
    bx, by, bw = b
    c = cos(aw)
    s = sin(aw)
    return (ax + c * bx - s * by, ay + s * bx + c * by, aw + bw)


def invert(a: PoseT) -> PoseT:
    x, y, w = a
    c = cos(w)
    s = sin(w)
    return (-c * x - s * y, s * x - c * y, -w)


def apply(pose: PoseT, x: float, y: float) -> tuple[float, float]:
    """The point (x, y) of the pose's frame in the parent frame."""
    px, py, w = pose
    c = cos(w)
    s = sin(w)
    return (px + c * x - s * y, py + s * x + c * y)


class Pose2(NamedTuple):
    """A planar pose: the body in the odometry frame (the frame it started in).

    Immutable: a NamedTuple (x_m, y_m, yaw_rad) rather than a frozen dataclass, because the
    tick builds one (the gait's odometry) every 20 ms: a frozen dataclass's ``__init__`` sets
    each field through ``object.__setattr__`` (issue 10, callgrind: ~5.9k instructions to
    build one, against ~1.5k). Being a tuple, it unpacks like a PoseT (and compares equal
    to a plain tuple of the same numbers).
    """

    x_m: float = 0.0
    y_m: float = 0.0
    yaw_rad: float = 0.0

    @staticmethod
    def of(pose: PoseT) -> Pose2:
        """From a plain tuple, yaw wrapped to [-pi, pi]."""
        return _new_tuple(Pose2, (pose[0], pose[1], wrap_angle(pose[2])))

    def as_tuple(self) -> PoseT:
        return (self[0], self[1], self[2])

    def compose(self, other: Pose2) -> Pose2:
        return Pose2.of(compose(self.as_tuple(), other.as_tuple()))

    def inverse(self) -> Pose2:
        return Pose2.of(invert(self.as_tuple()))

    def between(self, other: Pose2) -> Pose2:
        """``other`` seen from this pose: self.compose(self.between(other)) == other."""
        return Pose2.of(compose(invert(self.as_tuple()), other.as_tuple()))


_new_tuple = tuple.__new__
