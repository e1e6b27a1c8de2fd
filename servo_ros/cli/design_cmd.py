"""``servo-ros design``: the lead, Kg, margins, bandwidths and poles of the loop."""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

from servo_ros.cli.common import add_config_args, param_value, scenario_from_args
from servo_ros.cli.output import print_json, table
from servo_ros.core.design import DesignTargets, design_loop
from servo_ros.core.params import Allocation, Discretization

__all__ = ['add_parser', 'run']


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser('design', help='design the n-stage lead and Kg, print margins and poles')
    add_config_args(p)
    p.add_argument(
        '--crossover',
        type=param_value('design_crossover'),
        metavar='RAD_S',
        help='target gain crossover [rad/s] (default: design_crossover of the config)',
    )
    p.add_argument(
        '--phase-margin',
        type=param_value('design_phase_margin'),
        metavar='DEG',
        help='target phase margin [deg] (default: design_phase_margin)',
    )
    p.add_argument(
        '--stages',
        type=param_value('lead_stages'),
        help='number of identical lead stages (default: lead_stages of the config)',
    )
    p.add_argument(
        '--sample-period', type=param_value('sample_period'), metavar='S', help='sample period [s]'
    )
    p.add_argument('--discretization', choices=[m.value for m in Discretization])
    p.add_argument('--allocation', choices=[m.value for m in Allocation])
    p.add_argument(
        '--computation-delay', action='store_true', help='include a one-sample computation delay'
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scn = scenario_from_args(args)
    ctl = scn.values['controller']
    wc = args.crossover if args.crossover is not None else float(ctl['design_crossover'])  # type: ignore[arg-type]
    pm = args.phase_margin if args.phase_margin is not None else float(ctl['design_phase_margin'])  # type: ignore[arg-type]
    n = args.stages if args.stages is not None else scn.loop.derivative.lead_stages
    base = scn.loop
    if args.sample_period is not None:
        base = replace(base, sample_period=args.sample_period)
    if args.discretization is not None:
        base = replace(base, discretization=Discretization(args.discretization))
    if args.allocation is not None:
        base = replace(base, allocation=Allocation(args.allocation))
    if args.computation_delay:
        base = replace(base, computation_delay=True)
    base = replace(base, prewarp_frequency=wc)
    d = design_loop(base, DesignTargets(crossover=wc, phase_margin_deg=pm, stages=n))
    a = d.analysis
    cfg = scn.loop
    matches = (
        math.isclose(cfg.amplifier.kg, d.kg, rel_tol=1e-9)
        and math.isclose(cfg.derivative.lead_a, d.lead_a, rel_tol=1e-9)
        and math.isclose(cfg.derivative.lead_t, d.lead_t, rel_tol=1e-9)
    )
    if args.json:
        out = d.to_dict()
        out['config_matches_design'] = matches
        print_json(out)
        return 0
    p = d.params
    table(
        [
            ('crossover target', wc, 'rad/s', f'{wc / (2 * math.pi):.4g} Hz'),
            ('phase margin target', pm, 'deg', ''),
            ('stages n', n, '', 'identical (seed 001 Theorem 1)'),
            ('sample period', p.sample_period, 's', p.discretization.value),
            ('allocation', p.allocation.value, '', ''),
            ('phase budget: plant', d.plant_phase_deg, 'deg', 'double integrator'),
            ('phase budget: integral', d.integral_phase_deg, 'deg', 'G(s) at crossover'),
            ('phase budget: sampling', d.sampling_phase_deg, 'deg', 'ZOH + delay, exact'),
            ('phi0 (lead must add)', d.phi0_deg, 'deg', f'{d.phi0_deg / n:.4g} deg per stage'),
            ('a', d.lead_a, '', '(1 + sin(phi0/n))/(1 - sin(phi0/n))'),
            ('T', d.lead_t, 's', '1/(wc sqrt(a))'),
            ('aT', d.lead_a * d.lead_t, 's', ''),
            ('Kg', d.kg, 'V/rad', f'{d.kg * math.pi / 648000 * 1e3:.4g} mV/arcsec'),
        ],
        header=('design', 'value', 'unit', 'note'),
        title='Loop design',
    )
    table(
        [
            ('crossover', a.crossover, 'rad/s'),
            ('phase margin', a.phase_margin_deg, 'deg'),
            ('gain margin (upper)', a.gain_margin_db, 'dB'),
            ('gain-reduction margin (low freq.)', a.gain_reduction_margin_db, 'dB'),
            (
                'phase crossings low / high',
                f'{a.phase_crossover_low:.5g} / {a.phase_crossover_high:.5g}',
                'rad/s',
            ),
            ('closed-loop bandwidth (-3 dB)', a.bandwidth, 'rad/s'),
            ('double-ten bandwidth', a.double_ten_bandwidth, 'rad/s'),
            ('resonance peak', a.resonance_db, 'dB'),
            ('spectral radius (sampled)', a.spectral_radius, ''),
            ('config matches this design', matches, ''),
        ],
        header=('sampled loop', 'value', 'unit'),
        title='Analysis',
    )
    rows = []
    for i, (sc, zd) in enumerate(zip(a.poles_continuous, a.poles_discrete, strict=False)):
        rows.append((i + 1, sc, abs(sc), zd, abs(zd)))
    table(
        rows,
        header=('#', 'pole s [1/s]', '|s|', 'pole z (sampled)', '|z|'),
        title='Closed-loop poles (continuous; sampled, by modulus)',
    )
    return 0
