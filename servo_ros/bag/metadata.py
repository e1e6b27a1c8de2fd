"""``metadata.yaml`` of a rosbag2 bag directory, version 9 (ROS 2 Jazzy).

Layout and field semantics follow rosbag2_storage ``yaml.hpp`` / ``bag_metadata.hpp``
(Jazzy): times are integer nanoseconds (``duration: {nanoseconds}``,
``starting_time: {nanoseconds_since_epoch}``); the bag duration is ``max(log_time) -
min(log_time)`` of the recorded (receive) times; a bag without messages keeps
``starting_time`` at ``INT64_MAX`` as rosbag2's writer leaves it.  The same mapping
(without the ``rosbag2_bagfile_information`` key) is what rosbag2 stores in the MCAP
metadata record ``rosbag2`` under the key ``serialized_metadata``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from servo_ros.bag.qos import QosProfile, qos_list_from_yaml, qos_list_to_yaml
from servo_ros.errors import BagError, BagFormatError, ConfigError

__all__ = [
    'METADATA_FILENAME',
    'METADATA_VERSION',
    'NO_START_NS',
    'BagMetadata',
    'FileInformation',
    'TopicMetadata',
    'read_metadata',
    'write_metadata',
]

METADATA_FILENAME = 'metadata.yaml'
METADATA_VERSION = 9
#: starting_time of a bag without messages (rosbag2 initialises it to nanoseconds::max()).
NO_START_NS = 2**63 - 1


@dataclass(frozen=True)
class TopicMetadata:
    """One entry of ``topics_with_message_count`` (topic_metadata + message_count)."""

    name: str
    type: str
    message_count: int = 0
    serialization_format: str = 'cdr'
    offered_qos_profiles: tuple[QosProfile, ...] = ()
    type_description_hash: str = ''

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.startswith('/'):
            msg = f'parameter topic name = {self.name!r} must be an absolute ROS name'
            raise ConfigError(msg)
        if self.message_count < 0:
            msg = f'parameter message_count = {self.message_count} must be >= 0'
            raise ConfigError(msg)

    def to_dict(self) -> dict[str, Any]:
        """Return the v9 mapping of this entry."""
        return {
            'topic_metadata': {
                'name': self.name,
                'type': self.type,
                'serialization_format': self.serialization_format,
                'offered_qos_profiles': qos_list_to_yaml(self.offered_qos_profiles),
                'type_description_hash': self.type_description_hash,
            },
            'message_count': self.message_count,
        }


@dataclass(frozen=True)
class FileInformation:
    """One entry of ``files``: a storage file with its own time range and count."""

    path: str
    starting_time_ns: int = NO_START_NS
    duration_ns: int = 0
    message_count: int = 0

    def to_dict(self) -> dict[str, Any]:
        """Return the v9 mapping of this entry."""
        return {
            'path': self.path,
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'duration': {'nanoseconds': self.duration_ns},
            'message_count': self.message_count,
        }


@dataclass(frozen=True)
class BagMetadata:
    """Content of ``metadata.yaml``; see the module docstring for the semantics."""

    topics: tuple[TopicMetadata, ...]
    files: tuple[FileInformation, ...]
    starting_time_ns: int = NO_START_NS
    duration_ns: int = 0
    message_count: int = 0
    storage_identifier: str = 'mcap'
    compression_format: str = ''
    compression_mode: str = ''
    custom_data: Mapping[str, str] = field(default_factory=dict)
    ros_distro: str = 'jazzy'
    version: int = METADATA_VERSION

    def __post_init__(self) -> None:
        for key, value in self.custom_data.items():
            if not isinstance(key, str) or not isinstance(value, str):
                msg = f'parameter custom_data[{key!r}] = {value!r}: keys and values must be str'
                raise ConfigError(msg)

    @property
    def relative_file_paths(self) -> tuple[str, ...]:
        """Storage file names relative to the bag directory."""
        return tuple(f.path for f in self.files)

    def to_dict(self) -> dict[str, Any]:
        """Return the mapping under ``rosbag2_bagfile_information`` (rosbag2 key order)."""
        return {
            'version': self.version,
            'storage_identifier': self.storage_identifier,
            'duration': {'nanoseconds': self.duration_ns},
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'message_count': self.message_count,
            'topics_with_message_count': [t.to_dict() for t in self.topics],
            'compression_format': self.compression_format,
            'compression_mode': self.compression_mode,
            'relative_file_paths': list(self.relative_file_paths),
            'files': [f.to_dict() for f in self.files],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': self.ros_distro,
        }

    def to_yaml(self) -> str:
        """Return the text of ``metadata.yaml``."""
        return _dump({'rosbag2_bagfile_information': self.to_dict()})

    def serialized(self) -> str:
        """Return the ``serialized_metadata`` value of the MCAP ``rosbag2`` metadata record."""
        return _dump(self.to_dict()).rstrip('\n')

    @classmethod
    def from_dict(cls, info: Mapping[str, Any]) -> BagMetadata:
        """Parse the mapping under ``rosbag2_bagfile_information``; raise BagFormatError."""
        try:
            version = int(info['version'])
            topics = tuple(
                TopicMetadata(
                    name=str(t['topic_metadata']['name']),
                    type=str(t['topic_metadata']['type']),
                    message_count=int(t['message_count']),
                    serialization_format=str(t['topic_metadata']['serialization_format']),
                    offered_qos_profiles=qos_list_from_yaml(
                        t['topic_metadata'].get('offered_qos_profiles')
                    ),
                    type_description_hash=str(
                        t['topic_metadata'].get('type_description_hash') or ''
                    ),
                )
                for t in info['topics_with_message_count'] or []
            )
            if info.get('files'):
                files = tuple(
                    FileInformation(
                        path=str(f['path']),
                        starting_time_ns=int(f['starting_time']['nanoseconds_since_epoch']),
                        duration_ns=int(f['duration']['nanoseconds']),
                        message_count=int(f['message_count']),
                    )
                    for f in info['files']
                )
            else:
                files = tuple(FileInformation(str(p)) for p in info['relative_file_paths'])
            custom = info.get('custom_data') or {}
            return cls(
                topics=topics,
                files=files,
                starting_time_ns=int(info['starting_time']['nanoseconds_since_epoch']),
                duration_ns=int(info['duration']['nanoseconds']),
                message_count=int(info['message_count']),
                storage_identifier=str(info['storage_identifier']),
                compression_format=str(info.get('compression_format') or ''),
                compression_mode=str(info.get('compression_mode') or ''),
                custom_data={str(k): str(v) for k, v in custom.items()},
                ros_distro=str(info.get('ros_distro') or ''),
                version=version,
            )
        except KeyError as exc:
            msg = f'metadata is missing the key {exc.args[0]!r}'
            raise BagFormatError(msg) from None
        except (TypeError, ValueError, AttributeError, ConfigError) as exc:
            msg = f'metadata is invalid: {exc}'
            raise BagFormatError(msg) from None


class _Dumper(yaml.SafeDumper):  # type: ignore[misc]
    """Block style with indented sequences, ``~`` for null (as yaml-cpp writes)."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)


