"""All servo_ros nodes in one process on one executor, like a component container.

``python -m servo_ros.ros.container [--nodes plant,controller,...] --ros-args ...``: the
ROS arguments (``--params-file``, ``-p use_sim_time:=true``) apply to every node, each
picking its own section of the parameter file.  The process ends when the plant has run
its steps (or on SIGINT/SIGTERM); then every node drains its queue and writes its summary.

In lockstep the nodes exchange the per-sample topics in process
(:class:`~servo_ros.ros.bus.LocalBus`; every message is still published on DDS for
everyone outside).  ``SERVO_ROS_LOCAL_BUS=0`` turns that off (every topic through DDS, as
between processes).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from collections.abc import Callable, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.signals import SignalHandlerOptions

from servo_ros.core.config import load_files
from servo_ros.errors import ConfigError, ServoError
from servo_ros.interface import CLOCK
from servo_ros.ros.bus import LocalBus, raw_time_source
from servo_ros.ros.node import ServoNode
from servo_ros.ros.process import one_line
from servo_ros.ros.spinning import (
    StopFlag,
    drain,
    dump_stacks_on_signal,
    flush_publishers,
    freeze_heap,
    limit_teardown,
    make_executor,
    realtime_priority,
    spin_nodes,
)

__all__ = ['ENV_LOCAL_BUS', 'NODE_CLASSES', 'main']

ENV_LOCAL_BUS = 'SERVO_ROS_LOCAL_BUS'

NODE_CLASSES = {
    'controller': 'servo_ros.nodes.controller:ControllerNode',
    'reference': 'servo_ros.nodes.reference:ReferenceNode',
    'monitor': 'servo_ros.nodes.monitor:MonitorNode',
    'recorder': 'servo_ros.nodes.recorder:Recorder',
    'plant': 'servo_ros.nodes.plant:PlantNode',
}
"""Composable nodes, in creation order (the plant last)."""


def _load(name: str) -> Callable[..., ServoNode]:
    """The node class of ``name``: a constructor taking ``cli_args`` and ``bus``."""
    mod, _, cls = NODE_CLASSES[name].partition(':')
    out: Callable[..., ServoNode] = getattr(importlib.import_module(mod), cls)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the container process; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index('--ros-args') :] if '--ros-args' in argv else []
    own = argv[: len(argv) - len(ros_args)]
    ap = argparse.ArgumentParser(prog='python -m servo_ros.ros.container')
    ap.add_argument('--nodes', default=','.join(NODE_CLASSES), help='comma-separated nodes')
    ap.add_argument(
        '--sim-time',
        action='store_true',
        help=f'use_sim_time for every node but the plant (which owns /{CLOCK})',
    )
    opts = ap.parse_args(own)
    names = [n for n in NODE_CLASSES if n in opts.nodes.split(',')]
    unknown = set(opts.nodes.split(',')) - set(NODE_CLASSES)
    files = [ros_args[i + 1] for i, a in enumerate(ros_args[:-1]) if a == '--params-file']
    try:
        if unknown:
            msg = (
                f'unknown node(s) {", ".join(sorted(unknown))} (known: {", ".join(NODE_CLASSES)})'
            )
            raise ConfigError(msg)
        values = load_files(files)
    except ConfigError as exc:
        print(f'servo_ros container: error: {exc}', file=sys.stderr)
        return 2
    stop = StopFlag()
    stop.install()
    dump_stacks_on_signal()
    try:
        rclpy.init(args=['container', *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rclpy's RCLError family: bad --ros-args
        print(
            f'servo_ros container: error: {type(exc).__name__}: {one_line(exc)}', file=sys.stderr
        )
        return 2
    nodes: list[ServoNode] = []
    lockstep = values.get('plant', {}).get('mode', 'lockstep') == 'lockstep'
    lockstep = lockstep and 'mode:=realtime' not in ros_args
    bus = LocalBus(names) if lockstep and os.environ.get(ENV_LOCAL_BUS, '1') != '0' else None
    try:
        try:
            sim = ['--ros-args', '-p', 'use_sim_time:=true'] if opts.sim_time else []
            for name in names:  # created one by one: a failure still destroys the others
                nodes.append(_load(name)(cli_args=sim if name != 'plant' else None, bus=bus))
            if bus is not None:
                bus.drive_clocks(nodes)
            for n in nodes:
                raw_time_source(n)  # those the bus does not drive
        except (ServoError, ValueError, TypeError, ParameterException) as exc:
            print(f'servo_ros container: error: {one_line(exc)}', file=sys.stderr)
            return 2
        realtime_priority(nodes)
        executor = make_executor()
        for n in nodes:
            executor.add_node(n)
        freeze_heap()
        plant = [n for n in nodes if n.kind == 'plant']
        spin_nodes(nodes, executor, stop, until=lambda: any(p.done for p in plant))
        for n in nodes:
            n.stopping = not n.done and stop.is_set
        drain(executor, nodes)
        recorders = [n for n in nodes if n.kind == 'recorder']
        for n in nodes:
            if n not in recorders:
                n.finish()  # the monitor publishes its last batch here
        if recorders:  # ... which the recorder must still take in
            drain(executor, nodes, settled=getattr(recorders[0], 'settled', None))
        now = time.perf_counter()
        for n in nodes:
            if n in recorders:
                n.finish()
            n.publish_diagnostics(now, force=True)
            n.write_summary()
        flush_publishers(nodes)
        limit_teardown()
        executor.shutdown(timeout_sec=0.5)
        return 0
    finally:
        limit_teardown()
        for n in nodes:
            n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == '__main__':
    raise SystemExit(main())
