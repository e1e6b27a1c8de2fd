"""All servo_ros nodes in one process on one executor, like a component container.

``python -m servo_ros.nodes.container [--nodes plant,controller,...] --ros-args ...``: the
ROS arguments (``--params-file``, ``-p use_sim_time:=true``) apply to every node, each
picking its own section of the parameter file.  The process ends when the plant has run
its steps (or on SIGINT/SIGTERM); then every node drains its queue and writes its summary.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Sequence

import rclpy
from rclpy.signals import SignalHandlerOptions

from servo_ros.core.config import load_files
from servo_ros.errors import ConfigError, ServoError
from servo_ros.nodes.common import ServoNode, StopFlag, drain, make_executor, spin_nodes

__all__ = ['NODE_CLASSES', 'main']

NODE_CLASSES = {
    'controller': 'servo_ros.nodes.controller:ControllerNode',
    'reference': 'servo_ros.nodes.reference:ReferenceNode',
    'monitor': 'servo_ros.nodes.monitor:MonitorNode',
    'plant': 'servo_ros.nodes.plant:PlantNode',
}
"""Composable nodes, in creation order (the plant last)."""


def _load(name: str) -> type[ServoNode]:
    mod, _, cls = NODE_CLASSES[name].partition(':')
    out: type[ServoNode] = getattr(importlib.import_module(mod), cls)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the container process; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index('--ros-args'):] if '--ros-args' in argv else []
    own = argv[: len(argv) - len(ros_args)]
    ap = argparse.ArgumentParser(prog='python -m servo_ros.nodes.container')
    ap.add_argument('--nodes', default=','.join(NODE_CLASSES), help='comma-separated nodes')
    opts = ap.parse_args(own)
    names = [n for n in NODE_CLASSES if n in opts.nodes.split(',')]
    unknown = set(opts.nodes.split(',')) - set(NODE_CLASSES)
    files = [ros_args[i + 1] for i, a in enumerate(ros_args[:-1]) if a == '--params-file']
    try:
        if unknown:
            msg = f'unknown node(s) {", ".join(sorted(unknown))} (known: {", ".join(NODE_CLASSES)})'
            raise ConfigError(msg)
        load_files(files)
    except ConfigError as exc:
        print(f'servo_ros container: error: {exc}', file=sys.stderr)
        return 2
    stop = StopFlag()
    stop.install()
    rclpy.init(args=['container', *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[ServoNode] = []
    try:
        try:
            nodes = [_load(n)() for n in names]
        except (ServoError, ValueError, TypeError) as exc:
            print(f'servo_ros container: error: {str(exc).splitlines()[0]}', file=sys.stderr)
            return 2
        executor = make_executor()
        for n in nodes:
            executor.add_node(n)
        plant = [n for n in nodes if n.kind == 'plant']
        spin_nodes(nodes, executor, stop, until=lambda: any(p.done for p in plant))
        drain(executor, nodes)
        now = time.perf_counter()
        for n in nodes:
            n.finish()
            n.publish_diagnostics(now, force=True)
            n.write_summary()
        executor.shutdown(timeout_sec=0.5)
        return 0
    finally:
        for n in nodes:
            n.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == '__main__':
    raise SystemExit(main())
