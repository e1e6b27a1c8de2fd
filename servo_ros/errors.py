"""The one error hierarchy of servo_ros.

Every error a user can provoke derives from :class:`ServoError` and also from the
matching built-in, so ``except ValueError`` keeps working for callers who do not
know servo_ros.  Messages are built first, then raised, and name the parameter,
its value and the allowed range.
"""

from __future__ import annotations

import math

__all__ = [
    'BagError',
    'BagFormatError',
    'ConfigError',
    'DesignError',
    'ServoError',
    'TransportError',
    'check_finite',
    'check_int_range',
    'check_positive',
    'check_range',
]


class ServoError(Exception):
    """Base class of every servo_ros error."""


class ConfigError(ServoError, ValueError):
    """A parameter or configuration value is invalid."""


class DesignError(ServoError, ValueError):
    """A design problem has no solution for the given targets."""


class BagError(ServoError, OSError):
    """A bag cannot be opened, written or found."""


class BagFormatError(ServoError, ValueError):
    """A bag exists but its content is truncated, foreign or inconsistent."""


class TransportError(ServoError, RuntimeError):
    """The ROS graph did not come up or behave as required."""


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


def check_finite(name: str, value: float) -> float:
    """Return ``value`` as float, or raise :class:`ConfigError` if it is NaN or Inf."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        msg = f'parameter {name!r} = {value!r} is not a number'
        raise ConfigError(msg) from None
    if not math.isfinite(v):
        msg = f'parameter {name!r} = {_fmt(v)} must be a finite number'
        raise ConfigError(msg)
    return v


def check_positive(name: str, value: float) -> float:
    """Return ``value`` if finite and > 0, else raise :class:`ConfigError`."""
    v = check_finite(name, value)
    if v <= 0.0:
        msg = f'parameter {name!r} = {_fmt(v)} is out of range: must be > 0'
        raise ConfigError(msg)
    return v


def check_range(
    name: str,
    value: float,
    lo: float,
    hi: float,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Return ``value`` if finite and inside the range, else raise :class:`ConfigError`."""
    v = check_finite(name, value)
    bad_lo = v <= lo if lo_open else v < lo
    bad_hi = v >= hi if hi_open else v > hi
    if bad_lo or bad_hi:
        lb = '(' if lo_open else '['
        rb = ')' if hi_open else ']'
        msg = f'parameter {name!r} = {_fmt(v)} is out of range: allowed {lb}{lo:g}, {hi:g}{rb}'
        raise ConfigError(msg)
    return v


def check_int_range(name: str, value: int, lo: int, hi: int) -> int:
    """Return ``value`` if it is an integer in ``[lo, hi]``, else raise :class:`ConfigError`."""
    if isinstance(value, bool) or not isinstance(value, int):
        msg = f'parameter {name!r} = {value!r} must be an integer in [{lo}, {hi}]'
        raise ConfigError(msg)
    if not lo <= value <= hi:
        msg = f'parameter {name!r} = {value} is out of range: allowed [{lo}, {hi}]'
        raise ConfigError(msg)
    return value
