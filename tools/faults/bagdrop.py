"""Rewrite a bag with some messages dropped: message loss after the fact.

The loop's topics are all reliable, so DDS never loses a sample between live nodes; to give
``servo-ros check`` a recording with known holes, :func:`drop_messages` copies a bag message
by message (raw CDR, same topics, types, offered QoS, definitions and custom data) and leaves
out chosen messages.  The result says exactly which were dropped (per topic: the index in
the topic and the header stamp).
"""

from __future__ import annotations

import os
import random
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from servo_ros.bag import BagReader, BagWriter
from servo_ros.errors import ConfigError, check_range
from servo_ros.interface import NS_PER_S

__all__ = ['DropResult', 'drop_messages', 'stamp_of']


def stamp_of(topic_type: str, cdr: bytes) -> int:
    """Header stamp [ns] of a loop message (``rosgraph_msgs/Clock``: its clock)."""
    if len(cdr) < 12:
        return -1
    sec, nsec = struct.unpack_from('<iI', cdr, 4)  # Header.stamp or Clock.clock: first field
    del topic_type
    return int(sec) * NS_PER_S + int(nsec)


@dataclass(frozen=True)
class DropResult:
    """What :func:`drop_messages` did.

    Attributes
    ----------
    bag : Path
        The rewritten bag.
    kept, dropped : dict
        Messages per topic kept / dropped.
    dropped_stamps : dict
        Header stamps [ns] of the dropped messages per topic.
    """

    bag: Path
    kept: dict[str, int]
    dropped: dict[str, int]
    dropped_stamps: dict[str, list[int]] = field(default_factory=dict)


def drop_messages(
    src: str | os.PathLike[str],
    parent: str | os.PathLike[str],
    name: str,
    *,
    indices: Mapping[str, Sequence[int]] | None = None,
    loss: Mapping[str, float] | None = None,
    seed: int = 0,
    keep_first: int = 1,
    keep_last: int = 1,
) -> DropResult:
    """Copy the bag ``src`` to ``parent/name`` without some messages.

    Parameters
    ----------
    src
        The bag to copy (never changed).
    parent, name
        Where the new bag goes (``name`` must not exist).
    indices
        ``{topic: [i, ...]}``: drop the i-th message (file order, 0-based) of the topic.
    loss
        ``{topic: p}``: drop each message of the topic with probability ``p`` (seeded draws),
        except the first ``keep_first`` and the last ``keep_last`` ones (so that the holes
        are inside the run, where ``check`` must find them).
    seed
        Seed of the draws.

    Raises
    ------
    ConfigError
        A topic that the bag does not hold, or a probability outside [0, 1].
    """
    drop_at = {t: set(v) for t, v in (indices or {}).items()}
    loss = {t: check_range(f'loss[{t}]', p, 0.0, 1.0) for t, p in (loss or {}).items()}
    rng = random.Random(seed)
    with BagReader(src) as r:
        counts = dict(r.counts())
        for t in [*drop_at, *loss]:
            if t not in counts:
                msg = f'parameter topic = {t!r}: not in the bag (topics: {", ".join(counts)})'
                raise ConfigError(msg)
        custom = dict(r.metadata.custom_data)
        seen: dict[str, int] = {}
        kept: dict[str, int] = {}
        dropped: dict[str, int] = {}
        stamps: dict[str, list[int]] = {}
        with BagWriter(Path(parent), name, custom_data=custom) as w:
            for topic, ch in r.channels.items():
                w.add_topic(
                    topic,
                    ch.type,
                    qos=ch.offered_qos_profiles,
                    definition=ch.definition,
                    type_hash=ch.type_description_hash or None,
                )
            for m in r.messages():
                i = seen.get(m.topic, 0)
                seen[m.topic] = i + 1
                p = loss.get(m.topic, 0.0)
                inner = keep_first <= i < counts[m.topic] - keep_last
                if i in drop_at.get(m.topic, ()) or (p > 0.0 and inner and rng.random() < p):
                    dropped[m.topic] = dropped.get(m.topic, 0) + 1
                    stamps.setdefault(m.topic, []).append(stamp_of(m.type, m.data))
                    continue
                w.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
                kept[m.topic] = kept.get(m.topic, 0) + 1
    return DropResult(Path(parent) / name, kept, dropped, stamps)
