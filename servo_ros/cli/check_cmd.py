"""``servo-ros check BAG``: re-derive the run from its recording and judge it."""

from __future__ import annotations

import argparse
import sys

from servo_ros.cli.output import print_json, table
from servo_ros.offline.checks import run_checks
from servo_ros.offline.record import load_run

__all__ = ['add_parser', 'run']


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser('check', help='offline checks of a recorded run (exit 1 if one fails)')
    p.add_argument('bag', help='bag directory written by servo-ros run --bag')
    p.add_argument('--scenario', help='scenario to judge against (default: the recorded one)')
    p.add_argument('--json', action='store_true', help='print JSON on stdout')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    report = run_checks(load_run(args.bag), scenario=args.scenario)
    for w in report.warnings:
        print(f'servo-ros check: warning: {w}', file=sys.stderr)
    if args.json:
        print_json(report.to_dict())
    else:
        table(
            [(c.name, c.verdict, c.reason) for c in report.checks],
            header=('check', 'verdict', 'reason'),
            title=f'{report.bag}: scenario {report.scenario}, {report.steps} samples',
        )
        print('PASSED' if report.passed else 'FAILED')
    return 0 if report.passed else 1
