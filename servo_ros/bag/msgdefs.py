"""Message definitions and type hashes of installed ROS 2 interfaces.

rosbag2 stores, per message type, one MCAP schema whose data is the ``.msg`` text of the
type followed by the text of every dependency.  This module rebuilds that text from the
``share/<pkg>/msg/*.msg`` files of the installed interface packages the way rosbag2_cpp's
``LocalMessageDefinitionSource::get_full_text`` (Jazzy) does, and reads the REP-2011 type
hash (``RIHS01_<sha256>``) from the ``*.json`` type descriptions installed next to them.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from servo_ros.errors import ConfigError

__all__ = [
    'DELIMITER',
    'MessageDefinition',
    'compute_type_hash',
    'interface_search_paths',
    'message_definition',
    'normalize_type_name',
    'type_hash',
]

#: The 80 '=' line that separates concatenated definitions (MCAP ros1msg/ros2msg format).
DELIMITER = '=' * 80 + '\n'

_TYPE_NAME = re.compile(r'^([a-zA-Z0-9_]+)/(?:msg/|srv/)?([a-zA-Z0-9_]+)$')
# First token of each line of a .msg file, without an array suffix (rosbag2's regex).
_MSG_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+', re.ASCII)
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)', re.ASCII)
_PRIMITIVES = frozenset(
    {
        'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
        'int32', 'uint32', 'int64', 'uint64', 'string',
    }
)  # fmt: skip
_MAX_DEPTH = 50
Format = Literal['msg', 'idl']


@dataclass(frozen=True)
class MessageDefinition:
    """The schema of one message type as stored in a bag.

    Parameters
    ----------
    type_name
        ``pkg/msg/Type``.
    encoding
        ``ros2msg``, ``ros2idl``, or ``''`` when no definition is known.
    text
        Concatenated definition text (MCAP schema data).
    type_hash
        ``RIHS01_<64 hex>`` or ``''`` when unknown.
    """

    type_name: str
    encoding: str
    text: str
    type_hash: str = ''

    def __post_init__(self) -> None:
        normalize_type_name(self.type_name)
        if self.encoding not in ('ros2msg', 'ros2idl', ''):
            msg = f'parameter encoding = {self.encoding!r} must be ros2msg, ros2idl or empty'
            raise ConfigError(msg)
        if self.type_hash and not re.fullmatch(r'RIHS01_[0-9a-f]{64}', self.type_hash):
            msg = f'parameter type_hash = {self.type_hash!r} is not an RIHS01 hash'
            raise ConfigError(msg)

    @classmethod
    def empty(cls, type_name: str, type_hash: str = '') -> MessageDefinition:
        """Definition used when the type is not installed (rosbag2 does the same)."""
        return cls(normalize_type_name(type_name), '', '', type_hash)


def normalize_type_name(type_name: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/Type`` or ``pkg/msg/Type``; raise ConfigError."""
    m = _TYPE_NAME.match(type_name) if isinstance(type_name, str) else None
    if m is None or '/srv/' in type_name:
        msg = f'parameter type_name = {type_name!r} is not a message type like pkg/msg/Type'
        raise ConfigError(msg)
    return f'{m.group(1)}/msg/{m.group(2)}'


