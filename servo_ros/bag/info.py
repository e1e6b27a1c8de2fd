"""Summary of a bag (``ros2 bag info`` equivalent) from its MCAP summary and metadata.yaml."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from servo_ros.bag.qos import QosProfile
from servo_ros.bag.reader import BagReader

__all__ = ['BagInfo', 'TopicInfo', 'info']


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag, as stored in the MCAP file(s)."""

    name: str
    type: str
    message_count: int
    serialization_format: str
    type_description_hash: str
    offered_qos_profiles: tuple[QosProfile, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            'name': self.name,
            'type': self.type,
            'message_count': self.message_count,
            'serialization_format': self.serialization_format,
            'type_description_hash': self.type_description_hash,
            'offered_qos_profiles': [q.to_dict() for q in self.offered_qos_profiles],
        }


@dataclass(frozen=True)
class BagInfo:
    """Counts, types and time range of a bag.

    Attributes
    ----------
    start_ns, end_ns
        First and last log time [ns]; None for a bag without messages.
    duration_ns
        ``end_ns - start_ns`` [ns] (rosbag2's definition; 0 without messages).
    warnings
        Disagreements between ``metadata.yaml`` and the MCAP content (e.g. a stale
        ``metadata.yaml`` after a crash).
    """

    path: str
    storage_identifier: str
    ros_distro: str
    files: tuple[str, ...]
    size_bytes: int
    message_count: int
    start_ns: int | None
    end_ns: int | None
    duration_ns: int
    chunk_count: int
    library: str
    topics: tuple[TopicInfo, ...]
    custom_data: dict[str, str]
    warnings: tuple[str, ...] = ()

    def topic(self, name: str) -> TopicInfo:
        """The topic called ``name`` (KeyError if absent)."""
        for t in self.topics:
            if t.name == name:
                return t
        raise KeyError(name)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict."""
        return {
            'path': self.path,
            'storage_identifier': self.storage_identifier,
            'ros_distro': self.ros_distro,
            'files': list(self.files),
            'size_bytes': self.size_bytes,
            'message_count': self.message_count,
            'start_ns': self.start_ns,
            'end_ns': self.end_ns,
            'duration_ns': self.duration_ns,
            'chunk_count': self.chunk_count,
            'library': self.library,
            'topics': [t.to_dict() for t in self.topics],
            'custom_data': dict(self.custom_data),
            'warnings': list(self.warnings),
        }


def info(bag_dir: str | os.PathLike[str]) -> BagInfo:
    """Describe the bag at ``bag_dir`` (raises BagError / BagFormatError like BagReader)."""
    with BagReader(bag_dir) as r:
        meta = r.metadata
        topics = tuple(
            TopicInfo(
                c.topic,
                c.type,
                c.message_count,
                c.message_encoding,
                c.type_description_hash,
                c.offered_qos_profiles,
            )
            for c in sorted(r.channels.values(), key=lambda c: c.topic)
        )
        total, t0, t1 = r.time_range()
        warnings = _compare(
            meta.message_count,
            {t.name: t.message_count for t in meta.topics},
            total,
            {t.name: t.message_count for t in topics},
        )
        return BagInfo(
            path=str(Path(bag_dir)),
            storage_identifier=meta.storage_identifier,
            ros_distro=meta.ros_distro,
            files=tuple(p.name for p in r.files),
            size_bytes=sum(p.stat().st_size for p in r.files),
            message_count=total,
            start_ns=t0,
            end_ns=t1,
            duration_ns=(t1 - t0) if t0 is not None and t1 is not None else 0,
            chunk_count=r.chunk_count,
            library='; '.join(sorted(set(r.libraries))),
            topics=topics,
            custom_data=dict(meta.custom_data),
            warnings=warnings,
        )


def _compare(
    yaml_total: int, yaml_topics: dict[str, int], total: int, topics: dict[str, int]
) -> tuple[str, ...]:
    out = []
    if yaml_total != total:
        out.append(
            f'metadata.yaml counts {yaml_total} messages, the MCAP file holds {total} '
            '(stale metadata.yaml? rebuild it with: servo-ros bag recover BAG)'
        )
    for name in sorted(set(yaml_topics) | set(topics)):
        a, b = yaml_topics.get(name), topics.get(name)
        if a != b:
            out.append(f'topic {name}: metadata.yaml says {a}, MCAP holds {b}')
    return tuple(out)
