"""Optimal multi-stage lead compensation (Zhang et al. 2001: Zhang, Yao, Meng 2001).

n stages (1 + aTs)/(1 + Ts) centred on the crossover omega_m add phi0 there (eq. (2)).
Theorem 1: for fixed n, n identical stages give the least magnitude rise at a frequency of
concern; Theorem 2: that rise strictly decreases with n; eq. (10) prices each stage.

All frequencies are in [rad/s]; only the ratio omega/omega_m enters the rise, so the paper's
Hz figures (40 Hz, 120 Hz) give the same ratio 3 in any unit.

OCR notes on the seed text: ``omega_m = 1/sqrt(aT)`` and ``1/(sqrt(a_i omega_m))`` in eq. (2)
are garbled forms of 1/(T sqrt(a)) and 1/(sqrt(a_i) omega_m); eq. (8) is garbled and means
A(omega_m) = 20 log10(sqrt((1+sin)/(1-sin)))^n = 10 n log10 a; "omega = 3 omega_0" in the
application is a typo for 3 omega_m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import reduce
from typing import Literal

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray
from scipy.optimize import minimize

from servo_ros.errors import ConfigError, check_int_range, check_positive, check_range

# fmt: off
__all__ = [
    'DEFAULT_WEIGHT_DB', 'EQ11_N', 'EQ11_OMEGA_M_HZ', 'EQ11_PHI0_DEG', 'FIG2_N_OPT',
    'FIG2_OMEGA0_HZ', 'FIG2_OMEGA_M_HZ', 'FIG2_PHI0_DEG', 'FIG2_STEP_GAIN_DB', 'PRINTED_EQ11',
    'CostVariant', 'Eq11Check', 'LeadDesign', 'LeadStage', 'OrderResult', 'Theorem1Check',
    'Theorem2Check', 'cost_index', 'cost_index_cascade', 'default_concern_frequency',
    'identical_stages', 'magnitude_rise_db', 'min_order', 'optimal_order',
    'reproduce_eq11', 'reproduce_fig2', 'stage_from_center', 'stage_ratio', 'verify_theorem1',
    'verify_theorem2'
]
# fmt: on

CostVariant = Literal['printed', 'cascade']

DEFAULT_WEIGHT_DB = 1.5  # weight per stage [dB], Zhang et al. 2001 eq. (10)
FIG2_OMEGA_M_HZ = 40.0  # Zhang et al. 2001 Fig. 2
FIG2_OMEGA0_HZ = 120.0  # Zhang et al. 2001 Fig. 2
FIG2_PHI0_DEG = 120.0  # Zhang et al. 2001 Fig. 2
FIG2_N_OPT = 5  # Zhang et al. 2001 Fig. 2(a): J is least at n = 5
FIG2_STEP_GAIN_DB = 0.3  # Zhang et al. 2001 Fig. 2(b): for n >= 5 each extra stage gains < 0.3 dB
EQ11_PHI0_DEG = 108.0  # Zhang et al. 2001 application text
EQ11_OMEGA_M_HZ = 40.0  # Zhang et al. 2001 application text (crossover)
EQ11_N = 5  # Zhang et al. 2001 application text and eq. (11)
PRINTED_EQ11 = (
    0.0057,
    0.0027,
)  # (aT, T) [s] printed in Zhang et al. 2001 eq. (11), 2 significant figures

_HALF_PI = 0.5 * math.pi
_TWO_PI = 2.0 * math.pi
_N_LIMIT = 10_000
_DB_PER_NEPER_POWER = 10.0 / math.log(10.0)  # 10 log10(x) = this * ln(x)


@dataclass(frozen=True)
class LeadStage:
    """One lead stage G(s) = (1 + aTs)/(1 + Ts) (Zhang et al. 2001 eq. (1)).

    a > 1 [-], T > 0 [s].
    """

    a: float
    T: float

    def __post_init__(self) -> None:
        check_range('a', self.a, 1.0, math.inf, lo_open=True, hi_open=True)
        check_positive('T', self.T)

    @property
    def aT(self) -> float:
        """Zero time constant aT [s]."""
        return self.a * self.T

    @property
    def omega_m(self) -> float:
        """Centre frequency 1/(T sqrt(a)) [rad/s], where the phase lead is largest."""
        return 1.0 / (self.T * math.sqrt(self.a))

    @property
    def phi_m(self) -> float:
        """Largest phase lead arcsin((a-1)/(a+1)) [rad], reached at ``omega_m``."""
        return math.asin((self.a - 1.0) / (self.a + 1.0))

    @property
    def num(self) -> tuple[float, ...]:
        """Numerator coefficients (aT, 1), highest power of s first."""
        return (self.aT, 1.0)

    @property
    def den(self) -> tuple[float, ...]:
        """Denominator coefficients (T, 1), highest power of s first."""
        return (self.T, 1.0)

    def frequency_response(self, w: npt.ArrayLike) -> NDArray[np.complex128]:
        """G(jw) at angular frequencies ``w`` [rad/s] (shape kept)."""
        wv = np.asarray(w, dtype=np.float64)
        return np.asarray((1.0 + 1j * self.aT * wv) / (1.0 + 1j * self.T * wv), np.complex128)


def _polyprod(polys: list[tuple[float, ...]]) -> tuple[float, ...]:
    return tuple(float(c) for c in reduce(np.polymul, [np.asarray(p) for p in polys]))


@dataclass(frozen=True)
class LeadDesign:
    """Stages in series, all centred on ``omega_m`` [rad/s], adding ``phi0`` [rad] there.

    ``phi0`` must equal the sum of the stages' phi_m (within 1e-9 rad) and ``omega_m`` every
    stage's centre (within rel 1e-9), so the fields cannot disagree with the stages.
    """

    stages: tuple[LeadStage, ...]
    phi0: float
    omega_m: float

    def __post_init__(self) -> None:
        if not self.stages or not all(isinstance(s, LeadStage) for s in self.stages):
            msg = f"parameter 'stages' = {self.stages!r} must be a non-empty tuple of LeadStage"
            raise ConfigError(msg)
        check_positive('omega_m', self.omega_m)
        check_range('phi0', self.phi0, 0.0, self.n * _HALF_PI, lo_open=True, hi_open=True)
        total = sum(s.phi_m for s in self.stages)
        centres = [s.omega_m for s in self.stages]
        if not all(math.isclose(w, self.omega_m, rel_tol=1e-9) for w in centres):
            msg = f"parameter 'omega_m' = {self.omega_m!r} must equal the stage centres {centres}"
            raise ConfigError(msg)
        if not math.isclose(total, self.phi0, rel_tol=0.0, abs_tol=1e-9):
            msg = f"parameter 'phi0' = {self.phi0!r} must equal the stages' total lead {total!r}"
            raise ConfigError(msg)

    @property
    def n(self) -> int:
        """Number of stages."""
        return len(self.stages)

    @property
    def num(self) -> tuple[float, ...]:
        """Numerator of the whole cascade, highest power of s first."""
        return _polyprod([s.num for s in self.stages])

    @property
    def den(self) -> tuple[float, ...]:
        """Denominator of the whole cascade, highest power of s first."""
        return _polyprod([s.den for s in self.stages])

    def frequency_response(self, w: npt.ArrayLike) -> NDArray[np.complex128]:
        """Product of the stages' G(jw) at ``w`` [rad/s]."""
        responses = [s.frequency_response(w) for s in self.stages]
        return np.asarray(np.prod(responses, axis=0), np.complex128)

    def magnitude_db(self, w: npt.ArrayLike) -> NDArray[np.float64]:
        """Cascade magnitude 20 log10 |G(jw)| [dB]."""
        return np.asarray(20.0 * np.log10(np.abs(self.frequency_response(w))), np.float64)

    def phase_rad(self, w: npt.ArrayLike) -> NDArray[np.float64]:
        """Cascade phase [rad], summed per stage (no wrapping; each stage is in (0, pi/2))."""
        phases = [np.angle(s.frequency_response(w)) for s in self.stages]
        return np.asarray(np.sum(phases, axis=0), np.float64)


