"""Seed 002 (Han 1999): the tracking spec of eq. (9)-(17) applied to the default loop.

The paper prints no numerical example, so the example is ours: the smooth 1 deg bump of
:func:`servo_ros.core.fourier.example_profile` on ``l = 2 s``, ``eps_r = 1 %``, tracked by the
default loop (its exact sampled closed-loop response).  The prediction is set beside a
simulation of the same input (the odd periodic extension, several periods, last one measured).
A ramp shows what the sine series cannot guarantee.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from servo_ros.core import fourier, tracking
from servo_ros.core.analysis import closed_loop_response
from servo_ros.core.config import load_scenario
from servo_ros.core.params import LoopParams
from servo_ros.core.reference import Profile, ProfileKind
from servo_ros.core.simulate import ARCSEC, simulate
from servo_ros.reproduction.rows import Row

__all__ = ['reproduce']

PAPER = 'han1999'
F64 = NDArray[np.float64]
C128 = NDArray[np.complex128]


def _loop_T(loop: LoopParams) -> tracking.ClosedLoop:
    def T(w: F64) -> C128:
        return closed_loop_response(loop, np.asarray(w, dtype=np.float64), sampled=True)

    return T


def reproduce(
    *, quick: bool = False, progress: Callable[[str], None] | None = None
) -> tuple[dict[str, object], list[Row]]:
    """Reproduce the seed 002 method on an example; returns the JSON section and rows."""
    del progress  # one quick step: servo-ros reproduce announces the paper
    loop = load_scenario('default').loop
    l = 2.0
    eps_r = 0.01
    prof = fourier.example_profile(amplitude=math.radians(1.0), l=l)
    T = _loop_T(loop)
    spec = tracking.tracking_spec(prof, l, eps_r, T)
    periods = 3 if quick else 4
    h = loop.sample_period
    t = np.arange(round(periods * 2 * l / h) + 1) * h
    r = fourier.odd_extension(prof, l, t)
    ref = Profile(kind=ProfileKind.TABLE, table_t=tuple(t.tolist()), table_theta=tuple(r.tolist()))
    tr = simulate(loop, theta0=0.0, profile=ref, duration=float(t[-1]))
    nu = spec.nu if spec.nu is not None else 50
    cmp = tracking.compare_with_simulation(prof, l, T, tr.t, tr.theta, n_terms=nu)
    ramp = tracking.tracking_spec(lambda x: 0.01 * np.asarray(x, dtype=np.float64), l, eps_r, T)
    rows = [
        Row(
            PAPER,
            'nu for eps_r = 1 % (eq. (10)/(12))',
            'method',
            str(spec.nu),
            'n/a',
            spec.nu_reason or 'smallest nu with |R - s_nu(R)| <= eps_r Rmax / 3',
        ),
        Row(
            PAPER,
            'omega_s = nu pi / l',
            'method',
            f'{spec.omega_s:.4g} rad/s',
            'n/a',
            f'closed-loop bandwidth {spec.omega_h:.4g} rad/s > omega_s: {spec.bandwidth_ok}',
        ),
        Row(
            PAPER,
            'Delta_max allowed (eq. (17))',
            'method',
            f'{tracking.delta_max_allowed(eps_r, spec.rmax, nu, float(spec.b[0])):.3g}',
            'n/a',
            f'actual max |Delta(N w)| = {spec.delta_max_actual:.3g}',
        ),
        Row(
            PAPER,
            'predicted steady-state error',
            'method',
            f'{spec.predicted_max_error / ARCSEC:.4g} arcsec',
            'n/a',
            f'harmonic {spec.harmonic_error / ARCSEC:.4g} + truncation '
            f'{spec.truncation_error / ARCSEC:.4g} arcsec; budget '
            f'{spec.error_budget / ARCSEC:.4g} arcsec (2/3 of eps_r Rmax)',
        ),
        Row(
            PAPER,
            'simulated steady-state error (last period)',
            f'{cmp.predicted_max_error / ARCSEC:.4g} arcsec (predicted, nu terms)',
            f'{cmp.measured_max_error / ARCSEC:.4g} arcsec',
            'matches' if cmp.waveform_max_deviation <= cmp.tail_estimate else 'differs',
            f'simulated vs predicted waveform differ by {cmp.waveform_max_deviation / ARCSEC:.3g}'
            f' arcsec <= the {cmp.tail_estimate / ARCSEC:.3g} arcsec the nu-term prediction '
            'leaves out'
            if cmp.waveform_max_deviation <= cmp.tail_estimate
            else 'beyond the omitted harmonics',
        ),
        Row(
            PAPER,
            'does the default loop meet the 1 % spec for this input?',
            'method',
            str(spec.meets_spec),
            'n/a',
            "predicted error vs budget; the loop's double-ten bandwidth is below omega_s"
            if not spec.meets_spec
            else 'predicted error within budget',
        ),
        Row(
            PAPER,
            'a ramp on [0, l] (R(l) != 0)',
            'any input',
            f'nu = {ramp.nu}',
            'n/a',
            ramp.nu_reason,
        ),
    ]
    out: dict[str, object] = {
        'example': {
            'profile': 'bump A (27/4)(t/l)^2 (1 - t/l), A = 1 deg',
            'l_s': l,
            'eps_r': eps_r,
            'spec': spec.to_dict(),
            'simulation': {
                'periods': periods,
                'measured_max_error_rad': cmp.measured_max_error,
                'predicted_max_error_rad': cmp.predicted_max_error,
                'waveform_max_deviation_rad': cmp.waveform_max_deviation,
            },
        },
        'ramp': {'nu': ramp.nu, 'reason': ramp.nu_reason},
        'notes': list(spec.notes),
    }
    return out, rows
