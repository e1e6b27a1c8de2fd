"""What a servo_ros Foxglove server advertises: channels, schemas, log times, the start service.

One owner for the live bridge (:mod:`servo_ros.nodes.bridge`) and the bag server
(:mod:`servo_ros.viewer.playback`), so a recorded run looks in Foxglove exactly as a live one:

* a channel per topic, named as in the bag (absolute), schema encoding ``ros2msg`` with the
  text the bag layer writes (:func:`~servo_ros.bag.msgdefs.message_definition`, rosbag2's
  concatenated form), message encoding ``cdr``; the payload is the raw CDR of the sample;
* log time [ns]: the message's ``header.stamp`` (the ``Clock`` value for ``clock``) for the
  types that start with one (:data:`HEADER_FIRST`), else the caller's fallback (the node
  clock live, the recorded log time in a bag);
* the ``plant/start`` service schema (``std_srvs/srv/Trigger``, CDR).

No rclpy here: the bag server runs without a ROS graph.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

from foxglove import Channel, Context, MessageSchema, Schema, Service, ServiceSchema

from servo_ros.bag.msgdefs import MessageDefinition, interface_search_paths, message_definition
from servo_ros.errors import ConfigError
from servo_ros.interface import NS_PER_S

__all__ = [
    'HEADER_FIRST',
    'MESSAGE_ENCODING',
    'log_time_of',
    'make_channel',
    'service_text',
    'stamp_of',
    'trigger_service',
]

MESSAGE_ENCODING = 'cdr'
HEADER_FIRST = frozenset(
    {
        'sensor_msgs/msg/JointState',
        'diagnostic_msgs/msg/DiagnosticArray',
        'rosgraph_msgs/msg/Clock',
    }
)
"""Message types whose CDR starts with a ``builtin_interfaces/Time`` (a header or a Clock)."""
_STAMP_LE, _STAMP_BE = struct.Struct('<iI'), struct.Struct('>iI')


def stamp_of(data: bytes) -> int:
    """The stamp [ns] at the start of a CDR payload (``header.stamp``, a Clock), -1 if none.

    Parameters
    ----------
    data : bytes
        CDR payload (4-byte encapsulation header, then a ``builtin_interfaces/Time``).
    """
    if len(data) < 12 or data[0] != 0:
        return -1
    fmt = _STAMP_LE if data[1] in (1, 3) else _STAMP_BE
    sec, nsec = fmt.unpack_from(data, 4)
    return -1 if sec < 0 or nsec >= NS_PER_S else sec * NS_PER_S + nsec


def log_time_of(type_name: str, data: bytes, fallback: int) -> int:
    """Log time [ns] of a message on a servo_ros channel.

    Parameters
    ----------
    type_name : str
        ``pkg/msg/Type`` of the topic.
    data : bytes
        CDR payload.
    fallback : int
        Time [ns] for a type without a leading stamp, or a payload without a valid one.
    """
    if type_name in HEADER_FIRST:
        t = stamp_of(data)
        if t >= 0:
            return t
    return fallback


def make_channel(
    topic: str,
    type_name: str,
    context: Context,
    definition: MessageDefinition | None = None,
) -> Channel:
    """The channel of ``topic``: ``ros2msg`` schema as the bag layer writes it, ``cdr``.

    Parameters
    ----------
    topic : str
        Absolute topic name.
    type_name : str
        ``pkg/msg/Type``.
    context : foxglove.Context
        The server's context (one per server: channels are not shared between servers).
    definition : MessageDefinition, optional
        The definition to advertise when the type is not installed (a bag's stored one);
        the installed one is used when there is one, so live and recorded channels agree.

    Raises
    ------
    ConfigError
        The type is not installed and no definition is given.
    """
    try:
        d = message_definition(type_name)
    except ConfigError:
        if definition is None:
            raise
        d = definition
    return Channel(
        topic,
        schema=Schema(name=type_name, encoding=d.encoding, data=d.text.encode()),
        message_encoding=MESSAGE_ENCODING,
        context=context,
    )


def service_text(pkg: str, name: str) -> tuple[str, str]:
    """Request and response text of the installed ``pkg/srv/name`` ('' if not found)."""
    for prefix in interface_search_paths():
        f = Path(prefix) / 'share' / pkg / 'srv' / f'{name}.srv'
        if f.is_file():
            lines = f.read_text().splitlines()
            cut = next((i for i, x in enumerate(lines) if x.strip() == '---'), len(lines))
            req, res = '\n'.join(lines[:cut]).strip(), '\n'.join(lines[cut + 1 :]).strip()
            return req + '\n' if req else '', res + '\n' if res else ''
    return '', ''


def trigger_service(name: str, handler: Callable[[Any], bytes]) -> Service:
    """A ``std_srvs/srv/Trigger`` service ``name`` (CDR request and response).

    Parameters
    ----------
    name : str
        Absolute service name.
    handler : callable
        Called on the SDK's thread with the request; returns the CDR response.
    """
    req, res = service_text('std_srvs', 'Trigger')

    def part(suffix: str, text: str) -> MessageSchema:
        return MessageSchema(
            encoding=MESSAGE_ENCODING,
            schema=Schema(
                name=f'std_srvs/srv/Trigger_{suffix}', encoding='ros2msg', data=text.encode()
            ),
        )

    return Service(
        name=name,
        schema=ServiceSchema(
            name='std_srvs/srv/Trigger',
            request=part('Request', req),
            response=part('Response', res),
        ),
        handler=handler,
    )
