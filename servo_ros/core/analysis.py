"""Frequency-domain and pole analysis of the loop: margins, bandwidths, poles.

Two views are offered: the continuous loop (ideal blocks, no sampling) and the sampled loop
evaluated exactly at ``z = exp(j w h)`` (ZOH plant, discrete controller, optional
computation delay).  The design and the report use the sampled one: it is what runs.

The continuous loop is a python-control transfer function (:func:`continuous_loop`): its
response, margins (``control.stability_margins``) and -3 dB bandwidth (``control.bandwidth``)
come from python-control.  The sampled loop is evaluated here, block by block, because
python-control cannot do it to the precision the design needs: ``stability_margins`` works on
the polynomials of the discrete loop, whose double root at ``z = 1`` (the held double
integrator) loses ``eps/(w h)^2`` relative, and for the default loop it falls back to
interpolated frequency data with dozens of spurious phase crossings and a phase margin
0.02 deg off; ``bandwidth`` evaluates a discrete system at ``z = j w``; and its
state-space frequency response, accurate to 1e-13, takes seconds on the analysis grid.
The double-ten bandwidth (Zhang 2001) has no python-control counterpart.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from servo_ros.core.controller import integral_coefficients
from servo_ros.core.discretize import lead_stage
from servo_ros.core.loop import LoopModel, discrete_closed_loop_matrix
from servo_ros.core.params import DerivativeKind, IntegralForm, LoopParams
from servo_ros.errors import DesignError

if TYPE_CHECKING:
    import control

__all__ = [
    'LoopAnalysis',
    'analyze',
    'closed_loop_response',
    'continuous_loop',
    'open_loop_response',
]

F64 = NDArray[np.float64]
C128 = NDArray[np.complex128]


def continuous_loop(params: LoopParams) -> control.TransferFunction:
    """The continuous loop gain ``L(s) = (Km/J) Kg G(s) D(s) / s^2`` (Wang 1979, Fig. 1).

    ``G(s)`` is the integral correction, ``200 (0.22 s + 1)/(22 s + 1)`` (Wang 1979, eq. (5))
    or its R3-neglected form ``2 + 1/(R1 C s)`` (eq. (4)); ``D(s)`` the ideal PD ``1 + Td s``
    or the n identical lead stages ``((1 + a T s)/(1 + T s))^n`` (Zhang 2001, Theorem 1).

    Returns
    -------
    control.TransferFunction
        ``L(s)`` [dimensionless], negative-feedback convention.
    """
    import control  # here, not at the top: it takes seconds to import, and the nodes need none

    s = control.tf('s')
    ip = params.effective_integral
    if ip.form is IntegralForm.FULL:
        g = ip.gain * (ip.tau_zero * s + 1.0) / (ip.tau_pole * s + 1.0)
    else:
        g = ip.feedthrough + 1.0 / (ip.r1c * s)
    d = params.derivative
    if d.kind is DerivativeKind.IDEAL_PD:
        dd = 1.0 + d.td * s
    else:
        dd = ((1.0 + d.lead_a * d.lead_t * s) / (1.0 + d.lead_t * s)) ** d.lead_stages
    out: control.TransferFunction = params.plant.km_over_j * params.effective_kg * g * dd / s**2
    return out


def open_loop_response(params: LoopParams, w: F64, *, sampled: bool = True) -> C128:
    """Loop gain ``L`` broken at the drive, negative-feedback convention.

    Parameters
    ----------
    params : LoopParams
        The loop.
    w : ndarray
        Frequencies [rad/s] (below the Nyquist frequency when ``sampled``).
    sampled : bool
        Exact sampled loop at ``z = exp(j w h)``; otherwise the continuous loop.

    Returns
    -------
    ndarray of complex
        ``L(jw)`` [dimensionless].
    """
    w = np.asarray(w, dtype=np.float64)
    if not sampled:
        return np.asarray(continuous_loop(params)(1j * w), dtype=np.complex128).reshape(w.shape)
    b = params.plant.km_over_j
    kg = params.effective_kg
    d = params.derivative
    h = params.sample_period
    z = np.exp(1j * w * h)
    ic = integral_coefficients(params)
    g = ic.feedthrough + ic.lin_b / (z - ic.lin_a)
    p_theta = b * h * h * (z + 1.0) / (2.0 * (z - 1.0) ** 2)
    p_omega = b * h / (z - 1.0)
    if d.kind is DerivativeKind.IDEAL_PD:
        path = p_theta + d.td * p_omega
    else:
        st = lead_stage(
            d.lead_a, d.lead_t, h, method=params.discretization, prewarp=params.prewarp_frequency
        )
        stage = st.cd * st.bd / (z - st.ad) + st.dd
        path = stage**d.lead_stages * p_theta
    out = np.asarray(kg * g * path, dtype=np.complex128)
    if params.computation_delay:
        out = out / z
    return out


def closed_loop_response(params: LoopParams, w: F64, *, sampled: bool = True) -> C128:
    """Reference-to-angle response ``T = L/(1 + L)`` [dimensionless]."""
    L = open_loop_response(params, w, sampled=sampled)
    out: C128 = L / (1.0 + L)
    return out


@dataclass(frozen=True)
class LoopAnalysis:
    """Margins, bandwidths and poles of a loop.

    Attributes
    ----------
    crossover : float
        Gain crossover ``|L| = 1`` [rad/s].
    phase_margin_deg : float
        Phase margin at the crossover [deg].
    gain_margin_db : float
        Upper gain margin at the phase crossing above the crossover [dB] (inf if none).
    gain_reduction_margin_db : float
        Low-frequency gain-reduction margin of the conditionally stable loop: how far the
        gain may drop before the phase crossing below the crossover destabilises it [dB].
    phase_crossover_low, phase_crossover_high : float
        Frequencies of those phase crossings [rad/s] (nan if none).
    bandwidth : float
        Closed-loop -3 dB bandwidth [rad/s].
    double_ten_bandwidth : float
        Largest frequency up to which ``| |T| - 1 | <= 10 %`` and ``|arg T| <= 10 deg`` [rad/s].
    resonance_db : float
        Closed-loop peak ``max |T|`` [dB].
    poles_continuous : tuple of complex
        Eigenvalues of the continuous linear closed loop [1/s].
    poles_discrete : tuple of complex
        Eigenvalues of the sampled linear closed loop [-].
    spectral_radius : float
        ``max |z|`` of the sampled loop (< 1 is stable).
    sampled : bool
        Whether the frequency figures are for the sampled loop.
    """

    crossover: float
    phase_margin_deg: float
    gain_margin_db: float
    gain_reduction_margin_db: float
    phase_crossover_low: float
    phase_crossover_high: float
    bandwidth: float
    double_ten_bandwidth: float
    resonance_db: float
    poles_continuous: tuple[complex, ...]
    poles_discrete: tuple[complex, ...]
    spectral_radius: float
    sampled: bool

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dictionary (complex numbers as ``[re, im]``)."""
        d = asdict(self)
        for k in ('poles_continuous', 'poles_discrete'):
            d[k] = [[float(p.real), float(p.imag)] for p in getattr(self, k)]
        return d


