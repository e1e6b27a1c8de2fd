"""A ``launch_testing`` test of the servo loop: launch file in, verdict from the topics out.

Run it where servo_ros is built and sourced (``source install/setup.bash``)::

    launch_test test_servo_loop_launch.py                        # large_step, lockstep
    launch_test test_servo_loop_launch.py scenario:=fast_start mode:=realtime
    launch_test test_servo_loop_launch.py scenario:=conventional # fails: the loop diverges

It starts ``servo_loop.launch.py`` (every launch argument of this file is passed on) and
judges the run only from what any ROS user can see: the table states flow
(``launch_testing_ros.WaitForTopics``), the launch ends by itself when the run is over, the
last ``/diagnostics`` status of every node is OK and none was ever ERROR, the monitor's
final status says ``converged`` with a settle time, and every process exits 0.

To test your own controller, copy this file, start the loop with ``controller:=false`` and
add your node to :func:`generate_test_description` (see the controller contract in the
servo_ros docs); the monitor and these checks then judge your controller.
"""

from __future__ import annotations

import math
import threading
import time
import unittest
from typing import Any

import launch_testing
import launch_testing.actions
import launch_testing.asserts
import launch_testing.markers
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.events.process import ProcessExited
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.substitutions import FindPackageShare
from launch_testing_ros import WaitForTopics
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from launch import LaunchDescription

ARGUMENTS = {'scenario': 'large_step', 'mode': 'lockstep', 'namespace': ''}
"""Launch arguments of this test (``launch_test FILE name:=value`` overrides them)."""
LOOP_NODES = ('controller', 'reference', 'monitor', 'plant')
RUN_TIMEOUT = 600.0
"""Wall seconds the whole run may take (start-up, the run, shut-down) on a loaded machine."""
OK, ERROR = 0, 2


def _ns(test_args: dict[str, str]) -> str:
    ns = test_args.get('namespace', ARGUMENTS['namespace']).strip('/')
    return f'/{ns}' if ns else ''


@pytest.mark.launch_test
@launch_testing.markers.keep_alive  # the loop ends by itself: keep the launch until we are done
def generate_test_description() -> LaunchDescription:
    """The loop's launch file, with this file's launch arguments."""
    loop = IncludeLaunchDescription(
        PythonLaunchDescriptionSource(
            PathJoinSubstitution([FindPackageShare('servo_ros'), 'launch', 'servo_loop.launch.py'])
        ),
        launch_arguments={k: LaunchConfiguration(k) for k in ARGUMENTS}.items(),
    )
    return LaunchDescription(
        [
            *(DeclareLaunchArgument(k, default_value=v) for k, v in ARGUMENTS.items()),
            loop,
            launch_testing.actions.ReadyToTest(),
        ]
    )


class Diagnostics:
    """Every ``/diagnostics`` status, collected from the start on a thread of its own."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node('servo_loop_launch_test', context=self.context)
        self.lock = threading.Lock()
        self.last: dict[str, DiagnosticStatus] = {}
        self.worst: dict[str, int] = {}
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_msg, qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # the context was shut down under us
                return

    def _on_msg(self, msg: DiagnosticArray) -> None:
        with self.lock:
            for s in msg.status:
                level = s.level if isinstance(s.level, int) else ord(s.level)
                self.last[s.name] = s
                self.worst[s.name] = max(self.worst.get(s.name, OK), level)

    def close(self) -> None:
        self.context.try_shutdown()
        self.thread.join(timeout=5)


def _values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _level(status: DiagnosticStatus) -> int:
    return status.level if isinstance(status.level, int) else ord(status.level)


class TestServoLoop(unittest.TestCase):
    """While the launch runs (these tests start at ReadyToTest)."""

    diagnostics: Diagnostics

    @classmethod
    def setUpClass(cls) -> None:
        cls.diagnostics = Diagnostics()  # before the nodes are up: nothing is missed

    @classmethod
    def tearDownClass(cls) -> None:
        cls.diagnostics.close()

    def test_1_the_loop_publishes(self, test_args: dict[str, str]) -> None:
        ns = _ns(test_args)
        topics = [
            (f'{ns}/turntable/joint_states', JointState),
            (f'{ns}/monitor/lyapunov', JointState),
        ]
        with WaitForTopics(topics, timeout=RUN_TIMEOUT) as got:
            self.assertEqual(got.topics_not_received(), set())

    def test_2_the_launch_ends_by_itself(self, proc_info: Any) -> None:
        """Every process exits without being asked: the plant ends the run, the rest follow."""

        def over() -> bool:
            procs = proc_info.processes()
            names = [p.process_details['name'] for p in procs]
            plant = any(n.startswith(('plant', 'container')) for n in names)
            return plant and all(isinstance(proc_info[p], ProcessExited) for p in procs)

        with proc_info.proc_event:
            ended = proc_info.proc_event.wait_for(over, timeout=RUN_TIMEOUT)
        self.assertTrue(ended, f'the loop was still running after {RUN_TIMEOUT:g} s')

    def test_3_diagnostics_healthy_and_converged(self, test_args: dict[str, str]) -> None:
        ns = _ns(test_args)
        d = self.diagnostics
        names = [f'servo_ros{ns}/{n}' for n in LOOP_NODES]
        t_end = time.monotonic() + 30.0  # the final statuses are already out: let them arrive
        while time.monotonic() < t_end:
            with d.lock:
                if all(n in d.last for n in names):
                    break
            time.sleep(0.1)
        with d.lock:
            last, worst = dict(d.last), dict(d.worst)
        for n in names:
            self.assertIn(n, last, f'no /diagnostics status of {n}')
            self.assertLess(worst[n], ERROR, f'{n} reported ERROR during the run')
        monitor = last[f'servo_ros{ns}/monitor']
        self.assertTrue(monitor.message.startswith('converged'), monitor.message)
        vals = _values(monitor)
        self.assertEqual(vals.get('converged'), 'true', vals)
        settle = float(vals['settle_time_s'])
        self.assertTrue(math.isfinite(settle) and settle > 0.0, vals)
        for n in names:
            s = last[n]
            self.assertEqual(_level(s), OK, f'{n} ended {_level(s)}: {s.message}')
        plant = _values(last[f'servo_ros{ns}/plant'])
        self.assertEqual(plant.get('count.watchdog_trips', '0'), '0', plant)


@launch_testing.post_shutdown_test()
class TestExit(unittest.TestCase):
    """After the launch has ended."""

    def test_every_process_exited_0(self, proc_info: Any) -> None:
        launch_testing.asserts.assertExitCodes(proc_info)
