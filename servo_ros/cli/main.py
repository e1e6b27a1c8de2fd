"""The ``servo-ros`` command: one entry point, one subcommand per job.

Every subcommand prints a human-readable table, or JSON with ``--json``.  Bad input gives a
one-line error and exit status 2, never a traceback.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

from servo_ros.cli.common import OneLineParser
from servo_ros.errors import ServoError

__all__ = ['main']

# subcommand -> module defining add_parser(subparsers) and run(args) -> int
SUBCOMMANDS = {
    'design': 'servo_ros.cli.design_cmd',
    'simulate': 'servo_ros.cli.simulate_cmd',
    'reproduce': 'servo_ros.cli.reproduce_cmd',
    'region': 'servo_ros.cli.region_cmd',
    'run': 'servo_ros.cli.run_cmd',
    'replay': 'servo_ros.cli.replay_cmd',
    'check': 'servo_ros.cli.check_cmd',
    'report': 'servo_ros.cli.report_cmd',
    'bag': 'servo_ros.cli.bag_cmd',
    'robust': 'servo_ros.cli.robust_cmd',
}


def _parser() -> OneLineParser:
    ap = OneLineParser(
        prog='servo-ros',
        description='Simulated high-precision turntable servo loop (ROS 2) and its analysis.',
    )
    sub = ap.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for modname in SUBCOMMANDS.values():
        importlib.import_module(modname).add_parser(sub)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``servo-ros``; returns the exit status."""
    ap = _parser()
    args = ap.parse_args(argv)
    try:
        rc: int = args.func(args)
    except ServoError as exc:
        print(f'servo-ros {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'servo-ros {args.command}: interrupted', file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    return rc


if __name__ == '__main__':
    sys.exit(main())
