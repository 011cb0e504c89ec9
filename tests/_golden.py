"""What the golden tests share (tests/test_tick_golden.py, tests/test_gait_golden.py): values
as exact text for a hash, and a calibrated robot's stride.

A golden test hashes what the robot does, recorded before a change that must not alter it;
``words`` makes that text exact (floats by ``float.hex``), so one ulp anywhere moves the hash.
"""

from __future__ import annotations

from collections.abc import Iterator

from trotd.gait.motions import StrideGains

# A calibrated robot's stride (as `trotd calibrate stride` writes it): every model path.
CALIBRATED_STRIDE = StrideGains(
    forward_gain=0.93, forward_offset_m=0.002, backward_gain=0.95, backward_offset_m=-0.001,
    turn_left_gain=0.97, turn_left_offset_rad=0.01, turn_right_gain=1.02,
    turn_right_offset_rad=-0.005, forward_yaw_rad_per_m=0.05, backward_yaw_rad_per_m=-0.03)


def words(x: object) -> Iterator[str]:
    """Every value as exact text: floats by float.hex, dicts by sorted key, tuples and lists
    in order (bracketed, so nesting shows), anything else by repr."""
    if isinstance(x, float):
        yield x.hex()
    elif isinstance(x, dict):
        for k in sorted(x):
            yield str(k)
            yield from words(x[k])
    elif isinstance(x, tuple | list):
        yield "("
        for v in x:
            yield from words(v)
        yield ")"
    else:
        yield repr(x)
