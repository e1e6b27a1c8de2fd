"""The start of a node process: parameter files, signals, rclpy, the node itself.

Shared by every node's entry point (``node.node_main``, the recorder's and the player's
``main``): bad input ends the process with one line on stderr and exit status 2, never a
traceback.  What follows the start (spinning, draining, the summary) differs per node.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import TypeVar

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.signals import SignalHandlerOptions

from servo_ros.core.config import foreign, read_sections
from servo_ros.errors import ConfigError, ServoError
from servo_ros.ros.spinning import StopFlag, dump_stacks_on_signal

__all__ = ['one_line', 'param_files', 'start_node']

N = TypeVar('N')


def one_line(exc: BaseException) -> str:
    """The first line of an exception's message (its type name if it has none)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def param_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` arguments of a command line, in order."""
    out: list[str] = []
    it = iter(argv)
    for a in it:
        if a == '--params-file':
            out.append(next(it, ''))
    return out


def start_node(
    factory: Callable[[], N], label: str, args: Sequence[str], *, check_files: bool = True
) -> tuple[N, StopFlag] | None:
    """Validate, install the signal handlers, init rclpy and build the node.

    Parameters
    ----------
    factory : callable
        Builds the node (after ``rclpy.init``).
    label : str
        Name in the error line (``'<label>: error: ...'``).
    args : sequence of str
        The process's command line (``--ros-args`` included).
    check_files : bool
        Validate the layout of the ``--params-file`` files before rclpy starts (the node
        itself then checks the sections that name it: ``ServoNode``).

    Returns
    -------
    (node, stop) or None
        None after a one-line error on stderr (rclpy is shut down again): exit with 2.
    """
    files = param_files(args)
    try:  # readable YAML of the right layout, before anything starts
        sections = read_sections(files) if check_files else []
    except ConfigError as exc:
        print(f'{label}: error: {exc}', file=sys.stderr)
        return None
    stop = StopFlag()
    stop.install()
    dump_stacks_on_signal()
    try:
        rclpy.init(args=list(args), signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rclpy's RCLError family: bad --ros-args
        print(f'{label}: error: {type(exc).__name__}: {one_line(exc)}', file=sys.stderr)
        return None
    node: N | None = None
    try:
        node = factory()
        ignored = foreign(sections)
        if ignored and hasattr(node, 'get_logger'):
            node.get_logger().info(
                f'not servo_ros parameters, left to other nodes: {", ".join(ignored)}'
            )
        return node, stop
    except (ServoError, ValueError, TypeError, ParameterException) as exc:
        print(f'{label}: error: {one_line(exc)}', file=sys.stderr)
        if node is not None and hasattr(node, 'destroy_node'):
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        return None
