"""``servo-ros reproduce``: each paper's printed numbers next to the code's values."""

from __future__ import annotations

import argparse
import importlib

from servo_ros.cli.output import print_json, say, table
from servo_ros.reproduction.rows import Row

__all__ = ['add_parser', 'reproduce_all', 'run']

PAPERS = {
    'wang1979': 'servo_ros.reproduction.wang1979',
    'zhang2001': 'servo_ros.reproduction.zhang2001',
    'han1999': 'servo_ros.reproduction.han1999',
}


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser('reproduce', help="reproduce the three papers' printed results")
    p.add_argument(
        '--paper',
        choices=list(PAPERS),
        action='append',
        help='only this paper (repeatable; default: all)',
    )
    p.add_argument('--quick', action='store_true', help='smaller region searches')
    p.add_argument('--json', action='store_true', help='print JSON on stdout')
    p.set_defaults(func=run)


def reproduce_all(
    papers: list[str] | None = None, *, quick: bool = False
) -> tuple[dict[str, object], list[Row]]:
    """Run the reproductions; returns the JSON document and all rows."""
    doc: dict[str, object] = {}
    rows: list[Row] = []
    for name in papers or list(PAPERS):
        mod = importlib.import_module(PAPERS[name])
        section, r = mod.reproduce(quick=quick)
        section['rows'] = [x.to_dict() for x in r]
        doc[name] = section
        rows.extend(r)
    return doc, rows


def run(args: argparse.Namespace) -> int:
    doc, rows = reproduce_all(args.paper, quick=args.quick)
    if args.json:
        print_json(doc)
        return 0
    for paper in doc:
        table(
            [
                (r.item, r.printed, r.computed, r.verdict, r.reason)
                for r in rows
                if r.paper == paper
            ],
            header=('item', 'printed', 'computed', 'verdict', 'reason'),
            title=f'== {paper} ==',
        )
    n_diff = sum(r.verdict == 'differs' for r in rows)
    n_match = sum(r.verdict == 'matches' for r in rows)
    n_na = len(rows) - n_diff - n_match
    say(
        f'{n_match + n_diff} printed values checked: {n_match} match, {n_diff} differ (each with '
        f'its reason above); {n_na} rows apply a method with no printed value.'
    )
    return 0