def stage_ratio(phi_stage: float) -> float:
    """Ratio a = (1 + sin phi)/(1 - sin phi) [-] for a lead ``phi_stage`` in (0, pi/2) [rad].

    Notes
    -----
    Zhang et al. 2001 Theorem 1; the inverse of phi_m = arcsin((a-1)/(a+1)).
    """
    p = check_range('phi_stage', phi_stage, 0.0, _HALF_PI, lo_open=True, hi_open=True)
    s = math.sin(p)
    return (1.0 + s) / (1.0 - s)


def stage_from_center(a: float, omega_m: float) -> LeadStage:
    """Stage of ratio ``a`` [-] centred on ``omega_m`` [rad/s], T = 1/(sqrt(a) omega_m) [s].

    Notes
    -----
    Zhang et al. 2001 eq. (2): G_i(s) = (1 + sqrt(a_i) s/omega_m)/(1 + s/(sqrt(a_i) omega_m)).
    """
    check_range('a', a, 1.0, math.inf, lo_open=True, hi_open=True)
    w = check_positive('omega_m', omega_m)
    return LeadStage(a=float(a), T=1.0 / (math.sqrt(a) * w))


def min_order(phi0: float) -> int:
    """Smallest n with phi0/n < pi/2 for a total lead ``phi0`` [rad] > 0."""
    p = check_positive('phi0', phi0)
    return math.floor(p / _HALF_PI) + 1


