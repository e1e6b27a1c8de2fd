"""``servo-ros region``: c* of the configured loop and the simulated region of attraction."""

from __future__ import annotations

import argparse
import math

import numpy as np

from servo_ros.cli.common import add_config_args, float_in, int_in, param_value, scenario_from_args
from servo_ros.cli.output import Progress, add_progress_arg, print_json, say, table
from servo_ros.core.certify import PMethod, loop_lyapunov, loop_region
from servo_ros.core.config import Scenario
from servo_ros.core.region import SearchOptions
from servo_ros.core.roa import RoaMap, RoaSearch, certified_extent, roa_maps, roa_search
from servo_ros.errors import ConfigError

__all__ = ['add_parser', 'run']


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser('region', help='certified region c* and simulated region of attraction')
    add_config_args(p, default_scenario='default')
    p.add_argument(
        '--theta-max',
        type=float_in(0.0, 10.0, lo_open=True),
        metavar='RAD',
        help=(
            'grid half-width in theta0 [rad] (default: search grids of 2, 8, 32, ... times '
            'the certified ellipse until a start does not converge)'
        ),
    )
    p.add_argument(
        '--omega-max',
        type=float_in(0.0, 100.0, lo_open=True),
        metavar='RAD_S',
        help='grid half-width in omega0 [rad/s] (with --theta-max; default: the search)',
    )
    p.add_argument(
        '--grid', type=int_in(2, 2001), default=41, help='points per axis, 2..2001 (default 41)'
    )
    p.add_argument(
        '--duration',
        type=float_in(0.0, 1e6, lo_open=True),
        default=5.0,
        metavar='S',
        help='simulated time per start [s]',
    )
    p.add_argument(
        '--directions',
        type=param_value('region_directions'),
        default=8192,
        help='c* search directions',
    )
    add_progress_arg(p)
    p.set_defaults(func=run)


HEADER = (
    'P',
    'c*',
    'grid',
    'theta0 [deg]',
    'in V<=c*',
    'converged',
    'grid conv.',
    'min V0 not conv./c*',
)
"""Columns: the grid (xS: S times the certified ellipse), its theta0 half-width, starts
inside c* and how many converged, the converged share of the grid, and the smallest V0 of a
start that did not converge over c* (inf: all converged)."""


def _row(name: str, c_star: float, grid: str, m: RoaMap) -> tuple[object, ...]:
    return (
        name,
        c_star,
        grid,
        math.degrees(float(m.theta0[-1])),
        m.n_inside,
        m.n_inside_converged,
        m.fraction_converged,
        m.conservatism,
    )


def run(args: argparse.Namespace) -> int:
    if (args.theta_max is None) != (args.omega_max is None):
        msg = '--theta-max and --omega-max go together (or give neither for the search)'
        raise ConfigError(msg)
    scn = scenario_from_args(args)
    live = Progress('servo-ros region', force=args.progress)
    try:
        return _run(args, scn, live)
    finally:
        live.done()


def _run(args: argparse.Namespace, scn: Scenario, live: Progress) -> int:
    loop = scn.loop
    name = scn.name
    out: dict[str, object] = {'scenario': name, 'n_states': loop.n_states}
    levels = []
    for k, method in enumerate(PMethod):
        live(f'c* {k + 1}/{len(PMethod)} ({method.name}, {args.directions} directions)')
        lyap = loop_lyapunov(loop, method)
        lvl = loop_region(loop, lyap, options=SearchOptions(n_directions=args.directions))
        levels.append((lyap, lvl))
    pairs = [(lyap, lvl.c_star) for lyap, lvl in levels]
    search: RoaSearch | None = None
    if args.theta_max is None:
        search = roa_search(loop, pairs, n=args.grid, duration=args.duration, progress=live)
        first, last = search.first, search.last
        out['search'] = search.to_dict()
    else:
        live(f'{args.grid}x{args.grid} starts, {args.duration:g} s each')
        first = roa_maps(
            loop,
            pairs,
            theta_max=args.theta_max,
            omega_max=args.omega_max,
            n=args.grid,
            duration=args.duration,
        )
        last = first
    rows = []
    for (lyap, lvl), m1, m2 in zip(levels, first, last, strict=True):
        out[lyap.name] = {'region': lvl.to_dict(), 'roa': m1.to_dict()}
        if search is not None:
            out[lyap.name]['roa_widest'] = m2.to_dict()  # type: ignore[index]
        rows.append(
            _row(lyap.name, lvl.c_star, f'x{search.scales[0]:g}' if search else 'given', m1)
        )
        if search is not None and len(search.scales) > 1:
            rows.append(('', '', f'x{search.scales[-1]:g}', *_row('', 0.0, '', m2)[3:]))
    live.done()
    if args.json:
        print_json(out)
        return 0
    table(
        rows,
        header=HEADER,
        title=f'Certified level vs simulated region ({name}, {loop.n_states} states, '
        f'{args.grid}x{args.grid} switch-on states (theta0, omega0), {args.duration:g} s each)',
    )
    ext = [certified_extent(loop, lyap, c) for lyap, c in pairs]
    th_c, om_c = max(e[0] for e in ext), max(e[1] for e in ext)
    say(
        f'The certified ellipses reach theta0 = {math.degrees(th_c):.3g} deg, omega0 = '
        f'{math.degrees(om_c):.3g} deg/s on this plane (grid "xS": S times that).'
    )
    if search is not None:
        tried = ', '.join(
            f'x{s:g} ({100 * f:.3g} % converged)'
            for s, f in zip(search.scales, search.fractions, strict=True)
        )
        if search.found:
            ratio = ', '.join(
                f'{lyap.name} {m.conservatism:.3g} x c*'
                for (lyap, _), m in zip(levels, last, strict=True)
            )
            say(
                f'Grids tried: {tried}.  The smallest V0 of a start that does not converge '
                f'within {args.duration:g} s is {ratio}: the certified level is that '
                'conservative on this plane (the Lyapunov test is only sufficient).'
            )
        else:
            say(
                f'Grids tried: {tried}; every start converged up to theta0 = '
                f'{math.degrees(float(last[0].theta0[-1])):.3g} deg (pass --theta-max and '
                '--omega-max for other grids).'
            )
    elif all(np.all(m.converged) for m in first):
        say(
            'Every start of this grid converged: widen --theta-max and --omega-max (or give '
            'neither, for the search) to find where the loop stops converging.'
        )
    return 0
