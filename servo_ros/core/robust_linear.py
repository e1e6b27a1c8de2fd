"""The linear layer of the robustness analysis: worst-case margins over a tolerance box.

Each parameter set of the box is a sampled loop; its margins, crossover and bandwidth are
those of :func:`~servo_ros.core.analysis.analyze` (the one owner of the margins, the figures
``servo-ros design`` prints) and its stability is the spectral radius of the sampled closed
loop (:func:`~servo_ros.core.loop.discrete_closed_loop_matrix`, the real controller and plant
code).  :func:`open_loop_lti` gives the same loop as a python-control state-space model
(series of the ZOH plant, amplifier, lead stages and integral stage), used to cross-check the
poles of the worst set.

The worst case of each figure is searched on the ``2^k`` corners, then by a bounded local
optimiser (Powell) started from the worst corner.  The robust stability margin is the factor
``k*`` by which the box may grow about the nominal before a closed-loop pole leaves the unit
circle (bisection on ``k``; corners plus a short local search at each ``k``): ``k* >= 1``
means the whole box is stable.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import control
import numpy as np
import scipy.optimize
from numpy.typing import NDArray

from servo_ros.core.analysis import LoopAnalysis, analyze
from servo_ros.core.controller import integral_coefficients
from servo_ros.core.discretize import lead_stage
from servo_ros.core.loop import discrete_closed_loop_matrix
from servo_ros.core.params import DerivativeKind, LoopParams
from servo_ros.core.schema import spec
from servo_ros.core.uncertain import UncertainBox
from servo_ros.errors import ConfigError, check_int_range

__all__ = [
    'FIGURES',
    'LinearWorst',
    'StabilityMargin',
    'WorstFigure',
    'closed_loop_poles',
    'linear_worst_case',
    'open_loop_lti',
    'robust_stability_margin',
    'spectral_radius',
]

F64 = NDArray[np.float64]
Builder = Callable[[F64], LoopParams]
"""``x (k,) -> LoopParams``: the loop at one parameter set of the box."""

FIGURES: dict[str, tuple[str, int]] = {
    'phase_margin_deg': ('phase_margin_deg', +1),
    'gain_margin_db': ('gain_margin_db', +1),
    'gain_reduction_margin_db': ('gain_reduction_margin_db', +1),
    'crossover_min_rad_s': ('crossover', +1),
    'crossover_max_rad_s': ('crossover', -1),
    'bandwidth_min_rad_s': ('bandwidth', +1),
    'bandwidth_max_rad_s': ('bandwidth', -1),
    'spectral_radius': ('spectral_radius', -1),
}
"""Reported figure -> (attribute of :class:`LoopAnalysis`, +1 if worst is smallest else -1)."""

_OPTIMISED = ('phase_margin_deg', 'gain_margin_db', 'gain_reduction_margin_db', 'spectral_radius')


def open_loop_lti(params: LoopParams) -> control.StateSpace:
    """The sampled loop gain ``L`` broken at the drive, as a python-control model (dt = h).

    Series of the ZOH double integrator ``theta = Km/J ...`` (exact over a sample), the
    amplifier ``Kg`` (after allocation), the discrete lead stages (or the PD), the discrete
    integral stage (:func:`~servo_ros.core.controller.integral_coefficients`) and the optional
    one-sample computation delay; negative feedback closes it.
    """
    h = params.sample_period
    b = params.plant.km_over_j
    d = params.derivative
    out_c = [[1.0, d.td]] if d.kind is DerivativeKind.IDEAL_PD else [[1.0, 0.0]]
    blocks = [
        control.ss([[1.0, h], [0.0, 1.0]], [[0.5 * h * h * b], [h * b]], out_c, [[0.0]], dt=h),
        control.ss([], [], [], [[params.effective_kg]], dt=h),
    ]
    if d.kind is DerivativeKind.LEAD:
        st = lead_stage(
            d.lead_a, d.lead_t, h, method=params.discretization, prewarp=params.prewarp_frequency
        )
        blocks += [
            control.ss([[st.ad]], [[st.bd]], [[st.cd]], [[st.dd]], dt=h)
            for _ in range(d.lead_stages)
        ]
    ic = integral_coefficients(params)
    blocks.append(control.ss([[ic.lin_a]], [[ic.lin_b]], [[1.0]], [[ic.feedthrough]], dt=h))
    if params.computation_delay:
        blocks.append(control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt=h))
    return control.series(*blocks)


def closed_loop_poles(params: LoopParams) -> NDArray[np.complex128]:
    """Poles of the sampled closed loop ``L/(1 + L)`` from :func:`open_loop_lti` [-]."""
    poles: NDArray[np.complex128] = np.asarray(
        control.feedback(open_loop_lti(params), 1).poles(), dtype=np.complex128
    )
    return poles


def spectral_radius(params: LoopParams) -> float:
    """``max |z|`` of the sampled closed loop in its linear region (< 1: stable) [-]."""
    return float(np.max(np.abs(np.linalg.eigvals(discrete_closed_loop_matrix(params)))))


@dataclass(frozen=True)
class WorstFigure:
    """The worst value of one figure over the box and where it is reached.

    Attributes
    ----------
    value, nominal : float
        Worst value over the box and the nominal one (unit of the figure).
    set : dict
        The parameter set of the worst value ``{name: value}``.
    at_corner : bool
        Whether the worst value is a corner's (the local optimiser found nothing worse).
    """

    value: float
    nominal: float
    set: dict[str, float]
    at_corner: bool

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dictionary."""
        return {
            'value': self.value,
            'nominal': self.nominal,
            'worst_set': dict(self.set),
            'at_corner': self.at_corner,
        }