def _grid(params: LoopParams, sampled: bool) -> F64:
    hi = 0.999 * math.pi / params.sample_period if sampled else 1e5
    return np.geomspace(1e-3, hi, 40000)


def _refine(f: object, lo: float, hi: float) -> float:
    return float(brentq(f, lo, hi, xtol=1e-12, rtol=1e-13))


_Margins = tuple[float, float, float, float, float, float]
"""crossover, phase margin [deg], gain margin [dB], gain-reduction margin [dB], w_lo, w_hi."""


def _margins_continuous(params: LoopParams) -> _Margins:
    """Margins of the continuous loop from ``control.stability_margins`` (polynomial method).

    The crossover is the last ``|L| = 1`` crossing; of the phase crossings on the negative
    real axis (``w > 0``: the double integrator puts ``L(0)`` at ``-inf``) the last below the
    crossover sets the gain-reduction margin and the first above it the upper gain margin.
    """
    import control

    L = continuous_loop(params)
    gm, pm, _sm, w180, wgc, _wms = (
        np.atleast_1d(np.asarray(x, dtype=np.float64))
        for x in control.stability_margins(L, returnall=True)
    )
    if wgc.size == 0:
        msg = 'analyze: the continuous loop gain never crosses |L| = 1'
        raise DesignError(msg)
    i = int(np.argmax(wgc))
    wc, pm_c = float(wgc[i]), float(pm[i])
    keep = w180 > 0.0
    w180, gm = w180[keep], gm[keep]
    lo, hi = w180 < wc, w180 > wc
    w_lo, grm = math.nan, math.inf
    if np.any(lo):
        j = int(np.argmax(np.where(lo, w180, -np.inf)))
        w_lo, grm = float(w180[j]), -20.0 * math.log10(float(gm[j]))
    w_hi, gmu = math.nan, math.inf
    if np.any(hi):
        j = int(np.argmin(np.where(hi, w180, np.inf)))
        w_hi, gmu = float(w180[j]), 20.0 * math.log10(float(gm[j]))
    return wc, pm_c, gmu, grm, w_lo, w_hi


