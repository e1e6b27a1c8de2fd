"""Read ``config/*.yaml`` (ROS parameter files) into validated values.

The files use the ROS layout ``<node>: ros__parameters: {...}``, with ``/**`` for
parameters every node reads.  Files are applied in order, later ones override earlier
ones, exactly as several ``--params-file`` arguments do for a ROS node.
"""

from __future__ import annotations

import math
import re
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
    'Section',
    'coerce',
    'config_dir',
    'foreign',
    'load_files',
    'load_scenario',
    'loop_params',
    'node_fqn',
    'node_values',
    'profile_params',
    'read_sections',
    'ros_parameter',
    'scenario_file',
    'section_matches',
]

_NAMES = frozenset(p.name for p in PARAMETERS)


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


# -- ROS parameter files, resolved as rcl does ------------------------------------------------
ROS_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})
"""Parameters rclpy declares on every node; accepted in any section, not ours to check."""
ROS_PARAMETER_PREFIXES = ('qos_overrides.',)
"""Prefixes of the parameters rclpy reads for QoS overrides (``qos_overrides./topic.*``)."""


def ros_parameter(name: str) -> bool:
    """Whether ``name`` is one of the parameters rclpy itself handles."""
    return name in ROS_PARAMETERS or name.startswith(ROS_PARAMETER_PREFIXES)


def _flatten(params: Mapping[object, object], prefix: str = '') -> dict[str, object]:
    """Nested parameter mappings as rcl names them: ``a: {b: 1}`` is ``a.b``."""
    out: dict[str, object] = {}
    for k, v in params.items():
        name = f'{prefix}{k}'
        if isinstance(v, dict):
            out.update(_flatten(v, name + '.'))
        else:
            out[name] = v
    return out


def _pattern(key: str) -> str:
    """A section key as rcl stores it: with a leading ``/``, no trailing ``/``."""
    key = key.strip('/')
    return '/' + key if key else '/'


def section_matches(pattern: str, fqn: str) -> bool:
    """Whether the section ``pattern`` applies to the node ``fqn`` (rcl's wildcards).

    ``*`` stands for one name token, ``**`` for any number (zero included); a key without
    a leading ``/`` is absolute all the same (rcl prepends it): ``plant`` matches ``/plant``
    only, ``/**/plant`` matches a plant in any namespace.
    """
    parts = [p for p in pattern.split('/') if p]
    rx = ''
    for p in parts:
        if p == '**':
            rx += '(?:/[^/]+)*'
        elif p == '*':
            rx += '/[^/]+'
        else:
            rx += '/' + re.escape(p)
    return re.fullmatch(rx or '/', fqn) is not None


@dataclass(frozen=True)
class Section:
    """One node section of the merged parameter files.

    Attributes
    ----------
    pattern : str
        The node name or wildcard pattern (``'/**'``, ``'/plant'``, ``'/**/plant'``).
    params : dict
        ``{name: (value, file)}`` with nested names flattened (``qos_overrides./t.depth``).
    """

    pattern: str
    params: Mapping[str, tuple[object, str]]

    @property
    def wildcard(self) -> bool:
        """Whether the section addresses nodes of any name (``/**``, ``/table1/*``).

        ``/**/plant`` is the plant's own section, in any namespace."""
        return self.pattern.rsplit('/', 1)[-1] in ('*', '**')


def _sections_of(path: Path, data: Mapping[str, object]) -> list[tuple[str, object]]:
    """``(node key, ros__parameters)`` of one file, nested namespace keys joined."""
    out: list[tuple[str, object]] = []

    def walk(prefix: str, node: Mapping[str, object]) -> None:
        for key, section in node.items():
            name = f'{prefix}/{str(key).strip("/")}'
            if not isinstance(section, dict):
                msg = f'config file {str(path)!r}: node {name!r} must contain ros__parameters'
                raise ConfigError(msg)
            if 'ros__parameters' in section:
                if set(section) != {'ros__parameters'}:
                    msg = (
                        f'config file {str(path)!r}: node {name!r} must contain only '
                        'ros__parameters'
                    )
                    raise ConfigError(msg)
                out.append((name, section['ros__parameters']))
            else:
                walk(name, section)

    walk('', data)
    return out