@dataclass(frozen=True)
class LinearWorst:
    """Worst case of every figure of :data:`FIGURES` over a box.

    Attributes
    ----------
    figures : dict
        ``{figure: WorstFigure}``.
    nominal : LoopAnalysis
        The nominal loop's analysis.
    corners : int
        Corners evaluated.
    evaluations : int
        Loop analyses in all (corners and the local searches).
    corner_values : dict
        ``{figure: values at every corner, in the order of UncertainBox.corners}``: the spread
        of each figure over the box's vertices (an unstable corner's margin as -inf).
    """

    figures: dict[str, WorstFigure]
    nominal: LoopAnalysis
    corners: int
    evaluations: int
    corner_values: dict[str, tuple[float, ...]]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dictionary."""
        out: dict[str, object] = {k: v.to_dict() for k, v in self.figures.items()}
        out['corners'] = self.corners
        out['evaluations'] = self.evaluations
        out['corner_values'] = {k: list(v) for k, v in self.corner_values.items()}
        return out


def _figure(a: LoopAnalysis, attr: str) -> float:
    return float(getattr(a, attr))


def _to_x(box: UncertainBox, u: F64, factor: float = 1.0) -> F64:
    """Normalised ``u`` in [-1, 1]^k to a parameter set of the box grown by ``factor``."""
    lo, hi = box.bounds(factor)
    nom = box.nominal
    out: F64 = np.where(u < 0.0, nom + u * (nom - lo), nom + u * (hi - nom))
    return out


def _to_u(box: UncertainBox, x: F64, factor: float = 1.0) -> F64:
    lo, hi = box.bounds(factor)
    nom = box.nominal
    with np.errstate(divide='ignore', invalid='ignore'):
        out: F64 = np.where(x < nom, (x - nom) / (nom - lo), (x - nom) / (hi - nom))
    return np.nan_to_num(out)


def _search(
    box: UncertainBox,
    cost: Callable[[F64], float],
    x0: F64,
    *,
    factor: float,
    maxfev: int,
) -> tuple[F64, float]:
    """Bounded Powell from ``x0``: the set with the smallest ``cost`` found and the cost."""
    best_x = [x0.copy()]
    best_c = [cost(x0)]

    def f(u: F64) -> float:
        x = _to_x(box, np.clip(u, -1.0, 1.0), factor)
        c = cost(x)
        if c < best_c[0]:
            best_x[0], best_c[0] = x.copy(), c
        return c

    k = len(box.params)
    scipy.optimize.minimize(
        f,
        _to_u(box, x0, factor),
        method='Powell',
        bounds=[(-1.0, 1.0)] * k,
        options={'maxfev': maxfev, 'xtol': 1e-3, 'ftol': 1e-6},
    )
    return best_x[0], float(best_c[0])


def linear_worst_case(box: UncertainBox, build: Builder, *, maxfev: int = 60) -> LinearWorst:
    """Worst margins, crossover, bandwidth and spectral radius over the box.

    Parameters
    ----------
    box : UncertainBox
        The tolerances.
    build : callable
        ``x -> LoopParams`` (:func:`~servo_ros.core.uncertain.loop_at`).
    maxfev : int
        Analyses per local search (0: corners only).

    Returns
    -------
    LinearWorst
        For each figure of :data:`FIGURES` the worst value and its set.  A set whose loop is
        unstable counts as a margin of -inf (phase margin -180 deg).
    """
    check_int_range('maxfev', maxfev, 0, 100_000)
    count = [0]

    def analysis(x: F64) -> LoopAnalysis:
        count[0] += 1
        return analyze(build(x))

    def value(a: LoopAnalysis, name: str) -> float:
        attr, _ = FIGURES[name]
        v = _figure(a, attr)
        if a.spectral_radius >= 1.0 and name.endswith(('_deg', '_db')):
            return -180.0 if name.endswith('_deg') else -math.inf
        return v if math.isfinite(v) or name != 'gain_margin_db' else math.inf

    nominal = analysis(box.nominal)
    corners = box.corners()
    res = [analysis(x) for x in corners]
    n_corners = int(corners.shape[0])
    corners = np.vstack([corners, box.nominal[None, :]])  # the nominal is a candidate too
    res.append(nominal)
    figures: dict[str, WorstFigure] = {}
    spread: dict[str, tuple[float, ...]] = {}
    for name, (_, sign) in FIGURES.items():
        vals = np.array([sign * value(a, name) for a in res])
        spread[name] = tuple(float(sign * v) for v in vals[:n_corners])
        i = int(np.argmin(vals))
        x_best, c_best, at_corner = corners[i], float(vals[i]), i < n_corners
        if maxfev and name in _OPTIMISED and math.isfinite(c_best):

            def cost(x: F64, name: str = name, sign: int = sign) -> float:
                return sign * value(analysis(x), name)

            x_opt, c_opt = _search(box, cost, corners[i], factor=1.0, maxfev=maxfev)
            if c_opt < c_best:
                x_best, c_best, at_corner = x_opt, c_opt, False
        figures[name] = WorstFigure(
            value=sign * c_best,
            nominal=value(nominal, name),
            set=box.as_dict(x_best),
            at_corner=at_corner,
        )
    return LinearWorst(figures, nominal, n_corners, count[0], spread)


@dataclass(frozen=True)
class StabilityMargin:
    """How far the box may grow before the sampled closed loop loses stability.

    Attributes
    ----------
    factor : float
        ``k*``: the box grown ``k*`` times about the nominal is the largest found stable [-].
    bounded : bool
        False when no instability was found before the growth limit ``factor`` itself (the
        box would leave a parameter's allowed range): ``k* >= factor``.
    worst_set : dict
        The set of largest spectral radius at the first unstable growth (or at the limit).
    worst_radius : float
        Its spectral radius [-].
    limit : float
        Largest growth keeping every parameter in its allowed range [-].
    steps : int
        Bisection steps.
    """

    factor: float
    bounded: bool
    worst_set: dict[str, float]
    worst_radius: float
    limit: float
    steps: int
    history: tuple[tuple[float, float], ...] = field(default=())

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dictionary."""
        return {
            'value': self.factor,
            'bounded': self.bounded,
            'worst_set': dict(self.worst_set),
            'worst_spectral_radius': self.worst_radius,
            'growth_limit': self.limit,
            'bisection_steps': self.steps,
        }


def growth_limit(box: UncertainBox, cap: float = 100.0) -> float:
    """Largest factor keeping the grown box inside every parameter's allowed range [-]."""
    k = cap
    for p in box.params:
        s = spec(p.name)
        down, up = p.nominal - p.lo, p.hi - p.nominal
        if s.lo is not None and down > 0:
            k = min(k, (p.nominal - s.lo) / down)
        if s.hi is not None and up > 0:
            k = min(k, (s.hi - p.nominal) / up)
    return 0.999 * k


def robust_stability_margin(
    box: UncertainBox,
    build: Builder,
    *,
    rel_tol: float = 1e-3,
    maxfev: int = 30,
    cap: float = 100.0,
) -> StabilityMargin:
    """The robust stability margin ``k*`` of the box by bisection on the growth factor.

    At a factor ``k`` the box ``nominal +- k (bound - nominal)`` is unstable when a corner,
    or the set a short local search (``maxfev`` evaluations from the worst corner) finds,
    has a closed-loop pole on or outside the unit circle.  A set that is not a valid loop
    (e.g. ``tau_pole <= tau_zero``) ends the growth like an instability, and is reported so.
    """
    limit = growth_limit(box, cap)
    steps = 0
    hist: list[tuple[float, float]] = []

    def radius(x: F64) -> float:
        try:
            return spectral_radius(build(x))
        except ConfigError:
            return math.inf

    def worst(k: float) -> tuple[float, F64]:
        corners = box.corners(k) if k > 0.0 else box.nominal[None, :]
        r = np.array([radius(x) for x in corners])
        i = int(np.argmax(r))
        x, rr = corners[i], float(r[i])
        if rr < 1.0 and maxfev:
            x, neg = _search(box, lambda y: -radius(y), x, factor=k, maxfev=maxfev)
            rr = -neg
        hist.append((k, rr))
        return rr, x

    r0, x0 = worst(0.0)
    if r0 >= 1.0:
        return StabilityMargin(0.0, True, box.as_dict(x0), r0, limit, 0, tuple(hist))
    lo, hi = 0.0, 1.0
    r_hi, x_hi = worst(min(hi, limit))
    while r_hi < 1.0 and hi < limit:
        lo, hi = hi, min(2.0 * hi, limit)
        r_hi, x_hi = worst(hi)
    if r_hi < 1.0:
        return StabilityMargin(limit, False, box.as_dict(x_hi), r_hi, limit, 0, tuple(hist))
    while hi - lo > rel_tol * hi:
        steps += 1
        mid = 0.5 * (lo + hi)
        r, x = worst(mid)
        if r < 1.0:
            lo = mid
        else:
            hi, r_hi, x_hi = mid, r, x
    return StabilityMargin(lo, True, box.as_dict(x_hi), r_hi, limit, steps, tuple(hist))
