"""load_run: decoded batch by batch, equal to decoding the whole topic, memory of the columns."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from servo_ros.bag import BagReader, BagWriter
from servo_ros.cdr import (
    absent,
    decode_clock,
    decode_joint_states,
    encode_clock,
    encode_joint_state,
)
from servo_ros.offline import record
from servo_ros.offline.record import TOPICS, load_run
from tests.offline.synth import write_simulated_bag

JS = 'sensor_msgs/msg/JointState'
H = 1_000_000  # 1 ms [ns]


def _shuffled_bag(parent: Path, n: int) -> Path:
    """A loop bag whose log times go backwards in places (a recorder fed out of order)."""
    rng = np.random.default_rng(3)
    log = np.arange(n, dtype=np.int64) * H
    swap = rng.choice(n - 1, n // 10, replace=False)
    log[swap], log[swap + 1] = log[swap + 1], log[swap].copy()
    with BagWriter(parent, 'bag') as w:
        for role in ('state', 'command', 'controller'):
            w.add_topic(TOPICS[role], JS)
        w.add_topic(TOPICS['clock'], 'rosgraph_msgs/msg/Clock')
        for k in range(n):
            s, t = k * H, int(log[k])
            w.write(TOPICS['clock'], encode_clock(s), t, t)
            w.write(TOPICS['state'], encode_joint_state(s, ['table'], [k], [-k], [0.5]), t, t)
            w.write(TOPICS['command'], encode_joint_state(s, ['table'], (), (), [k * 1e-3]), t, t)
            wide = k % 7 == 3  # more joints than the first message
            names = ['u_c', 'q1', 'extra'] if wide else ['u_c', 'q1']
            w.write(
                TOPICS['controller'],
                encode_joint_state(s, names, [float(k)] * len(names)),
                t,
                t,
            )
    return parent / 'bag'


@pytest.mark.parametrize('batch', [3, 64, record.BATCH])
def test_batched_decoding_equals_decoding_each_topic_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, batch: int
) -> None:
    bag = _shuffled_bag(tmp_path, 500)
    monkeypatch.setattr(record, 'BATCH', batch)
    rec = load_run(bag)
    with BagReader(bag) as r:
        whole = r.read_topics()  # sorted by log time, one list of payloads per topic
    for role in ('state', 'command'):
        ref = decode_joint_states(whole[TOPICS[role]].data)
        got = rec.topics[role]
        assert np.array_equal(got.stamp_ns, ref.stamp_ns)
        for f in ('position', 'velocity', 'effort'):
            assert np.array_equal(getattr(got, f), getattr(ref, f), equal_nan=True), (role, f)
        assert np.array_equal(rec.log_time_ns[role], whole[TOPICS[role]].log_time_ns)
    # the controller: the first message has 2 joints, every 7th later one 3.  Whatever
    # message starts a batch, the result is the whole topic's decoding: the first message's
    # names and width (a wider message is cut, as decode_joint_states cuts it)
    ctl, ref = rec.topics['controller'], decode_joint_states(whole[TOPICS['controller']].data)
    assert ctl.names == ref.names == ('u_c', 'q1') and ctl.position.shape == (500, 2)
    assert np.array_equal(ctl.stamp_ns, ref.stamp_ns)
    assert np.array_equal(ctl.position, ref.position)
    assert np.array_equal(ctl.position[:, 1], (ctl.stamp_ns // H).astype(float))
    assert np.array_equal(rec.clock_ns, decode_clock(whole[TOPICS['clock']].data))


def test_a_field_no_message_holds_is_a_read_only_nan_view(tmp_path: Path) -> None:
    rec = load_run(_shuffled_bag(tmp_path, 50))
    cmd = rec.topics['command']
    assert cmd.position.shape == (50, 1) and np.all(np.isnan(cmd.position))
    assert cmd.position.strides[0] == 0 and not cmd.position.flags.writeable
    assert cmd.effort.flags.writeable  # held by every message: a real column
    v = absent(4, 2)
    assert v.shape == (4, 2) and v.nbytes == 64 and np.all(np.isnan(v))


def test_column_is_the_aligned_column(tmp_path: Path) -> None:
    rec = load_run(_shuffled_bag(tmp_path, 200))
    for role, j, f in (('controller', 1, 'position'), ('command', 0, 'effort')):
        vals, found = rec.aligned(role, f)
        got = rec.column(role, j, f)
        assert np.array_equal(got, np.where(found, vals[:, j], np.nan), equal_nan=True)
        assert found.all()


def _decoded_bytes(rec: record.RunRecord) -> int:
    """Bytes of the decoded columns (views of :func:`absent` hold none)."""
    n = rec.clock_ns.nbytes + sum(t.nbytes for t in rec.log_time_ns.values())
    for js in rec.topics.values():
        n += js.stamp_ns.nbytes
        n += sum(a.nbytes for a in (js.position, js.velocity, js.effort) if a.strides[0])
    return n


def _load_peak(bag: Path) -> tuple[int, int]:
    tracemalloc.start()
    try:
        rec = load_run(bag)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return peak, _decoded_bytes(rec)


def test_loading_needs_the_columns_and_one_field_not_the_payloads(tmp_path: Path) -> None:
    # two bags of n and 3 n samples: what the loader holds at its peak grows, per sample,
    # by at most the decoded columns plus the widest field being joined (the controller's
    # 14 positions, 112 B) -- not by the payloads (~150 B per message as bytes objects, 6
    # messages per sample), which are held one BATCH at a time whatever the length
    small = write_simulated_bag('large_step', tmp_path, 's', duration=4.0, repeat=5)
    large = write_simulated_bag('large_step', tmp_path, 'l', duration=4.0, repeat=15)
    p_small, d_small = _load_peak(small)
    p_large, d_large = _load_peak(large)
    n_extra = 40_000
    per_sample = (p_large - p_small) / n_extra
    columns = (d_large - d_small) / n_extra
    assert columns < 400  # ~336 B: the real columns of the six topics and their log times
    assert per_sample <= columns + 14 * 8 + 16, (per_sample, columns)