def _check_order(phi0: float, n: int) -> tuple[float, int]:
    p = check_positive('phi0', phi0)
    k = check_int_range('n', n, 1, _N_LIMIT)
    if p / k >= _HALF_PI:
        msg = (
            f"parameter 'phi0' = {p!r} rad with 'n' = {k} gives phi0/n = {p / k!r} rad: "
            f'out of range, each stage must lead in (0, pi/2) rad, so n >= {min_order(p)}'
        )
        raise ConfigError(msg)
    return p, k


def identical_stages(phi0: float, omega_m: float, n: int) -> LeadDesign:
    """Optimal n-stage lead: n equal stages leading phi0/n [rad] each at ``omega_m`` [rad/s].

    Notes
    -----
    Zhang et al. 2001 Theorem 1 and eq. (2): a_i = (1 + sin(phi0/n))/(1 - sin(phi0/n)); phi0/n must
    lie in (0, pi/2), i.e. n >= :func:`min_order` (phi0).
    """
    p, k = _check_order(phi0, n)
    stage = stage_from_center(stage_ratio(p / k), omega_m)
    return LeadDesign(stages=(stage,) * k, phi0=p, omega_m=float(omega_m))


def _rise_db(a: NDArray[np.float64], c: float) -> NDArray[np.float64]:
    """10 log10((1 + a c)/(1 + c/a)) elementwise [dB]; c = (omega/omega_m)^2."""
    return np.asarray(_DB_PER_NEPER_POWER * np.log((1.0 + a * c) / (1.0 + c / a)), np.float64)


def _ratio_sq(omega_m: float, omega: float) -> float:
    return (check_positive('omega', omega) / check_positive('omega_m', omega_m)) ** 2


def magnitude_rise_db(a_values: npt.ArrayLike, omega_m: float, omega: float) -> float:
    """Rise A(omega) = sum_i 20 log10 |G_i(j omega)| [dB] of stages a_i > 1 [-] (eq. (2)).

    Notes
    -----
    A_i(omega) = 20 log10 sqrt((1 + a_i c)/(1 + c/a_i)), c = (omega/omega_m)^2, from the proof
    of Zhang et al. 2001 Theorem 1.
    """
    a = np.atleast_1d(np.asarray(a_values, dtype=np.float64))
    if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)) or np.any(a <= 1.0):
        msg = f"parameter 'a_values' = {a_values!r} is out of range: need ratios in (1, inf)"
        raise ConfigError(msg)
    return float(np.sum(_rise_db(a, _ratio_sq(omega_m, omega))))


