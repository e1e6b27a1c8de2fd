"""Console entry points of the node processes (``ros2 run servo_ros <node>``).

A stop request (SIGINT, SIGTERM) that arrives while a node process is still importing
numpy, scipy and rclpy -- a launch stopped at once, Ctrl-C right after ``ros2 run`` -- ends
it quietly with status 0 instead of a ``KeyboardInterrupt`` traceback; once the node is
built, its own handlers take over (:class:`~servo_ros.nodes.spinning.StopFlag`).
"""

from __future__ import annotations

import importlib
import signal
from types import FrameType

__all__ = ['bridge', 'container', 'controller', 'monitor', 'plant', 'recorder', 'reference']


def _stop_quietly(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(0)


def _run(module: str) -> int:
    signal.signal(signal.SIGINT, _stop_quietly)
    signal.signal(signal.SIGTERM, _stop_quietly)
    main = importlib.import_module(f'servo_ros.nodes.{module}').main
    status: int = main()
    return status


def plant() -> int:
    """``ros2 run servo_ros plant``: the turntable."""
    return _run('plant')


def controller() -> int:
    """``ros2 run servo_ros controller``: integral correction and lead stages."""
    return _run('controller')


def monitor() -> int:
    """``ros2 run servo_ros monitor``: Lyapunov function and certified region."""
    return _run('monitor')


def reference() -> int:
    """``ros2 run servo_ros reference``: the reference profile."""
    return _run('reference')


def recorder() -> int:
    """``ros2 run servo_ros recorder``: every loop topic into a rosbag2 MCAP bag."""
    return _run('recorder')


def bridge() -> int:
    """``ros2 run servo_ros bridge``: the loop live in Foxglove (WebSocket server)."""
    return _run('bridge')


def container() -> int:
    """``ros2 run servo_ros container``: every node in one process."""
    return _run('container')
