"""A real ``colcon build`` of the package, then a node started the way ``ros2 run`` finds it."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray

from servo_ros.core.schema import NODES
from servo_ros.interface import DIAGNOSTICS
from servo_ros.ros.qos import DIAG_QOS

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
COLCON = Path(sys.executable).parent / 'colcon'
SOURCES = ('setup.py', 'setup.cfg', 'package.xml', 'resource', 'servo_ros', 'config', 'launch')


def _ros2_run_resolve(env: dict[str, str], package: str, exe: str) -> Path:
    """``ros2 run``'s lookup: the ament index marker, then ``<prefix>/lib/<package>/<exe>``."""
    for prefix in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        marker = Path(prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if prefix and marker.is_file():
            path = Path(prefix) / 'lib' / package / exe
            assert os.access(path, os.X_OK), f'{path} is not executable'
            return path
    msg = f'package {package!r} not found in AMENT_PREFIX_PATH'
    raise AssertionError(msg)


@pytest.mark.skipif(not COLCON.is_file(), reason='colcon is not installed in this environment')
def test_colcon_build_and_ros2_run_style_start(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ws = tmp_path / 'ws'
    src = ws / 'src' / 'servo_ros'
    src.mkdir(parents=True)
    for name in SOURCES:
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns('__pycache__'))
        else:
            shutil.copy2(p, src / name)
    b = subprocess.run(
        [str(COLCON), 'build', '--event-handlers', 'console_direct-'],
        cwd=ws,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert b.returncode == 0, b.stdout + b.stderr
    # source the workspace like a user does, and take the resulting environment
    out = subprocess.run(
        ['bash', '-c', 'source install/setup.bash && env -0'],
        cwd=ws,
        capture_output=True,
        timeout=60,
        check=True,
    ).stdout
    env = dict(kv.split('=', 1) for kv in out.decode().split('\0') if '=' in kv)
    exes = {n: _ros2_run_resolve(env, 'servo_ros', n) for n in NODES}
    assert str(ws / 'install') in str(exes['controller'])

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from servo_ros.ros.domain import allocate_domain

    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    did, lock = allocate_domain()
    env.update(ROS_DOMAIN_ID=str(did), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    cfg = ws / 'install' / 'servo_ros' / 'share' / 'servo_ros' / 'config' / 'servo_loop.yaml'
    proc = subprocess.Popen(
        [str(exes['controller']), '--ros-args', '--params-file', str(cfg)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=did, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('colcon_test', context=ctx)
        seen: list[str] = []
        node.create_subscription(
            DiagnosticArray,
            DIAGNOSTICS,
            lambda m: seen.extend(
                s.name
                for s in m.status
                if any(kv.key == 'ready' and kv.value == 'true' for kv in s.values)
            ),
            DIAG_QOS,
        )
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        t_end = time.monotonic() + 60
        while 'servo_ros/controller' not in seen and time.monotonic() < t_end:
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ''
            ex.spin_once(timeout_sec=0.1)
        assert 'servo_ros/controller' in seen
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=30)
        ctx.try_shutdown()
        lock.close()
    assert rc == 0
