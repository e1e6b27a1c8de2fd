"""The node entry points (``ros2 run servo_ros <node>``): a stop request while importing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from servo_ros.ros import entry
from servo_ros.ros.domain import choose_domain

# What the console script that colcon installs does, with a mark once the entry module is in
# (before it, a signal meets Python's own start-up, not ours).
SCRIPT = (
    "from servo_ros.ros import entry; print('in', flush=True); raise SystemExit(entry.reference())"
)


def test_a_signal_while_importing_is_noted_and_acted_on_after() -> None:
    early = entry._EarlyStop()
    early(signal.SIGINT, None)  # inside the import: no exception
    assert early.requested
    early.importing = False
    with pytest.raises(SystemExit) as exc:
        early(signal.SIGINT, None)
    assert exc.value.code == 0


@pytest.mark.parametrize('delay', [0.02, 0.1, 0.3, 1.0])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_stopped_while_starting_exits_0_without_a_traceback(delay: float, sig: int) -> None:
    """The launch stops a node at once (a bad parameter file of another node): status 0."""
    dom = choose_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom.domain_id))
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', SERVO_ROS_START='trigger')
    env.pop('SERVO_ROS_RUN_DIR', None)
    p = subprocess.Popen(
        [sys.executable, '-c', SCRIPT],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stdout is not None and p.stdout.readline() == 'in\n'
        time.sleep(delay)  # somewhere in numpy, scipy or rclpy's import, or the node's start
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
    finally:
        dom.lock.close()
    assert 'Traceback' not in err, err
    assert p.returncode == 0, (p.returncode, err)


def test_every_console_script_runs_a_module_with_a_main() -> None:
    """setup.py's console scripts (what ``ros2 run servo_ros <name>`` finds) each reach a
    module with ``main`` (the container is plumbing, not a node: it moved once unnoticed)."""
    import ast
    import importlib
    from pathlib import Path

    setup = ast.parse((Path(__file__).resolve().parents[2] / 'setup.py').read_text())
    names = next(
        ast.literal_eval(n.value)
        for n in ast.walk(setup)
        if isinstance(n, ast.Assign) and getattr(n.targets[0], 'id', None) == 'NODES'
    )
    assert set(names) == set(entry.MODULES)
    for name in names:
        assert callable(getattr(entry, name)), name
        assert callable(importlib.import_module(entry.MODULES[name]).main), name
