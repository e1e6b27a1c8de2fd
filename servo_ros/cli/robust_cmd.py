"""``servo-ros robust``: the loop over its tolerance box (linear, in the large, Monte Carlo)."""

from __future__ import annotations

import argparse
import math

from servo_ros.cli.common import add_config_args, int_in, scenario_from_args
from servo_ros.cli.output import Progress, add_progress_arg, print_json, say, table
from servo_ros.core.sweep import Layout, LayoutKind, default_workers, parse_dask

__all__ = ['add_parser', 'run']


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        'robust',
        help='worst-case margins, c*/V(x0) and a Monte Carlo over the tolerance box',
        description=(
            'Robustness over the tolerances of the robust: section of the parameter files '
            '(docs/robust.md): worst-case margins and robust stability margin, c*/V(x0) per '
            'sampled set for both gain allocations, and a Monte Carlo of the scenario.'
        ),
    )
    add_config_args(p, default_scenario='large_step')
    p.add_argument(
        '--samples',
        type=int_in(0, 100_000_000),
        default=2000,
        metavar='N',
        help='parameter sets of the Monte Carlo (default 2000; 0: skip it)',
    )
    p.add_argument(
        '--seed', type=int_in(0, 2**63 - 1), default=0, metavar='K', help='sample seed (0)'
    )
    p.add_argument(
        '--region-samples',
        type=int_in(0, 1_000_000),
        default=32,
        metavar='R',
        help='sets (the first of the sample) whose c* is searched (default 32; 0: skip)',
    )
    p.add_argument(
        '--region-directions',
        type=int_in(16, 10_000_000),
        default=256,
        metavar='D',
        help='ray directions of each of those c* searches (default 256)',
    )
    p.add_argument(
        '--recertify-directions',
        type=int_in(0, 10_000_000),
        default=8192,
        metavar='D',
        help='directions of the full c* search of the worst set (default 8192; 0: none)',
    )
    p.add_argument(
        '--linear-maxfev',
        type=int_in(0, 100_000),
        default=60,
        metavar='N',
        help='loop analyses per local search of the linear worst case (0: corners only)',
    )
    p.add_argument(
        '--no-compare',
        action='store_true',
        help='skip the other gain allocation in the large and Monte Carlo layers',
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        '--dask',
        metavar='ADDRESS',
        help='run the chunks on Dask: local[:N] (a LocalCluster) or tcp://HOST:PORT',
    )
    where.add_argument(
        '--workers',
        type=int_in(1, 4096),
        metavar='N',
        help=f'local worker processes (default: every core, {default_workers()} here; 1: serial)',
    )
    add_progress_arg(p)
    p.set_defaults(func=run)


def _layout(args: argparse.Namespace) -> Layout:
    if args.dask is not None:
        return parse_dask(args.dask)
    n = args.workers or default_workers()
    return Layout(LayoutKind.SERIAL if n == 1 else LayoutKind.PROCESSES, workers=n)


def _set_text(s: object) -> str:
    if not isinstance(s, dict):
        return ''
    return ', '.join(f'{k}={v:.4g}' for k, v in s.items())


def run(args: argparse.Namespace) -> int:
    # imported here: python-control takes seconds to import, and every servo-ros command
    # builds this parser
    from servo_ros.core.robust import RobustOptions, robust_analysis
    from servo_ros.core.uncertain import load_box

    scn = scenario_from_args(args)
    box = load_box(scn)
    layout = _layout(args)
    opts = RobustOptions(
        samples=args.samples,
        seed=args.seed,
        region_samples=args.region_samples,
        region_directions=args.region_directions,
        linear_maxfev=args.linear_maxfev,
        recertify_directions=args.recertify_directions,
        compare=not args.no_compare,
    )
    live = Progress('servo-ros robust', force=args.progress)
    try:
        out = robust_analysis(scn, box, opts, layout, progress=live)
    finally:
        live.done()
    if args.json:
        print_json(out)
        return 0
    _print(out)
    return 0


def _print(out: dict[str, object]) -> None:
    box = out['box']
    assert isinstance(box, dict)
    table(
        [
            (name, d['nominal'], d['range'][0], d['range'][1], d['distribution'])
            for name, d in box.items()
        ],
        header=('parameter', 'nominal', 'lo', 'hi', 'distribution'),
        title=f'Tolerance box ({out["scenario"]}, {out["allocation"]})',
    )
    lin = out['linear']
    assert isinstance(lin, dict)
    rows: list[tuple[object, ...]] = []
    for key in (
        'worst_phase_margin_deg',
        'worst_gain_margin_db',
        'worst_gain_reduction_margin_db',
        'crossover_min_rad_s',
        'crossover_max_rad_s',
        'bandwidth_min_rad_s',
        'bandwidth_max_rad_s',
        'worst_spectral_radius',
    ):
        f = lin[key]
        rows.append((key, f['nominal'], f['value'], _set_text(f['worst_set'])))
    rsm = lin['robust_stability_margin']
    rows.append(
        (
            'robust_stability_margin',
            '',
            rsm['value'] if rsm['bounded'] else f'>= {rsm["value"]:.4g}',
            _set_text(rsm['worst_set']),
        )
    )
    table(
        rows,
        header=('linear', 'nominal', 'worst', 'worst set'),
        title=f'Linear layer ({lin["corners"]} corners, {lin["evaluations"]} loop analyses)',
    )
    large = out.get('large')
    if isinstance(large, dict):
        big: list[tuple[object, ...]] = []
        for d in [large] + [v for v in large.values() if isinstance(v, dict) and 'sets' in v]:
            w = d.get('min_cstar_over_v0', {})
            big.append(
                (
                    d['allocation'],
                    d['nominal']['cstar_over_v0'],
                    w.get('value', math.nan),
                    w.get('recertified_value', math.nan),
                    _set_text(w.get('worst_set')),
                )
            )
        table(
            big,
            header=('allocation', 'nominal c*/V0', 'min c*/V0', 'recertified', 'worst set'),
            title=f'In the large (Wang 1979): c*/V(x0) over {large["sets"]} sampled sets',
        )
    mc = out.get('montecarlo')
    if isinstance(mc, dict):
        for d in [mc] + [v for v in mc.values() if isinstance(v, dict) and 'trajectories' in v]:
            mc_rows: list[tuple[object, ...]] = [
                (k, v['p50'], v['p95'], v['max'], _set_text(v['worst_set']))
                for k, v in d.items()
                if isinstance(v, dict) and 'p50' in v
            ]
            div = d.get('diverged', {})
            table(
                mc_rows,
                header=('figure', 'p50', 'p95', 'max', 'worst set'),
                title=(
                    f'Monte Carlo ({d["allocation"]}): {d["computed"]} of {d["trajectories"]} '
                    f'trajectories, {div.get("count", 0)} diverged'
                ),
            )
            if d.get('missing'):
                say(f'{d["missing"]} trajectories are missing: {"; ".join(d["missing_reasons"])}')
