"""Argument checks shared by the package: each returns the value in its checked
type or raises a ValueError that names the argument and the allowed values.

    >>> from torchrl_teleop._checks import check_int, check_float
    >>> check_int("delay", 3), check_float("mass", 60, 0.0, low_open=True)
    (3, 60.0)
    >>> check_int("delay", 2.0)
    Traceback (most recent call last):
    ...
    ValueError: delay must be an integer >= 0, got 2.0 of type float.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

__all__ = ["check_int", "check_float", "check_prob", "check_positive", "check_choice", "check_joints"]


def check_int(name: str, value, low: int = 0, high: int | None = None) -> int:
    """``value`` as an int in ``[low, high]`` (``high=None``: no upper bound).

    Booleans and floats are refused even when integral (``True`` or ``2.0``
    as a delay is almost always a mistake in a config).
    """
    rng = f">= {low}" if high is None else f"in [{low}, {high}]"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer {rng}, "
                         f"got {value!r} of type {type(value).__name__}.")
    value = int(value)
    if value < low or (high is not None and value > high):
        raise ValueError(f"{name} must be an integer {rng}, got {value}.")
    return value


def check_float(name: str, value, low: float, high: float | None = None, *, low_open: bool = False) -> float:
    """``value`` as a finite float in ``[low, high]`` (``(low, ...`` with ``low_open``)."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > low if low_open else value >= low) and (high is None or value <= high)
    if not ok:
        lo = f"({low}" if low_open else f"[{low}"
        hi = "inf)" if high is None else f"{high}]"
        raise ValueError(f"{name}={value!r} must be a finite number in {lo}, {hi}")
    return float(value)


def check_prob(name: str, value) -> float:
    """``value`` as a float in ``[0, 1)`` (any real number type; booleans are refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (0.0 <= float(value) < 1.0):
        raise ValueError(f"{name} must be a float in [0, 1), got {value!r}.")
    return float(value)


def check_positive(name: str, value, strict: bool = True) -> float:
    """``value`` as a finite float, > 0 (``strict``) or >= 0."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if not (ok and (value > 0 if strict else value >= 0)):
        raise ValueError(f"{name} must be a float {'>' if strict else '>='} 0 (finite), got {value!r}")
    return float(value)


def check_choice(name: str, value, allowed):
    """``value`` if it is one of ``allowed``."""
    if value not in allowed:
        raise ValueError(f"{name}={value!r} is not supported; allowed values: {list(allowed)}")
    return value


def check_joints(joints) -> tuple[int, ...] | None:
    """``None`` (every joint) or distinct 0-based joint indices."""
    if joints is None:
        return None
    if isinstance(joints, int) and not isinstance(joints, bool):
        joints = (joints,)
    if not isinstance(joints, Sequence) or isinstance(joints, str) or len(joints) == 0:
        raise ValueError(
            f"joints={joints!r} must be None (every joint) or a non-empty sequence of 0-based joint indices"
        )
    out = []
    for j in joints:
        if isinstance(j, bool) or not isinstance(j, int) or j < 0:
            raise ValueError(f"joints={joints!r} must hold 0-based joint indices (integers >= 0), got {j!r}")
        out.append(int(j))
    if len(set(out)) != len(out):
        raise ValueError(f"joints={joints!r} names a joint twice")
    return tuple(out)
