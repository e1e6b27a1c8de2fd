"""Publication sequence numbers per topic: the gaps the recorder counts (no ROS graph)."""

from __future__ import annotations

from servo_ros.ros.sequences import SequenceGaps


def test_one_writer_counts_every_skipped_number() -> None:
    g = SequenceGaps()
    for s in (1, 2, 3, 7, 8, 10):  # 4, 5, 6 and 9 lost
        g.see('/a', s)
    for s in (5, 6):  # another topic, matched late: its first number can be anything
        g.see('/b', s)
    assert g.gaps == {'/a': 4}


def test_interleaved_writers_are_followed_apart() -> None:
    # the plant at 1000.., an injector from 1.., on the same topic: nothing lost
    g = SequenceGaps()
    two = {'/clock': 2}.__getitem__
    plant, inj = iter(range(1000, 1100)), iter(range(1, 40))
    for i in range(100):
        g.see('/clock', next(plant), two)
        if i % 3 == 0:
            g.see('/clock', next(inj), two)
    assert g.gaps == {}
    g.see('/clock', 1102, two)  # the plant's 1100 and 1101 lost
    g.see('/clock', 36, two)  # the injector's 35 lost
    assert g.gaps == {'/clock': 3}


def test_a_late_writer_is_a_new_writer_while_the_graph_has_more() -> None:
    six = {'/diagnostics': 6}.__getitem__
    g = SequenceGaps()
    for first in (5, 9, 3, 12, 7, 8):  # six nodes, each first seen at some number
        g.see('/diagnostics', first, six)
    for k in range(1, 20):
        for first in (5, 9, 3, 12, 7, 8):
            g.see('/diagnostics', first + k, six)
    assert g.gaps == {}
    # without the writer count the first numbers are ambiguous: counted as gaps
    blind = SequenceGaps()
    for first in (5, 9):
        blind.see('/diagnostics', first)
    assert blind.gaps == {'/diagnostics': 3}
