"""Uncertain loop parameters: a tolerance box, its corners and reproducible samples (issue 14).

A numeric loop parameter may carry a tolerance in the ``robust:`` section of a parameter file
(``config/servo_loop.yaml``, a scenario or a user file).  That section addresses a node named
``robust`` that never runs, so rcl and the nodes accept the files unchanged and run the
nominal loop; only ``servo-ros robust`` reads it::

    robust:
      ros__parameters:
        km_over_j: {tolerance: 0.2}                 # +-20 % of the configured value
        drive_limit: {range: [5.4, 6.6]}            # absolute bounds
        kg: {tolerance: 0.05, distribution: normal, sigma: 9.0}

``nominal`` (optional) replaces the configured value as the centre of the box.  A ``normal``
parameter is sampled from a normal law of standard deviation ``sigma`` (parameter units)
truncated to its box; the box is what the corners and the worst-case search cover.

Samples are drawn per chunk of :data:`CHUNK` sets, chunk ``c`` from
``SeedSequence(seed).spawn(c + 1)[c]`` (the same stream as ``SeedSequence(seed,
spawn_key=(c,))``), so set ``i`` is the same whatever the number of sets, the chunking of the
work or the machine that draws it.
"""

from __future__ import annotations

import enum
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtr, ndtri

from servo_ros.core.config import Scenario, loop_params, read_sections, section_matches
from servo_ros.core.params import LoopParams
from servo_ros.core.schema import PARAMETERS, ParamSpec, Value, spec
from servo_ros.errors import ConfigError, check_int_range

__all__ = [
    'CHUNK',
    'ROBUST_SECTION',
    'UNCERTAIN_NAMES',
    'Distribution',
    'UncertainBox',
    'UncertainParam',
    'box_from_section',
    'load_box',
    'loop_at',
    'sample_chunk',
    'sample_sets',
]

F64 = NDArray[np.float64]

ROBUST_SECTION = '/robust'
"""Node name of the parameter-file section holding the tolerances (no node has it)."""

CHUNK = 256
"""Parameter sets per sampling chunk; fixed, so the numbers never depend on the layout."""

_NOT_LOOP = frozenset(
    {'duration', 'design_crossover', 'design_phase_margin', 'watchdog_timeout', 'stale_timeout'}
)
UNCERTAIN_NAMES: tuple[str, ...] = tuple(
    p.name
    for p in PARAMETERS
    if isinstance(p.default, float)
    and ('controller' in p.nodes or 'plant' in p.nodes)
    and p.name not in _NOT_LOOP
)
"""Parameters that may carry a tolerance: the real-valued parameters of the loop model and
the switch-on state (``initial_theta``, ``initial_omega``)."""

_KEYS = frozenset({'nominal', 'tolerance', 'range', 'distribution', 'sigma'})


class Distribution(enum.Enum):
    """How a parameter is sampled inside its box."""

    UNIFORM = 'uniform'
    """Uniform over ``[lo, hi]``."""
    NORMAL = 'normal'
    """Normal of mean ``nominal`` and standard deviation ``sigma``, truncated to ``[lo, hi]``."""


def _range_text(p: ParamSpec) -> str:
    return f'allowed [{p.lo:g}, {p.hi:g}]'


