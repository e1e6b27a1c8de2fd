"""``servo-ros report BAG -o DIR``: PNG plots and one HTML page of a recorded run, or of a
``servo-ros robust --json`` file (the robustness page)."""

from __future__ import annotations

import argparse
from pathlib import Path

from servo_ros.cli.common import existing_dir, float_in
from servo_ros.cli.output import print_json
from servo_ros.errors import ConfigError
from servo_ros.extras import require

__all__ = ['add_parser', 'run']


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        'report', help='plots and an HTML page of a recorded run or of a robustness analysis'
    )
    p.add_argument(
        'bag',
        metavar='BAG',
        help='bag directory written by servo-ros run --bag, or a file of servo-ros robust --json',
    )
    p.add_argument(
        '-o',
        '--output',
        type=existing_dir,
        required=True,
        metavar='DIR',
        help='output directory (created; an earlier report in it is replaced, others refused)',
    )
    p.add_argument('--scenario', help='scenario to judge against (default: the recorded one)')
    p.add_argument(
        '--slice-time',
        type=float_in(0.0),
        metavar='S',
        help='phase-portrait slice through the recorded x3.. at this time [s] (default: x3.. = 0)',
    )
    p.add_argument(
        '--embed',
        action='store_true',
        help='embed the PNGs in index.html (base64) instead of linking them',
    )
    p.add_argument('--json', action='store_true', help='print JSON on stdout')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from servo_ros.offline.report import write_report

    out_dir = args.output
    if out_dir.is_dir() and any(out_dir.iterdir()) and not (out_dir / 'index.html').is_file():
        msg = (
            f'-o {out_dir}: the directory is not empty and holds no earlier report '
            '(index.html); choose a new or empty directory'
        )
        raise ConfigError(msg)

    require('matplotlib', 'servo-ros report')
    if Path(args.bag).is_file():
        given = [f for f, v in (('--scenario', args.scenario), ('--slice-time', args.slice_time))
                 if v is not None]  # fmt: skip
        if given:
            msg = f'{", ".join(given)}: for a bag, not for a servo-ros robust file ({args.bag})'
            raise ConfigError(msg)
        from servo_ros.offline.robust_report import write_robust_report

        out = write_robust_report(args.bag, args.output, embed=args.embed)
    else:
        out = write_report(
            args.bag,
            args.output,
            scenario=args.scenario,
            slice_time=args.slice_time,
            embed=args.embed,
        )
    if args.json:
        print_json(out.to_dict())
    else:
        for f in out.files:
            print(f)
        print(f'report: {out.html}')
    return 0
