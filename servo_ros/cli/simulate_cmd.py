"""``servo-ros simulate``: one scenario offline, the same code the nodes run."""

from __future__ import annotations

import argparse
import math

import numpy as np

from servo_ros.cli.common import add_config_args, float_in, scenario_from_args
from servo_ros.cli.output import print_json, table
from servo_ros.core.certify import loop_lyapunov
from servo_ros.core.config import Scenario
from servo_ros.core.simulate import ARCSEC, settle_time, simulate
from servo_ros.core.verdict import scenario_converged, tracking_summary

__all__ = ['add_parser', 'run', 'summarize']


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser('simulate', help='simulate a scenario offline')
    add_config_args(p, default_scenario='large_step')
    p.add_argument(
        '--duration', type=float_in(0.0, 1e6, lo_open=True), metavar='S', help='simulated time [s]'
    )
    p.set_defaults(func=run)


def summarize(
    scn_name: str, loop: object, tr: object, scenario: Scenario | None = None
) -> dict[str, object]:
    """The ``simulate`` summary of a trajectory (also used by ``run``).

    ``converged`` (:mod:`servo_ros.core.verdict`): settled within 1 arcsec to the end for a
    reference that holds still; for a moving one (given ``scenario``, whose Han 1999
    settings it needs) within the predicted steady-state error over the last interval.
    """
    from servo_ros.core.params import LoopParams
    from servo_ros.core.simulate import Trajectory

    assert isinstance(loop, LoopParams) and isinstance(tr, Trajectory)
    st = settle_time(tr.t, tr.error)
    conv, track = (
        scenario_converged(scenario, tr.t, tr.error, tr.theta_ref)
        if scenario is not None
        else (st is not None, None)
    )
    lyap = loop_lyapunov(loop)
    finite = np.all(np.isfinite(tr.x), axis=1)
    v = lyap.V(tr.x[finite]) if np.any(finite) else np.array([math.inf])
    final = float(tr.theta[-1])
    return {
        'scenario': scn_name,
        'converged': conv,
        'settle_time_s': st,
        'final_theta_rad': final,
        'final_error_arcsec': float(tr.error[-1] / ARCSEC),
        'max_V': float(np.max(v)),
        'V0': float(v[0]),
        'steps': tr.steps,
        'duration_s': float(tr.steps * loop.sample_period),
        'saturation_events': tr.saturation_events(),
        'saturated_samples': tr.saturated_samples(),
        'max_abs_drive_V': float(np.max(np.abs(tr.drive))),
        'lyapunov': lyap.name,
    } | (tracking_summary(track) if track is not None else {})


def run(args: argparse.Namespace) -> int:
    scn = scenario_from_args(args, duration=args.duration)
    tr = simulate(
        scn.loop, theta0=scn.theta0, omega0=scn.omega0, profile=scn.profile, duration=scn.duration
    )
    out = summarize(scn.name, scn.loop, tr, scn)
    if args.json:
        print_json(out)
        return 0
    rows = [(k, v) for k, v in out.items() if not isinstance(v, dict)]
    for k in ('saturation_events', 'saturated_samples'):
        d = out[k]
        assert isinstance(d, dict)
        rows += [(f'{k}.{s}', n) for s, n in d.items()]
    table(rows, header=('simulate', 'value'), title=f'Scenario {scn.name}')
    return 0
