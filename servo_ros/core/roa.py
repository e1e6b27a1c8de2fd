"""Region of attraction by simulation, set beside the certified level c*.

Switch-on states ``(theta0, omega0)`` with the controller at rest form a plane of the state
space; the batch simulator runs every grid point at once and the result says how the
simulated region compares with the certified one: every start inside ``{V <= c*}`` must
converge (the theorem), and the smallest ``V`` of a start that does not converge bounds how
conservative c* is on that plane.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from servo_ros.core.batch import simulate_batch
from servo_ros.core.loop import X2_SCALE
from servo_ros.core.lyapunov import LyapunovFunction
from servo_ros.core.params import LoopParams
from servo_ros.errors import check_int_range, check_positive

__all__ = ['RoaMap', 'RoaSearch', 'certified_extent', 'roa_map', 'roa_maps', 'roa_search']

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class RoaMap:
    """Simulated region of attraction on the switch-on plane.

    Attributes
    ----------
    theta0, omega0 : ndarray, shape (k,)
        Grid axes [rad], [rad/s].
    converged : ndarray of bool, shape (len(omega0), len(theta0))
        Whether each start settled within 1 arcsec.
    V0 : ndarray, shape like ``converged``
        Lyapunov function at each start.
    c_star : float
        Certified level compared against.
    n_inside, n_inside_converged : int
        Starts with ``V0 <= c*`` and how many of them converged (must be equal).
    min_V0_diverged : float
        Smallest ``V0`` among starts that did not converge (inf if all converged).
    duration : float
        Simulated time per start [s].
    """

    theta0: F64
    omega0: F64
    converged: NDArray[np.bool_]
    V0: F64
    c_star: float
    n_inside: int
    n_inside_converged: int
    min_V0_diverged: float
    duration: float

    @property
    def fraction_converged(self) -> float:
        """Share of the grid that converged."""
        return float(np.mean(self.converged))

    @property
    def conservatism(self) -> float:
        """``min_V0_diverged / c*``: how much larger the simulated region is on this plane."""
        return self.min_V0_diverged / self.c_star if self.c_star > 0 else math.inf

    def to_dict(self) -> dict[str, object]:
        """JSON summary (the grid itself is left out)."""
        return {
            'theta0_range_rad': [float(self.theta0[0]), float(self.theta0[-1])],
            'omega0_range_rad_s': [float(self.omega0[0]), float(self.omega0[-1])],
            'grid': [int(self.omega0.size), int(self.theta0.size)],
            'fraction_converged': self.fraction_converged,
            'c_star': self.c_star,
            'n_inside': self.n_inside,
            'n_inside_converged': self.n_inside_converged,
            'min_V0_diverged': self.min_V0_diverged,
            'conservatism': self.conservatism,
            'duration_s': self.duration,
        }


def roa_map(
    params: LoopParams,
    lyap: LyapunovFunction,
    c_star: float,
    *,
    theta_max: float,
    omega_max: float,
    n: int = 41,
    duration: float = 5.0,
) -> RoaMap:
    """Simulate an ``n x n`` grid of switch-on states and compare with ``c*``.

    Parameters
    ----------
    params : LoopParams
        The loop.
    lyap : LyapunovFunction
        V in analysis coordinates of ``params``.
    c_star : float
        Its certified level.
    theta_max, omega_max : float
        Grid half-widths [rad], [rad/s].
    n : int
        Points per axis.
    duration : float
        Simulated time per start [s].
    """
    (m,) = roa_maps(
        params, [(lyap, c_star)], theta_max=theta_max, omega_max=omega_max, n=n, duration=duration
    )
    return m


def certified_extent(
    params: LoopParams, lyap: LyapunovFunction, c_star: float
) -> tuple[float, float]:
    """Half-widths of ``{V <= c*}`` on the switch-on plane: (theta [rad], omega [rad/s]).

    On the plane ``x = (Kg_eff theta, X2_SCALE omega, 0, ...)`` V is the quadratic form
    ``q^T Q q`` of ``q = (theta, omega)`` with ``Q = D P[:2, :2] D``, ``D = diag(Kg_eff,
    X2_SCALE)``; the ellipse ``q^T Q q <= c`` reaches ``sqrt(c (Q^-1)_ii)`` along axis i.
    """
    d = np.diag([params.effective_kg, X2_SCALE])
    q = d @ np.asarray(lyap.P, dtype=np.float64)[:2, :2] @ d
    qi = np.linalg.inv(q)
    c = max(float(c_star), 0.0)
    return math.sqrt(c * qi[0, 0]), math.sqrt(c * qi[1, 1])


def roa_maps(
    params: LoopParams,
    levels: Sequence[tuple[LyapunovFunction, float]],
    *,
    theta_max: float,
    omega_max: float,
    n: int = 41,
    duration: float = 5.0,
) -> list[RoaMap]:
    """One simulated ``n x n`` grid of switch-on states compared with several ``(V, c*)``.

    The grid is simulated once whatever the number of levels.  Parameters as
    :func:`roa_map`; returns one map per level, in order.
    """
    check_positive('theta_max', theta_max)
    check_positive('omega_max', omega_max)
    check_int_range('n', n, 2, 2001)
    th = np.linspace(-theta_max, theta_max, n)
    om = np.linspace(-omega_max, omega_max, n)
    TH, OM = np.meshgrid(th, om)
    res = simulate_batch(params, TH.ravel(), OM.ravel(), duration=duration)
    conv = res.converged.reshape(TH.shape)
    X0 = np.zeros((TH.size, params.n_states))
    X0[:, 0] = params.effective_kg * TH.ravel()
    X0[:, 1] = X2_SCALE * OM.ravel()
    div = ~conv
    out = []
    for lyap, c_star in levels:
        V0 = lyap.V(X0).reshape(TH.shape)
        inside = c_star >= V0
        out.append(
            RoaMap(
                theta0=th,
                omega0=om,
                converged=conv,
                V0=V0,
                c_star=float(c_star),
                n_inside=int(np.count_nonzero(inside)),
                n_inside_converged=int(np.count_nonzero(inside & conv)),
                min_V0_diverged=float(np.min(V0[div])) if np.any(div) else math.inf,
                duration=float(duration),
            )
        )
    return out


@dataclass(frozen=True)
class RoaSearch:
    """Grids scaled to the certified ellipse, widened until a start does not converge.

    Attributes
    ----------
    theta_c, omega_c : float
        Half-widths of the widest certified ellipse on the switch-on plane [rad], [rad/s]
        (see :func:`certified_extent`).
    scales : list of float
        Grid half-widths tried, in units of ``(theta_c, omega_c)`` [-].
    fractions : list of float
        Share of each grid that converged [-].
    first : list of RoaMap
        The first grid (it crosses c*: ``scales[0]`` > 1), one map per level.
    last : list of RoaMap
        The last grid (the first one where a start did not converge, or the widest tried).
    found : bool
        Whether a start that does not converge was found.
    duration : float
        Simulated time per start [s].
    """

    theta_c: float
    omega_c: float
    scales: list[float]
    fractions: list[float]
    first: list[RoaMap]
    last: list[RoaMap]
    found: bool
    duration: float

    def to_dict(self) -> dict[str, object]:
        """JSON summary (maps are reported per level by the caller)."""
        return {
            'theta_c_rad': self.theta_c,
            'omega_c_rad_s': self.omega_c,
            'scales': list(self.scales),
            'fractions_converged': list(self.fractions),
            'found_non_converging': self.found,
            'duration_s': self.duration,
        }


def roa_search(
    params: LoopParams,
    levels: Sequence[tuple[LyapunovFunction, float]],
    *,
    n: int = 41,
    duration: float = 5.0,
    first_scale: float = 2.0,
    growth: float = 4.0,
    max_theta: float = math.pi,
    progress: Callable[[str], None] | None = None,
) -> RoaSearch:
    """Simulated region around the certified one.

    Grids of ``s`` times the widest certified ellipse, ``s = first_scale * growth**k``, are
    simulated until a start does not converge within ``duration`` or the grid reaches
    ``max_theta``.  The first grid crosses every certified level (its corners lie outside
    the ellipse), so it checks the theorem on starts inside and outside c*; the last one
    bounds how conservative c* is (``min V0 not converged / c*``).

    Parameters
    ----------
    params : LoopParams
        The loop.
    levels : sequence of (LyapunovFunction, float)
        Each V with its certified level c*.
    n : int
        Points per axis.
    duration : float
        Simulated time per start [s].
    first_scale, growth : float
        First grid and the factor between grids [-] (``growth`` > 1).
    max_theta : float
        Widest grid in theta [rad].
    progress : callable, optional
        Called with a short text before each grid.
    """
    check_positive('first_scale', first_scale)
    check_positive('growth - 1', growth - 1.0)
    ext = [certified_extent(params, lyap, c) for lyap, c in levels]
    theta_c = max(e[0] for e in ext)
    omega_c = max(e[1] for e in ext)
    check_positive('certified theta extent', theta_c)
    scales: list[float] = []
    fractions: list[float] = []
    first: list[RoaMap] = []
    maps: list[RoaMap] = []
    s = first_scale
    while True:
        if progress is not None:
            progress(
                f'grid {len(scales) + 1}: {n}x{n} starts, {s:g} x the certified ellipse '
                f'(theta0 up to {math.degrees(s * theta_c):.3g} deg)'
            )
        maps = roa_maps(
            params, levels, theta_max=s * theta_c, omega_max=s * omega_c, n=n, duration=duration
        )
        first = first or maps
        scales.append(s)
        fractions.append(maps[0].fraction_converged)
        found = not bool(np.all(maps[0].converged))
        if found or s * theta_c >= max_theta:
            break
        s = min(s * growth, max_theta / theta_c)
    return RoaSearch(theta_c, omega_c, scales, fractions, first, maps, found, float(duration))
