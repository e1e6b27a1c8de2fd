"""``servo-ros reproduce``: each paper's printed numbers next to the code's values."""

from __future__ import annotations

import argparse
import importlib
from collections.abc import Callable

from servo_ros.cli.output import Progress, add_progress_arg, print_json, say, table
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
    p.add_argument(
        '--quick',
        action='store_true',
        help=(
            'about 4x faster: smaller c* searches (2048 directions, 4000 verification points) '
            'and a 1 ms RK4 step in the wang1979 switch-on simulations (same verdicts; '
            "settling times and the conventional run's largest angle differ)"
        ),
    )
    add_progress_arg(p)
    p.add_argument('--json', action='store_true', help='print JSON on stdout')
    p.set_defaults(func=run)


def reproduce_all(
    papers: list[str] | None = None,
    *,
    quick: bool = False,
    progress: Callable[[str], None] | None = None,
) -> tuple[dict[str, object], list[Row]]:
    """Run the reproductions; returns the JSON document and all rows.

    ``progress`` (optional) is called with a short text before each paper and each slow step.
    """
    doc: dict[str, object] = {}
    rows: list[Row] = []
    names = papers or list(PAPERS)
    for k, name in enumerate(names):
        if progress is not None:
            progress(f'paper {k + 1}/{len(names)}: {name}')
        mod = importlib.import_module(PAPERS[name])
        section, r = mod.reproduce(quick=quick, progress=progress)
        section['rows'] = [x.to_dict() for x in r]
        doc[name] = section
        rows.extend(r)
    return doc, rows


def run(args: argparse.Namespace) -> int:
    live = Progress('servo-ros reproduce', force=args.progress)
    try:
        doc, rows = reproduce_all(args.paper, quick=args.quick, progress=live)
    finally:
        live.done()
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
