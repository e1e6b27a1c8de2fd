"""``servo-ros region``: c* of the configured loop and the simulated region of attraction."""

from __future__ import annotations

import argparse
import math

from servo_ros.cli.common import add_config_args, float_in, int_in, param_value, scenario_from_args
from servo_ros.cli.output import print_json, table
from servo_ros.core.certify import PMethod, loop_lyapunov, loop_region
from servo_ros.core.region import SearchOptions
from servo_ros.core.roa import roa_map

__all__ = ['add_parser', 'run']


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser('region', help='certified region c* and simulated region of attraction')
    add_config_args(p, default_scenario='default')
    p.add_argument(
        '--theta-max',
        type=float_in(0.0, 10.0, lo_open=True),
        default=math.radians(2.0),
        metavar='RAD',
        help='grid half-width in theta0 [rad] (default 2 deg)',
    )
    p.add_argument(
        '--omega-max',
        type=float_in(0.0, 100.0, lo_open=True),
        default=math.radians(40.0),
        metavar='RAD_S',
        help='grid half-width in omega0 [rad/s] (default 40 deg/s)',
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scn = scenario_from_args(args)
    out: dict[str, object] = {'scenario': scn.name, 'n_states': scn.loop.n_states}
    rows = []
    for method in PMethod:
        lyap = loop_lyapunov(scn.loop, method)
        lvl = loop_region(scn.loop, lyap, options=SearchOptions(n_directions=args.directions))
        roa = roa_map(
            scn.loop,
            lyap,
            lvl.c_star,
            theta_max=args.theta_max,
            omega_max=args.omega_max,
            n=args.grid,
            duration=args.duration,
        )
        out[lyap.name] = {'region': lvl.to_dict(), 'roa': roa.to_dict()}
        rows.append(
            (
                lyap.name,
                lvl.c_star,
                lvl.status,
                roa.n_inside,
                roa.n_inside_converged,
                roa.fraction_converged,
                roa.min_V0_diverged,
                roa.conservatism,
            )
        )
    if args.json:
        print_json(out)
        return 0
    table(
        rows,
        header=(
            'P',
            'c*',
            'status',
            'starts in V<=c*',
            'of them converged',
            'grid converged',
            'min V0 diverged',
            'min V0 div / c*',
        ),
        title=f'Certified level vs simulated region ({scn.name}, {scn.loop.n_states} states)',
    )
    return 0
