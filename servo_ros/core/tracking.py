"""Frequency-domain tracking spec for an arbitrary input (Han 1999: Han Jukui 1999, sec. 2-5).

The input R on [0, l] is expanded in the sine series of its odd extension
(:mod:`servo_ros.core.fourier`).  A stable closed loop T(jw) = theta / theta_ref answers
harmonic N with C_N sin(N w t + phi_N), C_N = |T(jNw)| b_N (eq. 8); the paper writes
C_N = b_N (1 - Delta(Nw)) (eq. 14), so Delta = 1 - |T| and phi_N = arg T(jNw).

Error budget (eq. 9-12): |R - C| <= eps_r Rmax on [0, l] is split into three thirds,
truncation |R - s_nu(R)|, harmonic |s_nu(R) - s_nu(C)| and transient |s_nu(C) - C(t)|.
The method bounds only the first two; the transient third (response from rest) is not
bounded by it and is not checked here.

Harmonic error (eq. 15): s_nu(R) - s_nu(C) = sum E_N sin(N w t + theta_N) with
E_N = b_N sqrt((1 - cos phi + Delta cos phi)^2 + (sin phi - Delta sin phi)^2) = b_N |1 - T|.
Eq. (16) bounds the sum by nu |E_max|; eq. (17) then replaces E_max by b_1 Delta_max, which
needs |b_N| <= |b_1| and small phase.  The phase term is dropped entirely: for a first-order
loop |1 - T| ~ w/a while Delta ~ (w/a)^2 / 2, so eq. (17) can pass while the error is far
too large.  Both the exact quantities and the paper's approximations are reported.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

from servo_ros.core.fourier import (
    Profile,
    TruncationResult,
    _readonly,
    evaluate_profile,
    evaluation_grid,
    example_profile,
    odd_extension,
    partial_sum,
    sine_coefficients,
    sine_series,
    truncation_order,
)
from servo_ros.errors import ConfigError, check_int_range, check_positive, check_range

__all__ = [
    'ClosedLoop',
    'HarmonicErrors',
    'SimulationComparison',
    'TrackingSpec',
    'closed_loop_bandwidth',
    'compare_with_simulation',
    'delta_max_allowed',
    'en_exact',
    'en_small_phase',
    'example_profile',
    'first_order_loop',
    'harmonic_error_waveform',
    'harmonic_errors',
    'response_series',
    'tracking_spec',
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]
ClosedLoop = Callable[[FloatArray], ComplexArray]

SMALL_PHASE_RAD = 0.1  # |phi| above this is called "not small" in the notes [rad]


def _response(T: ClosedLoop, w: FloatArray) -> ComplexArray:
    out = np.asarray(T(np.asarray(w, dtype=np.float64)), dtype=np.complex128)
    if out.shape != w.shape or not np.all(np.isfinite(out)):
        msg = f'closed loop T(w) must return finite complex values of shape {w.shape}'
        raise ConfigError(msg)
    return out


def first_order_loop(a: float) -> ClosedLoop:
    """Test loop T(jw) = 1 / (1 + jw / a), bandwidth a [rad/s]."""
    av = check_positive('a', a)

    def T(w: FloatArray) -> ComplexArray:
        return np.asarray(1.0 / (1.0 + 1j * np.asarray(w) / av), dtype=np.complex128)

    return T


def en_exact(b: ArrayLike, delta: ArrayLike, phi: ArrayLike) -> FloatArray:
    """E_N [rad] of Han 1999 eq. (15), sign of b_N kept; equals b_N |1 - T(jNw)|.

    E_N = b_N sqrt((1 - cos phi + Delta cos phi)^2 + (sin phi - Delta sin phi)^2).
    """
    bn, d, p = (np.asarray(x, dtype=np.float64) for x in (b, delta, phi))
    re = 2.0 * np.sin(0.5 * p) ** 2 + d * np.cos(p)  # 1 - cos p, without cancellation
    im = np.sin(p) - d * np.sin(p)
    return np.asarray(bn * np.sqrt(re * re + im * im), dtype=np.float64)


def en_small_phase(b: ArrayLike, delta: ArrayLike) -> FloatArray:
    """Small-phase approximation E_N ~ b_N Delta(Nw) [rad] (Han 1999, text after eq. (16))."""
    return np.asarray(np.asarray(b, dtype=np.float64) * np.asarray(delta, dtype=np.float64))


def delta_max_allowed(eps_r: float, rmax: float, nu: int, b1: float) -> float:
    """Largest |Delta| allowed by Han 1999 eq. (17), eps_r Rmax / (3 nu |b_1|); inf if b_1 = 0."""
    check_positive('eps_r', eps_r)
    check_positive('rmax', rmax)
    check_int_range('nu', nu, 1, 10**7)
    return math.inf if b1 == 0.0 else eps_r * rmax / (3.0 * nu * abs(b1))


@dataclass(frozen=True, eq=False)
class HarmonicErrors:
    """Per-harmonic closed-loop error of Han 1999 eq. (14)-(17), N = 1..nu."""

    l: float  # half period [s]; w = pi / l
    b: FloatArray  # b_N [rad]
    gain: FloatArray  # |T(jNw)|
    delta: FloatArray  # Delta = 1 - |T| (eq. 14)
    phi: FloatArray  # arg T(jNw) [rad]
    E: FloatArray  # eq. (15) exact, signed like b_N [rad]
    theta: FloatArray  # arg(1 - T) = atan2(-g sin phi, 1 - g cos phi) [rad]
    theta_paper: FloatArray  # arctan of the printed ratio (eq. 15): theta only modulo pi
    E_small_phase: FloatArray  # b_N Delta_N [rad]

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name != 'l':
                object.__setattr__(self, f.name, _readonly(getattr(self, f.name)))

    @property
    def sum_abs_E(self) -> float:
        """Exact sum |E_N| [rad], the middle member of eq. (16)."""
        return float(np.sum(np.abs(self.E)))

    @property
    def bound_eq16(self) -> float:
        """nu |E_max| [rad], the right member of eq. (16) (exact E_N)."""
        return self.b.size * float(np.max(np.abs(self.E)))

    @property
    def sum_abs_b_delta(self) -> float:
        """Small-phase sum |b_N Delta_N| [rad], middle member of eq. (17)."""
        return float(np.sum(np.abs(self.E_small_phase)))

    @property
    def bound_eq17(self) -> float:
        """nu |b_1 Delta_max| [rad], right member of eq. (17)."""
        return self.b.size * abs(float(self.b[0])) * float(np.max(np.abs(self.delta)))


def harmonic_errors(b: ArrayLike, l: float, T: ClosedLoop) -> HarmonicErrors:
    """Delta, phi, E_N, theta_N of Han 1999 eq. (14)-(15) for b_1..b_nu [rad].

    ``l`` is the half period [s]; ``T(w [rad/s])`` the closed loop theta/theta_ref at s = jw.
    """
    lv = check_positive('l', l)
    bn = np.asarray(b, dtype=np.float64).ravel()
    if bn.size == 0:
        msg = 'parameter b: at least one coefficient is needed'
        raise ConfigError(msg)
    w = np.arange(1, bn.size + 1, dtype=np.float64) * (math.pi / lv)
    tn = _response(T, w)
    g = np.abs(tn)
    phi = np.angle(tn)
    delta = 1.0 - g
    re = 1.0 - g * np.cos(phi)
    im = -g * np.sin(phi)
    with np.errstate(divide='ignore', invalid='ignore'):
        theta_paper = np.arctan(np.where(re != 0.0, im / re, np.copysign(np.inf, im)))
    return HarmonicErrors(
        l=lv,
        b=bn,
        gain=g,
        delta=delta,
        phi=phi,
        E=en_exact(bn, delta, phi),
        theta=np.arctan2(im, re),
        theta_paper=theta_paper,
        E_small_phase=en_small_phase(bn, delta),
    )


def response_series(h: HarmonicErrors, t: ArrayLike) -> FloatArray:
    """Steady-state response s_nu(C)(t) = sum |T| b_N sin(N w t + phi_N) [rad] (eq. 8)."""
    return sine_series(h.gain * h.b, h.l, t, phases=h.phi)


def harmonic_error_waveform(h: HarmonicErrors, t: ArrayLike) -> FloatArray:
    """s_nu(R) - s_nu(C) = sum E_N sin(N w t + theta_N) [rad] (eq. 15)."""
    return sine_series(h.E, h.l, t, phases=h.theta)


def closed_loop_bandwidth(
    T: ClosedLoop, *, w_lo: float, w_hi: float, n_grid: int = 4000
) -> float | None:
    """First w [rad/s] in [w_lo, w_hi] where |T(jw)| falls to |T(j w_lo)| / sqrt(2) (-3 dB).

    Returns None if |T| stays above that level on the range.
    """
    lo = check_positive('w_lo', w_lo)
    hi = check_range('w_hi', w_hi, lo, math.inf, lo_open=True, hi_open=True)
    check_int_range('n_grid', n_grid, 10, 10**7)
    w = np.geomspace(lo, hi, n_grid)
    mag = np.abs(_response(T, w))
    level = float(mag[0]) / math.sqrt(2.0)
    below = np.flatnonzero(mag <= level)
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        return lo

    def f(x: float) -> float:
        return float(np.abs(_response(T, np.array([x]))[0])) - level

    return float(brentq(f, float(w[i - 1]), float(w[i]), xtol=1e-12 * float(w[i])))


@dataclass(frozen=True, eq=False)
class TrackingSpec:
    """Tracking spec of Han 1999 for one input and one closed loop (all errors in [rad]).

    ``nu`` is None when the truncation third cannot be met (``nu_reason``); the harmonic
    quantities are then evaluated with ``n_eval = nu_max`` terms and ``meets_spec`` is False.
    ``meets_spec``: truncation_error and harmonic_error both <= tolerance (eq. (10)-(11));
    the third term is not bounded.  ``predicted_max_error`` = max_[0,l] |R - s_n(C)| is
    bounded by ``error_budget`` = truncation_error + harmonic_error.  Fields mirror the
    paper's symbols: b_N, Delta, phi_N, E_N, theta_N; omega_H is the -3 dB bandwidth of T.
    """

    l: float
    eps_r: float
    rmax: float
    tolerance: float
    nu: int | None
    nu_reason: str
    n_eval: int
    omega: float
    omega_s: float | None
    omega_h: float | None
    bandwidth_ok: bool
    b: FloatArray
    delta: FloatArray
    phi: FloatArray
    E: FloatArray
    theta: FloatArray
    theta_paper: FloatArray
    E_small_phase: FloatArray
    sum_abs_E: float
    bound_eq16: float
    sum_abs_b_delta: float
    bound_eq17: float
    delta_max_allowed_eq17: float
    delta_max_actual: float
    max_abs_phi: float
    b1_dominant: bool
    eq16_met: bool
    eq17_met: bool
    harmonic_error: float
    truncation_error: float
    predicted_max_error: float
    error_budget: float
    third_steady_estimate: float  # sum_{nu<N<=nu_max} |T_N| |b_N|: steady part of third 1/3
    meets_spec: bool
    notes: tuple[str, ...]

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                object.__setattr__(self, f.name, _readonly(v))

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dict: arrays become lists; inf/nan become None."""

        def conv(v: object) -> object:
            if isinstance(v, np.ndarray | tuple):
                return [conv(float(x) if isinstance(v, np.ndarray) else x) for x in v]
            if isinstance(v, float):
                return v if math.isfinite(v) else None
            return v

        out = {f.name: conv(getattr(self, f.name)) for f in fields(self)}
        json.dumps(out, allow_nan=False)  # fail here, not in the caller, if not serialisable
        return out


