"""Read ``config/*.yaml`` (ROS parameter files) into validated values.

The files use the ROS layout ``<node>: ros__parameters: {...}``, with ``/**`` for
parameters every node reads.  Files are applied in order, later ones override earlier
ones, exactly as several ``--params-file`` arguments do for a ROS node.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml

from servo_ros.core.params import (
    Allocation,
    AmplifierParams,
    DerivativeKind,
    DerivativeParams,
    Discretization,
    IntegralForm,
    IntegralParams,
    LoopParams,
    PlantParams,
)
from servo_ros.core.reference import Profile, ProfileKind, load_csv_profile
from servo_ros.core.schema import NODES, PARAMETERS, ParamSpec, Value, spec
from servo_ros.errors import ConfigError

__all__ = [
    'Scenario',
    'coerce',
    'config_dir',
    'load_files',
    'load_scenario',
    'loop_params',
    'profile_params',
    'scenario_file',
]


def config_dir() -> Path:
    """The installed (or source-tree) ``config`` directory of servo_ros."""
    here = Path(__file__).resolve().parents[2] / 'config'
    candidates = [
        here,
        Path(sys.prefix) / 'share' / 'servo_ros' / 'config',
    ]
    try:  # a full ROS install: the ament index knows the share directory
        from ament_index_python.packages import get_package_share_directory

        candidates.insert(1, Path(get_package_share_directory('servo_ros')) / 'config')
    except Exception:
        pass
    for c in candidates:
        if (c / 'servo_loop.yaml').is_file():
            return c
    msg = (
        'cannot find the servo_ros config directory (looked in: '
        + ', '.join(str(c) for c in candidates)
        + ')'
    )
    raise ConfigError(msg)


def coerce(p: ParamSpec, value: object, *, where: str = '') -> Value:
    """Check ``value`` against ``p`` and return it with the parameter's type."""
    ctx = f' ({where})' if where else ''
    d = p.default
    if isinstance(d, bool):
        if not isinstance(value, bool):
            msg = f'parameter {p.name!r} = {value!r}{ctx} must be true or false'
            raise ConfigError(msg)
        return value
    if isinstance(d, int):
        if isinstance(value, bool) or not isinstance(value, int):
            msg = f'parameter {p.name!r} = {value!r}{ctx} must be an integer'
            raise ConfigError(msg)
        v: Value = value
    elif isinstance(d, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            msg = f'parameter {p.name!r} = {value!r}{ctx} must be a number'
            raise ConfigError(msg)
        v = float(value)
        if not math.isfinite(v):
            msg = f'parameter {p.name!r} = {value!r}{ctx} must be a finite number'
            raise ConfigError(msg)
    elif isinstance(d, str):
        if not isinstance(value, str):
            msg = f'parameter {p.name!r} = {value!r}{ctx} must be a string'
            raise ConfigError(msg)
        if p.choices and value not in p.choices:
            msg = f'parameter {p.name!r} = {value!r}{ctx} is not one of {", ".join(p.choices)}'
            raise ConfigError(msg)
        return value
    else:
        if not isinstance(value, list | tuple) or not all(
            isinstance(x, int | float) and not isinstance(x, bool) for x in value
        ):
            msg = f'parameter {p.name!r} = {value!r}{ctx} must be a list of numbers'
            raise ConfigError(msg)
        vals = tuple(float(x) for x in value)
        if not all(math.isfinite(x) for x in vals):
            msg = f'parameter {p.name!r} = {value!r}{ctx} must contain finite numbers only'
            raise ConfigError(msg)
        return vals
    assert isinstance(v, int | float)
    if (p.lo is not None and v < p.lo) or (p.hi is not None and v > p.hi):
        msg = f'parameter {p.name!r} = {v!r}{ctx} is out of range: allowed [{p.lo:g}, {p.hi:g}]'
        raise ConfigError(msg)
    return v


def _read(path: Path) -> Mapping[str, object]:
    if not path.is_file():
        msg = f'config file {str(path)!r} does not exist'
        raise ConfigError(msg)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' line {mark.line + 1}' if mark is not None else ''
        msg = f'config file {str(path)!r}{where}: not valid YAML'
        raise ConfigError(msg) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        msg = f'config file {str(path)!r}: top level must map node names to ros__parameters'
        raise ConfigError(msg)
    return data


def load_files(paths: Sequence[str | Path]) -> dict[str, dict[str, Value]]:
    """Merge ROS parameter files into per-node parameter values.

    Returns
    -------
    dict
        ``{node: {name: value}}`` for every node of :data:`NODES`, defaults filled in.

    Raises
    ------
    ConfigError
        Unknown node or parameter, wrong type, out of range, or unreadable file.
    """
    per_node: dict[str, dict[str, Value]] = {
        n: {p.name: p.default for p in PARAMETERS if n in p.nodes} for n in NODES
    }
    for raw in paths:
        path = Path(raw)
        data = _read(path)
        for key, section in data.items():
            node = str(key).lstrip('/')
            targets = list(NODES) if node == '**' else [node]
            if node != '**' and node not in NODES:
                known = ', '.join(NODES)
                msg = f'config file {str(path)!r}: unknown node {key!r} (known: /**, {known})'
                raise ConfigError(msg)
            if not isinstance(section, dict) or set(section) != {'ros__parameters'}:
                msg = f'config file {str(path)!r}: node {key!r} must contain only ros__parameters'
                raise ConfigError(msg)
            params = section['ros__parameters'] or {}
            if not isinstance(params, dict):
                msg = f'config file {str(path)!r}: {key}.ros__parameters must be a mapping'
                raise ConfigError(msg)
            for name, value in params.items():
                try:
                    p = spec(str(name))
                except KeyError:
                    msg = f'config file {str(path)!r}: unknown parameter {name!r} for node {key!r}'
                    raise ConfigError(msg) from None
                if node != '**' and node not in p.nodes:
                    msg = (
                        f'config file {str(path)!r}: parameter {name!r} does not belong to node '
                        f'{key!r} (it is read by {", ".join(p.nodes)})'
                    )
                    raise ConfigError(msg)
                v = coerce(p, value, where=str(path))
                for t in targets:
                    if t in p.nodes:
                        per_node[t][p.name] = v
    return per_node


def _f(values: Mapping[str, Value], name: str) -> float:
    v = values[name]
    assert isinstance(v, int | float)
    return float(v)


def loop_params(values: Mapping[str, Value]) -> LoopParams:
    """Build :class:`LoopParams` from one node's parameter values."""
    lead_stages = values['lead_stages']
    assert isinstance(lead_stages, int)
    return LoopParams(
        plant=PlantParams(
            km_over_j=_f(values, 'km_over_j'), drive_limit=_f(values, 'drive_limit')
        ),
        amplifier=AmplifierParams(kg=_f(values, 'kg'), limit=_f(values, 'amplifier_limit')),
        derivative=DerivativeParams(
            kind=DerivativeKind(values['derivative']),
            td=_f(values, 'td'),
            lead_a=_f(values, 'lead_a'),
            lead_t=_f(values, 'lead_t'),
            lead_stages=lead_stages,
        ),
        integral=IntegralParams(
            gain=_f(values, 'integral_gain'),
            tau_zero=_f(values, 'tau_zero'),
            tau_pole=_f(values, 'tau_pole'),
            clamp=_f(values, 'integral_clamp'),
            form=IntegralForm(values['integral_form']),
        ),
        allocation=Allocation(values['allocation']),
        sample_period=_f(values, 'sample_period'),
        discretization=Discretization(values['discretization']),
        prewarp_frequency=_f(values, 'prewarp_frequency'),
        computation_delay=bool(values['computation_delay']),
    )


def profile_params(values: Mapping[str, Value]) -> Profile:
    """Build the reference :class:`Profile` from the reference node's values."""
    kind = ProfileKind(values['profile'])
    if kind is ProfileKind.TABLE:
        path = str(values['csv_path'])
        if path and not Path(path).is_absolute() and not Path(path).exists():
            path = str(config_dir() / path)
        return load_csv_profile(path, offset=_f(values, 'offset'))
    flat = values['sines']
    assert isinstance(flat, tuple)
    if len(flat) % 3:
        msg = f'parameter {"sines"!r} = {list(flat)!r} must hold (amplitude, freq., phase) triples'
        raise ConfigError(msg)
    sines = tuple((flat[i], flat[i + 1], flat[i + 2]) for i in range(0, len(flat), 3))
    return Profile(
        kind=kind,
        offset=_f(values, 'offset'),
        amplitude=_f(values, 'amplitude'),
        rate=_f(values, 'rate'),
        frequency=_f(values, 'frequency'),
        start=_f(values, 'start'),
        sines=sines,
    )


@dataclass(frozen=True)
class Scenario:
    """A named run: the loop, its switch-on state, the reference and the duration.

    Attributes
    ----------
    name : str
        Scenario name.
    files : tuple of Path
        The parameter files it was built from (default config first).
    loop : LoopParams
        The loop.
    theta0, omega0 : float
        Switch-on angle [rad] and rate [rad/s].
    profile : Profile
        Reference.
    duration : float
        Run length [s].
    values : dict
        Every node's parameter values, for the nodes and the records.
    """

    name: str
    files: tuple[Path, ...]
    loop: LoopParams
    theta0: float
    omega0: float
    profile: Profile
    duration: float
    values: Mapping[str, Mapping[str, Value]]


def scenario_file(name: str) -> Path:
    """Path of the scenario ``name`` in the config directory."""
    d = config_dir() / 'scenarios'
    p = d / f'{name}.yaml'
    if not p.is_file():
        known = sorted(x.stem for x in d.glob('*.yaml'))
        msg = f'unknown scenario {name!r} (known: {", ".join(known)})'
        raise ConfigError(msg)
    return p


def load_scenario(
    name: str, *, extra_files: Sequence[str | Path] = (), duration: float | None = None
) -> Scenario:
    """Load ``config/servo_loop.yaml`` then ``config/scenarios/<name>.yaml`` (then extras)."""
    files = (config_dir() / 'servo_loop.yaml', scenario_file(name), *map(Path, extra_files))
    values = load_files(files)
    plant = values['plant']
    dur = _f(plant, 'duration') if duration is None else float(duration)
    if not (math.isfinite(dur) and dur > 0.0):
        msg = f'parameter {"duration"!r} = {dur!r} is out of range: must be > 0'
        raise ConfigError(msg)
    return Scenario(
        name=name,
        files=files,
        loop=loop_params(values['controller']),
        theta0=_f(plant, 'initial_theta'),
        omega0=_f(plant, 'initial_omega'),
        profile=profile_params(values['reference']),
        duration=dur,
        values=values,
    )