def _represent_none(dumper: yaml.SafeDumper, _value: None) -> yaml.Node:
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


_Dumper.add_representer(type(None), _represent_none)


def _dump(data: Mapping[str, Any]) -> str:
    text: str = yaml.dump(
        data,
        Dumper=_Dumper,
        sort_keys=False,
        default_flow_style=False,
        allow_unicode=True,
        width=2**30,  # never fold long strings
    )
    return text


def read_metadata(bag_dir: str | os.PathLike[str]) -> BagMetadata:
    """Read ``<bag_dir>/metadata.yaml``.

    Raises
    ------
    BagError
        If the directory or the file cannot be read.
    BagFormatError
        If the file is not rosbag2 metadata (or a version newer than 9).
    """
    path = Path(bag_dir) / METADATA_FILENAME
    try:
        text = path.read_text(encoding='utf-8')
    except FileNotFoundError:
        msg = (
            f'{path} does not exist (an interrupted recording? repair it with: '
            f'servo-ros bag recover {bag_dir})'
        )
        raise BagFormatError(msg) from None
    except (OSError, UnicodeDecodeError) as exc:
        msg = f'cannot read {path}: {exc}'
        raise BagError(msg) from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        msg = f'{path} is not valid YAML: {str(exc).splitlines()[0]}'
        raise BagFormatError(msg) from None
    if not isinstance(doc, Mapping) or not isinstance(
        doc.get('rosbag2_bagfile_information'), Mapping
    ):
        msg = f'{path} has no rosbag2_bagfile_information mapping'
        raise BagFormatError(msg)
    try:
        meta = BagMetadata.from_dict(doc['rosbag2_bagfile_information'])
    except BagFormatError as exc:
        msg = f'{path}: {exc}'
        raise BagFormatError(msg) from None
    if meta.version > METADATA_VERSION:
        msg = f'{path}: metadata version {meta.version} is newer than {METADATA_VERSION}'
        raise BagFormatError(msg)
    return meta


def write_metadata(bag_dir: str | os.PathLike[str], meta: BagMetadata) -> Path:
    """Write ``<bag_dir>/metadata.yaml`` atomically (temporary file, fsync, rename)."""
    path = Path(bag_dir) / METADATA_FILENAME
    tmp = path.with_name(METADATA_FILENAME + '.tmp')
    try:
        with open(tmp, 'w', encoding='utf-8') as f:
            f.write(meta.to_yaml())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        msg = f'cannot write {path}: {exc}'
        raise BagError(msg) from None
    return path