@dataclass(frozen=True)
class UncertainParam:
    """One parameter with its tolerance box.

    Parameters
    ----------
    name : str
        Parameter name (:data:`UNCERTAIN_NAMES`).
    nominal : float
        Nominal value (parameter unit, :mod:`servo_ros.core.schema`).
    lo, hi : float
        Box ``[lo, hi]``, ``lo < hi``, inside the parameter's allowed range.
    distribution : Distribution
        Sampling law.
    sigma : float or None
        Standard deviation of a normal law (parameter unit); None for uniform.
    """

    name: str
    nominal: float
    lo: float
    hi: float
    distribution: Distribution = Distribution.UNIFORM
    sigma: float | None = None

    def __post_init__(self) -> None:
        if self.name not in UNCERTAIN_NAMES:
            msg = (
                f'parameter {self.name!r} cannot carry a tolerance (allowed: '
                f'{", ".join(UNCERTAIN_NAMES)})'
            )
            raise ConfigError(msg)
        p = spec(self.name)
        for what, v in (('nominal', self.nominal), ('lo', self.lo), ('hi', self.hi)):
            if not math.isfinite(v):
                msg = f'tolerance of parameter {self.name!r}: {what} = {v!r} must be finite'
                raise ConfigError(msg)
        if not self.lo < self.hi:
            msg = (
                f'tolerance of parameter {self.name!r} = [{self.lo:g}, {self.hi:g}] is a '
                'zero-width box: need lo < hi'
            )
            raise ConfigError(msg)
        for v in (self.lo, self.hi):
            if (p.lo is not None and v < p.lo) or (p.hi is not None and v > p.hi):
                msg = (
                    f'tolerance of parameter {self.name!r} = [{self.lo:g}, {self.hi:g}] takes '
                    f'it to {v:g}, out of range: {_range_text(p)}'
                )
                raise ConfigError(msg)
        if not self.lo <= self.nominal <= self.hi:
            msg = (
                f'parameter {self.name!r}: nominal {self.nominal:g} is outside its box '
                f'[{self.lo:g}, {self.hi:g}]'
            )
            raise ConfigError(msg)
        if not isinstance(self.distribution, Distribution):
            msg = (
                f'tolerance of parameter {self.name!r}: distribution = {self.distribution!r} '
                'is not one of uniform, normal'
            )
            raise ConfigError(msg)
        if self.distribution is Distribution.NORMAL:
            if self.sigma is None:
                msg = f'tolerance of parameter {self.name!r}: distribution normal needs sigma'
                raise ConfigError(msg)
            if not (math.isfinite(self.sigma) and self.sigma > 0.0):
                msg = (
                    f'tolerance of parameter {self.name!r}: sigma = {self.sigma!r} is out of '
                    'range: must be > 0'
                )
                raise ConfigError(msg)

    def scaled(self, factor: float) -> tuple[float, float]:
        """Box grown by ``factor`` about the nominal: ``(lo', hi')`` [parameter unit]."""
        return (
            self.nominal - factor * (self.nominal - self.lo),
            self.nominal + factor * (self.hi - self.nominal),
        )

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description."""
        out: dict[str, object] = {
            'nominal': self.nominal,
            'range': [self.lo, self.hi],
            'distribution': self.distribution.value,
        }
        if self.sigma is not None:
            out['sigma'] = self.sigma
        return out


@dataclass(frozen=True)
class UncertainBox:
    """The uncertain parameters of a loop (their order is the column order of every set).

    Parameters
    ----------
    params : tuple of UncertainParam
        At least one, names unique.
    """

    params: tuple[UncertainParam, ...]

    def __post_init__(self) -> None:
        if not self.params:
            msg = 'no parameter carries a tolerance (robust: section empty or missing)'
            raise ConfigError(msg)
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            msg = f'tolerances: a parameter appears twice in {names}'
            raise ConfigError(msg)

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names, in column order."""
        return tuple(p.name for p in self.params)

    @property
    def nominal(self) -> F64:
        """Nominal set, shape (k,)."""
        return np.array([p.nominal for p in self.params])

    def bounds(self, factor: float = 1.0) -> tuple[F64, F64]:
        """Lower and upper corners of the box grown by ``factor``, shapes (k,)."""
        lo_hi = [p.scaled(factor) for p in self.params]
        return np.array([b[0] for b in lo_hi]), np.array([b[1] for b in lo_hi])

    def corners(self, factor: float = 1.0) -> F64:
        """The ``2^k`` corners, shape (2^k, k); row 0 is all-low, the last all-high."""
        lo, hi = self.bounds(factor)
        bits = np.array(list(itertools.product((0, 1), repeat=len(self.params))), dtype=bool)
        out: F64 = np.where(bits, hi, lo)
        return out

    def as_dict(self, x: Sequence[float] | F64) -> dict[str, float]:
        """One parameter set as ``{name: value}``."""
        return {n: float(v) for n, v in zip(self.names, x, strict=True)}

    def to_dict(self) -> dict[str, object]:
        """JSON-ready description."""
        return {p.name: p.to_dict() for p in self.params}


