"""Issue 12's done-when: ``servo-ros run --scenario large_step --realtime --foxglove 0 --json``
converges, and while it runs an independent client (``websockets`` and the documented protocol,
tests/nodes/foxglove_client.py) decodes ``/monitor/lyapunov``, ``/turntable/joint_states`` and
``/controller/state`` with rosbags and reads and sets ``/controller.kg``.

The issue's command, with port 0 (the bridge takes a free port; the run prints it on stderr).
The full 12 s: on a loaded 2-core machine the real-time loop misses many steps (each a drive one
sample older), and large_step then settles well after its 1.2 s.  Where ``SCHED_FIFO`` is
allowed the loop's nodes get it (``--rt-priority``, as the real-time benchmarks do): with a CI
run on the same two cores (load average 20) the loop without it answered a fifth of its
states.  The retune lowers the gain by 2 % (more phase margin for the late answers).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip('foxglove')
pytest.importorskip('websockets')

from rosbags.typesys import Stores, get_typestore

from servo_ros.core.config import load_scenario
from servo_ros.core.signals import LYAPUNOV_NAMES, TABLE, controller_state_names
from tests.nodes.foxglove_client import Client
from tests.nodes.loop_helpers import GENEROUS_TIMEOUTS, write
from tools.bench.harness import RT_PRIORITY, fifo_allowed

pytestmark = pytest.mark.ros

CLI = [sys.executable, '-m', 'servo_ros.cli.main']
TOPICS = {1: '/monitor/lyapunov', 2: '/turntable/joint_states', 3: '/controller/state'}
TS = get_typestore(Stores.ROS2_JAZZY)


def test_realtime_run_with_foxglove_converges_while_a_client_watches_and_tunes(
    tmp_path: Path,
) -> None:
    extra = write(tmp_path / 'timeouts.yaml', GENEROUS_TIMEOUTS)
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    env.pop('SERVO_ROS_RUN_DIR', None)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)  # the child re-execs itself, like a shell
    cmd = [*CLI, 'run', '--scenario', 'large_step', '--realtime', '--duration', '12']
    if fifo_allowed(RT_PRIORITY):
        cmd += ['--rt-priority', str(RT_PRIORITY)]
    p = subprocess.Popen(
        [*cmd, '--foxglove', '0', '--json', '--params-file', str(extra)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    lines: list[str] = []
    try:
        assert p.stderr is not None
        port = None
        for line in p.stderr:
            lines.append(line)
            m = re.search(r'Foxglove: ws://127\.0\.0\.1:(\d+)', line)
            if m:
                port = int(m[1])
                break
        assert port, ''.join(lines)
        cli = Client(port, timeout=60.0)
        cli.subscribe(TOPICS)
        cli.send({'op': 'getParameters', 'parameterNames': ['/controller.kg'], 'id': 'g'})
        (kg,) = cli.reply('parameterValues', 'g')['parameters']
        assert kg['name'] == '/controller.kg' and kg['value'] > 0
        new = kg['value'] * 0.98  # a small retune: the loop still converges
        cli.send(
            {
                'op': 'setParameters',
                'parameters': [{'name': '/controller.kg', 'value': new}],
                'id': 's',
            }
        )
        assert cli.reply('parameterValues', 's')['parameters'][0]['value'] == pytest.approx(new)
        cli.wait(lambda: all(len(cli.data.get(i, [])) >= 100 for i in TOPICS), '100 samples')
        cli.close()
        out, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(30)
    assert p.returncode == 0, ''.join(lines) + err
    summary = json.loads(out)
    assert summary['mode'] == 'realtime' and summary['converged'] is True, {
        k: summary.get(k) for k in ('settle_time_s', 'final_error_arcsec', 'alarms', 'warnings')
    }
    n_lead = load_scenario('large_step').loop.derivative.n_states
    layouts = {
        1: LYAPUNOV_NAMES,
        2: (TABLE,),
        3: controller_state_names(n_lead),
    }
    for sid, names in layouts.items():
        for log, cdr in cli.data[sid]:
            m = TS.deserialize_cdr(cdr, 'sensor_msgs/msg/JointState')
            assert tuple(m.name) == names and len(m.position) == len(names), TOPICS[sid]
            assert log == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    lyap = [TS.deserialize_cdr(c, 'sensor_msgs/msg/JointState') for _, c in cli.data[1]]
    assert all(x.position[0] >= 0.0 for x in lyap)  # V is a positive definite form
