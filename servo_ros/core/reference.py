"""Reference profiles theta_ref(t): hold, step, ramp, sine, sum of sines, CSV table."""

from __future__ import annotations

import bisect
import csv
import enum
import math
from dataclasses import dataclass
from pathlib import Path

from servo_ros.errors import ConfigError, check_finite, check_range

__all__ = ['Profile', 'ProfileKind', 'load_csv_profile']


class ProfileKind(enum.Enum):
    """Kinds of reference profile."""

    HOLD = 'hold'
    STEP = 'step'
    RAMP = 'ramp'
    SINE = 'sine'
    SINES = 'sines'
    TABLE = 'table'


@dataclass(frozen=True)
class Profile:
    """A reference profile.

    Parameters
    ----------
    kind : ProfileKind
        Which profile.
    offset : float
        Constant offset [rad] (the hold value).
    amplitude : float
        Step height / sine amplitude [rad].
    rate : float
        Ramp rate [rad/s].
    frequency : float
        Sine frequency [Hz].
    start : float
        Time the step, ramp or sine starts [s].
    sines : tuple of (amplitude [rad], frequency [Hz], phase [rad])
        Components of a sum of sines.
    table_t, table_theta : tuple of float
        Breakpoints of a piecewise-linear table [s], [rad] (from CSV).
    """

    kind: ProfileKind = ProfileKind.HOLD
    offset: float = 0.0
    amplitude: float = 0.0
    rate: float = 0.0
    frequency: float = 1.0
    start: float = 0.0
    sines: tuple[tuple[float, float, float], ...] = ()
    table_t: tuple[float, ...] = ()
    table_theta: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.kind, ProfileKind):
            allowed = ', '.join(repr(k.value) for k in ProfileKind)
            msg = f'parameter {"profile"!r} = {self.kind!r} is not one of {allowed}'
            raise ConfigError(msg)
        check_finite('offset', self.offset)
        check_finite('amplitude', self.amplitude)
        check_finite('rate', self.rate)
        check_range('frequency', self.frequency, 0.0, 1e3, lo_open=True)
        check_range('start', self.start, 0.0, 1e9)
        for i, (a, f, ph) in enumerate(self.sines):
            check_finite(f'sines[{i}].amplitude', a)
            check_range(f'sines[{i}].frequency', f, 0.0, 1e3, lo_open=True)
            check_finite(f'sines[{i}].phase', ph)
        if self.kind is ProfileKind.SINES and not self.sines:
            msg = (
                f'parameter {"sines"!r} = [] must list at least one (amplitude, frequency, phase)'
            )
            raise ConfigError(msg)
        if self.kind is ProfileKind.TABLE:
            if len(self.table_t) < 2 or len(self.table_t) != len(self.table_theta):
                msg = (
                    f'parameter {"csv_path"!r}: a table needs >= 2 rows of (t, theta), '
                    f'got {len(self.table_t)}'
                )
                raise ConfigError(msg)
            for i in range(1, len(self.table_t)):
                if not self.table_t[i] > self.table_t[i - 1]:
                    msg = (
                        f'parameter {"csv_path"!r}: time must increase strictly, row {i + 1} has '
                        f't = {self.table_t[i]!r} after {self.table_t[i - 1]!r}'
                    )
                    raise ConfigError(msg)

    def sample(self, t: float) -> tuple[float, float, float]:
        """Reference angle [rad], rate [rad/s] and acceleration [rad/s^2] at time ``t`` [s]."""
        k = self.kind
        if k is ProfileKind.HOLD:
            return self.offset, 0.0, 0.0
        tau = t - self.start
        if k is ProfileKind.STEP:
            return (self.offset + (self.amplitude if tau >= 0.0 else 0.0)), 0.0, 0.0
        if k is ProfileKind.RAMP:
            if tau < 0.0:
                return self.offset, 0.0, 0.0
            return self.offset + self.rate * tau, self.rate, 0.0
        if k is ProfileKind.SINE:
            if tau < 0.0:
                return self.offset, 0.0, 0.0
            w = 2.0 * math.pi * self.frequency
            return (
                self.offset + self.amplitude * math.sin(w * tau),
                self.amplitude * w * math.cos(w * tau),
                -self.amplitude * w * w * math.sin(w * tau),
            )
        if k is ProfileKind.SINES:
            th, om, ac = self.offset, 0.0, 0.0
            if tau >= 0.0:
                for a, f, ph in self.sines:
                    w = 2.0 * math.pi * f
                    th += a * math.sin(w * tau + ph)
                    om += a * w * math.cos(w * tau + ph)
                    ac -= a * w * w * math.sin(w * tau + ph)
            return th, om, ac
        ts, ys = self.table_t, self.table_theta
        if t <= ts[0]:
            return self.offset + ys[0], 0.0, 0.0
        if t >= ts[-1]:
            return self.offset + ys[-1], 0.0, 0.0
        i = bisect.bisect_right(ts, t) - 1
        slope = (ys[i + 1] - ys[i]) / (ts[i + 1] - ts[i])
        return self.offset + ys[i] + slope * (t - ts[i]), slope, 0.0


def load_csv_profile(path: str | Path, *, offset: float = 0.0) -> Profile:
    """Read a ``t, theta`` CSV file ([s], [rad]; a header line is allowed).

    Raises
    ------
    ConfigError
        Missing file, non-numeric or non-finite cells, or times not increasing.
    """
    p = Path(path)
    if not p.is_file():
        msg = f'parameter {"csv_path"!r} = {str(p)!r}: no such file'
        raise ConfigError(msg)
    ts: list[float] = []
    ys: list[float] = []
    with p.open(newline='') as fh:
        for lineno, row in enumerate(csv.reader(fh), start=1):
            if not row or row[0].strip().startswith('#'):
                continue
            try:
                t, y = float(row[0]), float(row[1])
            except (ValueError, IndexError):
                if lineno == 1:
                    continue
                msg = f'parameter {"csv_path"!r} = {str(p)!r}: line {lineno} is not "t, theta"'
                raise ConfigError(msg) from None
            check_finite(f'csv line {lineno} t', t)
            check_finite(f'csv line {lineno} theta', y)
            ts.append(t)
            ys.append(y)
    return Profile(kind=ProfileKind.TABLE, offset=offset, table_t=tuple(ts), table_theta=tuple(ys))