def cost_index(
    n: int, omega: float, *, phi0: float, omega_m: float, weight_db: float = DEFAULT_WEIGHT_DB
) -> float:
    """Order index J(n, omega) exactly as printed [dB].

    J = 20 log10 sqrt((a omega_m^2 + a^2 omega^2)/(a omega_m^2 + omega^2)) + weight_db n,
    a = (1 + sin(phi0/n))/(1 - sin(phi0/n)).  ``omega``, ``omega_m`` in [rad/s], ``phi0``
    in [rad].

    Notes
    -----
    Zhang et al. 2001 eq. (10).  Its first term is the magnitude of ONE stage at omega (the text
    says so: "the first term is the magnitude of a single stage"), not the cascade's rise; see
    :func:`cost_index_cascade` for the latter.
    """
    p, k = _check_order(phi0, n)
    w = check_positive('omega', omega)
    wm = check_positive('omega_m', omega_m)
    a = stage_ratio(p / k)
    first = 20.0 * math.log10(math.sqrt((a * wm**2 + a**2 * w**2) / (a * wm**2 + w**2)))
    return first + check_range('weight_db', weight_db, 0.0, math.inf, hi_open=True) * k


def cost_index_cascade(
    n: int, omega: float, *, phi0: float, omega_m: float, weight_db: float = DEFAULT_WEIGHT_DB
) -> float:
    """Variant of J with the whole cascade's rise: A(omega) + weight_db n [dB].

    Notes
    -----
    n times the first term of Zhang et al. 2001 eq. (10): the rise that Definition 1 and Theorem 2
    are about.
    """
    d = identical_stages(phi0, omega_m, n)
    a = np.array([s.a for s in d.stages])
    return (
        magnitude_rise_db(a, omega_m, omega)
        + check_range('weight_db', weight_db, 0.0, math.inf, hi_open=True) * d.n
    )


def default_concern_frequency(omega_m: float) -> float:
    """Frequency of concern 3 omega_m [rad/s], no resonance (Zhang et al. 2001, Sec. 3)."""
    return 3.0 * check_positive('omega_m', omega_m)