def _notes(tr: TruncationResult, h: HarmonicErrors, spec_vals: dict[str, float]) -> list[str]:
    notes = [
        'the third term |s_nu(C) - C(t)| of eq. (9) holds the transient from rest and the '
        'steady response to the dropped harmonics N > nu (third_steady_estimate); the '
        'method bounds neither, and it treats the 2l-periodic odd extension, not R alone',
        'sup errors are taken on a grid and can only underestimate the true sup',
    ]
    if tr.nu is None:
        notes.append(f'no truncation order: {tr.reason}; harmonic figures use {h.b.size} terms')
    elif not tr.uniform:
        notes.append('the odd extension is discontinuous: convergence is not uniform (Gibbs)')
    if not bool(np.all(np.abs(h.b) <= abs(float(h.b[0])))):
        notes.append('|b_N| > |b_1| for some N: eq. (17) E_max -> b_1 Delta_max is invalid')
    if spec_vals['max_abs_phi'] > SMALL_PHASE_RAD:
        notes.append(
            f'phase is not small (max |phi_N| = {spec_vals["max_abs_phi"]:.3g} rad): '
            f'E_N ~ b_N Delta_N is unsafe; exact sum |E_N| = {h.sum_abs_E:.4g} rad vs '
            f'small-phase sum |b_N Delta_N| = {h.sum_abs_b_delta:.4g} rad'
        )
    if h.sum_abs_b_delta < h.sum_abs_E * (1.0 - 1e-9):  # |1 - T| >= |1 - |T||, always
        notes.append('small-phase |b_N Delta_N| <= |E_N| always: eq. (17) can only under-count')
    if spec_vals['eq17_met'] and spec_vals['harmonic_error'] > spec_vals['tolerance']:
        notes.append(
            'eq. (17) is satisfied but the exact harmonic error exceeds eps_r Rmax / 3: '
            "the paper's frequency-domain criterion is unsafe for this loop"
        )
    if spec_vals['harmonic_error'] > 0.0:
        ratio = h.bound_eq16 / spec_vals['harmonic_error']
        notes.append(f'eq. (16) bound nu |E_max| is {ratio:.3g} x the exact harmonic error')
    notes.append('omega_H > omega_s (section 4) is necessary, not sufficient, for the spec')
    return notes