def interface_search_paths(extra: Sequence[str | os.PathLike[str]] = ()) -> tuple[Path, ...]:
    """Prefixes searched for ``share/<pkg>/msg``: extra, AMENT_PREFIX_PATH, sys.prefix."""
    paths = [Path(p) for p in extra]
    paths += [Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    paths.append(Path(sys.prefix))
    out: list[Path] = []
    for p in paths:
        if p not in out:
            out.append(p)
    return tuple(out)


class _NotFoundError(Exception):
    pass


class _Resolver:
    """Loads interface files from the search paths (one instance per lookup)."""

    def __init__(self, prefixes: tuple[Path, ...]) -> None:
        self.prefixes = prefixes
        self.texts: dict[tuple[str, Format], str] = {}

    def find(self, type_name: str, ext: str) -> Path:
        m = _TYPE_NAME.match(type_name)
        if m is None:
            raise _NotFoundError(type_name)
        for prefix in self.prefixes:
            path = prefix / 'share' / m.group(1) / 'msg' / f'{m.group(2)}{ext}'
            if path.is_file():
                return path
        raise _NotFoundError(type_name)

    def text(self, type_name: str, fmt: Format) -> str:
        key = (type_name, fmt)
        if key not in self.texts:
            path = self.find(type_name, '.' + fmt)
            self.texts[key] = path.read_text(encoding='utf-8')
        return self.texts[key]

    def dependencies(self, type_name: str, fmt: Format) -> list[str]:
        text = self.text(type_name, fmt)
        if fmt == 'idl':
            return sorted({m.group(1) for m in _IDL_INCLUDE.finditer(text)})
        package = type_name.split('/', 1)[0]
        deps = set()
        for m in _MSG_FIELD_TYPE.finditer(text):
            name = m.group(1)
            if name in _PRIMITIVES:
                continue
            deps.add(name if '/' in name else f'{package}/{name}')
        return sorted(deps)

    def full_text(self, root: str, fmt: Format) -> str:
        seen: set[str] = set()

        def append(name: str, depth: int) -> str:
            if depth <= 0:
                msg = f'message definition of {root!r} nests deeper than {_MAX_DEPTH} levels'
                raise ConfigError(msg)
            parts = [self.text(name, fmt)]
            for dep in self.dependencies(name, fmt):
                if dep not in seen:
                    seen.add(dep)
                    parts += ['\n', _delimiter(dep, fmt), append(dep, depth - 1)]
            return ''.join(parts)

        if fmt == 'idl':
            return _delimiter(root, fmt) + append(root, _MAX_DEPTH)
        return append(root, _MAX_DEPTH)


def _delimiter(type_name: str, fmt: Format) -> str:
    return f'{DELIMITER}{fmt.upper()}: {type_name}\n'


def message_definition(
    type_name: str, *, search_paths: Sequence[str | os.PathLike[str]] = ()
) -> MessageDefinition:
    """Return the rosbag2-style definition and type hash of an installed message type.

    Parameters
    ----------
    type_name
        ``pkg/msg/Type`` (``pkg/Type`` accepted).
    search_paths
        Extra install prefixes searched before AMENT_PREFIX_PATH and ``sys.prefix``.

    Raises
    ------
    ConfigError
        If the type (or one of its dependencies) is not installed.

    Notes
    -----
    Same text as rosbag2_cpp ``LocalMessageDefinitionSource::get_full_text``: the root
    ``.msg`` file, then for each dependency (sorted, depth first, each type once) a newline,
    the 80 '=' delimiter, ``MSG: <name as written in the parent>`` and its text.  If a
    ``.msg`` dependency is missing, the ``.idl`` files are used (``IDL:`` delimiters, the root
    included), as rosbag2 does.
    """
    name = normalize_type_name(type_name)
    resolver = _Resolver(interface_search_paths(search_paths))
    try:
        text, encoding = resolver.full_text(name, 'msg'), 'ros2msg'
    except _NotFoundError:
        try:
            text, encoding = resolver.full_text(name, 'idl'), 'ros2idl'
        except _NotFoundError as exc:
            msg = (
                f'no definition found for message type {name!r} (missing {exc.args[0]!r}; '
                f'searched {", ".join(str(p) for p in resolver.prefixes)})'
            )
            raise ConfigError(msg) from None
    return MessageDefinition(name, encoding, text, _hash_or_empty(resolver, name))


def _hash_or_empty(resolver: _Resolver, name: str) -> str:
    try:
        path = resolver.find(name, '.json')
    except _NotFoundError:
        return ''
    return _hash_from_json(path, name)


def _hash_from_json(path: Path, name: str) -> str:
    try:
        doc = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return ''
    for entry in doc.get('type_hashes', []):
        if entry.get('type_name') == name:
            return str(entry.get('hash_string', ''))
    if 'type_description_msg' in doc:
        return compute_type_hash(doc['type_description_msg'])
    return ''


def type_hash(type_name: str, *, search_paths: Sequence[str | os.PathLike[str]] = ()) -> str:
    """Return the installed RIHS01 type hash of a message type, or ``''`` if not installed."""
    resolver = _Resolver(interface_search_paths(search_paths))
    return _hash_or_empty(resolver, normalize_type_name(type_name))


def compute_type_hash(type_description_msg: Mapping[str, Any]) -> str:
    """Compute the RIHS01 hash of a ``type_description_interfaces/TypeDescription`` dict.

    Notes
    -----
    REP-2011, RIHS version 01: SHA-256 of the compact JSON (separators ``', '`` and
    ``': '``, ASCII, key order kept) of the type description with every field's
    ``default_value`` removed.
    """

    def strip(td: Mapping[str, Any]) -> dict[str, Any]:
        fields = [{k: v for k, v in f.items() if k != 'default_value'} for f in td['fields']]
        return {'type_name': td['type_name'], 'fields': fields}

    hashable = {
        'type_description': strip(type_description_msg['type_description']),
        'referenced_type_descriptions': [
            strip(td) for td in type_description_msg['referenced_type_descriptions']
        ],
    }
    text = json.dumps(hashable, ensure_ascii=True, separators=(', ', ': '), sort_keys=False)
    return 'RIHS01_' + hashlib.sha256(text.encode('utf-8')).hexdigest()
