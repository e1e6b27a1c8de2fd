"""Sine series of an input profile on [0, l] (Han 1999: Han Jukui 1999, sections 1 and 4).

The input R(t), t in [0, l], is extended to an odd function on [-l, l] and then periodically
with period 2l; its Fourier series is a pure sine series (Han 1999 eq. (1)-(2))::

    R(t) = sum_N b_N sin(N w t),   w = pi / l,   b_N = (2/l) int_0^l R(t) sin(N w t) dt.

A profile is either a vectorised callable R(t) [rad] or sampled data (t, R) taken as
piecewise linear (:class:`SampledProfile`).  For sampled data the integrals are exact (closed
form per segment); for callables a composite Gauss-Legendre rule is used.

Convergence is honest: every partial sum vanishes at t = 0 and t = l, and is continuous, so
if R(0) != 0, R(l) != 0 or R jumps, the odd periodic extension is discontinuous, the series
does not converge uniformly (Gibbs) and sup |R - s_nu(R)| never falls below the floor
max(|R(0)|, |R(l)|, |jump| / 2).  :func:`truncation_order` then returns ``nu=None`` and says
why, instead of a number that the grid happened to accept.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from servo_ros.errors import ConfigError, check_int_range, check_positive, check_range

__all__ = [
    'BumpProfile',
    'Profile',
    'ProfileFn',
    'SampledProfile',
    'TruncationResult',
    'error_floor',
    'evaluate_profile',
    'evaluation_grid',
    'example_profile',
    'odd_extension',
    'partial_sum',
    'sine_coefficients',
    'sine_series',
    'truncation_order',
]

FloatArray = NDArray[np.float64]
ProfileFn = Callable[[FloatArray], FloatArray]

_CHUNK = 1 << 22  # largest temporary matrix [elements] built at once
_ZERO_REL = 1e-12  # endpoint values below this * Rmax count as zero (rounding of R itself)


def _readonly(values: ArrayLike) -> FloatArray:
    arr = np.array(values, dtype=np.float64, copy=True)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class SampledProfile:
    """Sampled input profile on [0, l], taken as piecewise linear between samples.

    Parameters
    ----------
    t : array_like
        Sample times [s], non-decreasing, ``t[0] = 0``, ``l = t[-1] > 0``.  A time given twice
        marks a jump (value before, value after; right-continuous), never three times.
    r : array_like
        Sample values [rad], same length as ``t``.
    """

    t: FloatArray
    r: FloatArray

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64).ravel()
        r = np.asarray(self.r, dtype=np.float64).ravel()
        if t.size < 2 or t.size != r.size or not np.all(np.isfinite(np.r_[t, r])):
            msg = f'parameter t, r: sizes {t.size}, {r.size} must be equal, >= 2, all finite'
            raise ConfigError(msg)
        dt = np.diff(t)
        if t[0] != 0.0 or t[-1] <= 0.0 or np.any(dt < 0.0):
            msg = f'parameter t: must be non-decreasing from 0 to l > 0, got [{t[0]!r}, {t[-1]!r}]'
            raise ConfigError(msg)
        if np.any((dt[:-1] == 0.0) & (dt[1:] == 0.0)):
            msg = 'parameter t: a time may appear at most twice (one jump)'
            raise ConfigError(msg)
        object.__setattr__(self, 't', _readonly(t))
        object.__setattr__(self, 'r', _readonly(r))

    @property
    def length(self) -> float:
        """Length l of the interval [s]."""
        return float(self.t[-1])

    def breakpoints(self) -> FloatArray:
        """Distinct sample times [s] (the kinks and jumps of the profile)."""
        return np.unique(self.t)

    def jumps(self) -> FloatArray:
        """Sizes [rad] of the jumps at repeated sample times (value after minus before)."""
        same = np.flatnonzero(np.diff(self.t) == 0.0)
        return np.asarray(self.r[same + 1] - self.r[same], dtype=np.float64)

    def __call__(self, x: FloatArray) -> FloatArray:
        """Evaluate the piecewise-linear profile at times ``x`` [s] in [0, l]."""
        xa = np.asarray(x, dtype=np.float64)
        slack = 1e-12 * self.length
        if xa.size and (np.min(xa) < -slack or np.max(xa) > self.length + slack):
            msg = f'sampled profile evaluated outside [0, {self.length!r}]'
            raise ConfigError(msg)
        t, r = self.t, self.r
        i = np.clip(np.searchsorted(t, xa, side='right') - 1, 0, t.size - 2)
        t0, t1 = t[i], t[i + 1]
        dt = t1 - t0
        frac = np.where(dt > 0.0, (xa - t0) / np.where(dt > 0.0, dt, 1.0), 1.0)
        return np.asarray(r[i] + frac * (r[i + 1] - r[i]), dtype=np.float64)


Profile = ProfileFn | SampledProfile


@dataclass(frozen=True)
class BumpProfile:
    """Smooth bump R(t) = A (27/4) (t/l)^2 (1 - t/l) on [0, l], peak A [rad] at t = 2l/3.

    Notes
    -----
    R(0) = R(l) = 0 and R'(0) = 0: the odd periodic extension and its slope are continuous,
    its second derivative jumps at t = 0, l, so b_N = O(N^-3) and the series converges
    uniformly.  By hand (k = N pi): b_N = -27 A (2 (-1)^N + 1) / k^3, i.e. 27 A / k^3 for odd
    N and -81 A / k^3 for even N; |b_N| <= |b_1| for all N.
    """

    amplitude: float
    l: float

    def __post_init__(self) -> None:
        check_positive('amplitude', self.amplitude)
        check_positive('l', self.l)

    def __call__(self, t: FloatArray) -> FloatArray:
        """Evaluate R(t) [rad] at times ``t`` [s]."""
        x = np.asarray(t, dtype=np.float64) / self.l
        return np.asarray(self.amplitude * 6.75 * x * x * (1.0 - x), dtype=np.float64)

    def coefficients(self, n_terms: int) -> FloatArray:
        """Closed-form sine coefficients b_1..b_n [rad] (see Notes)."""
        check_int_range('n_terms', n_terms, 1, 10**7)
        n = np.arange(1, n_terms + 1, dtype=np.float64)
        sign = np.where(n % 2 == 0, 1.0, -1.0)
        return np.asarray(-27.0 * self.amplitude * (2.0 * sign + 1.0) / (n * math.pi) ** 3)


def example_profile(*, amplitude: float = math.radians(1.0), l: float = 2.0) -> BumpProfile:
    """Input of the Han 1999 reproduction (the paper has no numerical example).

    A :class:`BumpProfile` with peak ``amplitude`` [rad] (default 1 deg) over ``l`` [s]
    (default 2 s): it starts at rest (R = R' = 0), peaks at t = 2l/3 and returns to 0 at t = l,
    so the odd extension is continuous with a continuous slope and a truncation order exists
    for every eps_r > 0.
    """
    return BumpProfile(amplitude=amplitude, l=l)


def evaluate_profile(profile: Profile, t: ArrayLike) -> FloatArray:
    """Evaluate ``profile`` at ``t`` [s] and check the result is finite and shaped like ``t``."""
    ta = np.asarray(t, dtype=np.float64)
    out = np.asarray(profile(ta), dtype=np.float64)
    if out.shape != ta.shape:
        if out.size == 1:
            out = np.full(ta.shape, float(out.reshape(-1)[0]))
        else:
            msg = f'profile returned shape {out.shape} for input shape {ta.shape}'
            raise ConfigError(msg)
    if not np.all(np.isfinite(out)):
        msg = 'profile returned non-finite values on [0, l]'
        raise ConfigError(msg)
    return out


def _check_l(profile: Profile, l: float) -> float:
    lv = check_positive('l', l)
    if isinstance(profile, SampledProfile) and abs(profile.length - lv) > 1e-12 * lv:
        msg = f'parameter l = {lv!r} must equal the last sample time {profile.length!r}'
        raise ConfigError(msg)
    return lv


def _coeffs_sampled(p: SampledProfile, n_terms: int) -> FloatArray:
    # Exact: int (c + m t) sin(kt) dt = -R(t) cos(kt)/k + m sin(kt)/k^2 per segment.
    l = p.length
    t0, t1 = p.t[:-1], p.t[1:]
    r0, r1 = p.r[:-1], p.r[1:]
    keep = t1 > t0
    t0, t1, r0, r1 = t0[keep], t1[keep], r0[keep], r1[keep]
    slope = (r1 - r0) / (t1 - t0)
    mid, half = 0.5 * (t0 + t1), 0.5 * (t1 - t0)
    gap = np.flatnonzero(r0[1:] != r1[:-1])  # jumps between consecutive segments
    n_all = np.arange(1, n_terms + 1, dtype=np.float64)
    b = np.empty(n_terms)
    step = max(1, _CHUNK // max(1, t0.size))
    for s in range(0, n_terms, step):
        k = (n_all[s : s + step] * (math.pi / l))[:, None]
        # boundary terms telescope; only the ends and the jumps remain
        ends = r0[0] * np.cos(k[:, 0] * t0[0]) - r1[-1] * np.cos(k[:, 0] * t1[-1])
        if gap.size:
            ends = ends + np.cos(k * t1[gap]) @ (r0[gap + 1] - r1[gap])
        # sin(k t1) - sin(k t0) = 2 cos(k mid) sin(k half), stable for short segments
        inner = (2.0 * np.cos(k * mid) * np.sin(k * half)) @ slope
        kk = k[:, 0]
        b[s : s + step] = (2.0 / l) * (ends / kk + inner / kk**2)
    return b


def _coeffs_quadrature(
    f: ProfileFn, l: float, n_terms: int, panels: int, nodes: int, breakpoints: Sequence[float]
) -> FloatArray:
    bp = np.asarray(breakpoints, dtype=np.float64).ravel()
    bp = bp[(bp > 0.0) & (bp < l)]
    edges = np.unique(np.concatenate([np.linspace(0.0, l, panels + 1), bp]))
    xg, wg = np.polynomial.legendre.leggauss(nodes)
    a, h = edges[:-1, None], 0.5 * np.diff(edges)[:, None]
    x = (a + h * (xg[None, :] + 1.0)).ravel()
    w = (h * wg[None, :]).ravel()
    fw = evaluate_profile(f, x) * w
    n_all = np.arange(1, n_terms + 1, dtype=np.float64)
    b = np.empty(n_terms)
    step = max(1, _CHUNK // x.size)
    for s in range(0, n_terms, step):
        k = (n_all[s : s + step] * (math.pi / l))[:, None]
        b[s : s + step] = (2.0 / l) * (np.sin(k * x[None, :]) @ fw)
    return b


def sine_coefficients(
    profile: Profile,
    l: float,
    n_terms: int,
    *,
    panels: int | None = None,
    nodes: int = 20,
    breakpoints: Sequence[float] = (),
) -> FloatArray:
    """Sine coefficients b_N = (2/l) int_0^l R sin(N pi t / l) dt [rad], N = 1..n_terms.

    Parameters
    ----------
    profile : Profile
        Vectorised callable R(t) [rad] or :class:`SampledProfile` (then ``l`` must be its last
        sample time and the integrals are exact, closed form per segment).
    l : float
        Half period of the odd extension [s]; w = pi / l [rad/s].
    n_terms : int
        Number of coefficients.
    panels : int, optional
        Callables only: Gauss-Legendre panels on [0, l]; default max(64, ceil(n_terms / 2)),
        so a panel holds at most one period of the highest harmonic, where the 20-node rule
        errs by about pi^40 / 40! ~ 1e-28 (relative).  Cost is O(n_terms^2).
    nodes : int
        Callables only: Gauss-Legendre nodes per panel.
    breakpoints : sequence of float
        Callables only: times [s] of kinks or jumps of R, used as panel edges so that the
        rule stays exact-to-rounding for piecewise-smooth R.

    Notes
    -----
    Han 1999 eq. (1)-(2); ``b[N - 1]`` is b_N.
    """
    lv = _check_l(profile, l)
    check_int_range('n_terms', n_terms, 1, 10**7)
    if isinstance(profile, SampledProfile):
        return _coeffs_sampled(profile, n_terms)
    check_int_range('nodes', nodes, 2, 200)
    npan = (
        max(64, -(-n_terms // 2))
        if panels is None
        else check_int_range('panels', panels, 1, 10**6)
    )
    return _coeffs_quadrature(profile, lv, n_terms, npan, nodes, breakpoints)


def sine_series(
    amplitudes: ArrayLike, l: float, t: ArrayLike, *, phases: ArrayLike | None = None
) -> FloatArray:
    """sum_N a_N sin(N w t + phi_N) [rad], w = pi / l [rad/s], at times ``t`` [s] (any shape).

    ``amplitudes`` a_N [rad] and ``phases`` phi_N [rad] (default 0: the partial sum s_nu(R) of
    Han 1999 eq. (10)) are indexed N = 1..len(a).
    """
    lv = check_positive('l', l)
    a = np.asarray(amplitudes, dtype=np.float64).ravel()
    ph = np.zeros_like(a) if phases is None else np.asarray(phases, dtype=np.float64).ravel()
    if ph.shape != a.shape:
        msg = f'phases has {ph.size} entries, amplitudes {a.size}: must be equal'
        raise ConfigError(msg)
    ta = np.asarray(t, dtype=np.float64)
    x = ta.ravel()
    out = np.zeros(x.size)
    step = max(1, _CHUNK // max(1, x.size))
    n_all = np.arange(1, a.size + 1, dtype=np.float64) * (math.pi / lv)
    for s in range(0, a.size, step):
        arg = x[:, None] * n_all[None, s : s + step] + ph[None, s : s + step]
        out += np.sin(arg) @ a[s : s + step]
    return out.reshape(ta.shape)


def partial_sum(b: ArrayLike, l: float, t: ArrayLike) -> FloatArray:
    """Partial sum s_nu(R)(t) = sum_{N<=nu} b_N sin(N w t) [rad], nu = len(b) (Han 1999 eq. 10)."""
    return sine_series(b, l, t)


def odd_extension(profile: Profile, l: float, t: ArrayLike) -> FloatArray:
    """Odd, 2l-periodic extension R_ext(t) [rad] of R on [0, l], for any t [s].

    Each t is reduced to tau in (-l, l]; R_ext = sign(tau) R(|tau|), so R_ext = R on (0, l],
    R_ext(0) = 0 (the midpoint value when R(0) != 0) and R_ext(l) = R(l).  Driving a
    simulation with this signal gives exactly the periodic input whose steady state the
    series describes (Han 1999 section 1).
    """
    lv = _check_l(profile, l)
    ta = np.asarray(t, dtype=np.float64)
    tau = ta - 2.0 * lv * np.ceil((ta - lv) / (2.0 * lv))
    tau = np.clip(tau, -lv, lv)
    return np.sign(tau) * evaluate_profile(profile, np.abs(tau))


def error_floor(profile: Profile, l: float) -> float:
    """Lower bound [rad] of sup_[0,l] |R - s_nu(R)| valid for every nu.

    Every s_nu is continuous with s_nu(0) = s_nu(l) = 0, so the error is at least |R(0)|,
    |R(l)| and, for sampled data, half of any jump.  For callables interior jumps cannot be
    seen and only the endpoint values enter.
    """
    lv = _check_l(profile, l)
    if isinstance(profile, SampledProfile):
        t, r = profile.t, profile.r
        pos = np.flatnonzero(np.diff(t) > 0.0)
        ends = [r[0], r[-1], r[pos[0]], r[pos[-1] + 1]]
        jumps = np.abs(profile.jumps())
        half_jump = 0.5 * float(np.max(jumps)) if jumps.size else 0.0
        return max(max(abs(float(v)) for v in ends), half_jump)
    ends_v = evaluate_profile(profile, np.array([0.0, lv]))
    return float(np.max(np.abs(ends_v)))


@dataclass(frozen=True, eq=False)
class TruncationResult:
    """Outcome of :func:`truncation_order` (Han 1999 eq. (10)/(12)); errors in [rad]."""

    nu: int | None  # smallest number of terms meeting eq. (10) on the grid, or None
    reason: str  # why nu is what it is, in particular why no nu exists
    l: float  # interval [s]
    eps_r: float  # allowed relative error
    rmax: float  # max |R| on the grid
    tolerance: float  # eps_r * rmax / 3
    n_eval: int  # terms at which sup_error is reported: nu, else nu_max
    sup_error: float  # sup_[0,l] |R - s_n(R)| on the grid, n = n_eval
    margin: float  # [s] trimmed at t = l for sup_error_interior
    sup_error_interior: float | None  # sup over [0, l - margin] at n_eval; None if margin = 0
    floor: float  # lower bound of the sup error for every nu (error_floor)
    uniform: bool  # False if the odd periodic extension is known to be discontinuous
    errors: FloatArray  # sup error for nu = 1..nu_max
    coefficients: FloatArray  # b_1..b_{nu_max}
    grid_points: int  # number of evaluation times

    def __post_init__(self) -> None:
        object.__setattr__(self, 'errors', _readonly(self.errors))
        object.__setattr__(self, 'coefficients', _readonly(self.coefficients))

    @property
    def omega(self) -> float:
        """Fundamental w = pi / l [rad/s]."""
        return math.pi / self.l

    @property
    def omega_s(self) -> float | None:
        """Effective input bandwidth w_s = nu pi / l [rad/s] (Han 1999 section 4), or None."""
        return None if self.nu is None else self.nu * math.pi / self.l


def evaluation_grid(profile: Profile, l: float, points: int) -> FloatArray:
    """Uniform grid of ``points`` times on [0, l] [s], merged with the sample times if sampled."""
    t = np.linspace(0.0, l, points)
    if isinstance(profile, SampledProfile):
        t = np.unique(np.concatenate([t, profile.breakpoints()]))
    return t


def truncation_order(
    profile: Profile,
    l: float,
    eps_r: float,
    *,
    nu_max: int = 200,
    grid: int | None = None,
    margin: float = 0.0,
) -> TruncationResult:
    """Smallest nu with max_[0,l] |R - s_nu(R)| <= eps_r Rmax / 3 (Han 1999 eq. (10), (12)).

    Parameters
    ----------
    profile, l : Profile, float
        Input R(t) [rad] on [0, l] [s].
    eps_r : float
        Allowed relative tracking error, in (0, 3).
    nu_max : int
        Largest number of terms tried.
    grid : int, optional
        Evaluation points on [0, l] (sample times are added for sampled data); default
        max(2001, 32 nu_max + 1) so the highest harmonic is resolved.  The sup is taken on
        this grid: it can only underestimate the true sup.
    margin : float
        If > 0, also report the sup error on [0, l - margin] [s] (e.g. to show that away from
        a discontinuity at t = l the series does converge).

    Returns
    -------
    TruncationResult
        ``nu = None`` with a reason when the floor of :func:`error_floor` is >= the tolerance
        (no nu exists: non-uniform convergence, Gibbs, s_nu(l) = 0) or when nu_max terms do
        not reach it.  Rmax is max |R| on the grid (exact for sampled data).
    """
    lv = _check_l(profile, l)
    eps = check_range('eps_r', eps_r, 0.0, 3.0, lo_open=True, hi_open=True)
    check_int_range('nu_max', nu_max, 1, 100_000)
    npts = max(2001, 32 * nu_max + 1) if grid is None else check_int_range('grid', grid, 3, 10**7)
    mg = check_range('margin', margin, 0.0, lv, hi_open=True)
    t = evaluation_grid(profile, lv, npts)
    r = evaluate_profile(profile, t)
    rmax = float(np.max(np.abs(r)))
    if rmax == 0.0:
        msg = 'profile is identically zero on the grid: eps_r * Rmax = 0 cannot be met'
        raise ConfigError(msg)
    tol = eps * rmax / 3.0
    b = sine_coefficients(profile, lv, nu_max)
    errors = np.empty(nu_max)
    resid = r.copy()
    w = math.pi / lv
    for n in range(nu_max):
        resid -= b[n] * np.sin((n + 1) * w * t)
        errors[n] = np.max(np.abs(resid))
    floor = error_floor(profile, lv)
    uniform = floor <= _ZERO_REL * rmax
    met = np.flatnonzero(errors <= tol)
    nu: int | None
    if floor >= tol:
        nu = None
        reason = (
            f'no nu exists: the odd periodic extension is discontinuous (R(0) = '
            f'{float(r[0]):.6g}, R(l) = {float(r[-1]):.6g}, error floor {floor:.6g} rad); '
            f'every s_nu is continuous with s_nu(0) = s_nu(l) = 0, so '
            f'sup |R - s_nu| >= {floor:.6g} > eps_r*Rmax/3 = {tol:.6g} for all nu (Gibbs, '
            'non-uniform convergence)'
        )
    elif met.size == 0:
        nu = None
        reason = (
            f'eq. (10) not met with up to nu_max = {nu_max} terms: sup error '
            f'{float(errors[-1]):.6g} > {tol:.6g} rad (slow convergence, or an undetected '
            'interior jump of a callable profile)'
        )
    else:
        nu = int(met[0]) + 1
        reason = f'smallest nu with sup |R - s_nu| = {float(errors[nu - 1]):.6g} <= {tol:.6g}'
        if not uniform:
            reason += (
                f'; the extension is discontinuous (floor {floor:.6g} rad < tolerance), the '
                'series converges non-uniformly and the result is only as good as the grid'
            )
        if npts < 8 * nu + 1:
            reason += f'; grid of {npts} points is coarse for nu = {nu}'
    n_eval = nu if nu is not None else nu_max
    interior: float | None = None
    if mg > 0.0:
        inside = t <= lv - mg
        resid_n = r - partial_sum(b[:n_eval], lv, t)
        interior = float(np.max(np.abs(resid_n[inside])))
    return TruncationResult(
        nu=nu,
        reason=reason,
        l=lv,
        eps_r=eps,
        rmax=rmax,
        tolerance=tol,
        n_eval=n_eval,
        sup_error=float(errors[n_eval - 1]),
        margin=mg,
        sup_error_interior=interior,
        floor=floor,
        uniform=bool(uniform),
        errors=errors,
        coefficients=b,
        grid_points=int(t.size),
    )