def _number(name: str, key: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        msg = f'tolerance of parameter {name!r}: {key} = {v!r} must be a number'
        raise ConfigError(msg)
    return float(v)


def _param_from_entry(
    name: str, entry: Mapping[str, object], configured: float, where: str
) -> UncertainParam:
    unknown = sorted(set(entry) - _KEYS)
    if unknown:
        msg = (
            f'config file {where!r}: tolerance of parameter {name!r}: unknown key '
            f'{unknown[0]!r} (allowed: {", ".join(sorted(_KEYS))})'
        )
        raise ConfigError(msg)
    nominal = _number(name, 'nominal', entry['nominal']) if 'nominal' in entry else configured
    if ('tolerance' in entry) == ('range' in entry):
        msg = f'tolerance of parameter {name!r}: give either tolerance (+-relative) or range'
        raise ConfigError(msg)
    if 'tolerance' in entry:
        tol = _number(name, 'tolerance', entry['tolerance'])
        if not tol >= 0.0:
            msg = f'tolerance of parameter {name!r} = {tol:g} is out of range: must be > 0'
            raise ConfigError(msg)
        a, b = nominal * (1.0 - tol), nominal * (1.0 + tol)
        lo, hi = min(a, b), max(a, b)
    else:
        rng = entry['range']
        if not isinstance(rng, list | tuple) or len(rng) != 2:
            msg = f'tolerance of parameter {name!r}: range = {rng!r} must be [lo, hi]'
            raise ConfigError(msg)
        lo, hi = (_number(name, 'range', v) for v in rng)
        if 'nominal' not in entry and not lo <= nominal <= hi:
            nominal = 0.5 * (lo + hi)
    dist_text = entry.get('distribution', 'uniform')
    try:
        dist = Distribution(dist_text)
    except ValueError:
        msg = (
            f'tolerance of parameter {name!r}: distribution = {dist_text!r} is not one of '
            'uniform, normal'
        )
        raise ConfigError(msg) from None
    sigma = _number(name, 'sigma', entry['sigma']) if 'sigma' in entry else None
    if sigma is not None and dist is Distribution.UNIFORM:
        msg = f'tolerance of parameter {name!r}: sigma is for distribution normal only'
        raise ConfigError(msg)
    return UncertainParam(name, nominal, lo, hi, dist, sigma)


def box_from_section(
    params: Mapping[str, tuple[object, str]], values: Mapping[str, Mapping[str, Value]]
) -> UncertainBox:
    """The box of one merged ``robust:`` section.

    Parameters
    ----------
    params : mapping
        ``{flattened name: (value, file)}`` as :class:`~servo_ros.core.config.Section` holds
        them (``km_over_j.tolerance``).
    values : mapping
        Every node's configured values (:attr:`Scenario.values`): the default nominals.
    """
    entries: dict[str, dict[str, object]] = {}
    where: dict[str, str] = {}
    for key, (value, file) in params.items():
        name, _, sub = key.partition('.')
        if not sub:
            msg = (
                f'config file {file!r}: robust.{name} must map nominal/tolerance/range/'
                f'distribution/sigma (e.g. {name}: {{tolerance: 0.1}})'
            )
            raise ConfigError(msg)
        entries.setdefault(name, {})[sub] = value
        where[name] = file
    out = []
    for name, entry in entries.items():
        if name not in UNCERTAIN_NAMES:
            msg = (
                f'config file {where[name]!r}: parameter {name!r} cannot carry a tolerance '
                f'(allowed: {", ".join(UNCERTAIN_NAMES)})'
            )
            raise ConfigError(msg)
        node = 'plant' if name.startswith('initial_') else 'controller'
        configured = values[node][name]
        assert isinstance(configured, int | float)
        out.append(_param_from_entry(name, entry, float(configured), where[name]))
    return UncertainBox(tuple(out))


def load_box(scenario: Scenario) -> UncertainBox:
    """The box of ``scenario``: the ``robust:`` sections of its files.

    A parameter's entry in a later file replaces its whole entry of an earlier one (a user
    file's ``kg: {range: [..]}`` replaces the shipped ``kg: {tolerance: 0.05}``).

    Every corner must be a valid loop (cross-parameter rules such as ``tau_pole > tau_zero``),
    else a one-line :class:`ConfigError`.
    """
    by_name: dict[str, dict[str, tuple[object, str]]] = {}
    for path in scenario.files:  # a later file replaces a parameter's whole entry
        for sec in read_sections([path]):
            if not sec.wildcard and section_matches(sec.pattern, ROBUST_SECTION):
                fresh: dict[str, dict[str, tuple[object, str]]] = {}
                for key, value in sec.params.items():
                    fresh.setdefault(key.partition('.')[0], {})[key] = value
                by_name.update(fresh)
    merged = {k: v for entry in by_name.values() for k, v in entry.items()}
    box = box_from_section(merged, scenario.values)
    for x in box.corners():
        loop_at(scenario, box, x)
    return box


def loop_at(scenario: Scenario, box: UncertainBox, x: Sequence[float] | F64) -> LoopParams:
    """The scenario's loop with the uncertain parameters set to ``x`` (shape (k,)).

    Built by :func:`~servo_ros.core.config.loop_params`, the nodes' own path, so every rule of
    :mod:`~servo_ros.core.params` applies; ``initial_*`` do not change the loop.
    """
    values = dict(scenario.values['controller'])
    for name, v in zip(box.names, x, strict=True):
        if not name.startswith('initial_'):
            values[name] = float(v)
    try:
        return loop_params(values)
    except ConfigError as exc:
        msg = f'tolerance box: the set {box.as_dict(x)} is not a valid loop: {exc}'
        raise ConfigError(msg) from None


def sample_chunk(box: UncertainBox, seed: int, chunk: int) -> F64:
    """The :data:`CHUNK` parameter sets of chunk ``chunk``, shape (CHUNK, k).

    One uniform draw per cell from the chunk's own stream, mapped per column: uniform to
    ``lo + (hi - lo) u``, normal by the inverse CDF of the normal law truncated to the box.
    """
    check_int_range('seed', seed, 0, 2**63 - 1)
    check_int_range('chunk', chunk, 0, 2**40)
    ss = np.random.SeedSequence(seed, spawn_key=(chunk,))
    u = np.random.default_rng(ss).random((CHUNK, len(box.params)))
    out = np.empty_like(u)
    for j, p in enumerate(box.params):
        if p.distribution is Distribution.NORMAL:
            assert p.sigma is not None
            a = ndtr((p.lo - p.nominal) / p.sigma)
            b = ndtr((p.hi - p.nominal) / p.sigma)
            col = p.nominal + p.sigma * ndtri(a + u[:, j] * (b - a))
        else:
            col = p.lo + (p.hi - p.lo) * u[:, j]
        out[:, j] = np.clip(col, p.lo, p.hi)
    return out


def sample_sets(box: UncertainBox, n: int, seed: int, start: int = 0) -> F64:
    """Sets ``start .. start + n - 1`` of the sample of ``seed``, shape (n, k)."""
    check_int_range('samples', n, 0, 10**9)
    if n == 0:
        return np.empty((0, len(box.params)))
    first, last = start // CHUNK, (start + n - 1) // CHUNK
    rows = np.concatenate([sample_chunk(box, seed, c) for c in range(first, last + 1)])
    off = start - first * CHUNK
    out: F64 = rows[off : off + n]
    return out
