"""Certified region of a quadratic Lyapunov function along a switched field (Wang 1979 Sec. V).

``c* = inf { V(x) : x != 0, dV/dt(x) >= 0 }`` is the largest level with
``{V <= c} subset {dV/dt < 0} U {0}``.  The field is a black box ``f(X) -> (m, n)``
(piecewise affine in practice: saturations); the whole state space is searched: (1) rays
``x = r d`` through quasi-random directions on the V-unit ellipsoid, a geometric r-grid scan
for the first ``dV/dt >= 0`` and bisection (``V = r^2`` there); (2) SLSQP refinement of the best
rays (``min V`` s.t. ``dV/dt >= 0``); (3) a sampling verification inside and just outside.
:func:`plane_level` does the same in a plane ``x[axis] = value`` (the paper's Fig. 3).  The
search runs in whitened coordinates ``z`` of an affine set ``x = center + M z`` in which
``V(x) = v0 + |z|^2``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.stats
from numpy.typing import ArrayLike, NDArray

from servo_ros.core.lyapunov import Field, LyapunovFunction, check_lyapunov_matrix
from servo_ros.errors import (
    ConfigError,
    check_finite,
    check_int_range,
    check_positive,
    check_range,
)

__all__ = [
    'CertifiedLevel',
    'PlaneLevel',
    'RegionLabeler',
    'Restriction',
    'SearchOptions',
    'Status',
    'Verification',
    'certified_level',
    'plane_level',
]

Status = Literal['found', 'origin', 'beyond_search']
RegionLabeler = Callable[[NDArray[np.float64]], ArrayLike]
"""Optional callable ``X (m, n) -> labels (m,)`` naming the field region of each state."""
Restriction = Callable[[NDArray[np.float64]], ArrayLike]
"""Optional callable ``X (m, n) -> bool (m,)``: only states where it is True may violate."""

_FEAS_TOL = 1e-9  # tolerated negative cosine at a refined (tangency) point


@dataclass(frozen=True)
class SearchOptions:
    """Accuracy / runtime knobs of :func:`certified_level` and :func:`plane_level`.

    Attributes
    ----------
    n_directions : int
        Ray directions (scrambled Sobol through the normal inverse CDF, or Gaussian, on the
        unit sphere of ``z``; uniform angles when the search set is 2-D).
    n_grid, r_min, r_max : int, float, float
        Geometric ray grid: ``n_grid`` radii from ``r_min`` to ``r_max`` in units of
        ``sqrt(V)``, i.e. levels ``r_min^2 .. r_max^2`` are searched.
    n_bisect, n_refine : int
        Bisection steps after the scan; best rays refined by SLSQP (0: none).
    n_verify, verify_tol, shell, local_radius : int, float, float, float
        Verification: ``n_verify`` samples each in ``{V <= c(1 - verify_tol)}``, in
        ``{c <= V <= c(1 + shell)}`` and around ``x*`` (Gaussian, std
        ``local_radius sqrt(c)`` in ``z``); ``n_verify = 0`` skips it.
    sampler : {'sobol', 'gaussian'}
    seed : int
        Seed of every random draw (results are reproducible).
    chunk_rows : int
        Maximum number of states passed to the field in one call.
    """

    n_directions: int = 8192
    n_grid: int = 256
    r_min: float = 1e-4
    r_max: float = 1e4
    n_bisect: int = 48
    n_refine: int = 8
    n_verify: int = 20000
    verify_tol: float = 1e-6
    shell: float = 0.05
    local_radius: float = 0.02
    sampler: Literal['sobol', 'gaussian'] = 'sobol'
    seed: int = 0
    chunk_rows: int = 1 << 16

    def __post_init__(self) -> None:
        check_int_range('n_directions', self.n_directions, 2, 10_000_000)
        check_int_range('n_grid', self.n_grid, 2, 100_000)
        check_positive('r_min', self.r_min)
        check_range('r_max', self.r_max, self.r_min, math.inf, lo_open=True, hi_open=True)
        check_int_range('n_bisect', self.n_bisect, 1, 200)
        check_int_range('n_refine', self.n_refine, 0, 10_000)
        check_int_range('n_verify', self.n_verify, 0, 100_000_000)
        check_range('verify_tol', self.verify_tol, 0.0, 1.0, hi_open=True)
        check_positive('shell', self.shell)
        check_positive('local_radius', self.local_radius)
        if self.sampler not in ('sobol', 'gaussian'):
            msg = f"parameter 'sampler' = {self.sampler!r} is invalid: allowed 'sobol', 'gaussian'"
            raise ConfigError(msg)
        check_int_range('seed', self.seed, 0, 2**63 - 1)
        check_int_range('chunk_rows', self.chunk_rows, 1, 1 << 30)


@dataclass(frozen=True)
class Verification:
    """Sampling check of a level ``c``.

    Attributes
    ----------
    n_inside, n_inside_nonneg, n_shell, n_shell_nonneg, n_local, n_local_nonneg : int
        Samples uniform in ``{V <= c(1 - tol)}``, in ``{c <= V <= c(1 + shell)}`` and around
        ``x*`` with ``V >= c``, and how many of each have ``dV/dt >= 0`` (inside: must be 0).
    min_v_nonneg : float
        Smallest ``V`` among all sampled points with ``dV/dt >= 0`` (inf if none).
    """

    n_inside: int
    n_inside_nonneg: int
    n_shell: int
    n_shell_nonneg: int
    n_local: int
    n_local_nonneg: int
    min_v_nonneg: float

    def __post_init__(self) -> None:
        for k in ('inside', 'shell', 'local'):
            n, bad = getattr(self, f'n_{k}'), getattr(self, f'n_{k}_nonneg')
            if not 0 <= bad <= n:
                msg = f'Verification: n_{k}_nonneg = {bad} must be in [0, n_{k} = {n}]'
                raise ConfigError(msg)

    @property
    def passed(self) -> bool:
        """No sampled point inside the level has ``dV/dt >= 0``."""
        return self.n_inside_nonneg == 0

    @property
    def tight(self) -> bool:
        """Some sampled point just outside the level has ``dV/dt >= 0``."""
        return self.n_shell_nonneg + self.n_local_nonneg > 0

    def to_dict(self) -> dict[str, object]:
        """Plain-data form for reports."""
        d: dict[str, object] = asdict(self)
        d['passed'] = self.passed
        d['tight'] = self.tight
        return d


@dataclass(frozen=True)
class _Level:
    """Fields shared by :class:`CertifiedLevel` and :class:`PlaneLevel`."""

    status: Status
    x_star: tuple[float, ...] | None
    dvdt_star: float | None
    region: int | None
    verification: Verification | None
    runtime_s: float
    name: str

    def to_dict(self) -> dict[str, object]:
        """Plain-data form for reports."""
        d: dict[str, object] = asdict(self)
        d['verification'] = None if self.verification is None else self.verification.to_dict()
        return d


@dataclass(frozen=True)
class CertifiedLevel(_Level):
    """Result of :func:`certified_level`.

    Attributes
    ----------
    status : {'found', 'origin', 'beyond_search'}
        ``'origin'``: ``dV/dt >= 0`` arbitrarily close to 0 (already at ``V = r_min^2``, or
        ``J^T P + P J`` of the linearisation is not negative definite): nothing is certified.
    x_star, dvdt_star, region : tuple of float, float, int (or None)
        Minimiser (``V = c*``, ``dV/dt ~ 0``), ``dV/dt`` there, its ``region_of`` label.
    verification : Verification or None
    runtime_s : float
        Wall time [s].
    name : str
        Name of the Lyapunov function.
    c_star : float
        Certified level (0 for ``'origin'``; for ``'beyond_search'`` the searched ``r_max^2``,
        a lower bound of the true ``c*``).
    c_scan : float
        Level of the ray scan before refinement (``>= c_star``).
    n_directions, n_crossing : int
        Rays scanned; rays meeting ``dV/dt >= 0`` within ``r_max``.
    refined, linear_ok : bool
        SLSQP lowered the level; ``J^T P + P J`` (central differences at 0) is neg. definite.
    """

    c_star: float
    c_scan: float
    n_directions: int
    n_crossing: int
    refined: bool
    linear_ok: bool

    def __post_init__(self) -> None:
        if not self.c_star >= 0.0:
            msg = f"CertifiedLevel: 'c_star' = {self.c_star!r} must be >= 0"
            raise ConfigError(msg)


@dataclass(frozen=True)
class PlaneLevel(_Level):
    """Result of :func:`plane_level`: ``inf { V : x[axis] = value, x != 0, dV/dt >= 0 }``.

    Attributes
    ----------
    status, x_star, dvdt_star, region, verification, runtime_s, name
        As in :class:`CertifiedLevel` (``'origin'`` only for planes through 0).
    axis, value : int, float
        The plane ``x[axis] = value``.
    c_plane : float
        Largest in-plane level ``k`` whose closed curve ``V = k`` lies in ``{dV/dt < 0}``.
    x_center, v_center : tuple of float, float
        Point of the plane with the least V (centre of the in-plane level curves), ``V`` there.
    """

    axis: int
    value: float
    c_plane: float
    x_center: tuple[float, ...]
    v_center: float

    def __post_init__(self) -> None:
        if not self.c_plane >= 0.0:
            msg = f"PlaneLevel: 'c_plane' = {self.c_plane!r} must be >= 0"
            raise ConfigError(msg)


# --- internals ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Problem:
    """Affine search set ``x = center + M z`` with ``V(x) = v0 + |z|^2``."""

    P: NDArray[np.float64]
    field: Field
    center: NDArray[np.float64]
    M: NDArray[np.float64]
    v0: float
    chunk_rows: int
    restrict: Restriction | None = None

    @property
    def k(self) -> int:
        return int(self.M.shape[1])

    def x_of(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(self.center + z @ self.M.T, dtype=np.float64)

    def f(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The field at the rows of ``x``, shape-checked."""
        f = np.asarray(self.field(x), dtype=np.float64)
        if f.shape != x.shape:
            msg = f'field returned shape {f.shape} for states of shape {x.shape}: must be equal'
            raise ConfigError(msg)
        return f

    def dvdt(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """``dV/dt`` per row, evaluated in chunks."""
        out = np.empty(X.shape[0])
        step = self.chunk_rows
        for i in range(0, X.shape[0], step):
            x = X[i : i + step]
            f = self.f(x)
            out[i : i + step] = 2.0 * np.einsum('ij,jk,ik->i', x, self.P, f)
        if not np.all(np.isfinite(out)):
            msg = 'field returned non-finite values: dV/dt cannot be evaluated'
            raise ConfigError(msg)
        if self.restrict is not None:
            keep = np.asarray(self.restrict(X), dtype=bool).reshape(-1)
            out[~keep] = -1.0
        return out

    def cosine(self, x: NDArray[np.float64]) -> float:
        """``dV/dt / (2 |L^T x| |L^T f|)``: dimensionless sign-preserving version of dV/dt."""
        xx = x[None, :]
        if self.restrict is not None and not bool(np.asarray(self.restrict(xx)).reshape(-1)[0]):
            return -1.0
        f = self.f(xx)[0]
        num = 2.0 * float(x @ self.P @ f)
        den = 2.0 * math.sqrt(max(float(x @ self.P @ x), 0.0) * max(float(f @ self.P @ f), 0.0))
        return num / den if den > 0.0 else num


def _unit_sphere(k: int, m: int, opts: SearchOptions) -> NDArray[np.float64]:
    """``m`` directions on the unit sphere of R^k (quasi-random unless ``k <= 2``)."""
    if k == 1:
        return np.array([[1.0], [-1.0]])
    if k == 2:
        t = 2.0 * np.pi * (np.arange(m) + 0.5) / m
        return np.column_stack([np.cos(t), np.sin(t)])
    if opts.sampler == 'sobol':
        sob = scipy.stats.qmc.Sobol(d=k, scramble=True, seed=opts.seed)
        u = sob.random_base2(max(1, math.ceil(math.log2(m))))[:m]
        g = scipy.stats.norm.ppf(np.clip(u, 1e-12, 1.0 - 1e-12))
    else:
        g = np.random.default_rng(opts.seed).standard_normal((m, k))
    nrm = np.linalg.norm(g, axis=1, keepdims=True)
    return np.asarray(g / np.where(nrm > 0.0, nrm, 1.0), dtype=np.float64)


def _first_crossing(
    prob: _Problem, dirs: NDArray[np.float64], grid: NDArray[np.float64], n_bisect: int
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Smallest ``rho`` on each ray ``z = rho d`` with ``dV/dt >= 0``.

    Returns ``(rho, at_start)``: ``rho = inf`` where the grid meets none, ``at_start`` where
    the first grid point already has ``dV/dt >= 0`` (then ``rho = grid[0]``).
    """
    m, ng = dirs.shape[0], grid.size
    first = np.full(m, -1, dtype=np.int64)
    per = max(1, prob.chunk_rows // ng)
    for i in range(0, m, per):
        d = dirs[i : i + per]
        z = (grid[None, :, None] * d[:, None, :]).reshape(-1, prob.k)
        pos = (prob.dvdt(prob.x_of(z)) >= 0.0).reshape(d.shape[0], ng)
        first[i : i + per] = np.where(pos.any(axis=1), np.argmax(pos, axis=1), -1)
    rho = np.full(m, np.inf)
    at_start = first == 0
    rho[at_start] = grid[0]
    idx = np.flatnonzero(first > 0)
    if idx.size:
        lo, hi, d = grid[first[idx] - 1], grid[first[idx]], dirs[idx]
        for _ in range(n_bisect):
            mid = 0.5 * (lo + hi)
            ok = prob.dvdt(prob.x_of(mid[:, None] * d)) >= 0.0
            hi = np.where(ok, mid, hi)
            lo = np.where(ok, lo, mid)
        rho[idx] = hi
    return rho, at_start


def _refine(prob: _Problem, z0: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """SLSQP on ``min |z|^2`` s.t. cosine(dV/dt) >= 0, from ``z0``; None if not feasible."""
    r0 = float(np.linalg.norm(z0))
    if r0 == 0.0:
        return None

    def con(u: NDArray[np.float64]) -> float:
        return prob.cosine(prob.x_of(r0 * u))

    try:
        res = scipy.optimize.minimize(
            lambda u: float(u @ u), z0 / r0, jac=lambda u: 2.0 * u, method='SLSQP',
            constraints=[{'type': 'ineq', 'fun': con}], options={'maxiter': 200, 'ftol': 1e-13},
        )  # fmt: skip
    except (ValueError, FloatingPointError, np.linalg.LinAlgError):
        return None
    u = np.asarray(res.x, dtype=np.float64)
    if not np.all(np.isfinite(u)) or float(u @ u) < 1e-12 or con(u) < -_FEAS_TOL:
        return None
    return np.asarray(r0 * u, dtype=np.float64)


def _verify(
    prob: _Problem, c: float, z_star: NDArray[np.float64], opts: SearchOptions
) -> Verification:
    rng = np.random.default_rng(opts.seed + 1)
    n, k = opts.n_verify, prob.k
    g = rng.standard_normal((3, n, k))
    g[:2] /= np.linalg.norm(g[:2], axis=2, keepdims=True)
    r_in2 = c * (1.0 - opts.verify_tol) - prob.v0  # inside: |z|^2 <= c (1 - tol) - v0
    z_in = g[0] * (np.sqrt(max(r_in2, 0.0)) * rng.random(n) ** (1.0 / k))[:, None]
    z_in = z_in[np.linalg.norm(prob.x_of(z_in), axis=1) > 0.0] if r_in2 > 0.0 else z_in[:0]
    r_sh2 = c * (1.0 + opts.shell * rng.random(n)) - prob.v0  # shell: c <= V <= c (1 + shell)
    z_sh = g[1] * np.sqrt(np.maximum(r_sh2, 0.0))[:, None]
    z_lo = z_star[None, :] + opts.local_radius * math.sqrt(c) * g[2]  # local, outside
    z_lo = z_lo[prob.v0 + np.sum(z_lo**2, axis=1) >= c]
    counts: list[int] = []
    min_v = math.inf
    for z in (z_in, z_sh, z_lo):
        bad = prob.dvdt(prob.x_of(z)) >= 0.0 if z.shape[0] else np.zeros(0, dtype=bool)
        counts += [int(z.shape[0]), int(np.count_nonzero(bad))]
        if bad.any():
            min_v = min(min_v, prob.v0 + float(np.min(np.sum(z[bad] ** 2, axis=1))))
    return Verification(
        counts[0], counts[1], counts[2], counts[3], counts[4], counts[5], min_v_nonneg=min_v
    )


def _lyap(lyap: LyapunovFunction | ArrayLike) -> tuple[NDArray[np.float64], str]:
    if isinstance(lyap, LyapunovFunction):
        return np.asarray(lyap.P, dtype=np.float64), lyap.name
    return check_lyapunov_matrix('P', lyap), 'P'


def _linear_ok(prob: _Problem, opts: SearchOptions) -> tuple[bool, NDArray[np.float64]]:
    """Negative definiteness of ``J^T P + P J`` with J from central differences at 0."""
    h = opts.r_min / np.sqrt(np.diag(prob.P))  # V(h_i e_i) = r_min^2
    J = ((prob.f(np.diag(h)) - prob.f(-np.diag(h))) / (2.0 * h[:, None])).T  # col i: df/dx_i
    S = J.T @ prob.P + prob.P @ J
    w, v = np.linalg.eigh(0.5 * (S + S.T))
    scale = max(float(np.max(np.abs(w))), 1e-300)
    x_bad = v[:, -1] * opts.r_min / math.sqrt(float(v[:, -1] @ prob.P @ v[:, -1]))
    return bool(w[-1] < -1e-12 * scale), np.asarray(x_bad, dtype=np.float64)


def _search(
    prob: _Problem, opts: SearchOptions, grid: NDArray[np.float64]
) -> tuple[float, NDArray[np.float64] | None, float, int, bool, bool]:
    """Scan + refine.  Returns (c, z_star, c_scan, n_crossing, at_start, refined)."""
    dirs = _unit_sphere(prob.k, opts.n_directions, opts)
    rho, at_start = _first_crossing(prob, dirs, grid, opts.n_bisect)
    finite = np.isfinite(rho)
    if at_start.any():
        i = int(np.flatnonzero(at_start)[0])
        z = rho[i] * dirs[i]
        return prob.v0 + float(rho[i] ** 2), z, prob.v0 + float(rho[i] ** 2), 0, True, False
    if not finite.any():
        return math.inf, None, math.inf, 0, False, False
    order = np.argsort(rho)
    z_best = rho[order[0]] * dirs[order[0]]
    c_scan = prob.v0 + float(rho[order[0]] ** 2)
    c_best = c_scan
    refined = False
    for i in order[: min(opts.n_refine, int(finite.sum()))]:
        z = _refine(prob, rho[i] * dirs[i])
        if z is not None and prob.v0 + float(z @ z) < c_best:
            c_best, z_best, refined = prob.v0 + float(z @ z), z, True
    return c_best, z_best, c_scan, int(finite.sum()), False, refined


def _finish(
    prob: _Problem,
    opts: SearchOptions,
    status: Status,
    c: float,
    z: NDArray[np.float64] | None,
    region_of: RegionLabeler | None,
) -> tuple[tuple[float, ...] | None, float | None, int | None, Verification | None]:
    """Shared result fields: x_star, dvdt_star, region, verification."""
    if z is None:
        return None, None, None, None
    x = prob.x_of(z[None, :])[0]
    ver = _verify(prob, c, z, opts) if status == 'found' and opts.n_verify > 0 else None
    dv = float(prob.dvdt(x[None, :])[0])
    reg = None if region_of is None else int(np.asarray(region_of(x[None, :])).reshape(-1)[0])
    return tuple(float(v) for v in x), dv, reg, ver


# --- public API -----------------------------------------------------------------------------


def certified_level(
    lyap: LyapunovFunction | ArrayLike,
    field: Field,
    *,
    options: SearchOptions | None = None,
    region_of: RegionLabeler | None = None,
    restrict: Restriction | None = None,
) -> CertifiedLevel:
    """Largest certified level ``c* = inf { V(x) : x != 0, dV/dt(x) >= 0 }`` over the whole space.

    Parameters
    ----------
    lyap : LyapunovFunction or array_like, shape (n, n)
        ``V = x^T P x`` (``P`` symmetric positive definite).
    field : callable
        Vectorised field ``f(X) -> (m, n)`` of the real (switched, saturating) loop.
    options : SearchOptions, optional
        Accuracy / runtime knobs; defaults to ``SearchOptions()``.
    region_of : callable, optional
        ``X -> labels (m,)``; labels the region of the minimiser in the result.
    restrict : callable, optional
        ``X -> bool (m,)``: only states where it is True count as violating; the result is
        then ``inf { V : x != 0, restrict(x), dV/dt(x) >= 0 }``.

    Returns
    -------
    CertifiedLevel

    Notes
    -----
    Wang 1979 Section V asks for the largest closed level ``V = k`` inside ``{dV/dt < 0}``; the
    paper reads it on two planes only, this searches every direction.  The result estimates
    the infimum from above: each reported level is attained at a point with ``dV/dt >= 0``
    (up to a cosine of 1e-9 after refinement); the verification samples check it.
    """
    t0 = time.perf_counter()
    opts = SearchOptions() if options is None else options
    P, name = _lyap(lyap)
    n = P.shape[0]
    M = scipy.linalg.solve_triangular(np.linalg.cholesky(P).T, np.eye(n), lower=False)
    prob = _Problem(P, field, np.zeros(n), M, 0.0, opts.chunk_rows, restrict)  # x = L^-T z
    lin_ok, x_lin = _linear_ok(prob, opts)
    if not lin_ok and restrict is not None:
        lin_ok = not bool(np.asarray(restrict(x_lin[None, :])).reshape(-1)[0])
    grid = np.geomspace(opts.r_min, opts.r_max, opts.n_grid)
    c, z, c_scan, n_cross, at_start, refined = _search(prob, opts, grid)
    status: Status = 'found'
    if at_start or not lin_ok:
        status, c = 'origin', 0.0
        if not at_start:
            z = scipy.linalg.solve_triangular(M, x_lin)
    elif z is None:
        status, c = 'beyond_search', opts.r_max**2
    x_star, dv, reg, ver = _finish(prob, opts, status, c, z, region_of)
    return CertifiedLevel(
        status, x_star, dv, reg, ver, time.perf_counter() - t0, name,
        c_star=c, c_scan=c_scan, n_directions=opts.n_directions, n_crossing=n_cross,
        refined=refined, linear_ok=lin_ok,
    )  # fmt: skip


def plane_level(
    lyap: LyapunovFunction | ArrayLike,
    field: Field,
    *,
    axis: int,
    value: float,
    options: SearchOptions | None = None,
    region_of: RegionLabeler | None = None,
    restrict: Restriction | None = None,
) -> PlaneLevel:
    """In-plane certified level ``inf { V(x) : x[axis] = value, x != 0, dV/dt(x) >= 0 }``.

    Parameters
    ----------
    lyap : LyapunovFunction or array_like, shape (n, n)
    field : callable
        Vectorised field ``f(X) -> (m, n)``.
    axis, value : int, float
        The plane ``x[axis] = value`` (e.g. ``x3 = 6`` [V]: ``axis=2, value=6.0``).
    options : SearchOptions, optional
        As for :func:`certified_level`; ``n_directions`` rays in the plane.
    region_of : callable, optional
        Labels the region of the minimiser.
    restrict : callable, optional
        ``X -> bool (m,)``: only states where it is True count as violating, e.g. the
        ``u2 = +6`` clamp only, as the paper draws Fig. 3(a).

    Returns
    -------
    PlaneLevel

    Notes
    -----
    Wang 1979 Section V, Fig. 3(a)/(b): the largest closed curve ``V = k`` of the plane inside
    ``{dV/dt < 0}``.  In the plane the level curves are ellipses centred on the point of least
    V; rays are cast from that centre (the centre itself is checked first).  A plane is a
    subset of the space, so ``c_plane >= c*`` of :func:`certified_level`.
    """
    t0 = time.perf_counter()
    opts = SearchOptions() if options is None else options
    P, name = _lyap(lyap)
    n = P.shape[0]
    if n < 2:
        msg = f'plane_level needs a state dimension n >= 2, got n = {n}'
        raise ConfigError(msg)
    check_int_range('axis', axis, 0, n - 1)
    val = check_finite('value', value)
    W = np.delete(np.eye(n), axis, axis=1)  # n x (n-1) in-plane basis
    e = np.eye(n)[axis]
    Ps = W.T @ P @ W
    center = val * (e - W @ np.linalg.solve(Ps, W.T @ P @ e))
    v0 = float(center @ P @ center)
    M = W @ scipy.linalg.solve_triangular(np.linalg.cholesky(Ps).T, np.eye(n - 1), lower=False)
    prob = _Problem(P, field, center, M, v0, opts.chunk_rows, restrict)
    geo = np.geomspace(opts.r_min, opts.r_max, opts.n_grid)
    through_origin = v0 <= 0.0
    grid = geo if through_origin else np.concatenate([[0.0], geo])
    c, z, _c_scan, _n, at_start, _ref = _search(prob, opts, grid)
    status: Status = 'found'
    if z is None:
        status, c = 'beyond_search', v0 + opts.r_max**2
    elif at_start and through_origin:
        status, c = 'origin', 0.0
    elif at_start:  # the centre itself has dV/dt >= 0
        c, z = v0, np.zeros(n - 1)
    x_star, dv, reg, ver = _finish(prob, opts, status, c, z, region_of)
    return PlaneLevel(
        status, x_star, dv, reg, ver, time.perf_counter() - t0, name,
        axis=axis, value=val, c_plane=c, x_center=tuple(float(v) for v in center), v_center=v0,
    )  # fmt: skip
