"""``make bench`` (``python -m tools.bench``): every benchmark in one run, side by side.

Progress goes to stderr; the figures to stdout (a table, or JSON with ``--json``).
``--write-results`` also regenerates ``bench/RESULTS.md``.  Items that cannot run are
``null`` in the JSON with a ``'not available: <reason>'`` entry under ``notes``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import time
from typing import Any

from servo_ros.cli.common import float_in, int_in, new_file
from servo_ros.cli.output import fmt, print_json, table

__all__ = ['add_parser', 'run']

_SIZE_OPTIONS = (
    ('--pingpong-count', 'pingpong_count', int, 'timed ping-pong round trips'),
    ('--pingpong-warmup', 'pingpong_warmup', int, 'untimed ping-pong round trips first'),
    ('--lockstep-steps', 'lockstep_steps', int, 'steps of each lockstep run'),
    ('--simulate-repeats', 'simulate_repeats', int, 'runs of the offline simulate'),
    ('--batch-size', 'batch_m', int, 'initial conditions of the batch comparison'),
    ('--batch-duration', 'batch_duration', float, 'horizon of the batch comparison [s]'),
    ('--ivp-sample', 'ivp_sample', int, 'trajectories given to solve_ivp (batch)'),
    ('--field-size', 'field_m', int, 'initial conditions of the field comparison'),
    ('--field-duration', 'field_duration', float, 'horizon of the field comparison [s]'),
    ('--field-sample', 'field_sample', int, 'trajectories given to solve_ivp (field)'),
    ('--realtime-duration', 'realtime_duration', float, 'wall length of each real-time run [s]'),
)


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from tools.bench.harness import BENCHMARKS

    p = sub.add_parser(
        'bench',
        help='benchmarks: transport limit, lockstep, core speed, real time, memory',
        description=(
            'Run the benchmarks on this machine (make bench): transport, lockstep, core, '
            'real time, recorder, check, memory.'
        ),
    )
    p.add_argument('--json', action='store_true', help='print JSON on stdout')
    p.add_argument('--quick', action='store_true', help='small sizes (well under 2 minutes)')
    p.add_argument('--only', metavar='NAME,...', help='run only these: ' + ', '.join(BENCHMARKS))
    p.add_argument('--write-results', action='store_true', help='regenerate bench/RESULTS.md')
    p.add_argument(
        '--results-file', type=new_file, metavar='FILE', help='write the results page here instead'
    )
    g = p.add_argument_group('sizes (override the full or --quick defaults)')
    for flag, dest, typ, text in _SIZE_OPTIONS:
        conv = int_in(1) if typ is int else float_in(0.0, None, lo_open=True)
        g.add_argument(flag, dest=dest, type=conv, metavar='N' if typ is int else 'S', help=text)
    p.set_defaults(func=run)


def _print_text(res: dict[str, Any]) -> None:
    pl = res.get('pingpong_latency_us') or {}
    rows: list[tuple[str, object]] = [
        ('pingpong_roundtrips_per_s', res['pingpong_roundtrips_per_s']),
        (
            'pingpong_latency_p50/p99/max_us',
            ' / '.join(fmt(pl.get(k), 4) for k in ('p50', 'p99', 'max')) if pl else None,
        ),
        ('pingpong_inprocess_roundtrips_per_s', res['pingpong_inprocess_roundtrips_per_s']),
        (
            'pingpong_single_executor_roundtrips_per_s',
            res['pingpong_single_executor_roundtrips_per_s'],
        ),
        ('pingpong_2_listeners_roundtrips_per_s', res['pingpong_2_listeners_roundtrips_per_s']),
        ('multiprocess_steps_per_s', res['multiprocess_steps_per_s']),
        ('skeleton_steps_per_s', res['skeleton_steps_per_s']),
        ('multiprocess_vs_skeleton', res['multiprocess_vs_skeleton']),
        ('composed_steps_per_s', res['composed_steps_per_s']),
        ('composed_recording_steps_per_s', res['composed_recording_steps_per_s']),
        ('core_steps_per_s', res['core_steps_per_s']),
        ('batch_speedup_vs_solve_ivp', res['batch_speedup_vs_solve_ivp']),
        (
            'batch_max_abs_theta_diff_rad',
            (res.get('batch_agreement') or {}).get('max_abs_theta_diff_rad'),
        ),
        ('field_speedup_vs_solve_ivp', res['field_speedup_vs_solve_ivp']),
        ('recorder_msgs_per_s', res['recorder_msgs_per_s']),
        ('recorder_lost_messages', res['recorder_lost_messages']),
        ('check_s_per_million_messages', res['check_s_per_million_messages']),
        ('bag_read_s_per_million_messages', res['bag_read_s_per_million_messages']),
    ]
    rows += [(k, res.get(k)) for k in res if k.startswith('bridge_')]
    for k, v in res['ratios'].items():
        rows.append((f'ratio.{k}', v))
    for key in ('realtime', 'realtime_loaded'):
        for k, v in (res.get(key) or {}).items():
            rows.append((f'{key}.{k}', v))
    for n, v in sorted((res.get('peak_rss_mb') or {}).items()):
        rows.append((f'peak_rss_mb.{n}', v))
    for n, g in sorted((res.get('memory_growth') or {}).items()):
        rows.append((f'rss_slope_mb_per_min.{n}', g.get('slope_mb_per_min')))
    table(rows, header=('figure', 'value'), title=f'make bench ({res["mode"]} sizes)')
    table(
        [
            (
                t['name'],
                t['target'],
                t['measured'],
                {None: 'n/a', True: 'pass', False: 'FAIL'}[t['pass']],
            )
            for t in res['targets']
        ],
        header=('target', 'required', 'measured', 'result'),
        title='Targets',
    )
    notes = res.get('notes') or {}
    print('Not available: ' + ('none' if not notes else ''))
    for k, v in sorted(notes.items()):
        print(f'  - {k}: {v}')


def run(args: argparse.Namespace) -> int:
    """Run the benchmarks; returns 0 (targets missed are figures, not errors)."""
    from tools.bench.harness import Sizes, parse_only, run_benchmarks
    from tools.bench.results import RESULTS_PATH, write
    from tools.bench.summary import summarize
    from tools.bench.system import loadavg, machine_info

    only = parse_only(args.only)
    base = Sizes.quick() if args.quick else Sizes()
    sizes = base.override({dest: getattr(args, dest, None) for _, dest, _, _ in _SIZE_OPTIONS})
    machine = machine_info()
    t0 = time.monotonic()

    def progress(text: str) -> None:
        print(f'make bench: {text}', file=sys.stderr, flush=True)

    raw = run_benchmarks(sizes, only=only, progress=progress)
    res: dict[str, Any] = {'mode': 'quick' if args.quick else 'full', **summarize(raw)}
    res['machine'] = machine
    res['sizes'] = sizes.__dict__.copy()
    res['benchmarks'] = list(only)
    res['elapsed_s'] = raw['elapsed_s']
    res['total_s'] = time.monotonic() - t0
    res['machine']['loadavg_at_end'] = loadavg()
    res['finished_at'] = dt.datetime.now(dt.UTC).isoformat(timespec='seconds')
    res['details'] = raw['details']
    if args.write_results or args.results_file is not None:
        path = write(res, args.results_file or RESULTS_PATH)
        progress(f'wrote {path}')
    if args.json:
        print_json(res)
    else:
        _print_text(res)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m tools.bench [options]`` from the repository (``make bench ARGS=...``)."""
    from servo_ros.cli.common import OneLineParser
    from servo_ros.errors import ServoError

    ap = OneLineParser(prog='make bench ARGS=', description='servo_ros benchmarks')
    sub = ap.add_subparsers(dest='command', required=True)
    add_parser(sub)
    args = ap.parse_args(['bench', *(sys.argv[1:] if argv is None else argv)])
    try:
        rc: int = args.func(args)
    except ServoError as exc:
        print(f'make bench: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('make bench: interrupted', file=sys.stderr)
        return 130
    return rc