def _margins_sampled(params: LoopParams, w: F64, L: C128) -> _Margins:
    """Margins of the sampled loop on the grid ``w``, refined with Brent's method.

    Phase crossings are located on the unwrapped phase of ``L`` where it crosses ``-180 deg``
    (mod 360).  Hand-written: see the module docstring for why not python-control.
    """
    mag = np.abs(L)
    ph = np.unwrap(np.angle(L))

    def resp(x: float) -> np.complex128:
        out: np.complex128 = open_loop_response(params, np.array([x]))[0]
        return out

    def lmag(x: float) -> float:
        return float(np.log(np.abs(resp(x))))

    idx = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    i_c = int(idx[-1]) if idx.size else int(np.argmin(np.abs(np.log(mag))))
    wc = _refine(lmag, float(w[i_c]), float(w[i_c + 1])) if idx.size else float(w[i_c])
    l_c = complex(resp(wc))
    pm = math.degrees(math.atan2(l_c.imag, l_c.real)) + 180.0
    pm = (pm + 180.0) % 360.0 - 180.0

    # phase crossings of -180 deg (mod 360)
    k = np.floor((ph + math.pi) / (2.0 * math.pi))
    cross = np.nonzero(np.diff(k) != 0)[0]

    def phase_err(x: float, kk: float) -> float:
        val = resp(x)
        p = float(np.interp(x, w, ph))
        exact = float(np.angle(val)) + 2.0 * math.pi * round(
            (p - float(np.angle(val))) / (2 * math.pi)
        )
        return exact + math.pi - 2.0 * math.pi * kk

    low = [(i, float(k[i + 1] if k[i + 1] > k[i] else k[i])) for i in cross if w[i] < wc]
    high = [(i, float(k[i + 1] if k[i + 1] > k[i] else k[i])) for i in cross if w[i] > wc]
    w_lo = math.nan
    grm = math.inf
    if low:
        i, kk = low[-1]
        try:
            w_lo = _refine(lambda x: phase_err(x, kk), float(w[i]), float(w[i + 1]))
        except ValueError:
            w_lo = float(w[i])
        grm = 20.0 * math.log10(float(np.abs(resp(w_lo))))
    w_hi = math.nan
    gm = math.inf
    if high:
        i, kk = high[0]
        try:
            w_hi = _refine(lambda x: phase_err(x, kk), float(w[i]), float(w[i + 1]))
        except ValueError:
            w_hi = float(w[i])
        gm = -20.0 * math.log10(float(np.abs(resp(w_hi))))
    return wc, pm, gm, grm, w_lo, w_hi