def tracking_spec(
    profile: Profile,
    l: float,
    eps_r: float,
    T: ClosedLoop,
    *,
    nu_max: int = 200,
    grid: int | None = None,
    margin: float = 0.0,
) -> TrackingSpec:
    """Apply Han 1999 (eq. 9-17) to input R(t) [rad] on [0, l] [s] and closed loop ``T``.

    ``eps_r`` in (0, 3) is the allowed relative error; ``T(w [rad/s])`` the closed-loop
    response at s = jw; ``nu_max``, ``grid``, ``margin`` are those of
    :func:`servo_ros.core.fourier.truncation_order`.  The closed-loop bandwidth omega_H is
    searched on [1e-3 w, 1e4 omega_s].
    """
    tr = truncation_order(profile, l, eps_r, nu_max=nu_max, grid=grid, margin=margin)
    n = tr.n_eval
    lv = tr.l
    b = np.asarray(tr.coefficients[:n])
    h = harmonic_errors(b, lv, T)
    t = evaluation_grid(profile, lv, tr.grid_points)
    r = evaluate_profile(profile, t)
    s_r = partial_sum(b, lv, t)
    s_c = response_series(h, t)
    harm = float(np.max(np.abs(s_r - s_c)))
    pred = float(np.max(np.abs(r - s_c)))
    omega, omega_s = math.pi / lv, n * math.pi / lv
    w_rest = np.arange(n + 1, tr.coefficients.size + 1, dtype=np.float64) * omega
    omega_h = closed_loop_bandwidth(T, w_lo=1e-3 * omega, w_hi=1e4 * omega_s)
    d_allow = delta_max_allowed(tr.eps_r, tr.rmax, n, float(b[0]))
    d_act = float(np.max(np.abs(h.delta)))
    vals: dict[str, float] = {
        'max_abs_phi': float(np.max(np.abs(h.phi))),
        'eq17_met': float(d_act <= d_allow),
        'harmonic_error': harm,
        'tolerance': tr.tolerance,
    }
    meets = tr.nu is not None and tr.sup_error <= tr.tolerance and harm <= tr.tolerance
    return TrackingSpec(
        l=lv,
        eps_r=tr.eps_r,
        rmax=tr.rmax,
        tolerance=tr.tolerance,
        nu=tr.nu,
        nu_reason=tr.reason,
        n_eval=n,
        omega=omega,
        omega_s=tr.omega_s,
        omega_h=omega_h,
        bandwidth_ok=omega_h is None or omega_h > omega_s,
        b=b,
        delta=h.delta,
        phi=h.phi,
        E=h.E,
        theta=h.theta,
        theta_paper=h.theta_paper,
        E_small_phase=h.E_small_phase,
        sum_abs_E=h.sum_abs_E,
        bound_eq16=h.bound_eq16,
        sum_abs_b_delta=h.sum_abs_b_delta,
        bound_eq17=h.bound_eq17,
        delta_max_allowed_eq17=d_allow,
        delta_max_actual=d_act,
        max_abs_phi=vals['max_abs_phi'],
        b1_dominant=bool(np.all(np.abs(b) <= abs(float(b[0])))),
        eq16_met=h.bound_eq16 <= tr.tolerance,
        eq17_met=bool(vals['eq17_met']),
        harmonic_error=harm,
        truncation_error=tr.sup_error,
        predicted_max_error=pred,
        error_budget=tr.sup_error + harm,
        third_steady_estimate=float(np.sum(np.abs(_response(T, w_rest) * tr.coefficients[n:]))),
        meets_spec=bool(meets),
        notes=tuple(_notes(tr, h, vals)),
    )


