"""Publication sequence numbers per topic: messages a writer published that never arrived.

DDS numbers the samples of each writer 1, 2, 3, ...; a reader gets the number of every
sample it takes (``publication_sequence_number`` of rclpy's message info), but not which
writer sent it.  A topic with one writer has a hole wherever a number is skipped; a topic
with several (``/diagnostics``, an injector next to the plant) interleaves several runs of
numbers.  :class:`SequenceGaps` follows up to :data:`MAX_WRITERS` runs per topic: a number
that continues a run belongs to it; one that continues none is a new writer while fewer runs
are known than the topic has writers (the graph's count, when given), otherwise a gap in the
nearest run below it (counted), or, with no run below, a new writer (a restarted one).  The
first number seen of a writer can be anything (it matched late), which is why the writer
count decides.  Pure Python; a number that continues the topic's last one costs one
dictionary look-up.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ['MAX_WRITERS', 'SequenceGaps']

MAX_WRITERS = 16
"""Writers per topic whose numbers are followed apart (the oldest runs are forgotten)."""


class SequenceGaps:
    """Per-topic gaps of publication sequence numbers (see the module docstring).

    Attributes
    ----------
    gaps : dict
        Topic -> messages skipped (published by a writer, never seen).
    """

    __slots__ = ('_last', '_runs', 'gaps')

    def __init__(self) -> None:
        self._last: dict[str, int] = {}
        self._runs: dict[str, list[int]] = {}
        self.gaps: dict[str, int] = {}

    def see(self, topic: str, seq: int, writers: Callable[[str], int] | None = None) -> None:
        """A message of ``topic`` with publication sequence number ``seq`` (>= 1).

        ``writers(topic)``: the topic's current number of writers (asked only when ``seq``
        continues no run); None: unknown.
        """
        if seq == self._last.get(topic, -1) + 1:
            self._last[topic] = seq
            return
        runs = self._runs.setdefault(topic, [])
        if topic in self._last:
            runs.append(self._last[topic])
        if seq - 1 in runs:
            runs.remove(seq - 1)
        elif writers is not None and len(runs) < writers(topic):
            pass  # a writer not seen yet
        else:
            below = [s for s in runs if s < seq]
            if below:
                nearest = max(below)
                runs.remove(nearest)
                self.gaps[topic] = self.gaps.get(topic, 0) + seq - nearest - 1
        del runs[:-MAX_WRITERS]
        self._last[topic] = seq