def read_sections(paths: Sequence[str | Path]) -> list[Section]:
    """Merge parameter files into node sections, as rcl does.

    A section is identified by its node key; it keeps the place where the key first
    appeared, and later files override its values.  A node applies every section that
    matches its name in that order (:func:`node_values`): so a node's own section beats
    ``/**`` wherever they first appear in that order, and ``-p`` (a ``/**`` value) loses
    to a node section -- measured with rclpy 7.1 (``docs/parameters.md``).
    """
    merged: dict[str, dict[str, tuple[object, str]]] = {}
    for raw in paths:
        path = Path(raw)
        for key, params in _sections_of(path, _read(path)):
            if params is None:
                params = {}
            if not isinstance(params, dict):
                msg = f'config file {str(path)!r}: {key}.ros__parameters must be a mapping'
                raise ConfigError(msg)
            target = merged.setdefault(_pattern(key), {})
            for name, value in _flatten(params).items():
                target[name] = (value, str(path))
    return [Section(k, v) for k, v in merged.items()]


def node_fqn(kind: str, namespace: str = '/') -> str:
    """Fully qualified name of the loop node ``kind`` in ``namespace``."""
    ns = '/' + namespace.strip('/')
    return f'{ns.rstrip("/")}/{kind}'


def node_values(
    sections: Sequence[Section], kind: str, *, fqn: str | None = None
) -> dict[str, Value]:
    """The parameter values of the node ``kind`` named ``fqn`` (default ``/<kind>``).

    Raises
    ------
    ConfigError
        A wrong type or a value out of range for one of the node's parameters; an unknown
        parameter, or one of another node, in a section that names this node alone.
        Wildcard sections (``/**``) reach every node: what they hold for other nodes, or
        for nobody in servo_ros, is left alone (a robot-wide file), see :func:`foreign`.
    """
    name = fqn or node_fqn(kind)
    out: dict[str, Value] = {p.name: p.default for p in PARAMETERS if kind in p.nodes}
    for sec in sections:
        if not section_matches(sec.pattern, name):
            continue
        for key, (value, where) in sec.params.items():
            if ros_parameter(key):
                continue
            try:
                p = spec(key)
            except KeyError:
                if sec.wildcard:
                    continue
                msg = (
                    f'config file {where!r}: unknown parameter {key!r} for node {name!r} '
                    f'(section {sec.pattern!r})'
                )
                raise ConfigError(msg) from None
            if kind not in p.nodes:
                if sec.wildcard:
                    continue
                msg = (
                    f'config file {where!r}: parameter {key!r} does not belong to node '
                    f'{name!r} (it is read by {", ".join(p.nodes)})'
                )
                raise ConfigError(msg)
            out[p.name] = coerce(p, value, where=where)
    return out


def foreign(sections: Sequence[Section]) -> list[str]:
    """Names in wildcard sections that are neither servo_ros's nor rclpy's (ignored)."""
    out = []
    for sec in sections:
        if sec.wildcard:
            for key in sec.params:
                if not ros_parameter(key) and key not in _NAMES:
                    out.append(key)
    return sorted(set(out))


def load_files(
    paths: Sequence[str | Path], *, namespace: str = '/'
) -> dict[str, dict[str, Value]]:
    """Merge ROS parameter files into per-node parameter values, as the nodes see them.

    Parameters
    ----------
    paths : sequence of path
        Parameter files (``<node>: ros__parameters: {...}``), in ``--params-file`` order.
    namespace : str
        The loop's namespace: a section applies to a node when it matches the node's fully
        qualified name ``<namespace>/<node>`` (:func:`section_matches`).

    Returns
    -------
    dict
        ``{node: {name: value}}`` for every node of :data:`NODES`, defaults filled in.

    Raises
    ------
    ConfigError
        Unknown parameter in a loop node's own section, wrong type, out of range, or an
        unreadable file.  Sections of other nodes (``camera_driver:``) are ignored.
    """
    sections = read_sections(paths)
    return {n: node_values(sections, n, fqn=node_fqn(n, namespace)) for n in NODES}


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
    name: str,
    *,
    extra_files: Sequence[str | Path] = (),
    duration: float | None = None,
    namespace: str = '/',
) -> Scenario:
    """Load ``config/servo_loop.yaml`` then ``config/scenarios/<name>.yaml`` (then extras).

    ``namespace``: the loop's, for the sections that name a namespace (:func:`load_files`).
    """
    files = (config_dir() / 'servo_loop.yaml', scenario_file(name), *map(Path, extra_files))
    values = load_files(files, namespace=namespace)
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
