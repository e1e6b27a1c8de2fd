"""QoS profiles as rosbag2 (Jazzy, metadata version 9) stores them.

rosbag2 keeps the QoS profiles *offered* by the publishers of a topic in two places:

* ``metadata.yaml`` (version 9): ``offered_qos_profiles`` is a native YAML sequence of
  mappings (versions <= 8 stored a YAML document inside a string, with integer enums);
* the MCAP channel metadata key ``offered_qos_profiles``: the same sequence dumped to a
  YAML *string* (yaml-cpp block style, no trailing newline, ``[]`` when empty).

Policies are spelled like ``rmw_qos_*_policy_to_str`` (``keep_last``, ``reliable``,
``volatile``, ``automatic``, ...) plus ``unknown``; durations are ``{sec, nsec}``
(an rmw_time_t).  This module never imports rclpy; :meth:`QosProfile.from_rclpy`
duck-types an ``rclpy.qos.QoSProfile``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, get_args

import yaml

from servo_ros.errors import BagFormatError, ConfigError, check_int_range
from servo_ros.interface import NS_PER_S

__all__ = [
    'DURATION_INFINITE_NS',
    'QosProfile',
    'qos_list_from_yaml',
    'qos_list_to_channel_string',
    'qos_list_to_yaml',
]

History = Literal['system_default', 'keep_last', 'keep_all', 'unknown']
Reliability = Literal['system_default', 'reliable', 'best_effort', 'best_available', 'unknown']
Durability = Literal['system_default', 'transient_local', 'volatile', 'best_available', 'unknown']
Liveliness = Literal['system_default', 'automatic', 'manual_by_topic', 'best_available', 'unknown']

#: RMW_DURATION_INFINITE = {sec: 9223372036, nsec: 854775807} = 2**63 - 1 [ns].
DURATION_INFINITE_NS = 2**63 - 1
# "Infinite" values written by Foxy-era RMWs, which rosbag2 maps to RMW_DURATION_INFINITE
# when it reads a bag (rosbag2_storage qos.cpp): Fast DDS, Connext (as sec, nsec).
_FOXY_INFINITES = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)}


def _check_choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        msg = f'parameter {name!r} = {value!r} is not one of {", ".join(allowed)}'
        raise ConfigError(msg)


def _check_duration(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        msg = f'parameter {name!r} = {value!r} must be an integer number of nanoseconds'
        raise ConfigError(msg)
    if not 0 <= value <= DURATION_INFINITE_NS:
        msg = f'parameter {name!r} = {value} is out of range: allowed [0, {DURATION_INFINITE_NS}]'
        raise ConfigError(msg)


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile of a topic.

    Parameters
    ----------
    history, reliability, durability, liveliness
        Policies, spelled as rosbag2 Jazzy writes them.
    depth
        History depth [messages]; 0 when the middleware does not report it.
    deadline_ns, lifespan_ns, liveliness_lease_duration_ns
        Durations [ns]; 0 is "unspecified", :data:`DURATION_INFINITE_NS` is infinite.
    avoid_ros_namespace_conventions
        As in ``rmw_qos_profile_t``.

    Notes
    -----
    The defaults are ``rmw_qos_profile_default`` (what ``rosbag2_storage::Rosbag2QoS{}``
    holds).  Profiles reported by discovery (``get_publishers_info_by_topic``) with Fast DDS
    usually read ``history: unknown, depth: 0`` and infinite durations.
    """

    history: History = 'keep_last'
    depth: int = 10
    reliability: Reliability = 'reliable'
    durability: Durability = 'volatile'
    deadline_ns: int = 0
    lifespan_ns: int = 0
    liveliness: Liveliness = 'system_default'
    liveliness_lease_duration_ns: int = 0
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        _check_choice('history', self.history, get_args(History))
        _check_choice('reliability', self.reliability, get_args(Reliability))
        _check_choice('durability', self.durability, get_args(Durability))
        _check_choice('liveliness', self.liveliness, get_args(Liveliness))
        check_int_range('depth', self.depth, 0, 2**31 - 1)
        for name in ('deadline_ns', 'lifespan_ns', 'liveliness_lease_duration_ns'):
            _check_duration(name, getattr(self, name))
        if not isinstance(self.avoid_ros_namespace_conventions, bool):
            msg = (
                'parameter avoid_ros_namespace_conventions = '
                f'{self.avoid_ros_namespace_conventions!r} must be a bool'
            )
            raise ConfigError(msg)

    def to_dict(self) -> dict[str, Any]:
        """Return the rosbag2 v9 mapping (key order as rosbag2_storage writes it)."""
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': _duration_dict(self.deadline_ns),
            'lifespan': _duration_dict(self.lifespan_ns),
            'liveliness': self.liveliness,
            'liveliness_lease_duration': _duration_dict(self.liveliness_lease_duration_ns),
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, item: Mapping[str, Any]) -> QosProfile:
        """Parse one profile mapping (v9 strings, or the integer enums of versions <= 8)."""
        try:
            return cls(
                history=_policy(item['history'], _HISTORY_INT),  # type: ignore[arg-type]
                depth=int(item['depth']),
                reliability=_policy(item['reliability'], _RELIABILITY_INT),  # type: ignore[arg-type]
                durability=_policy(item['durability'], _DURABILITY_INT),  # type: ignore[arg-type]
                deadline_ns=_duration_ns(item['deadline']),
                lifespan_ns=_duration_ns(item['lifespan']),
                liveliness=_policy(item['liveliness'], _LIVELINESS_INT),  # type: ignore[arg-type]
                liveliness_lease_duration_ns=_duration_ns(item['liveliness_lease_duration']),
                avoid_ros_namespace_conventions=bool(item['avoid_ros_namespace_conventions']),
            )
        except (KeyError, TypeError, ValueError, ConfigError) as exc:
            msg = f'invalid QoS profile {dict(item)!r}: {exc}'
            raise BagFormatError(msg) from None

    @classmethod
    def from_rclpy(cls, profile: Any) -> QosProfile:
        """Convert an ``rclpy.qos.QoSProfile`` (duck-typed; rclpy is not imported).

        Enum members are read by ``.name`` and durations by ``.nanoseconds``.
        """

        def pol(value: Any) -> str:
            return str(getattr(value, 'name', value)).lower()

        return cls(
            history=pol(profile.history),  # type: ignore[arg-type]
            depth=int(profile.depth),
            reliability=pol(profile.reliability),  # type: ignore[arg-type]
            durability=pol(profile.durability),  # type: ignore[arg-type]
            deadline_ns=min(int(profile.deadline.nanoseconds), DURATION_INFINITE_NS),
            lifespan_ns=min(int(profile.lifespan.nanoseconds), DURATION_INFINITE_NS),
            liveliness=pol(profile.liveliness),  # type: ignore[arg-type]
            liveliness_lease_duration_ns=min(
                int(profile.liveliness_lease_duration.nanoseconds), DURATION_INFINITE_NS
            ),
            avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
        )