@dataclass(frozen=True)
class SimulationComparison:
    """Measured vs predicted steady-state error over the last periods of a simulation [rad]."""

    period: float  # 2l [s]
    t_start: float  # window of the last whole periods [s]
    t_end: float
    measured_max_error: float  # max |R - C_sim| over the window, where t mod 2l is in [0, l]
    measured_max_error_full: float  # the same over whole periods (incl. the mirrored half)
    predicted_max_error: float  # max |R_ext - s_n(C)| over the [0, l] samples
    waveform_max_deviation: float  # max |C_sim - s_n(C)| over the window
    tail_estimate: float  # sum_{n<N<=n_tail} |T(jNw)| |b_N|: what the prediction leaves out
    predicted_harmonic_error: float  # max |s_n(R) - s_n(C)| over the [0, l] samples (eq. 15)
    harmonic_tail_estimate: float  # sum_{n<N<=n_tail} |b_N| |1 - T(jNw)|
    first_interval_max_error: float | None  # max |R - C_sim| on the first [0, l] (transient)
    n_terms: int  # harmonics in the prediction


def compare_with_simulation(
    profile: Profile,
    l: float,
    T: ClosedLoop,
    t: ArrayLike,
    c_sim: ArrayLike,
    *,
    n_terms: int,
    last_periods: int = 1,
    n_tail: int | None = None,
) -> SimulationComparison:
    """Compare a simulated response to the predicted steady state (Han 1999 eq. 8, 15).

    ``T`` must have been simulated from rest at t = 0, driven by the odd extension of
    ``profile``; ``t`` [s] and ``c_sim`` [rad] are the record.  The prediction uses ``n_terms``
    harmonics, the last ``last_periods`` periods 2l are the steady state, ``n_tail`` harmonics
    (default min(16 n_terms, 4096); cost O(n_tail^2)) give the tails.  The measured error is
    sum_N b_N (1 - T_N) sin(..) over all N: it differs from ``predicted_harmonic_error`` by at
    most the harmonic tail and from ``predicted_max_error`` by at most ``tail_estimate``.
    """
    lv = check_positive('l', l)
    ta = np.asarray(t, dtype=np.float64).ravel()
    c = np.asarray(c_sim, dtype=np.float64).ravel()
    if ta.size != c.size or ta.size < 2 or np.any(np.diff(ta) <= 0.0):
        msg = 't and c_sim must have equal sizes >= 2 and t must be increasing'
        raise ConfigError(msg)
    check_int_range('n_terms', n_terms, 1, 10**6)
    period = 2.0 * lv
    k = check_int_range('last_periods', last_periods, 1, 10**6)
    t_end = float(ta[-1])
    t_start = t_end - k * period
    if t_start < float(ta[0]) - 1e-12 * period:
        msg = f'simulation spans {t_end - ta[0]!r} s, less than {k} period(s) of {period!r} s'
        raise ConfigError(msg)
    nt = max(n_terms, min(16 * n_terms, 4096))
    if n_tail is not None:
        nt = check_int_range('n_tail', n_tail, n_terms, 10**6)
    b_all = sine_coefficients(profile, lv, nt)
    h = harmonic_errors(b_all[:n_terms], lv, T)
    win = ta >= t_start - 1e-12 * period
    tw = ta[win]
    half = np.mod(tw, period) <= lv * (1.0 + 1e-12)  # the interval [0, l] of eq. (9)
    r_ext = odd_extension(profile, lv, tw)
    e_sim, e_pred = r_ext - c[win], r_ext - response_series(h, tw)
    w_tail = np.arange(n_terms + 1, nt + 1, dtype=np.float64) * (math.pi / lv)
    t_tail, e_harm = _response(T, w_tail), harmonic_error_waveform(h, tw[half])
    tail = float(np.sum(np.abs(t_tail) * np.abs(b_all[n_terms:])))
    harm_tail = float(np.sum(np.abs(1.0 - t_tail) * np.abs(b_all[n_terms:])))
    first: float | None = None
    if abs(float(ta[0])) <= 1e-12 * period and t_end >= lv:
        sel = ta <= lv
        first = float(np.max(np.abs(evaluate_profile(profile, ta[sel]) - c[sel])))
    return SimulationComparison(
        period=period,
        t_start=t_start,
        t_end=t_end,
        measured_max_error=float(np.max(np.abs(e_sim[half]))),
        measured_max_error_full=float(np.max(np.abs(e_sim))),
        predicted_max_error=float(np.max(np.abs(e_pred[half]))),
        waveform_max_deviation=float(np.max(np.abs(e_sim - e_pred))),
        tail_estimate=tail,
        predicted_harmonic_error=float(np.max(np.abs(e_harm))),
        harmonic_tail_estimate=harm_tail,
        first_interval_max_error=first,
        n_terms=n_terms,
    )