def _decrements(r: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(r[i] - r[i + 1] for i in range(len(r) - 1))


@dataclass(frozen=True)
class OrderResult:
    """Eq. (10) evaluated for n = n_min..n_max (Zhang et al. 2001 Fig. 2(a), (b)).

    ``cost`` [dB] is J per n, ``rise_db`` [dB] the identical-stage cascade rise A(omega)
    per n, ``n_opt`` the n of least J (the smallest such n on ties).
    """

    phi0: float
    omega_m: float
    omega: float
    weight_db: float
    variant: CostVariant
    n_values: tuple[int, ...]
    cost: tuple[float, ...]
    rise_db: tuple[float, ...]
    n_opt: int

    def __post_init__(self) -> None:
        same = len(self.n_values) == len(self.cost) == len(self.rise_db) >= 1
        if not same or self.n_opt not in self.n_values:
            msg = f"OrderResult: 'n_opt' = {self.n_opt} must be in equally long non-empty tables"
            raise ConfigError(msg)

    @property
    def ratio(self) -> float:
        """omega/omega_m [-], the only frequency information the result depends on."""
        return self.omega / self.omega_m

    @property
    def table(self) -> tuple[tuple[int, float, float], ...]:
        """Rows (n, J [dB], A [dB])."""
        return tuple(zip(self.n_values, self.cost, self.rise_db, strict=True))

    @property
    def decrements_db(self) -> tuple[float, ...]:
        """A(n) - A(n+1) [dB] for consecutive n: the gain of one more stage."""
        return _decrements(self.rise_db)

    @property
    def at_boundary(self) -> bool:
        """True if n_opt is the last n evaluated (the minimum may lie beyond n_max)."""
        return self.n_opt == self.n_values[-1]

    def gain_beyond(self, n: int) -> float:
        """Largest A(k) - A(k+1) [dB] over the steps k -> k+1 with k >= ``n``."""
        steps = [d for k, d in zip(self.n_values, self.decrements_db, strict=False) if k >= n]
        if not steps:
            msg = f"parameter 'n' = {n} is out of range: allowed < {self.n_values[-1]}"
            raise ConfigError(msg)
        return max(steps)


def optimal_order(
    phi0: float,
    omega_m: float,
    omega: float,
    *,
    n_max: int = 20,
    weight_db: float = DEFAULT_WEIGHT_DB,
    variant: CostVariant = 'printed',
) -> OrderResult:
    """Minimise J(n, omega) over n = min_order(phi0)..n_max (Zhang et al. 2001 eq. (10)).

    ``phi0`` [rad]; ``omega_m``, ``omega`` [rad/s]; ``weight_db`` [dB per stage] >= 0;
    ``variant`` 'printed' uses :func:`cost_index`, 'cascade' :func:`cost_index_cascade`.
    """
    n_min = min_order(phi0)
    n_hi = check_int_range('n_max', n_max, n_min, _N_LIMIT)
    if variant not in ('printed', 'cascade'):
        msg = f"parameter 'variant' = {variant!r} is out of range: allowed 'printed', 'cascade'"
        raise ConfigError(msg)
    fn = cost_index if variant == 'printed' else cost_index_cascade
    ns = tuple(range(n_min, n_hi + 1))
    cost = tuple(fn(k, omega, phi0=phi0, omega_m=omega_m, weight_db=weight_db) for k in ns)
    rise = tuple(_identical_rise(phi0, omega_m, omega, k) for k in ns)
    n_opt = ns[int(np.argmin(cost))]
    return OrderResult(
        float(phi0), float(omega_m), float(omega), float(weight_db), variant, ns, cost, rise, n_opt
    )


def reproduce_fig2(variant: CostVariant = 'printed', *, n_max: int = 20) -> OrderResult:
    """Zhang et al. 2001 Fig. 2: omega_m = 40 Hz, omega0 = 120 Hz, phi0 = 120 deg (ratio 3)."""
    wm, w0 = _TWO_PI * FIG2_OMEGA_M_HZ, _TWO_PI * FIG2_OMEGA0_HZ
    return optimal_order(math.radians(FIG2_PHI0_DEG), wm, w0, n_max=n_max, variant=variant)


def _identical_rise(phi0: float, omega_m: float, omega: float, n: int) -> float:
    d = identical_stages(phi0, omega_m, n)
    return magnitude_rise_db(np.array([s.a for s in d.stages]), omega_m, omega)


def _ratio_of(phi: NDArray[np.float64]) -> NDArray[np.float64]:
    """(1 + sin)/(1 - sin) as tan^2(pi/4 + phi/2): finite and accurate up to pi/2."""
    return np.asarray(np.tan(0.25 * math.pi + 0.5 * phi) ** 2, np.float64)


def _split_rise(phi: NDArray[np.float64], c: float) -> NDArray[np.float64]:
    """Cascade rise [dB] of splits ``phi`` (last axis = stages) at c = (omega/omega_m)^2."""
    return np.asarray(np.sum(_rise_db(_ratio_of(phi), c), axis=-1), np.float64)


def _split_rise_grad(phi: NDArray[np.float64], c: float) -> NDArray[np.float64]:
    """d(rise)/d(phi_i) [dB/rad]: 10/ln10 * 2c sec(phi) (a/(1 + c a) + 1/(a + c))."""
    a = _ratio_of(phi)
    g = 2.0 * c / np.cos(phi) * (a / (1.0 + c * a) + 1.0 / (a + c))
    return np.asarray(_DB_PER_NEPER_POWER * g, np.float64)


@dataclass(frozen=True)
class Theorem1Check:
    """Numerical test of Zhang et al. 2001 Theorem 1 (identical split is optimal) [rad], [dB]."""

    phi0: float
    omega_m: float
    omega: float
    n: int
    samples: int
    seed: int
    identical_rise_db: float
    n_feasible: int
    best_random_rise_db: float
    best_random_split: tuple[float, ...]
    start_split: tuple[float, ...]
    optimiser_split: tuple[float, ...]
    optimiser_rise_db: float
    optimiser_success: bool
    max_deviation_rad: float

    @property
    def random_margin_db(self) -> float:
        """Best random split's rise minus the identical split's [dB]; >= 0 if Theorem 1 holds."""
        return self.best_random_rise_db - self.identical_rise_db

    def holds(self, *, tol_rad: float = 1e-5, tol_db: float = 1e-9) -> bool:
        """True if no split beat the identical one and the optimiser returned phi0/n."""
        return (
            self.optimiser_success
            and self.random_margin_db >= -tol_db
            and self.optimiser_rise_db >= self.identical_rise_db - tol_db
            and self.max_deviation_rad <= tol_rad
        )


def verify_theorem1(
    phi0: float, omega_m: float, omega: float, n: int, *, samples: int = 10_000, seed: int = 0
) -> Theorem1Check:
    """Compare the identical split of ``phi0`` [rad] into n >= 2 parts with other splits.

    ``samples`` random splits are drawn from Dirichlet(1, ..., 1) * phi0 (generator seeded
    with ``seed``); those with a part >= pi/2 cannot be realised and are dropped
    (``n_feasible`` counts the rest).  Then scipy SLSQP minimises A(omega) over phi_i with
    sum phi_i = phi0, 0 < phi_i < pi/2 (analytic gradient), from an unequal start (weights
    1..2).  ``omega_m``, ``omega`` [rad/s].

    Notes
    -----
    Zhang et al. 2001 Theorem 1, stated for omega > omega_m.  ln|G_i(j omega)| is convex in phi_i
    for every omega > 0 (checked numerically), so the equal split is the global minimum anywhere.
    """
    p, k = _check_order(phi0, n)
    check_int_range('n', k, 2, _N_LIMIT)
    m = check_int_range('samples', samples, 1, 10_000_000)
    c = _ratio_sq(omega_m, omega)
    eq = np.full(k, p / k)
    ident = float(_split_rise(eq, c))
    rng = np.random.default_rng(seed)
    draws = rng.dirichlet(np.ones(k), size=m) * p
    ok = draws[np.all(draws < _HALF_PI, axis=1)]
    rises = _split_rise(ok, c) if ok.shape[0] else np.array([math.inf])
    i = int(np.argmin(rises))
    best, best_split = float(rises[i]), tuple(float(x) for x in ok[i]) if ok.shape[0] else ()
    w = 1.0 + np.arange(k) / (k - 1.0)
    x0 = p * w / np.sum(w)
    cap = 0.5 * (p / k + _HALF_PI)
    if x0.max() > cap:
        t = (x0.max() - cap) / (x0.max() - p / k)
        x0 = (1.0 - t) * x0 + t * eq
    eps = 1e-9
    res = minimize(
        lambda x: float(_split_rise(x, c)),
        x0,
        jac=lambda x: _split_rise_grad(x, c),
        method='SLSQP',
        bounds=[(eps, _HALF_PI - eps)] * k,
        constraints=[{'type': 'eq', 'fun': lambda x: np.sum(x) - p, 'jac': lambda x: np.ones(k)}],
        options={'ftol': 1e-15, 'maxiter': 1000},
    )
    xs = np.asarray(res.x, dtype=np.float64)
    success = bool(res.success) and abs(float(np.sum(xs)) - p) < 1e-9
    dev = float(np.max(np.abs(xs - p / k)))
    start, opt = tuple(float(x) for x in x0), tuple(float(x) for x in xs)
    return Theorem1Check(
        phi0=p, omega_m=float(omega_m), omega=float(omega), n=k, samples=m, seed=seed,
        identical_rise_db=ident, n_feasible=int(ok.shape[0]), best_random_rise_db=best,
        best_random_split=best_split, start_split=start, optimiser_split=opt,
        optimiser_rise_db=float(_split_rise(xs, c)), optimiser_success=success,
        max_deviation_rad=dev,
    )  # fmt: skip


@dataclass(frozen=True)
class Theorem2Check:
    """Identical-stage cascade rise A(omega) [dB] per n (Zhang et al. 2001 Theorem 2)."""

    phi0: float
    omega_m: float
    omega: float
    n_values: tuple[int, ...]
    rise_db: tuple[float, ...]

    @property
    def decrements_db(self) -> tuple[float, ...]:
        """A(n) - A(n+1) [dB]."""
        return _decrements(self.rise_db)

    @property
    def strictly_decreasing(self) -> bool:
        """True if every decrement is > 0."""
        return all(d > 0.0 for d in self.decrements_db)


def verify_theorem2(
    phi0: float, omega_m: float, omega: float, *, n_max: int = 20
) -> Theorem2Check:
    """Tabulate A(omega) for identical stages, n = min_order(phi0)..n_max.

    Notes
    -----
    Zhang et al. 2001 Theorem 2; its proof covers omega = omega_m only (eq. (8), (9)).
    """
    n_min = min_order(phi0)
    ns = tuple(range(n_min, check_int_range('n_max', n_max, n_min + 1, _N_LIMIT) + 1))
    rise = tuple(_identical_rise(phi0, omega_m, omega, k) for k in ns)
    return Theorem2Check(float(phi0), float(omega_m), float(omega), ns, rise)


def _half_unit(x: float, sig: int = 2) -> float:
    """Half a unit in the last printed place of ``x`` printed to ``sig`` significant figures."""
    return 0.5 * 10.0 ** (math.floor(math.log10(abs(x))) - sig + 1)


@dataclass(frozen=True)
class Eq11Check:
    """The application design of Zhang et al. 2001 next to its printed eq. (11).

    Times in [s], frequencies in [rad/s], phases in [rad].  ``printed_*`` values are derived
    from :data:`PRINTED_EQ11`; ``printed_total_phase_range`` is the total lead at
    ``omega_m`` over the rounding box of the printed (aT, T).
    """

    design: LeadDesign
    n_from_eq10: int
    printed_aT: float
    printed_T: float
    printed_a: float
    printed_center: float
    printed_stage_phase: float
    printed_total_phase: float
    printed_total_phase_range: tuple[float, float]

    @property
    def stage(self) -> LeadStage:
        """The computed stage (all five are equal): ``.a``, ``.T``, ``.aT``."""
        return self.design.stages[0]

    @property
    def T_within_print(self) -> bool:
        """True if the computed T rounds to the printed one (2 significant figures)."""
        return abs(self.stage.T - self.printed_T) <= _half_unit(self.printed_T)

    @property
    def aT_within_print(self) -> bool:
        """True if the computed aT rounds to the printed one (2 significant figures)."""
        return abs(self.stage.aT - self.printed_aT) <= _half_unit(self.printed_aT)


def reproduce_eq11() -> Eq11Check:
    """Design phi0 = 108 deg at omega_m = 40 Hz with n = 5 and compare with eq. (11).

    Notes
    -----
    Zhang et al. 2001 eq. (11) and Sec. 4; ``n_from_eq10`` applies eq. (10) as printed with
    omega = 3 omega_m (no resonance).
    """
    wm = _TWO_PI * EQ11_OMEGA_M_HZ
    phi0 = math.radians(EQ11_PHI0_DEG)
    design = identical_stages(phi0, wm, EQ11_N)
    n10 = optimal_order(phi0, wm, default_concern_frequency(wm)).n_opt
    paT, pT = PRINTED_EQ11
    printed = LeadStage(a=paT / pT, T=pT)
    stage_phase = float(np.angle(printed.frequency_response(wm)))
    hz, ht = _half_unit(paT), _half_unit(pT)

    def total(zero: float, pole: float) -> float:
        return EQ11_N * (math.atan(zero * wm) - math.atan(pole * wm))

    box = (total(paT - hz, pT + ht), total(paT + hz, pT - ht))
    return Eq11Check(
        design, n10, paT, pT, printed.a, printed.omega_m, stage_phase, EQ11_N * stage_phase, box
    )
