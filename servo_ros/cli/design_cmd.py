"""``servo-ros design``: the lead, Kg, margins, bandwidths and poles of the loop."""

from __future__ import annotations

import argparse
import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import linear_sum_assignment

from servo_ros.cli.common import add_config_args, param_value, scenario_from_args
from servo_ros.cli.output import print_json, say, table
from servo_ros.core.design import DesignTargets, design_loop
from servo_ros.core.params import Allocation, Discretization

__all__ = ['PolePair', 'add_parser', 'pair_poles', 'run']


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


@dataclass(frozen=True)
class PolePair:
    """A continuous closed-loop pole beside the sampled pole nearest to its image.

    Attributes
    ----------
    s : complex or None
        Pole of the continuous linear closed loop [1/s] (None: a sampled pole left over).
    z : complex or None
        Pole of the sampled linear closed loop [-] (None: a continuous pole left over).
    s_of_z : complex or None
        ``ln(z) / h`` [1/s], the sampled pole in the s-plane (None for ``z = 0``, e.g. the
        computation delay's state).
    mismatch : float
        ``|z - exp(s h)|`` [-] (nan when one side is missing).
    """

    s: complex | None
    z: complex | None
    s_of_z: complex | None
    mismatch: float


def pair_poles(s_poles: Sequence[complex], z_poles: Sequence[complex], h: float) -> list[PolePair]:
    """Pair each s-plane pole with a z-plane pole by the mapping ``z = exp(s h)``.

    The sampled loop is not the exact ZOH image of the continuous one (its plant is held for
    a sample, an equivalent delay of ``h/2``, and Tustin lead stages warp frequencies), so
    no pair satisfies the mapping exactly: the pairing is the assignment that minimises the
    total ``|z - exp(s h)|`` (Hungarian method), in the order of the continuous poles by
    falling ``|s|``.  Poles without a partner (the sampled loop may have more states, e.g.
    the computation delay) come last.

    Parameters
    ----------
    s_poles : sequence of complex
        Continuous poles [1/s].
    z_poles : sequence of complex
        Sampled poles [-].
    h : float
        Sample period [s].
    """
    sp = np.asarray(s_poles, dtype=complex)
    zp = np.asarray(z_poles, dtype=complex)
    cost = np.abs(zp[None, :] - np.exp(sp[:, None] * h))
    rows, cols = linear_sum_assignment(cost) if cost.size else ((), ())
    taken = dict(zip((int(r) for r in rows), (int(c) for c in cols), strict=True))

    def s_of(z: complex) -> complex | None:
        return None if z == 0 else cmath.log(z) / h

    order = sorted(range(sp.size), key=lambda i: (-abs(sp[i]), sp[i].imag))
    out = []
    for i in order:
        if i in taken:
            z = complex(zp[taken[i]])
            out.append(PolePair(complex(sp[i]), z, s_of(z), float(cost[i, taken[i]])))
        else:
            out.append(PolePair(complex(sp[i]), None, None, math.nan))
    used = set(taken.values())
    for j in sorted(set(range(zp.size)) - used, key=lambda j: -abs(zp[j])):
        z = complex(zp[j])
        out.append(PolePair(None, z, s_of(z), math.nan))
    return out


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
            ('stages n', n, '', 'identical (Zhang et al. 2001 Theorem 1)'),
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
    h = p.sample_period
    rows = [
        (
            i + 1,
            '-' if q.s is None else q.s,
            '-' if q.s is None else abs(q.s),
            '-' if q.z is None else q.z,
            '-' if q.z is None else abs(q.z),
            '-' if q.s_of_z is None else q.s_of_z,
        )
        for i, q in enumerate(pair_poles(a.poles_continuous, a.poles_discrete, h))
    ]
    table(
        rows,
        header=('#', 'pole s [1/s]', '|s| [1/s]', 'pole z (sampled)', '|z|', 'ln(z)/h [1/s]'),
        title='Closed-loop poles: continuous s beside the sampled z nearest to exp(s h)',
    )
    say(
        f'h = {h:g} s.  The sampled loop is not the exact image of the continuous one (the '
        'held plant input is an equivalent delay of h/2; the lead stages are discretised '
        f'{p.discretization.value}), so ln(z)/h differs from s by a few % of |s| for the '
        'fastest poles.'
    )
    return 0
