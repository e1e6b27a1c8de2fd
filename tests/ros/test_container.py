"""Determinism: the loop as four processes and composed in one process, against simulate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from servo_ros.ros.run_options import RunOptions
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, offline, plant_log, run_loop, write

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def _localhost(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def test_two_lockstep_runs_are_identical_and_equal_simulate(tmp_path: Path) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    logs = []
    for composed in (False, True):
        out, lr = run_loop(
            RunOptions(
                scenario='large_step',
                composed=composed,
                extra_files=(extra,),
                run_dir=tmp_path / f'c{composed}',
            )
        )
        assert out['converged'] is True
        assert out['alarms'] == []  # no watchdog, no rejection, no monitor alarm
        assert out['steps'] == 5000
        logs.append(plant_log(lr.run_dir))
    a, b = logs
    for k in ('stamp_ns', 'theta', 'omega', 'drive', 'applied'):
        assert np.array_equal(a[k], b[k]), k
    s = offline('large_step', (extra,))
    # same Controller.step / Plant.step calls with the same floats: bit-identical
    assert np.array_equal(a['theta'], s.theta)
    assert np.array_equal(a['drive'], s.drive)
    assert np.array_equal(a['stamp_ns'], np.arange(s.steps, dtype=np.int64) * 1_000_000)


def test_the_recorder_in_the_container_records_every_message_and_the_same_run(
    tmp_path: Path,
) -> None:
    """``servo-ros run --composed --bag``: the recorder is one of the container's nodes and
    takes the per-sample topics from its bus; the run is still simulate's, bit for bit, and
    the bag holds every message the nodes sent and passes ``check``."""
    from servo_ros.bag import BagReader
    from servo_ros.cdr import decode_joint_states
    from servo_ros.interface import (
        CLOCK,
        COMMAND,
        CONTROLLER_STATE,
        JOINT_STATES,
        LYAPUNOV,
        REFERENCE,
        resolve,
    )
    from servo_ros.offline.checks import run_checks
    from servo_ros.offline.record import load_run

    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    bag = tmp_path / 'bag'
    out, lr = run_loop(
        RunOptions(
            scenario='large_step',
            composed=True,
            bag=bag,
            extra_files=(extra,),
            run_dir=tmp_path / 'run',
        )
    )
    assert set(lr.procs) == {'container'}  # the recorder is not a process of its own
    assert out['alarms'] == [] and out['steps'] == 5000
    assert out['matches_simulate'] is True
    s = offline('large_step', (extra,))
    log = plant_log(lr.run_dir)
    assert np.array_equal(log['theta'], s.theta) and np.array_equal(log['drive'], s.drive)
    summ = lr.summaries()
    rec = summ['recorder']
    assert rec['closed'] is True and rec['error'] == '' and rec['sequence_gaps'] == {}
    sent = {
        JOINT_STATES: 5000,
        CLOCK: 5000,
        COMMAND: summ['controller']['counters']['commands'],
        CONTROLLER_STATE: summ['controller']['counters']['commands'],
        LYAPUNOV: summ['monitor']['counters']['samples'],
    }
    assert sent[COMMAND] == sent[LYAPUNOV] == 5000
    for topic, n in sent.items():
        assert rec['messages'][resolve(topic)] == n, topic
    assert rec['messages'][resolve(REFERENCE)] >= 5000  # published ahead of the states
    assert 'flow_holds' not in summ['plant']['counters']  # no flow control on the bus
    with BagReader(bag) as r:  # the bytes the plant published: its trajectory exactly
        js = decode_joint_states(r.read_topic(resolve(JOINT_STATES)).data)
    assert np.array_equal(js.stamp_ns, log['stamp_ns'])
    assert np.array_equal(js.column('table'), log['theta'])
    report = run_checks(load_run(bag))
    assert report.passed, [(c.name, c.verdict, c.reason) for c in report.checks]
    integrity = next(c for c in report.checks if c.name == 'integrity')
    assert integrity.verdict == 'pass', integrity.reason