def _bandwidth_sampled(params: LoopParams, w: F64, tmag: F64) -> float:
    """First frequency above the peak of ``|T|`` where it falls to ``1/sqrt(2)`` [rad/s]."""
    i_bw = np.nonzero(tmag < 1.0 / math.sqrt(2.0))[0]
    i_bw = i_bw[w[i_bw] > w[int(np.argmax(tmag))]] if i_bw.size else i_bw
    if not i_bw.size:
        return math.inf
    j = int(i_bw[0])

    def tm(x: float) -> float:
        v = closed_loop_response(params, np.array([x]))[0]
        return float(np.abs(v)) - 1.0 / math.sqrt(2.0)

    return _refine(tm, float(w[j - 1]), float(w[j]))


def analyze(params: LoopParams, *, sampled: bool = True) -> LoopAnalysis:
    """Analyse the loop in the frequency domain and by its poles.

    Parameters
    ----------
    params : LoopParams
        The loop.
    sampled : bool
        The sampled loop (margins and bandwidths refined here with Brent's method) or the
        continuous one (margins and -3 dB bandwidth from python-control).

    Notes
    -----
    The -3 dB bandwidth is where ``|T|`` falls to ``1/sqrt(2)`` (-3.01 dB) above its peak; the
    double-ten bandwidth (Zhang 2001) is refined with Brent's method from the grid in both
    views; the resonance peak is the largest ``|T|`` on the 40000-point grid.
    """
    w = _grid(params, sampled)
    L = open_loop_response(params, w, sampled=sampled)
    T = L / (1.0 + L)
    tmag = np.abs(T)
    if sampled:
        wc, pm, gm, grm, w_lo, w_hi = _margins_sampled(params, w, L)
        bw = _bandwidth_sampled(params, w, tmag)
    else:
        import control

        wc, pm, gm, grm, w_lo, w_hi = _margins_continuous(params)
        tc = control.feedback(continuous_loop(params), 1)
        bw = float(control.bandwidth(tc, dbdrop=20.0 * math.log10(1.0 / math.sqrt(2.0))))
    ok = (np.abs(tmag - 1.0) <= 0.1) & (np.abs(np.angle(T)) <= math.radians(10.0))
    bad = np.nonzero(~ok)[0]
    if bad.size == 0:
        dt = float(w[-1])
    elif bad[0] == 0:
        dt = 0.0
    else:
        j = int(bad[0])

        def ten(x: float) -> float:
            v = closed_loop_response(params, np.array([x]), sampled=sampled)[0]
            return max(
                float(abs(abs(v) - 1.0)) - 0.1, abs(float(np.angle(v))) - math.radians(10.0)
            )

        dt = _refine(ten, float(w[j - 1]), float(w[j]))
    A = LoopModel(params).linear_matrix()
    pc = np.linalg.eigvals(A)
    pd = np.linalg.eigvals(discrete_closed_loop_matrix(params))
    pc = pc[np.lexsort((pc.imag, pc.real))]
    pd = pd[np.lexsort((pd.imag, -np.abs(pd)))]
    return LoopAnalysis(
        crossover=wc,
        phase_margin_deg=pm,
        gain_margin_db=gm,
        gain_reduction_margin_db=grm,
        phase_crossover_low=w_lo,
        phase_crossover_high=w_hi,
        bandwidth=bw,
        double_ten_bandwidth=dt,
        resonance_db=20.0 * math.log10(float(np.max(tmag))),
        poles_continuous=tuple(complex(x) for x in pc),
        poles_discrete=tuple(complex(x) for x in pd),
        spectral_radius=float(np.max(np.abs(pd))),
        sampled=sampled,
    )
