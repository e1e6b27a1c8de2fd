"""Han 1999 (Han 1999): the tracking spec of eq. (9)-(17) applied to the default loop.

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
from servo_ros.core.analysis import analyze, closed_loop_response
from servo_ros.core.config import load_scenario
from servo_ros.core.params import LoopParams
from servo_ros.core.reference import Profile, ProfileKind
from servo_ros.core.simulate import ARCSEC, simulate
from servo_ros.reproduction.rows import Row, check, fmt, method

__all__ = ['reproduce', 'spec_rows']

PAPER = 'han1999'
F64 = NDArray[np.float64]
C128 = NDArray[np.complex128]


def _loop_T(loop: LoopParams) -> tracking.ClosedLoop:
    def T(w: F64) -> C128:
        return closed_loop_response(loop, np.asarray(w, dtype=np.float64), sampled=True)

    return T


def _arcsec(x: float) -> str:
    return f'{x / ARCSEC:.4g}'


def _cmp(x: float, y: float) -> str:
    return '<=' if x <= y else '>'


def spec_rows(
    spec: tracking.TrackingSpec,
    cmp: tracking.SimulationComparison,
    ramp: tracking.TrackingSpec,
    *,
    double_ten: float,
) -> list[Row]:
    """The Han 1999 rows, every figure and verdict computed from the arguments.

    Parameters
    ----------
    spec, ramp : TrackingSpec
        The spec of the example input and of the ramp (Han 1999, eq. (9)-(17)).
    cmp : SimulationComparison
        The simulated last period beside the ``nu``-term prediction.
    double_ten : float
        Double-ten bandwidth of the loop [rad/s] (Zhang 2001's spec, :func:`analyze`).
    """
    tol = spec.tolerance  # eps_r Rmax / 3 [rad], one third of the budget (eq. (9))
    nu = spec.nu if spec.nu is not None else spec.n_eval
    bw = fmt(spec.omega_h, none='not reached')
    ws = fmt(spec.omega_s)
    if spec.omega_s is None:
        bw_text = f'no omega_s: no nu meets the truncation third (omega_H = {bw} rad/s)'
    elif spec.omega_h is None:
        bw_text = (
            f'|T| stays above -3 dB up to 1e4 omega_s: omega_H > omega_s: {spec.bandwidth_ok}'
        )
    else:
        bw_text = f'closed-loop bandwidth {bw} rad/s > omega_s: {spec.bandwidth_ok}'
    within = cmp.waveform_max_deviation <= cmp.tail_estimate
    dev, tail = cmp.waveform_max_deviation / ARCSEC, cmp.tail_estimate / ARCSEC
    if spec.omega_s is None:
        dt_text = f'double-ten bandwidth {double_ten:.4g} rad/s (no omega_s to compare)'
    else:
        side = 'below' if double_ten < spec.omega_s else 'not below'
        dt_text = f'double-ten bandwidth {double_ten:.4g} rad/s is {side} omega_s = {ws} rad/s'
    verdict_text = (
        f'truncation {_arcsec(spec.truncation_error)} {_cmp(spec.truncation_error, tol)} '
        f'{_arcsec(tol)} and harmonic {_arcsec(spec.harmonic_error)} '
        f'{_cmp(spec.harmonic_error, tol)} {_arcsec(tol)} arcsec (eps_r Rmax / 3 each, '
        f'eq. (10)-(11)); {dt_text}'
    )
    return [
        method(
            PAPER,
            'nu for eps_r = 1 % (eq. (10)/(12))',
            fmt(spec.nu),
            spec.nu_reason or 'smallest nu with |R - s_nu(R)| <= eps_r Rmax / 3',
        ),
        method(PAPER, 'omega_s = nu pi / l', f'{ws} rad/s', bw_text),
        method(
            PAPER,
            'Delta_max allowed (eq. (17))',
            f'{tracking.delta_max_allowed(spec.eps_r, spec.rmax, nu, float(spec.b[0])):.3g}',
            f'actual max |Delta(N w)| = {spec.delta_max_actual:.3g}',
        ),
        method(
            PAPER,
            'predicted steady-state error',
            f'{_arcsec(spec.predicted_max_error)} arcsec',
            f'bounded by harmonic {_arcsec(spec.harmonic_error)} + truncation '
            f'{_arcsec(spec.truncation_error)} = {_arcsec(spec.error_budget)} arcsec '
            f'(eq. (9)); the two thirds allow 2/3 of eps_r Rmax = {_arcsec(2.0 * tol)} arcsec',
        ),
        check(
            PAPER,
            'simulated steady-state error (last period)',
            f'{_arcsec(cmp.predicted_max_error)} arcsec (predicted, nu terms)',
            f'{_arcsec(cmp.measured_max_error)} arcsec',
            within,
            why_match=f'simulated vs predicted waveform differ by {dev:.3g} arcsec <= the '
            f'{tail:.3g} arcsec the nu-term prediction leaves out',
            why_differ=f'simulated vs predicted waveform differ by {dev:.3g} arcsec, beyond the '
            f'{tail:.3g} arcsec of the omitted harmonics',
        ),
        method(
            PAPER,
            'does the default loop meet the 1 % spec for this input?',
            str(spec.meets_spec),
            verdict_text,
        ),
        method(
            PAPER,
            'a ramp on [0, l] (R(l) != 0)',
            f'nu = {ramp.nu}',
            ramp.nu_reason,
            printed='any input',
        ),
    ]


def reproduce(
    *, quick: bool = False, progress: Callable[[str], None] | None = None
) -> tuple[dict[str, object], list[Row]]:
    """Reproduce the Han 1999 method on an example; returns the JSON section and rows."""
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
    double_ten = analyze(loop).double_ten_bandwidth
    rows = spec_rows(spec, cmp, ramp, double_ten=double_ten)
    out: dict[str, object] = {
        'example': {
            'profile': 'bump A (27/4)(t/l)^2 (1 - t/l), A = 1 deg',
            'l_s': l,
            'eps_r': eps_r,
            'spec': spec.to_dict(),
            'double_ten_bandwidth_rad_s': double_ten,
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
