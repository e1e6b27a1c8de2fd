"""Console entry points of the node processes (``ros2 run servo_ros <node>``).

A stop request (SIGINT, SIGTERM) that arrives while a node process is still importing
numpy, scipy and rclpy -- a launch stopped at once, Ctrl-C right after ``ros2 run`` -- ends
it quietly with status 0 instead of a ``KeyboardInterrupt`` traceback; once the node is
built, its own handlers take over (:class:`~servo_ros.ros.spinning.StopFlag`).  A node
whose optional package is not installed (the bridge without the Foxglove SDK) exits with a
one-line error and status 2 (:mod:`servo_ros.extras`).
"""

from __future__ import annotations

import importlib
import signal
import sys
from types import FrameType

from servo_ros.extras import EXTRAS, missing

__all__ = [
    'MODULES',
    'bridge',
    'container',
    'controller',
    'monitor',
    'plant',
    'recorder',
    'reference',
]


class _EarlyStop:
    """The stop handler until the node's own: noted during the import, an exit after it.

    An exception raised inside the import could land in the initialisation of an extension
    module (scipy's, rclpy's), which turns it into an ``ImportError`` with a traceback.
    """

    def __init__(self) -> None:
        self.importing = True
        self.requested = False

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True
        if not self.importing:
            raise SystemExit(0)


MODULES = {
    **{n: f'servo_ros.nodes.{n}' for n in ('plant', 'controller', 'monitor', 'reference')},
    'recorder': 'servo_ros.nodes.recorder',
    'bridge': 'servo_ros.nodes.bridge',
    'container': 'servo_ros.ros.container',
}
"""The module whose ``main`` each console script runs (``ros2 run servo_ros <name>``)."""


def _run(module: str) -> int:
    early = _EarlyStop()
    signal.signal(signal.SIGINT, early)
    signal.signal(signal.SIGTERM, early)
    try:
        main = importlib.import_module(MODULES[module]).main
    except ModuleNotFoundError as exc:
        if exc.name not in EXTRAS:
            raise
        print(
            f'servo_ros {module}: error: {missing(exc.name, f"the {module} node")}',
            file=sys.stderr,
        )
        return 2
    early.importing = False
    if early.requested:
        return 0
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