# Integer enums of metadata versions <= 8 (rmw_qos_*_policy_e values).
_HISTORY_INT = ('system_default', 'keep_last', 'keep_all', 'unknown')
_RELIABILITY_INT = ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available')
_DURABILITY_INT = ('system_default', 'transient_local', 'volatile', 'unknown', 'best_available')
_LIVELINESS_INT = (
    'system_default',
    'automatic',
    'manual_by_node',
    'manual_by_topic',
    'unknown',
    'best_available',
)


def _policy(value: object, by_int: tuple[str, ...]) -> str:
    if isinstance(value, bool):
        raise ValueError(f'policy {value!r} is not a string or integer')
    if isinstance(value, int):
        if not 0 <= value < len(by_int):
            raise ValueError(f'policy value {value} is out of range')
        name = by_int[value]
        return 'unknown' if name == 'manual_by_node' else name
    return str(value).lower()


def _duration_dict(ns: int) -> dict[str, int]:
    return {'sec': ns // NS_PER_S, 'nsec': ns % NS_PER_S}


def _duration_ns(node: Mapping[str, Any]) -> int:
    sec, nsec = int(node['sec']), int(node['nsec'])
    if (sec, nsec) in _FOXY_INFINITES:
        return DURATION_INFINITE_NS
    return min(sec * NS_PER_S + nsec, DURATION_INFINITE_NS)


def qos_list_to_yaml(profiles: Sequence[QosProfile]) -> list[dict[str, Any]]:
    """Return the ``offered_qos_profiles`` value of ``metadata.yaml`` version 9 (a list)."""
    return [p.to_dict() for p in profiles]


def qos_list_to_channel_string(profiles: Sequence[QosProfile]) -> str:
    """Return the MCAP channel-metadata string rosbag2 Jazzy writes.

    Notes
    -----
    Same text as ``YAML::Dump`` of the v9 sequence in rosbag2_storage
    (``serialize_rclcpp_qos_vector``): block style, two-space indent, no trailing newline,
    ``[]`` for no profiles.
    """
    if not profiles:
        return '[]'
    lines: list[str] = []
    for p in profiles:
        d = p.to_dict()
        first = True
        for key, value in d.items():
            lead = '- ' if first else '  '
            first = False
            if isinstance(value, dict):
                lines.append(f'{lead}{key}:')
                lines.extend(f'    {k}: {v}' for k, v in value.items())
            elif isinstance(value, bool):
                lines.append(f'{lead}{key}: {"true" if value else "false"}')
            else:
                lines.append(f'{lead}{key}: {value}')
    return '\n'.join(lines)


def qos_list_from_yaml(value: object) -> tuple[QosProfile, ...]:
    """Parse ``offered_qos_profiles``: a v9 list, or a YAML string (channel metadata, v <= 8)."""
    if value is None or value == '':
        return ()
    if isinstance(value, str):
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            msg = f'offered_qos_profiles is not valid YAML: {str(exc).splitlines()[0]}'
            raise BagFormatError(msg) from None
        if value is None:
            return ()
    if not isinstance(value, list) or not all(isinstance(x, Mapping) for x in value):
        msg = f'offered_qos_profiles must be a list of mappings, got {type(value).__name__}'
        raise BagFormatError(msg)
    return tuple(QosProfile.from_dict(x) for x in value)
